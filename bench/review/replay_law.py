"""A control law re-run on a recorded run's inputs, its commands compared with the recorded ones.

The law is stepped open-loop on exactly what the recorded controller was given —
``/controller/io``: the measurement after the link's measurement path (latency,
quantisation), with the recorded step times — and its commands are compared with the
recorded ones: bit for bit with the same law and parameters (the laws are deterministic),
which is how a refactor is checked.  Everything else comes from the log (the scenario, the
survey, the DBC are in it), so a log recorded on another machine or bus replays here.
Logs without ``/controller/io`` (an external controller on the bus, older logs) fall back
to the frames as the plant sent them (exact only when the measurement path was ideal) or,
without frames, to ``/plant/truth``.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import ConfigError, LogFormatError
from bench.recording.logread import RunLog, step_rows
from bench.recording.mcap_schema import CONTROLLER_IO_FIELDS
from bench.recording.records import TOPICS
from bench.review.replay_frames import attached_dbc
from bench.units import NS_PER_S

#: Command transforms: what the recorded controller's side did to the law's output.
TRANSFORMS = ("none", "clamp", "wire")


# =========================================================================== a control law
@dataclass(frozen=True)
class ControllerInputs:
    """What a recorded controller was given, step by step, and what it answered.

    Attributes
    ----------
    source : str
        Where the inputs come from: ``/controller/io``, ``bus frames`` or ``/plant/truth``.
    step : numpy.ndarray of int64
        Control steps, increasing.
    t_s, omega_td_rad_s, tau_td_nm, tau_motor_nm, omega_dh_rad_s, disturbance_nm
        The measurement of each step (SI; truth fields NaN when the law did not get them).
    command_nm : numpy.ndarray
        The recorded command of each step, N·m.
    transform : {"none", "clamp", "wire"}
        What the recorded side did to the law's output before it was recorded: nothing
        (``simulate``), clamped to TORQUE_CMD's range (a controller node on a bus), or
        clamped and rounded to the frame's resolution (commands read off the bus).
    notes : list of str
        Caveats about the inputs (one line each).
    """

    source: str
    step: np.ndarray
    t_s: np.ndarray
    omega_td_rad_s: np.ndarray
    tau_td_nm: np.ndarray
    tau_motor_nm: np.ndarray
    omega_dh_rad_s: np.ndarray
    disturbance_nm: np.ndarray
    command_nm: np.ndarray
    transform: str
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.step)


def _by_step(step: np.ndarray) -> np.ndarray:
    """Indices of the first message of each step, in step order."""
    order = np.argsort(step, kind="stable")
    s = step[order]
    first = np.ones(len(s), dtype=bool)
    first[1:] = s[1:] != s[:-1]
    return order[first]


def _ideal_measurement_path(log: RunLog) -> bool:
    path = log.link().get("measurement", {})
    return not any(float(v or 0) for k, v in path.items())


def recorded_inputs(log: RunLog) -> ControllerInputs:
    """The recorded controller's inputs and commands (see :class:`ControllerInputs`).

    Raises
    ------
    LogFormatError
        The log holds neither ``/controller/io``, nor PLANT_MEAS and TORQUE_CMD frames,
        nor ``/plant/truth``.
    """
    notes: list[str] = []
    if log.has(TOPICS["io"]):
        io = log.table(TOPICS["io"])
        i = _by_step(io["step"])
        # the measurement: every io field between step and the command (torque_nm)
        cols = {k: io[k][i] for k in CONTROLLER_IO_FIELDS[1:-1]}
        return ControllerInputs(
            TOPICS["io"],
            io["step"][i],
            **cols,
            command_nm=io["torque_nm"][i],
            transform="clamp" if log.on_bus else "none",
            notes=notes,
        )
    meas_topic, cmd_topic = TOPICS["decoded"] + "PLANT_MEAS", TOPICS["decoded"] + "TORQUE_CMD"
    period_ns = round(log.period_s * NS_PER_S)
    if log.has(meas_topic) and log.has(cmd_topic):
        meas, cmd = log.table(meas_topic), log.table(cmd_topic)
        k_meas = np.round(meas["sim_time_ns"] / period_ns).astype(np.int64)
        k_cmd = np.round(cmd["sim_time_ns"] / period_ns).astype(np.int64)
        im, ic = _by_step(k_meas), _by_step(k_cmd)
        steps = np.intersect1d(k_meas[im], k_cmd[ic])
        pick_m = im[np.searchsorted(k_meas[im], steps)]
        pick_c = ic[np.searchsorted(k_cmd[ic], steps)]
        n = len(steps)
        omega_dh = np.full(n, np.nan)
        dist = np.full(n, np.nan)
        truth_topic = TOPICS["decoded"] + "PLANT_TRUTH"
        if log.has(truth_topic):
            tr = log.table(truth_topic)
            k_tr = np.round(tr["sim_time_ns"] / period_ns).astype(np.int64)
            it = _by_step(k_tr)
            pos = np.searchsorted(k_tr[it], steps)
            ok = (pos < len(it)) & (k_tr[it][np.minimum(pos, len(it) - 1)] == steps)
            omega_dh[ok] = tr["omega_dh"][it[pos[ok]]]
            dist[ok] = tr["disturbance"][it[pos[ok]]]
        notes.append(
            f"no {TOPICS['io']} in the log: inputs are the PLANT_MEAS/PLANT_TRUTH frames as the "
            "plant sent them, commands the TORQUE_CMD frames (compared at the frame's resolution)"
        )
        if not _ideal_measurement_path(log):
            notes.append(
                "the link's measurement path was impaired in this run "
                f"({log.link().get('measurement')}): the controller saw other values than "
                "these frames, so its commands will not match"
            )
        return ControllerInputs(
            "bus frames",
            steps,
            steps * log.period_s,
            meas["omega_td"][pick_m],
            meas["tau_td"][pick_m],
            meas["tau_motor"][pick_m],
            omega_dh,
            dist,
            cmd["torque"][pick_c],
            "wire",
            notes,
        )
    if log.has(TOPICS["plant"]):
        p = log.table(TOPICS["plant"])
        i = _by_step(p["step"])
        u = p["tau_motor_nm"][i]  # applied; the law's commands are tau_command_nm (1.2 on)
        sent = p["tau_command_nm"][i] if "tau_command_nm" in p else u
        notes.append(
            f"no {TOPICS['io']} in the log: inputs rebuilt from {TOPICS['plant']} "
            "(exact for drillbench simulate, which has no link)"
        )
        return ControllerInputs(
            TOPICS["plant"],
            p["step"][i],
            p["t_s"][i],
            p["omega_td_rad_s"][i],
            p["tau_td_nm"][i],
            np.concatenate([[0.0], u[:-1]]) if len(u) else u,
            p["omega_dh_rad_s"][i],
            p["disturbance_nm"][i],
            sent,
            "none",
            notes,
        )
    raise LogFormatError(
        f"{log.path}: no controller inputs in the log (neither {TOPICS['io']}, nor "
        f"PLANT_MEAS and TORQUE_CMD frames, nor {TOPICS['plant']})"
    )


@dataclass(frozen=True)
class Comparison:
    """A law re-run on recorded inputs, against the recorded commands.

    Attributes
    ----------
    controller, recorded_controller : str
        The law replayed and the one recorded.
    params, recorded_params : dict
        Their parameters.
    source : str
        Where the inputs came from (see :class:`ControllerInputs`).
    steps : int
        Steps compared.
    identical : bool
        Every command equal (bit for bit, NaN equal to NaN) or within ``tolerance_nm``.
    tolerance_nm : float
        The tolerance used, N·m (0: bit for bit).
    max_abs_diff_nm, rms_diff_nm : float
        Of replayed − recorded over the steps, N·m.
    first_diff_step : int or None
        First step whose commands differ; ``first_diff_t_s``, ``first_recorded_nm`` and
        ``first_replayed_nm`` describe it.
    internals_max_diff : dict of str to float
        Largest difference of each internal term both logs name (same controller only).
    compute_us_median : float
        The replayed law's compute time per step, µs (median).
    t_s, recorded_nm, replayed_nm : numpy.ndarray
        The compared series.
    notes : list of str
        Caveats (inputs rebuilt, truth filled in …).
    """

    controller: str
    recorded_controller: str
    params: dict[str, Any]
    recorded_params: dict[str, Any]
    source: str
    steps: int
    identical: bool
    tolerance_nm: float
    max_abs_diff_nm: float
    rms_diff_nm: float
    first_diff_step: int | None
    first_diff_t_s: float | None
    first_recorded_nm: float | None
    first_replayed_nm: float | None
    internals_max_diff: dict[str, float]
    compute_us_median: float
    t_s: np.ndarray
    recorded_nm: np.ndarray
    replayed_nm: np.ndarray
    notes: list[str]

    def summary(self) -> dict[str, Any]:
        """The comparison without the series (JSON-ready)."""
        out = {k: v for k, v in self.__dict__.items() if not isinstance(v, np.ndarray)}
        return out


def _command_transform(log: RunLog, kind: str) -> Callable[[float], float]:
    """What the recorded side did to a law's output (see :attr:`ControllerInputs.transform`),
    with the ranges and resolution of the DBC attached to the log."""
    if kind == "none":
        return lambda u: u
    from drivers.codec import Codec

    data = attached_dbc(log)
    with tempfile.TemporaryDirectory(prefix="drillbench-dbc-") as tmp:
        path = Path(tmp) / "log.dbc"
        if data is not None:
            path.write_bytes(data)
            codec = Codec(log.node_offset, dbc_path=path)
        else:
            codec = Codec(log.node_offset)
    spec = codec.spec("TORQUE_CMD").signals["torque"]
    lo, hi = spec.minimum, spec.maximum

    def clamp(u: float) -> float:
        return min(max(u, lo), hi) if math.isfinite(u) else u

    if kind == "clamp":
        return clamp

    def wire(u: float) -> float:
        if not math.isfinite(u):
            return u
        values = {"torque": clamp(u), "seq_echo": 0, "mode": 1, "alive": 0}
        return float(codec.wire_values("TORQUE_CMD", values)["torque"])

    return wire


def recorded_origin(log: RunLog) -> dict[str, Any]:
    """Where the recorded law came from (``controllers.Origin`` fields; empty in older logs)."""
    text = log.run_info.get("controller_origin")
    try:
        found = json.loads(text) if text else {}
    except json.JSONDecodeError:
        found = {}
    return found if isinstance(found, dict) else {}


def _describe(origin: Mapping[str, Any]) -> str:
    """``entry point my_pd → my_pd:MyPD of drillbench-my-pd 0.1.0`` and the like."""
    kind, target = origin.get("kind"), origin.get("target", "?")
    if kind == "builtin":
        return f"built-in {target}"
    what = f"entry point {origin.get('name')} → {target}" if kind == "entry_point" else target
    dist = origin.get("distribution")
    if not dist:
        return f"{what}, no distribution"
    return f"{what} of {dist} {origin.get('version') or ''}".rstrip()


def _controller_overrides(log: RunLog, name: str | None, notes: list[str]) -> list[Any]:
    """The overrides that pick the law to replay (``--controller NAME``, else the recorded
    one, found again by the name the scenario gives it or by its recorded ``module:Class``).

    Raises
    ------
    ConfigError
        ``NAME`` is not a controller here; or the recorded law is not installed here (names
        it, where it came from, and how to get it).
    """
    import controllers
    from bench.config import external_controller

    if (name is None or name == log.controller_name) and external_controller(log.controller_name):
        raise ConfigError(
            f"{log.path}: the run's controller was {log.controller_name} (outside the bench): "
            f"there is no law of it to replay; --controller NAME replays one of the bench's "
            f"laws on the inputs it was given"
        )
    if name is not None and name != log.controller_name:
        try:
            controllers.controller_class(name)
        except ConfigError as err:
            raise ConfigError(f"--controller {name}: {err}") from err
        return [("controller", {"name": name})]  # that law's defaults
    recorded = recorded_origin(log)
    try:
        here = controllers.origin(log.controller_name)
        controllers.controller_class(log.controller_name)
    except ConfigError as err:
        target = recorded.get("target")
        if isinstance(target, str) and target != log.controller_name:
            try:
                controllers.controller_class(target)
            except ConfigError:
                pass
            else:
                notes.append(
                    f"the recorded law {log.controller_name!r} is not registered here: "
                    f"replayed as its recorded {target}"
                )
                return [("controller.name", target)]
        dist, version = recorded.get("distribution"), recorded.get("version")
        if dist:
            fix = f"install it (pip install '{dist}=={version}')" if version else f"install {dist}"
        else:
            module = str(target or log.controller_name).partition(":")[0]
            fix = f"put the module {module} on PYTHONPATH"
        what = _describe(recorded) if recorded else "no origin recorded"
        raise ConfigError(
            f"{log.path}: the recorded controller {log.controller_name!r} ({what}) is not "
            f"available here: {str(err).removeprefix(f'controller {log.controller_name!r}: ')}; "
            f"{fix}"
        ) from err
    if recorded.get("version") and here.version != recorded.get("version"):
        notes.append(
            f"the law was recorded with {recorded.get('distribution')} {recorded['version']}, "
            f"replayed with {here.distribution} {here.version}"
        )
    return []  # the recorded block, parameters and all


def replay_controller(
    log: RunLog,
    name: str | None = None,
    overrides: Sequence[str] = (),
    *,
    tolerance_nm: float = 0.0,
) -> Comparison:
    """Step a law open-loop on the log's recorded inputs and compare its commands.

    Parameters
    ----------
    log : RunLog
        The log.
    name : str, optional
        The law to replay (default: the recorded one, with its recorded parameters; a
        different name starts from that law's defaults).
    overrides : sequence of str
        ``--set`` overrides of the recorded scenario (``controller.kp_nms=5000``).
    tolerance_nm : float
        Differences up to this are "identical", N·m (0: bit for bit).

    Raises
    ------
    LogFormatError
        No inputs in the log.
    ConfigError
        A bad controller name or override (names the key).
    """
    from bench.session.build import build_controller
    from controllers.base import SURFACE, TRUTH, Measurement

    if not (math.isfinite(tolerance_nm) and tolerance_nm >= 0):
        raise ConfigError(f"--tolerance must be >= 0 N·m, got {tolerance_nm}")
    notes: list[str] = []
    picked = _controller_overrides(log, name, notes)
    scenario = log.scenario([*picked, *overrides])
    ctrl = build_controller(scenario)
    inputs = recorded_inputs(log)
    notes = [*inputs.notes, *notes]
    needs_truth = bool(ctrl.requires & (TRUTH - SURFACE))
    n = len(inputs)
    omega_dh, dist = inputs.omega_dh_rad_s, inputs.disturbance_nm
    if needs_truth and n and np.isnan(omega_dh).all():
        omega_dh, dist = _truth_from_plant(log, inputs.step)
        notes.append(
            f"{scenario.controller_name} needs the truth frame and the recorded controller did "
            f"not get it: ω_DH and d taken from {TOPICS['plant']} (the plant's exact values)"
        )
    elif not needs_truth:
        omega_dh = dist = np.full(n, np.nan)  # as the node gives a surface-only law
    transform = _command_transform(log, inputs.transform)
    rows = zip(
        inputs.t_s.tolist(),
        inputs.omega_td_rad_s.tolist(),
        inputs.tau_td_nm.tolist(),
        inputs.tau_motor_nm.tolist(),
        np.asarray(omega_dh).tolist(),
        np.asarray(dist).tolist(),
        strict=True,
    )
    replayed = np.empty(n)
    compute = np.empty(n, dtype=np.int64)
    terms: list[Mapping[str, float]] = []
    same_law = name is None or name == log.controller_name
    clock = time.perf_counter_ns
    for i, (t, w_td, tau_td, tau_m, w_dh, d) in enumerate(rows):
        meas = Measurement(w_td, tau_td, tau_m, w_dh, d)
        t0 = clock()
        u = float(ctrl.step(meas, t))
        compute[i] = clock() - t0
        replayed[i] = transform(u)
        if same_law:
            terms.append(dict(ctrl.internals()))
    recorded = inputs.command_nm.astype(np.float64)
    diff = replayed - recorded
    both_nan = np.isnan(replayed) & np.isnan(recorded)
    absdiff = np.where(both_nan, 0.0, np.abs(diff))
    absdiff = np.where(np.isnan(absdiff), np.inf, absdiff)  # NaN against a number differs
    differs = absdiff > tolerance_nm
    first = int(np.argmax(differs)) if differs.any() else None
    finite = np.isfinite(absdiff)
    internals_diff = _internals_diff(log, inputs.step, terms) if same_law else {}
    return Comparison(
        controller=scenario.controller_name,
        recorded_controller=log.controller_name,
        params=dict(scenario.controller_params),
        recorded_params=log.controller_params(),
        source=inputs.source,
        steps=n,
        identical=first is None,
        tolerance_nm=tolerance_nm,
        max_abs_diff_nm=float(absdiff.max()) if n else 0.0,
        rms_diff_nm=float(np.sqrt(np.mean(absdiff[finite] ** 2))) if finite.any() else 0.0,
        first_diff_step=int(inputs.step[first]) if first is not None else None,
        first_diff_t_s=float(inputs.t_s[first]) if first is not None else None,
        first_recorded_nm=float(recorded[first]) if first is not None else None,
        first_replayed_nm=float(replayed[first]) if first is not None else None,
        internals_max_diff=internals_diff,
        compute_us_median=float(np.median(compute) / 1e3) if n else math.nan,
        t_s=inputs.t_s,
        recorded_nm=recorded,
        replayed_nm=replayed,
        notes=notes,
    )


def _truth_from_plant(log: RunLog, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if not log.has(TOPICS["plant"]):
        raise LogFormatError(
            f"{log.path}: the law needs ω_DH and d, and the log has no {TOPICS['plant']}"
        )
    p = log.table(TOPICS["plant"])
    rows = step_rows(p["step"], steps)
    w = np.where(rows >= 0, p["omega_dh_rad_s"][rows], np.nan)
    d = np.where(rows >= 0, p["disturbance_nm"][rows], np.nan)
    return w, d


def _internals_diff(
    log: RunLog, steps: np.ndarray, terms: Sequence[Mapping[str, float]]
) -> dict[str, float]:
    if not log.has(TOPICS["internals"]) or not terms:
        return {}
    rec = log.table(TOPICS["internals"])
    rows = step_rows(rec["step"], steps)
    ok = rows >= 0
    out = {}
    for name in terms[0]:
        if name not in rec or rec[name].dtype == object:
            continue
        mine = np.array([t.get(name, math.nan) for t in terms], dtype=float)[ok]
        theirs = rec[name][rows[ok]].astype(float)
        d = np.abs(mine - theirs)
        d = np.where(np.isnan(mine) & np.isnan(theirs), 0.0, d)
        out[name] = float(np.nan_to_num(d, nan=math.inf).max()) if len(d) else 0.0
    return out
