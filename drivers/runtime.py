"""The node runtime loop: receive, decode, dispatch, send, heartbeat.

A node is a *role* (a steppable state machine: :class:`Role`, see
:mod:`drivers.handshake` and :mod:`drivers.controller_role` for the roles) driven by a
:class:`NodeLoop`.  The loop owns nothing but time: it waits in the port until the
role's next wake-up or the next heartbeat, hands every good frame to the role, handles
the bench control frames (start, stop, reset), and sends the node's heartbeat every
``heartbeat_s`` of wall time.  The role never blocks, so the same roles run

* one per process (HIL): ``NodeLoop(role).run()`` in each process, on any bus that
  crosses processes (socketcan, remote);
* together in one thread (sweeps): :func:`run_in_process` polls several loops in turn,
  over python-can's ``virtual`` bus.

Only the transport changes.
"""

from __future__ import annotations

import argparse
import enum
import logging
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

from bench.errors import BenchError, HandshakeTimeoutError
from bench.units import NS_PER_S, seconds_to_ns
from drivers.clocks import frozen_gc
from drivers.codec import DecodedFrame
from drivers.faults import RepeatedFrameError, StaleFrameError
from drivers.port import LATE_READS, Port

logger = logging.getLogger(__name__)

#: Frames a loop reads ahead at most when it looks for the newest of a kind.
_MAX_COALESCED = 256


class NodeState(enum.IntEnum):
    """Heartbeat ``state`` values (the DBC's value table)."""

    INIT = 0
    READY = 1
    RUNNING = 2
    STOPPED = 3
    FAULT = 4


class BenchCommand(enum.IntEnum):
    """BENCH_CTRL ``command`` values (the DBC's value table)."""

    NONE = 0
    START = 1
    STOP = 2
    RESET = 3


CLOCK_CODES = {"lockstep": 0, "realtime": 1}


class Role:
    """A node's behaviour: reacts to frames and to its own wake-ups, never blocks.

    Subclasses set :attr:`node` and :attr:`heartbeat_frame` and override the hooks.

    Parameters
    ----------
    port : Port
        Where the role sends; the loop receives for it.
    clock : {"lockstep", "realtime"}
        Which clock the run uses.
    """

    node: ClassVar[str] = "node"
    heartbeat_frame: ClassVar[str] = "HEARTBEAT_BENCH"

    def __init__(self, port: Port, clock: str) -> None:
        self.port = port
        self.clock = clock
        self.state = NodeState.INIT
        self.done = False
        #: Polling window before a deadline, ns (realtime ticks only).
        self.spin_ns = 0
        #: Frames the role answers only at their newest: of several of one name waiting
        #: in the port, the loop hands the older ones to :meth:`supersede`.
        self.latest_only: frozenset[str] = frozenset()
        #: Frames of :attr:`latest_only` handed to :meth:`supersede`.
        self.superseded = 0

    @property
    def step_index(self) -> int:
        """The step this node is at (carried by its heartbeat)."""
        return 0

    def begin(self, now_ns: int) -> None:
        """The loop starts: the node is ready."""
        self.state = NodeState.READY

    def start(self, now_ns: int) -> None:
        """BENCH_CTRL START."""

    def stop(self, now_ns: int) -> None:
        """BENCH_CTRL STOP (or the end of the run): finish cleanly."""
        self.done = True

    def reset(self, now_ns: int) -> None:
        """BENCH_CTRL RESET: clear latched faults and sequence tracking."""

    def handle(self, frame: DecodedFrame, now_ns: int) -> None:
        """A good frame arrived (every frame: ignore the ones of no interest)."""

    def supersede(self, frame: DecodedFrame, now_ns: int) -> None:
        """A frame of :attr:`latest_only` with a newer one of its name waiting behind it
        (the loop dispatches that one): take what it says, answer nothing.  Default: drop it."""
        self.superseded += 1

    def next_wakeup_ns(self) -> int | None:
        """Monotonic time the role wants :meth:`on_wakeup` called, or ``None``."""
        return None

    def on_wakeup(self, now_ns: int) -> None:
        """The wake-up time has come."""


