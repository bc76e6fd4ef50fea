"""An external ECU the bench starts itself: its command, its process, its end.

``drillbench run --controller external:NAME --ecu-command CMD`` and a campaign's
``ecus: {NAME: {command: [...]}}`` start the ECU once the run's bus is up (for ``remote``,
once the case's loopback relay has its port) and hand it the bus two ways: as
placeholders in the command (``{interface}``, ``{channel}``, ``{node_offset}``,
``{python}``: the bench's own interpreter) and as python-can's environment variables
``CAN_INTERFACE`` and ``CAN_CHANNEL``.  Its stdout and stderr go to files in the log
folder.  The ECU runs in a session of its own, so a terminal's Ctrl-C reaches the bench,
which then stops it (BENCH_CTRL STOP, a bounded wait, SIGTERM, SIGKILL to its process
group); it also dies with the bench (``PR_SET_PDEATHSIG``).  An ECU that exits before
STOP, exits non-zero, or has to be killed fails the run: :class:`EcuFailedError` names
its exit status and the last line of its stderr.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import string
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from bench.errors import ConfigError, NodeCrashedError

#: What the bench fills in an ECU's command once the bus is up.
PLACEHOLDERS = ("python", "interface", "channel", "node_offset")

#: After STOP, how long an ECU may take to exit before it is killed, s (the default).
EXIT_TIMEOUT_S = 10.0

#: After SIGTERM, how long before SIGKILL, s.
TERM_GRACE_S = 2.0

#: Where the ECU's output goes, in the log folder.
STDOUT_NAME, STDERR_NAME = "ecu-stdout.txt", "ecu-stderr.txt"

_PR_SET_PDEATHSIG = 1


class EcuFailedError(NodeCrashedError):
    """The ECU the bench started exited early, exited non-zero, or had to be killed."""


def check_command(argv: Any, where: str) -> tuple[str, ...]:
    """``argv`` as an ECU command: a non-empty list of strings whose placeholders are
    :data:`PLACEHOLDERS`; ``where`` names it in the :class:`ConfigError`."""
    if isinstance(argv, str) or not isinstance(argv, Sequence) or not argv:
        raise ConfigError(f"{where}: expected the command as a non-empty list of arguments")
    out = []
    for i, arg in enumerate(argv):
        if not isinstance(arg, str) or not arg:
            raise ConfigError(f"{where}[{i}]: expected a non-empty string, got {arg!r}")
        try:
            fields = [f for _, f, _, _ in string.Formatter().parse(arg) if f is not None]
        except ValueError as err:
            raise ConfigError(f"{where}[{i}]: {arg!r}: {err} (a literal brace is {{{{)") from err
        bad = [f for f in fields if f not in PLACEHOLDERS]
        if bad:
            raise ConfigError(
                f"{where}[{i}]: unknown placeholder {{{bad[0]}}}; valid: "
                + ", ".join(f"{{{p}}}" for p in PLACEHOLDERS)
            )
        out.append(arg)
    return tuple(out)


@dataclass(frozen=True)
class EcuCommand:
    """How to start an external ECU.

    Parameters
    ----------
    argv : tuple of str
        The command (no shell), with :data:`PLACEHOLDERS` in ``{braces}``.
    cwd : str, optional
        Its working folder (a campaign's: the campaign file's folder; default the bench's).
    exit_timeout_s : float
        After BENCH_CTRL STOP (and the bench's wait for it to leave the bus), how long it
        may take to exit before it is killed and the run fails, s.
    """

    argv: tuple[str, ...]
    cwd: str | None = None
    exit_timeout_s: float = EXIT_TIMEOUT_S

    def filled(self, interface: str, channel: str, node_offset: int) -> list[str]:
        """The command with the placeholders filled."""
        values = {"python": sys.executable, "interface": interface, "channel": channel,
                  "node_offset": str(node_offset)}  # fmt: skip
        return [arg.format_map(values) for arg in self.argv]

    @property
    def shown(self) -> str:
        """The command on one line, as given."""
        import shlex

        return shlex.join(self.argv)


def _death_signal() -> Any:
    """A pre-exec hook: the ECU gets SIGKILL when the bench dies (prctl resolved here,
    before the fork, so the child only makes the call)."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def hook() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent:  # the bench died before the call
            os._exit(1)

    return hook


class EcuProcess:
    """An ECU started by the bench (see the module docstring).

    Parameters
    ----------
    command : EcuCommand
        What to start.
    label : str
        The run's controller (``external:NAME``), for messages.
    interface, channel : str
        The bus as python-can opens it.
    node_offset : int
        The bench number.
    folder : path, optional
        Where its output goes (default: a temporary file for stderr, stdout dropped).
    """

    def __init__(
        self,
        command: EcuCommand,
        label: str,
        interface: str,
        channel: str,
        node_offset: int = 0,
        folder: Path | None = None,
    ) -> None:
        self.command = command
        self.label = label
        self.argv = command.filled(interface, channel, node_offset)
        env = {**os.environ, "CAN_INTERFACE": interface, "CAN_CHANNEL": channel}
        self._files: list[IO[bytes]] = []
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            out: Any = self._file(open(folder / STDOUT_NAME, "wb"))  # noqa: SIM115 - kept open
            self.stderr = self._file(open(folder / STDERR_NAME, "w+b"))  # noqa: SIM115
        else:
            out = subprocess.DEVNULL
            self.stderr = self._file(tempfile.TemporaryFile())  # noqa: SIM115
        try:
            self.proc = subprocess.Popen(
                self.argv,
                cwd=command.cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=self.stderr,
                start_new_session=True,  # the bench stops it, not the terminal's Ctrl-C
                preexec_fn=_death_signal(),  # noqa: PLW1509 - prctl only, resolved before
            )
        except OSError as err:
            self.close_files()
            raise ConfigError(
                f"{label}: cannot start the ECU ({command.shown}"
                f"{f' in {command.cwd}' if command.cwd else ''}): {err}"
            ) from err
        self.pid = self.proc.pid
        self.killed = False
        self._swept = False

    def _file(self, f: IO[bytes]) -> IO[bytes]:
        self._files.append(f)
        return f

    def exited(self) -> int | None:
        """Its exit status once it has exited (negative: the signal), else ``None``."""
        code = self.proc.poll()
        if code is not None:
            self._sweep()
        return code

    def _sweep(self) -> None:
        """SIGKILL what it started in its process group and left behind, once, right after
        it was reaped (later, the group's id could be someone else's)."""
        if not self._swept:
            self._swept = True
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.pid, signal.SIGKILL)

    def last_line(self) -> str:
        """The last non-empty line it wrote to stderr ("" when none)."""
        with contextlib.suppress(OSError, ValueError):
            self.stderr.flush()
            size = os.fstat(self.stderr.fileno()).st_size
            data = os.pread(self.stderr.fileno(), 4096, max(0, size - 4096))
            lines = [ln.strip() for ln in data.decode(errors="replace").splitlines()]
            lines = [ln for ln in lines if ln]
            if lines:
                return lines[-1][:200]
        return ""

    def failure(self, when: str) -> EcuFailedError:
        """The error of an ECU that ended badly ``when`` (``before STOP``, …)."""
        code = self.proc.returncode
        if self.killed:
            how = "was killed"
        elif code is not None and code < 0:
            how = f"was killed by {signal.Signals(-code).name}"
        else:
            how = f"exited with status {code}"
        line = self.last_line()
        said = f"; its stderr's last line: {line}" if line else "; nothing on its stderr"
        return EcuFailedError(f"{self.label}: the ECU (pid {self.pid}) {how} {when}{said}")

    def check_alive(self) -> None:
        """Raise :class:`EcuFailedError` if it has exited (before the bench's STOP)."""
        if self.exited() is not None:
            raise self.failure("before the bench's STOP")

    def finish(self) -> None:
        """After STOP: wait up to ``exit_timeout_s`` for it to exit; kill it if it does not.

        Raises
        ------
        EcuFailedError
            It did not exit in time (it is killed), or exited non-zero.
        """
        try:
            self.proc.wait(self.command.exit_timeout_s)
            self._sweep()
        except subprocess.TimeoutExpired:
            self.stop(0.0)
            raise self.failure(
                f"after it did not exit within {self.command.exit_timeout_s:g} s of the "
                "bench's STOP"
            ) from None
        if self.proc.returncode != 0:
            raise self.failure("after the bench's STOP")

    def stop(self, grace_s: float) -> None:
        """End it whatever it does: up to ``grace_s`` to exit, then SIGTERM, then SIGKILL
        (to its whole process group), reaped."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            if grace_s > 0:
                self.proc.wait(grace_s)
        for sig, wait_s in ((signal.SIGTERM, TERM_GRACE_S), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.killed = True
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(wait_s)
        if self.proc.poll() is not None:
            self._sweep()

    def close_files(self) -> None:
        """Close its output files."""
        for f in self._files:
            with contextlib.suppress(OSError):
                f.close()
        self._files.clear()

    def close(self) -> None:
        """Kill it if it still runs, reap it, close its files."""
        self.stop(0.0)
        self.close_files()
