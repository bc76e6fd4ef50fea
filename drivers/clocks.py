"""Clocks of a node: the absolute realtime schedule, and what makes a process hold it.

Lockstep needs no clock object: its time is the step count (``t_k = k · period``, in
integer nanoseconds).  Realtime runs on :func:`time.monotonic_ns` with an *absolute*
schedule: deadline k is ``t0 + k · period``, computed, never accumulated, so there is
no drift; a wake-up that finds several deadlines past counts them as overruns and
goes on from the latest.  The loop sleeps in the bus until shortly before the deadline
and polls for the rest (see :meth:`drivers.port.Port.receive`): never a pure busy-wait.
"""

from __future__ import annotations

import gc
import logging
import os
from array import array
from collections.abc import Iterator
from contextlib import contextmanager

logger = logging.getLogger(__name__)


class Schedule:
    """Periodic absolute deadlines on the monotonic clock.

    Parameters
    ----------
    period_ns : int
        Period, ns.
    max_samples : int
        How many wake-up latenesses are kept for :meth:`stats`.

    Attributes
    ----------
    index : int
        Index of the last deadline handled.
    overruns : int
        Deadlines skipped because a wake-up came too late for them.
    """

    def __init__(self, period_ns: int, *, max_samples: int = 1_000_000) -> None:
        if period_ns <= 0:
            raise ValueError(f"period must be > 0 ns, got {period_ns}")
        self.period_ns = int(period_ns)
        self.t0_ns = 0
        self.index = 0
        self.overruns = 0
        self._max = max_samples
        self._lateness = array("q")

    def start(self, t0_ns: int) -> None:
        """Deadline 0 is ``t0_ns`` (handled by the caller right away)."""
        self.t0_ns = t0_ns
        self.index = 0
        self.overruns = 0
        del self._lateness[:]

    def deadline_ns(self, index: int) -> int:
        """Monotonic time of deadline ``index``."""
        return self.t0_ns + index * self.period_ns

    @property
    def next_deadline_ns(self) -> int:
        """The deadline to wake up for."""
        return self.deadline_ns(self.index + 1)

    def tick(self, now_ns: int) -> int:
        """Account a wake-up at ``now_ns`` (at or after :attr:`next_deadline_ns`).

        Returns
        -------
        int
            How many periods the index advanced (1 on time; more after an overrun).
        """
        due = max((now_ns - self.t0_ns) // self.period_ns, self.index + 1)
        advanced = due - self.index
        self.overruns += advanced - 1
        if len(self._lateness) < self._max:
            self._lateness.append(now_ns - self.deadline_ns(due))
        self.index = due
        return advanced

    def stats(self) -> dict[str, float]:
        """Wake-up lateness percentiles (µs), ticks (wake-ups), overruns, and the periods
        elapsed (``ticks + overruns``: the last wake-up may skip past a target count)."""
        samples = sorted(self._lateness)
        n = len(samples)

        def pct(q: float) -> float:
            return samples[min(n - 1, int(q * n))] / 1e3 if n else float("nan")

        return {
            "ticks": float(n),
            "overruns": float(self.overruns),
            "periods": float(self.index),
            "lateness_p50_us": pct(0.50),
            "lateness_p99_us": pct(0.99),
            "lateness_max_us": samples[-1] / 1e3 if n else float("nan"),
        }


def try_realtime_priority(priority: int = 10) -> str:
    """Ask for SCHED_FIFO at ``priority``; returns a one-line notice of what happened."""
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO: not available on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        return f"SCHED_FIFO refused ({err.strerror}): running at normal priority"
    return f"SCHED_FIFO priority {priority}"


@contextmanager
def frozen_gc(enabled: bool = True) -> Iterator[None]:
    """Freeze the objects alive now and pause the cyclic collector inside the block.

    A collection in the middle of a control period costs milliseconds; reference
    counting still frees everything that is not cyclic.
    """
    if not enabled:
        yield
        return
    was_enabled = gc.isenabled()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.unfreeze()