class NodeLoop:
    """Drive one role: the node's runtime.

    Parameters
    ----------
    role : Role
        The node's behaviour (holds the port).
    heartbeat_s : float
        Heartbeat period, s of wall time.
    supervisor_timeout_s : float, optional
        Once a HEARTBEAT_BENCH has been seen, stop with an error if none comes for
        this long (the orchestrator died: no orphan node keeps running).
    freeze_gc : bool, optional
        Freeze and pause the garbage collector in :meth:`run`; default: in realtime.
    """

    def __init__(
        self,
        role: Role,
        *,
        heartbeat_s: float = 0.1,
        supervisor_timeout_s: float | None = None,
        freeze_gc: bool | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.role = role
        self.port = role.port
        self.heartbeat_ns = seconds_to_ns(heartbeat_s)
        self.supervisor_timeout_ns = (
            None if supervisor_timeout_s is None else seconds_to_ns(supervisor_timeout_s)
        )
        self.freeze_gc = role.clock == "realtime" if freeze_gc is None else freeze_gc
        self.clock = clock
        self._next_hb = 0
        self._alive = 0
        self._bench_seen: int | None = None
        self._bench_counter: int | None = None  # of the last BENCH_CTRL obeyed
        counter = self.port.codec.spec("BENCH_CTRL").signals["counter"]
        self._counter_modulo = counter.raw_max + 1
        self._begun = False
        self._ended = False

    # ------------------------------------------------------------------ blocking
    def run(self) -> Role:
        """Run until the role is done; returns the role (its results).

        Raises whatever the role raises (a :class:`~bench.errors.HandshakeTimeoutError`,
        a :class:`~bench.errors.BusError`…), after a FAULT heartbeat.
        """
        with frozen_gc(self.freeze_gc):
            self.begin()
            try:
                while not self.role.done:
                    self.poll()
            except BaseException:
                self.end(failed=True)
                raise
            self.end()
        return self.role

    # ------------------------------------------------------------------ steppable
    def begin(self) -> None:
        """Make the role ready and send the first heartbeat."""
        if self._begun:
            return
        self._begun = True
        now = self.clock()
        self.role.begin(now)
        self._heartbeat(now)

    def poll(self, until_ns: int | None = None) -> bool:
        """Wait for one event (a frame, the role's wake-up, a heartbeat) and handle it.

        Parameters
        ----------
        until_ns : int, optional
            Return by this monotonic time at the latest; ``poll(now)`` only polls.

        Returns
        -------
        bool
            Whether a frame or a wake-up was handled.
        """
        role = self.role
        wake = role.next_wakeup_ns()
        limit = self._next_hb if wake is None else min(wake, self._next_hb)
        if until_ns is not None:
            limit = min(limit, until_ns)
        spin = role.spin_ns if wake is not None and wake == limit else 0
        frame = self.port.receive(limit, spin_ns=spin)
        now = self.clock()
        handled = False
        if frame is not None:
            now = self._handle(frame, now)
            handled = True
        if not role.done:
            wake = role.next_wakeup_ns()
            late = 0
            # past the deadline, frames already waiting are read before it fires: a stall of
            # this process (a loaded machine, one thread polling two roles) left them there,
            # not a silent bus; bounded, so a flood cannot hold the deadline off
            while wake is not None and now >= wake and late < LATE_READS:
                frame = self.port.receive(now)
                if frame is None:
                    break
                now = self._handle(frame, self.clock())
                late += 1
                handled = True
                wake = None if role.done else role.next_wakeup_ns()
            if wake is not None and now >= wake:
                role.on_wakeup(now)
                handled = True
        if now >= self._next_hb:
            self._heartbeat(now)
        self._check_supervisor(now)
        return handled

    def _handle(self, frame: DecodedFrame, now: int) -> int:
        """Dispatch one received frame; returns the monotonic time after it, ns."""
        if frame.name in self.role.latest_only:
            self._dispatch_newest(frame)
            return self.clock()
        self._dispatch(frame, now)
        return now

    def end(self, *, failed: bool = False) -> None:
        """Send the last heartbeat (STOPPED, or FAULT after an error)."""
        if self._ended:
            return
        self._ended = True
        self.role.done = True
        self.role.state = NodeState.FAULT if failed else NodeState.STOPPED
        try:
            self._heartbeat(self.clock())
        except BenchError as err:  # the bus may be what failed
            logger.debug("%s: last heartbeat not sent: %s", self.role.node, err)

    # ------------------------------------------------------------------ internals
    def _dispatch(self, frame: DecodedFrame, now: int) -> None:
        role = self.role
        if frame.name == "BENCH_CTRL":
            if not self._newer_command(frame):
                return
            command = frame.values["command"]
            if command == BenchCommand.START:
                role.start(now)
            elif command == BenchCommand.STOP:
                logger.info("%s: BENCH_CTRL STOP", role.node)
                role.stop(now)
            elif command == BenchCommand.RESET:
                logger.info("%s: BENCH_CTRL RESET", role.node)
                role.reset(now)
            return
        if frame.name == "HEARTBEAT_BENCH":
            self._bench_seen = now
        role.handle(frame, now)

    def _dispatch_newest(self, frame: DecodedFrame) -> None:
        """Dispatch ``frame`` and every frame already waiting behind it, in order, each
        frame of ``frame``'s name but the newest to :meth:`Role.supersede` instead.

        Why: a realtime controller that fell behind (descheduled, a burst) would answer
        each queued measurement in turn, every command late and, past the counter's wrap,
        for a step the plant cannot place; answering the newest catches up at once.  At
        most :data:`_MAX_COALESCED` frames are read ahead, so a flood cannot starve the
        node.
        """
        waiting = [frame]
        for _ in range(_MAX_COALESCED):
            nxt = self.port.receive(self.clock())  # only what is waiting already
            if nxt is None:
                break
            waiting.append(nxt)
        newest = max(i for i, f in enumerate(waiting) if f.name == frame.name)
        for i, f in enumerate(waiting):
            if i < newest and f.name == frame.name:
                self.role.supersede(f, self.clock())
            else:
                self._dispatch(f, self.clock())

    def _newer_command(self, frame: DecodedFrame) -> bool:
        """Whether a BENCH_CTRL is newer than the last one obeyed (a replayed or repeated
        one is counted and ignored)."""
        counter = frame.values["counter"]
        last = self._bench_counter
        if last is not None:
            delta = (counter - last) % self._counter_modulo
            if delta == 0 or delta >= self._counter_modulo // 2:
                cls = RepeatedFrameError if delta == 0 else StaleFrameError
                self.port.count_fault(
                    cls(
                        f"{self.role.node}: BENCH_CTRL counter {counter} after {last}",
                        frame="BENCH_CTRL",
                    )
                )
                return False
        self._bench_counter = counter
        return True

    def _heartbeat(self, now: int) -> None:
        role = self.role
        self.port.send(
            role.heartbeat_frame,
            {
                "state": int(role.state),
                "alive": self._alive,
                "clock": CLOCK_CODES[role.clock],
                "faults": min(self.port.faults.total, 0xFFFF),
                "step": role.step_index & 0xFFFFFF,
            },
        )
        self._alive = (self._alive + 1) % 16
        nxt = self._next_hb + self.heartbeat_ns
        self._next_hb = nxt if nxt > now else now + self.heartbeat_ns

    def _check_supervisor(self, now: int) -> None:
        if self.supervisor_timeout_ns is None or self._bench_seen is None:
            return
        if now - self._bench_seen > self.supervisor_timeout_ns:
            raise HandshakeTimeoutError(
                f"{self.role.node}: no HEARTBEAT_BENCH for "
                f"{self.supervisor_timeout_ns / NS_PER_S:.1f} s at step {self.role.step_index}: "
                f"the orchestrator is gone, stopping"
            )


def run_in_process(
    loops: Sequence[NodeLoop],
    *,
    primary: int = 0,
    idle_wait_s: float = 0.001,
) -> None:
    """Run several node loops in this thread, until ``loops[primary]``'s role is done.

    Each loop is polled in turn without blocking; when none has anything to do, the
    primary's port is waited on for at most ``idle_wait_s``.  Over the ``virtual`` bus a
    frame is in the receiver's queue as soon as it is sent, so a lockstep run never
    waits.  Every loop ends (last heartbeat) whatever happens.
    """
    clock = time.monotonic_ns
    idle_ns = seconds_to_ns(idle_wait_s)
    current: NodeLoop | None = None
    failed: NodeLoop | None = None
    try:
        for loop in loops:
            current = loop
            loop.begin()
        main = loops[primary]
        while not main.role.done:
            progressed = False
            for loop in loops:
                if not loop.role.done:
                    current = loop
                    progressed |= loop.poll(clock())
            if not progressed and not main.role.done:
                current = main
                main.poll(clock() + idle_ns)
    except BaseException:
        failed = current
        raise
    finally:
        for loop in loops:
            loop.end(failed=loop is failed)


def describe_loop(loop: NodeLoop) -> dict[str, Any]:
    """Counters of a loop's port, for logs and reports."""
    port = loop.port
    return {
        "node": loop.role.node,
        "frames_rx": port.frames_rx,
        "frames_tx": port.frames_tx,
        "faults": port.faults.as_dict(),
    }


# ---------------------------------------------------------------------- node processes
def node_parser(module: str, description: str | None) -> argparse.ArgumentParser:
    """The command line every node process takes: ``SCENARIO --bus SPEC [--clock]
    [--node-offset]``; the node adds its own options.

    Parameters
    ----------
    module : str
        The node's module, for ``prog`` (``python -m MODULE``).
    description : str or None
        The help text (the module docstring).
    """
    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=description)
    parser.add_argument("scenario")
    parser.add_argument("--bus", required=True, help="bus config string (remote:HOST:PORT, …)")
    parser.add_argument("--clock", choices=tuple(CLOCK_CODES), default="lockstep")
    parser.add_argument("--node-offset", type=int, default=0)
    return parser


def run_node_process(node: str, body: Callable[[], object]) -> int:
    """Run a node process's ``body`` with INFO logging; the process's exit code.

    Returns 0, or a :class:`~bench.errors.BenchError`'s exit code after one
    ``"NODE node: error"`` line on stderr (no traceback: the orchestrator shows it), or
    130 on Ctrl-C.
    """
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        body()
    except BenchError as err:
        sys.stderr.write(f"{node} node: {err}\n")
        return err.exit_code
    except KeyboardInterrupt:
        return 130
    return 0
