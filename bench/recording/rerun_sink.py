"""Stream a run to Rerun: buffered columns, a blueprint, and a loopback-only viewer.

A plain ``rr.log`` costs tens of microseconds, so the sink appends each sample to Python
lists (~0.2 µs) and sends them as columns (``send_columns``) every ``send_interval_s`` of
wall time.  Speeds are in rpm and torques in kN·m (for people); the MCAP log keeps SI.

Modes
-----
``save``
    Write ``run.rrd`` (open it with ``rerun run.rrd``).
``serve``
    Start the ``rerun`` CLI as a web-viewer server bound to 127.0.0.1 only (Rerun's own
    ``serve_grpc`` listens on every interface and has no bind option) and stream to it;
    :attr:`RerunSink.viewer_url` is the address to open in a browser.  The server runs in
    its own session (a Ctrl-C to the run's group does not cut the stream under the run)
    and dies with the bench, even a SIGKILLed one (``PR_SET_PDEATHSIG``).
``spawn``
    Start the native viewer (bound to 127.0.0.1) and stream to it; it stays open after
    the run.

Entities (timeline ``sim_time``; ``wall_time`` too with the realtime clock):
``speeds`` [reference, top drive, downhole] rpm · ``torques`` [motor, pipe at the top,
disturbance] kN·m · ``stuck`` stuck cells % · ``profile/omega`` rpm and ``profile/tau``
kN·m against measured depth (bar charts) · ``controller`` one series per internal term ·
``bus/rate`` frames/s · ``bus/faults`` [plant, controller, undecodable] · ``bus/link``
[dropped, overruns, watchdog trips] · ``events`` text log.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa

from bench.errors import BenchError, ConfigError
from bench.recording.mcap_schema import BUS_STATS_FIELDS, PLANT_FIELDS
from bench.units import RPM_PER_RAD_S as _RPM
from bench.units import seconds_to_ns
from drivers.loopback import LOOPBACK

RerunMode = Literal["off", "save", "spawn", "serve"]
RERUN_MODES: tuple[str, ...] = ("off", "save", "spawn", "serve")


class RerunError(BenchError, RuntimeError):
    """The Rerun viewer or server could not be started (says why)."""


def rerun_executable() -> Path:
    """The ``rerun`` binary shipped with rerun-sdk (``RERUN_CLI_PATH`` overrides it)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def child_env() -> dict[str, str]:
    """The environment of a ``rerun`` child process: analytics off (loopback only)."""
    # The rerun CLI sends usage analytics to tel.rerun.io unless it believes it runs on CI;
    # the bench talks to 127.0.0.1 only, so tell it so (for this child only).
    env = {k: v for k, v in os.environ.items() if k != "FORCE_RERUN_ANALYTICS"}
    env["CI"] = "1"
    return env


