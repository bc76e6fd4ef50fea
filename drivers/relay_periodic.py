"""The relay's periodic tasks (python-can-remote's ``periodic_start``/``periodic_stop``):
who runs which, when each is due, and the limits a client is held to.

The relay (:mod:`drivers.remote_relay`) sends what :meth:`PeriodicTasks.due` hands back;
the limits are :class:`~drivers.relay_clients.RelayLimits`' (a minimum period is checked
when the message is parsed, :func:`~drivers.relay_messages.periodic_start`).
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Any

from drivers.relay_clients import RelayClient, RelayLimits
from drivers.relay_messages import CanFrame, RelayInputError


@dataclass
class PeriodicTask:
    """One client's frame, sent every ``period_s`` until ``until`` (monotonic s; None: ever)."""

    client: RelayClient
    frame: CanFrame
    period_s: float
    until: float | None


class PeriodicTasks:
    """Every running task, by id, and a heap of when each is next due."""

    def __init__(self, limits: RelayLimits) -> None:
        self.limits = limits
        self._timers: list[tuple[float, int]] = []
        self._tasks: dict[int, PeriodicTask] = {}
        self._ids = itertools.count(1)

    def __len__(self) -> int:
        return len(self._tasks)

    def next_due(self) -> float | None:
        """When the next task is due (monotonic s), or None without any."""
        return self._timers[0][0] if self._timers else None

    def start(self, client: RelayClient, start: Any, now: float) -> None:
        """Run ``start`` (a parsed ``periodic_start``) for ``client``; a running task of
        the same id gets the new data.

        Raises
        ------
        RelayInputError
            ``not_joined`` before ``bus_request``; ``too_many_tasks`` beyond the client's
            count or the relay's rate budget.
        """
        if not client.joined:
            raise RelayInputError("not_joined", "a periodic task before bus_request")
        arb_id = start.frame.arbitration_id
        old = client.tasks.get(arb_id)
        if old is not None and old in self._tasks:  # modify the running task's data
            self._tasks[old].frame = start.frame
            return
        limits = self.limits
        rate = sum(1.0 / t.period_s for t in self._tasks.values()) + 1.0 / start.period_s
        if len(client.tasks) >= limits.max_tasks_per_client or rate > limits.max_periodic_rate_hz:
            raise RelayInputError(
                "too_many_tasks",
                f"{len(client.tasks)} tasks, {rate:.0f} frames/s with this one: the relay "
                f"runs {limits.max_tasks_per_client} per client, "
                f"{limits.max_periodic_rate_hz:g} frames/s in all",
            )
        task_id = next(self._ids)
        until = now + start.duration_s if start.duration_s else None
        self._tasks[task_id] = PeriodicTask(client, start.frame, start.period_s, until)
        client.tasks[arb_id] = task_id
        heapq.heappush(self._timers, (now, task_id))

    def stop(self, client: RelayClient, arb_id: int) -> None:
        """End ``client``'s task for ``arb_id`` (none running: nothing happens)."""
        task_id = client.tasks.pop(arb_id, None)
        if task_id is not None:
            self._tasks.pop(task_id, None)

    def drop(self, client: RelayClient) -> None:
        """End every task of a client that went away."""
        for task_id in client.tasks.values():
            self._tasks.pop(task_id, None)
        client.tasks.clear()

    def due(self, now: float, connected: list[RelayClient]) -> list[PeriodicTask]:
        """The tasks due by ``now`` of clients still ``connected``, each rescheduled a
        period on (never into the past: a late loop skips sends rather than bursts them)."""
        ready = []
        while self._timers and self._timers[0][0] <= now:
            due, task_id = heapq.heappop(self._timers)
            task = self._tasks.get(task_id)
            if task is None or task.client not in connected:
                self._tasks.pop(task_id, None)
                continue
            if task.until is not None and due > task.until:
                self._tasks.pop(task_id, None)
                task.client.tasks = {a: t for a, t in task.client.tasks.items() if t != task_id}
                continue
            heapq.heappush(self._timers, (max(due + task.period_s, now), task_id))
            ready.append(task)
        return ready
