"""A campaign case in a forked child, watched without blocking.

:func:`run_isolated` runs a case in a forked child (:class:`CaseProcess`): a crash, a
hard ``os._exit`` or a hang (past ``timeout_s``: SIGTERM, then SIGKILL) becomes an
``error`` or ``timeout`` outcome and the caller goes on.  The child ignores SIGINT (a
terminal's Ctrl-C reaches the whole process group: the executor stops its children) and
dies with the thread that forked it (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import pickle
import select
import signal
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from bench.campaign.case import (
    COMPLETED,
    ERROR,
    INTERRUPTED,
    MCAP_NAME,
    TIMEOUT,
    CaseOutcome,
    CaseSpec,
    CaseTerminatedError,
    first_line,
    run_case,
)
from bench.forking import fork_with_pipe

#: After SIGTERM, how long a case child gets to finalise its log before SIGKILL, s.
TERM_GRACE_S = 5.0


# --------------------------------------------------------------------------- isolation
def _child(spec: CaseSpec, out_dir: Path | None, write_fd: int) -> int:
    """Body of a forked case child: run the case, send the pickled outcome, exit."""
    from bench.session.node_child import set_parent_death_signal

    def on_term(signum: int, frame: Any) -> None:
        raise CaseTerminatedError(f"case {spec.case_id} stopped by SIGTERM")

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the executor stops us, not the terminal
    signal.signal(signal.SIGTERM, on_term)
    set_parent_death_signal(signal.SIGKILL)
    root = logging.getLogger()
    for handler in list(root.handlers):  # the verdicts are the terminal's; the log the rest
        root.removeHandler(handler)
    root.addHandler(logging.NullHandler())
    root.setLevel(logging.INFO)
    for noisy in ("can", "can_remote", "distributed", "tornado", "asyncio"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    # SIGTERM is taken only inside the try (it stays blocked, as the fork left it, until
    # then, and is blocked again for the write), so it always ends as an outcome
    stop = {signal.SIGINT, signal.SIGTERM}
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, stop)
        outcome = run_case(spec, out_dir)
    except KeyboardInterrupt as err:
        # the run finalised its log on the way out: the case points at it
        log = out_dir / MCAP_NAME if out_dir is not None else None
        outcome = CaseOutcome(
            spec.case_id,
            INTERRUPTED,
            error=first_line(err),
            mcap_path=str(log) if log is not None and log.exists() else None,
        )
    finally:
        signal.pthread_sigmask(signal.SIG_BLOCK, stop)
    data = pickle.dumps(outcome, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(data)
    while view:
        written = os.write(write_fd, view)
        view = view[written:]
    os.close(write_fd)
    return 0


def _child_modules(spec: CaseSpec) -> tuple[str, ...]:
    """What a case child imports to run ``spec``: the in-process nodes and the metrics
    (:func:`_run_virtual`), the HIL orchestrator else.  Not the MCAP writer: pyarrow
    starts an allocator thread, and the children are forked."""
    if not spec.in_process:
        return ("bench.session.metrics", "bench.session.orchestrator")
    return (
        "bench.session.metrics",
        "bench.session.loop",
        "bench.session.plant_node",
        "bench.session.controller_node",
    )


class CaseProcess:
    """A case in a forked child, watched without blocking (the executors' unit of work).

    Parameters
    ----------
    spec : CaseSpec
        The case.
    out_dir : path, optional
        Its folder.

    Notes
    -----
    :meth:`poll` reads the outcome as it comes (a pipe holds 64 KiB: the child must not
    block on a full one) and reaps the child; :meth:`terminate` asks (SIGTERM: the log
    is finalised), then kills.  A child that dies without an outcome gives an ``error``
    outcome saying how it ended.
    """

    def __init__(self, spec: CaseSpec, out_dir: Path | None) -> None:
        self.spec = spec
        self.out_dir = out_dir
        self.pid = 0
        self.fd = -1
        self.started = 0.0
        self._chunks: list[bytes] = []
        self._eof = False
        self._status: int | None = None
        self._term_at: float | None = None
        self._why_stopped: str | None = None

    def start(self) -> CaseProcess:
        """Fork the child."""
        # The children inherit what the parent has imported: load the case's modules once
        # here, not in every case.
        for module in _child_modules(self.spec):
            importlib.import_module(module)
        pid, read_fd = fork_with_pipe(lambda write_fd: _child(self.spec, self.out_dir, write_fd))
        self.pid, self.fd = pid, read_fd
        os.set_blocking(read_fd, False)
        self.started = time.monotonic()
        return self

    def fileno(self) -> int:
        """The outcome pipe (for ``select``; see :attr:`readable`)."""
        return self.fd

    @property
    def readable(self) -> bool:
        """Whether the outcome pipe is still open (worth a ``select``)."""
        return not self._eof

    def wait(self, timeout_s: float) -> None:
        """Block until the child writes or ``timeout_s`` passes (no reading)."""
        if self._eof:
            time.sleep(min(timeout_s, 0.02))
        else:
            select.select([self.fd], [], [], timeout_s)

    @property
    def elapsed_s(self) -> float:
        """Wall time since the start, s."""
        return time.monotonic() - self.started

    def poll(self) -> CaseOutcome | None:
        """Read what came; the outcome once the child has ended, else ``None``."""
        self._read()
        if self._status is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid == 0:
                if self._term_at is not None and time.monotonic() - self._term_at > TERM_GRACE_S:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(self.pid, signal.SIGKILL)
                return None
            self._status = status
        while not self._eof:  # the child is gone: the rest of the pipe is there
            self._read(block=True)
        return self._outcome()

    def _read(self, block: bool = False) -> None:
        if self._eof:
            return
        if block:
            select.select([self.fd], [], [], 1.0)
        while True:
            try:
                chunk = os.read(self.fd, 1 << 16)
            except BlockingIOError:
                return
            if not chunk:
                self._eof = True
                os.close(self.fd)
                return
            self._chunks.append(chunk)

    def _outcome(self) -> CaseOutcome:
        spec = self.spec
        data = b"".join(self._chunks)
        outcome: CaseOutcome | None = None
        if data:
            with contextlib.suppress(Exception):
                outcome = pickle.loads(data)
        why = self._why_stopped
        if outcome is not None and outcome.status == COMPLETED:
            return outcome  # it finished as it was being stopped: a result is a result
        if why == TIMEOUT:
            return CaseOutcome(
                spec.case_id,
                TIMEOUT,
                error=f"exceeded its timeout of {spec.timeout_s:g} s (stopped)",
                wall_s=self.elapsed_s,
                mcap_path=outcome.mcap_path if outcome is not None else None,
            )
        if outcome is not None:
            if why == INTERRUPTED:
                return replace(outcome, status=INTERRUPTED, error="interrupted")
            return outcome
        status = self._status or 0
        if os.WIFSIGNALED(status):
            how = f"killed by {signal.Signals(os.WTERMSIG(status)).name}"
        else:
            how = f"exited with status {os.waitstatus_to_exitcode(status)}"
        return CaseOutcome(
            spec.case_id,
            INTERRUPTED if why == INTERRUPTED else ERROR,
            error=f"case process {how} without a result",
            wall_s=self.elapsed_s,
        )

    def terminate(self, why: str) -> None:
        """Stop the child: SIGTERM now (its log is finalised), SIGKILL after the grace."""
        if self._status is not None or self._term_at is not None:
            return
        self._why_stopped = why
        self._term_at = time.monotonic()
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL the child and reap it (the last resort of a clean-up)."""
        if self._status is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                _, self._status = os.waitpid(self.pid, 0)
        if not self._eof:
            self._eof = True
            with contextlib.suppress(OSError):
                os.close(self.fd)

    def check_timeout(self) -> None:
        """SIGTERM the child once it has run past its timeout."""
        if self._term_at is None and self.elapsed_s > self.spec.timeout_s:
            self.terminate(TIMEOUT)


def stop_cases(procs: list[CaseProcess]) -> None:
    """SIGTERM every case child, wait for them (bounded), SIGKILL the rest, reap all."""
    for p in procs:
        p.terminate(INTERRUPTED)
    deadline = time.monotonic() + TERM_GRACE_S
    left = list(procs)
    while left and time.monotonic() < deadline:
        left = [p for p in left if p.poll() is None]
        if left:
            time.sleep(0.02)
    for p in procs:
        p.kill()


def _scratch_root() -> str | None:
    """A dask worker's own scratch folder (dask removes it with the worker, also when a
    cancelled task's thread dies with it); ``None``: the system's temporary folder."""
    try:
        from distributed import get_worker

        return get_worker().local_directory
    except (ImportError, ValueError):
        return None


def run_isolated(
    spec: CaseSpec, out_dir: Path | None = None, *, return_log: bool = False
) -> CaseOutcome:
    """Run a case in a forked child and wait for it (a dask task; see the module docstring).

    Parameters
    ----------
    spec : CaseSpec
        The case.
    out_dir : path, optional
        Its folder; default (and with ``return_log``) a temporary one.
    return_log : bool
        Return the MCAP's bytes in the outcome (the caller is on another machine).
    """
    import shutil
    import tempfile

    tmp = None
    if out_dir is None and spec.record:
        tmp = Path(
            tempfile.mkdtemp(prefix=f"drillbench-case-{spec.case_id[:40]}-", dir=_scratch_root())
        )
        out_dir = tmp
    try:
        proc = CaseProcess(spec, out_dir).start()
        try:
            while True:
                outcome = proc.poll()
                if outcome is not None:
                    break
                proc.check_timeout()
                proc.wait(0.2)
        except BaseException:
            stop_cases([proc])
            raise
        if return_log and outcome.mcap_path and Path(outcome.mcap_path).is_file():
            outcome = replace(outcome, mcap_bytes=Path(outcome.mcap_path).read_bytes())
    finally:
        # also on a cancelled or timed-out task: the folder is ours alone
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return outcome