#: ``prctl`` option: the signal a process gets when the thread that forked it ends.
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child get SIGKILL when the bench ends, even by
    SIGKILL (Linux ``PR_SET_PDEATHSIG``; ``None`` elsewhere).

    The signal follows the *thread* that starts the child: start it from a thread that
    lives as long as the child should (the main thread, here).
    """
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)  # loaded before the fork: the child only calls
    parent = os.getpid()

    def preexec() -> None:
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    return preexec


def _wait_listening(proc: subprocess.Popen, port: int, timeout_s: float) -> None:
    """Return once ``port`` accepts on 127.0.0.1; raise if ``proc`` exits or time runs out."""
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RerunError(
                f"the rerun viewer exited with code {proc.returncode} before listening on "
                f"{LOOPBACK}:{port} (no display? use --rerun save or serve)"
            )
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((LOOPBACK, port)) == 0:
                return
        if time.monotonic() > deadline:
            raise RerunError(f"the rerun viewer did not listen on {LOOPBACK}:{port} in time")
        time.sleep(0.05)


def build_blueprint():
    """The default layout: speeds, torques, internals | profile, stuck cells, bus, events."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/speeds", name="Speeds [rpm]"),
                rrb.TimeSeriesView(origin="/torques", name="Torques [kN·m]"),
                rrb.TimeSeriesView(origin="/controller", name="Controller internals"),
            ),
            rrb.Vertical(
                rrb.BarChartView(
                    origin="/profile/omega", name="ω along the string [rpm] vs MD [m]"
                ),
                rrb.BarChartView(origin="/profile/tau", name="τ along the string [kN·m] vs MD [m]"),
                rrb.Horizontal(
                    rrb.TimeSeriesView(origin="/stuck", name="Stuck cells [%]"),
                    rrb.TimeSeriesView(origin="/bus", name="Bus statistics and faults"),
                ),
                rrb.TextLogView(origin="/events", name="Events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def tensor_rows(values: np.ndarray):
    """A TensorData column (one 1-D float32 tensor per row) built directly in Arrow.

    Rerun's own TensorData conversion costs ~1 ms per row in Python; this builds the same
    Arrow layout (struct of shape, names, dense-union buffer) from one numpy array.
    """
    from rerun.components import TensorDataBatch

    dtype = TensorDataBatch._ARROW_DATATYPE
    union = dtype.field("buffer").type
    f32 = [f.name for f in union].index("F32")
    n, m = values.shape
    rows = np.arange(n + 1, dtype=np.int32)
    shape = pa.ListArray.from_arrays(
        pa.array(rows), pa.array(np.full(n, m, np.uint64)), type=dtype.field("shape").type
    )
    names = pa.nulls(n, dtype.field("names").type)
    children = [pa.nulls(0, type=f.type) for f in union]
    children[f32] = pa.ListArray.from_arrays(
        pa.array(rows * m), pa.array(values.ravel(), pa.float32()), type=union[f32].type
    )
    buffer = pa.Array.from_buffers(
        type=union,
        length=n,
        buffers=[
            None,
            pa.py_buffer(np.full(n, union.type_codes[f32], np.int8)),
            pa.py_buffer(np.arange(n, dtype=np.int32)),
        ],
        children=children,
    )
    return TensorDataBatch(pa.StructArray.from_arrays([shape, names, buffer], fields=list(dtype)))


class _Table:
    """Rows buffered until the next send, each ``(wall_ns, row)`` with ``row[0]`` the
    simulation time, ns; each output takes some columns of the rows to one entity (times a
    unit scale).  One append per sample keeps the per-step cost at a fraction of a µs."""

    __slots__ = ("outputs", "rows")

    def __init__(self, outputs: Sequence[tuple[str, Sequence[str], Sequence[int], float]]) -> None:
        self.outputs = tuple(outputs)  # entity, series names, row columns, scale
        self.rows: list[tuple[int, tuple]] = []


def _col(name: str, fields: Sequence[str]) -> int:
    return 1 + list(fields).index(name)  # row[0] is sim_time_ns


#: entity, series names, /plant/truth fields, scale: how the plant's truth is streamed
PLANT_SERIES = (
    (
        "speeds",
        ("reference", "top drive", "downhole"),
        ("omega_ref_rad_s", "omega_td_rad_s", "omega_dh_rad_s"),
        _RPM,
    ),
    (
        "torques",
        ("motor", "pipe (top)", "disturbance"),
        ("tau_motor_nm", "tau_td_nm", "disturbance_nm"),
        1e-3,
    ),
    ("stuck", ("stuck cells",), ("stuck_fraction",), 100.0),
)
#: the same for /bus/stats
BUS_SERIES = (
    ("bus/rate", ("frames/s",), ("frames_per_s",), 1.0),
    (
        "bus/faults",
        ("plant", "controller", "undecodable"),
        ("faults_plant", "faults_controller", "undecodable"),
        1.0,
    ),
    (
        "bus/link",
        ("dropped", "overruns", "watchdog trips"),
        ("dropped", "overruns", "watchdog_trips"),
        1.0,
    ),
)


def _series_table(series: Sequence[tuple], fields: Sequence[str]) -> _Table:
    """A :class:`_Table` whose rows are a record's scalars ``(sim_time_ns, *fields)``."""
    return _Table(
        [
            (entity, names, [_col(f, fields) for f in used], scale)
            for entity, names, used, scale in series
        ]
    )


def profile_axis(rr: Any, x_m: np.ndarray) -> list:
    """The profile bar charts' static batches: abscissa (measured depth, m) and widths."""
    x = np.asarray(x_m, dtype=np.float64)
    widths = np.gradient(x) if len(x) > 1 else np.ones(1)
    bar = rr.BarChart
    # BarChart.from_fields() without values raises in rerun 0.41: log the batches
    return [
        tensor_rows(x[None, :]).described(bar.descriptor_abscissa()),
        rr.components.LengthBatch(widths.astype(np.float32)).described(bar.descriptor_widths()),
    ]


def time_indexes(rr: Any, sim_ns: Sequence[float], wall_ns: Sequence[float] | None) -> list:
    """``send_columns`` indexes: the ``sim_time`` timeline, and ``wall_time`` when given."""
    out = [rr.TimeColumn("sim_time", duration=np.asarray(sim_ns, np.int64).astype("m8[ns]"))]
    if wall_ns is not None:
        out.append(
            rr.TimeColumn("wall_time", duration=np.asarray(wall_ns, np.int64).astype("m8[ns]"))
        )
    return out


class RerunSink:
    """Buffer run signals and send them to Rerun as columns.

    Parameters
    ----------
    mode : {"save", "spawn", "serve"}
        Where the stream goes (``off`` is handled by the caller: no sink).
    rrd_path : path, optional
        Output of ``save``.
    recording_name : str
        Shown in the viewer (the run folder's name).
    realtime : bool
        Also index every row on a ``wall_time`` timeline (monotonic, since the run start).
    send_interval_s : float
        Wall time between two sends, s.
    grpc_port, web_port : int, optional
        Ports for ``serve``/``spawn`` (default: free ones); always on 127.0.0.1.
    log_dir : path, optional
        Where the viewer's output goes (``rerun.log``); discarded when not given.
    """

    def __init__(
        self,
        mode: RerunMode,
        *,
        rrd_path: Path | None = None,
        recording_name: str = "drillbench",
        realtime: bool = False,
        send_interval_s: float = 0.5,
        grpc_port: int | None = None,
        web_port: int | None = None,
        log_dir: Path | None = None,
    ) -> None:
        if mode not in ("save", "spawn", "serve"):
            raise ConfigError(f"rerun mode must be one of save, spawn, serve; got {mode!r}")
        if mode == "save" and rrd_path is None:
            raise ConfigError("rerun save needs an .rrd path")
        import rerun as rr

        self._rr = rr
        self.mode = mode
        self.rrd_path = rrd_path
        self.realtime = realtime
        self.send_interval_ns = seconds_to_ns(send_interval_s)
        self._next_send_ns = time.monotonic_ns() + self.send_interval_ns
        self._closed = False
        self.server: subprocess.Popen | None = None
        #: Browser address of the ``serve`` web viewer (``None`` in other modes).
        self.viewer_url: str | None = None
        self.rec = rr.RecordingStream("drillbench", recording_id=uuid.uuid4())
        blueprint = build_blueprint()
        if mode == "save":
            self.rec.save(str(rrd_path), default_blueprint=blueprint)
        else:
            grpc_port = grpc_port or free_loopback_port()
            try:
                self.server = self._start_viewer(mode, grpc_port, web_port, log_dir)
            except BaseException:
                self.rec.disconnect()
                raise
            url = f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"
            self.rec.connect_grpc(url, default_blueprint=blueprint)
        self.rec.send_recording_name(recording_name)
        self._plant = _series_table(PLANT_SERIES, PLANT_FIELDS)
        self._bus = _series_table(BUS_SERIES, [name for name, _ in BUS_STATS_FIELDS])
        self._internals = _Table([])
        self._internal_names: tuple[str, ...] = ()
        self._profile_sim: list[int] = []
        self._profile_wall: list[int] = []
        self._profile_omega: list[np.ndarray] = []
        self._profile_tau: list[np.ndarray] = []
        self._profile_x: np.ndarray | None = None
        self._style(self._plant)
        self._style(self._bus)

    # ------------------------------------------------------------------ viewer process
    def _start_viewer(
        self, mode: str, grpc_port: int, web_port: int | None, log_dir: Path | None
    ) -> subprocess.Popen:
        if mode == "spawn" and not any(
            os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")
        ):
            # the native viewer would listen for a moment, then exit: say so up front
            raise RerunError(
                "--rerun spawn needs a display (DISPLAY or WAYLAND_DISPLAY); "
                "use --rerun save or --rerun serve"
            )
        exe = rerun_executable()
        cmd = [str(exe), "--bind", LOOPBACK, "--port", str(grpc_port)]
        if mode == "serve":
            web_port = web_port or free_loopback_port()
            cmd += ["--serve-web", "--web-viewer-port", str(web_port)]
        else:
            cmd += ["--expect-data-soon"]
        log = open(log_dir / "rerun.log", "wb") if log_dir else subprocess.DEVNULL  # noqa: SIM115
        try:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=child_env(),
                # its own session: a Ctrl-C to the run's process group reaches the run,
                # which flushes the stream and then stops the server (not the reverse)
                start_new_session=True,
                # the native viewer is the user's window: it outlives the run; the web
                # server dies with the bench, even when the bench is SIGKILLed
                preexec_fn=die_with_parent() if mode == "serve" else None,  # noqa: PLW1509
            )
        except OSError as err:
            raise RerunError(f"cannot start {exe}: {err.strerror}") from err
        finally:
            if log is not subprocess.DEVNULL:
                log.close()
        try:
            _wait_listening(proc, grpc_port, timeout_s=15.0)
            if mode == "serve":  # the address said next must answer when it is opened
                _wait_listening(proc, web_port, timeout_s=15.0)
        except RerunError:
            _stop(proc)
            raise
        if mode == "serve":
            proxy = f"rerun%2Bhttp%3A%2F%2F{LOOPBACK}%3A{grpc_port}%2Fproxy"
            self.viewer_url = f"http://{LOOPBACK}:{web_port}/?url={proxy}"
        return proc

    # ------------------------------------------------------------------ samples
    def plant(self, wall_ns: int, row: Sequence[float]) -> None:
        """One control step: ``row`` is ``/plant/truth``'s scalars, ``(sim_time_ns, step,
        t_s, omega_ref_rad_s, …)`` in :data:`~bench.recording.mcap_schema.PLANT_FIELDS` order
        (SI)."""
        self._plant.rows.append((wall_ns, row))
        if time.monotonic_ns() >= self._next_send_ns:
            self.send()

    def profile(
        self,
        sim_ns: int,
        wall_ns: int,
        x_m: np.ndarray,
        omega_rad_s: np.ndarray,
        tau_nm: np.ndarray,
    ) -> None:
        """Speed and torque along the string (cell centres)."""
        if self._profile_x is None or len(x_m) != len(self._profile_x):
            self._send_profiles()
            self._profile_x = np.asarray(x_m, dtype=np.float64).copy()
            static = profile_axis(self._rr, self._profile_x)
            for entity in ("profile/omega", "profile/tau"):
                self.rec.log(entity, static, static=True)
        self._profile_sim.append(sim_ns)
        self._profile_wall.append(wall_ns)
        self._profile_omega.append(np.asarray(omega_rad_s, dtype=np.float32) * np.float32(_RPM))
        self._profile_tau.append(np.asarray(tau_nm, dtype=np.float32) * np.float32(1e-3))

    def internals(self, wall_ns: int, names: Sequence[str], row: Sequence[float]) -> None:
        """The controller's terms of one step: ``row`` is ``(sim_time_ns, step, compute_ns,
        *values)`` with the values named ``names`` (one series each under ``controller``)."""
        names = tuple(names)
        if names != self._internal_names:
            self._send_table(self._internals)
            self._internal_names = names
            self._internals = _Table([("controller", names, list(range(3, 3 + len(names))), 1.0)])
            self._style(self._internals)
        self._internals.rows.append((wall_ns, row))

    def bus_stats(self, wall_ns: int, row: Sequence[float]) -> None:
        """A bus statistics snapshot: ``/bus/stats``'s scalars, ``(sim_time_ns, frames, …)``
        in :data:`~bench.recording.mcap_schema.BUS_STATS_FIELDS` order."""
        self._bus.rows.append((wall_ns, row))

    def event(self, sim_ns: int, wall_ns: int, text: str, level: str = "INFO") -> None:
        """A text event (logged at once: events are rare)."""
        self._set_time(sim_ns, wall_ns)
        self.rec.log("events", self._rr.TextLog(text, level=level.upper()))

    # ------------------------------------------------------------------ sending
    def poll(self) -> None:
        """Send the buffered rows if the send interval has passed."""
        if time.monotonic_ns() >= self._next_send_ns:
            self.send()

    def send(self) -> None:
        """Send every buffered row now."""
        self._next_send_ns = time.monotonic_ns() + self.send_interval_ns
        for table in (self._plant, self._internals, self._bus):
            self._send_table(table)
        self._send_profiles()

    def _send_table(self, table: _Table) -> None:
        if not table.rows:
            return
        wall = np.array([w for w, _ in table.rows], dtype=np.int64)
        # float64 holds integer nanoseconds exactly up to 2**53 ns (104 days)
        rows = np.array([r for _, r in table.rows], dtype=np.float64)
        table.rows = []
        indexes = self._indexes(rows[:, 0], wall)
        for entity, _names, cols, scale in table.outputs:
            self.rec.send_columns(
                entity,
                indexes=indexes,
                columns=self._rr.Scalars.columns(scalars=rows[:, cols] * scale),
            )

    def _send_profiles(self) -> None:
        if not self._profile_sim:
            return
        indexes = self._indexes(self._profile_sim, self._profile_wall)
        descriptor = self._rr.BarChart.descriptor_values()
        for entity, rows in (
            ("profile/omega", self._profile_omega),
            ("profile/tau", self._profile_tau),
        ):
            column = self._rr.ComponentColumn(descriptor, tensor_rows(np.stack(rows)))
            self.rec.send_columns(entity, indexes=indexes, columns=[column])
        self._profile_sim, self._profile_wall = [], []
        self._profile_omega, self._profile_tau = [], []

    def _indexes(self, sim: Sequence[float], wall: Sequence[float]) -> list:
        return time_indexes(self._rr, sim, wall if self.realtime else None)

    def _set_time(self, sim_ns: int, wall_ns: int) -> None:
        self.rec.set_time("sim_time", duration=np.timedelta64(sim_ns, "ns"))
        if self.realtime:
            self.rec.set_time("wall_time", duration=np.timedelta64(wall_ns, "ns"))

    def _style(self, table: _Table) -> None:
        for entity, names, _cols, _scale in table.outputs:
            self.rec.log(entity, self._rr.SeriesLines(names=list(names)), static=True)

    # ------------------------------------------------------------------ end
    def close(self, *, stop_server: bool = True) -> None:
        """Send what is buffered, close the stream (the .rrd is complete afterwards).

        ``stop_server`` ends a ``serve`` server; a spawned viewer is left open.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self.send()
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as err:  # rerun's "gRPC connection severed" and the like
            gone = self.server is not None and self.server.poll() is not None
            why = f"the rerun server exited ({self.server.returncode})" if gone else str(err)
            raise RerunError(f"the Rerun stream could not be flushed: {why}") from err
        finally:
            self.rec.disconnect()
            if stop_server and self.mode == "serve" and self.server is not None:
                _stop(self.server)

    def stop_server(self) -> None:
        """End the ``serve`` server (after :meth:`close` with ``stop_server=False``)."""
        if self.server is not None and self.mode == "serve":
            _stop(self.server)


def _stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
