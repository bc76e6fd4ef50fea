"""A recorded run as a table: the run's CSV columns plus any decoded signal, CSV or Parquet.

Row k is control step k, as in ``drillbench simulate --csv`` (speeds in rpm, torques in
N·m; :data:`bench.result.CSV_COLUMNS` then
:data:`~bench.result.EXTRA_COLUMNS`).  A
signal asked for is sampled and held on that grid: row k holds the latest message whose
``sim_time_ns`` is at or before t_k (NaN before the first), so a 100 Hz frame lands on
its own step and a 10 Hz heartbeat is held between its messages.

Signals are named ``FRAME.signal`` (a DBC frame's decoded channel, e.g.
``TORQUE_CMD.torque``) or ``/topic.field`` (any numeric field of any channel, e.g.
``/controller/internals.feedback_nm``).

The bus frames themselves go out as a CAN log other tools read (:func:`write_can_log`:
candump ``.log``, Vector ``.asc`` and ``.blf``, through python-can's writers).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bench.errors import ConfigError
from bench.recording.logread import RunLog
from bench.recording.records import TOPICS
from bench.review.replay_frames import RecordedFrames, can_log_suffix
from bench.units import NS_PER_S


def signal_topic(log: RunLog, spec: str) -> tuple[str, str]:
    """(topic, field) of a signal name (see the module docstring).

    Raises
    ------
    ConfigError
        Not ``FRAME.signal`` nor ``/topic.field``, or not in this log (lists what is).
    """
    name, dot, fld = spec.strip().rpartition(".")
    if not dot or not name or not fld:
        raise ConfigError(
            f"--signal {spec!r}: expected FRAME.signal (e.g. TORQUE_CMD.torque) or /topic.field"
        )
    if name.startswith("/"):
        topic = name
        if topic not in log.channels:
            raise ConfigError(
                f"--signal {spec}: no channel {topic} in {log.path}; channels: "
                f"{', '.join(sorted(log.channels))}"
            )
    else:
        frames = log.decoded_frames()
        if name not in frames:
            have = ", ".join(frames) if frames else "none (drillbench simulate records no frames)"
            raise ConfigError(
                f"--signal {spec}: no decoded frame {name} in {log.path}; frames: {have}"
            )
        topic = TOPICS["decoded"] + name
    return topic, fld


def sampled(log: RunLog, spec: str, t_s: np.ndarray) -> np.ndarray:
    """The signal ``spec`` sampled and held at the step times ``t_s`` (s)."""
    topic, fld = signal_topic(log, spec)
    table = log.table(topic)
    if fld not in table.columns:
        numeric = [n for n, v in table.columns.items() if v.dtype != object and v.ndim == 1]
        raise ConfigError(
            f"--signal {spec}: {topic} has no field {fld!r}; fields: {', '.join(numeric)}"
        )
    values = table[fld]
    if values.dtype == object or values.ndim != 1:
        raise ConfigError(f"--signal {spec}: {topic}.{fld} is not a number per message")
    stamps = table.columns.get("sim_time_ns", table.log_time_ns)
    order = np.argsort(stamps, kind="stable")  # ties keep file order: the latest wins
    stamps, values = stamps[order], values[order].astype(np.float64)
    grid = np.round(np.asarray(t_s) * NS_PER_S).astype(np.int64)
    at = np.searchsorted(stamps, grid, side="right") - 1
    out = np.full(len(grid), np.nan)
    ok = at >= 0
    out[ok] = values[at[ok]]
    return out


def export_table(log: RunLog, signals: Sequence[str] = ()) -> tuple[list[str], np.ndarray]:
    """(column names, rows × columns array) of the run: CSV columns, extras, ``signals``.

    The CSV columns are listed in docs/reference/recording.md.
    """
    from bench.result import CSV_COLUMNS, EXTRA_COLUMNS

    result = log.run_result()
    base = np.asarray(result.rows(), dtype=np.float64).reshape(len(result), -1)
    names = [*CSV_COLUMNS, *EXTRA_COLUMNS]
    extra = []
    for spec in signals:
        if spec in names:
            raise ConfigError(f"--signal {spec}: already a column")
        extra.append(sampled(log, spec, result.t_s))
        names.append(spec)
    data = np.column_stack([base, *extra]) if extra else base
    return names, data


def write_parquet(path: Path, names: Sequence[str], data: np.ndarray) -> None:
    """Write the table as Parquet (needs the optional pyarrow)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as err:
        raise ConfigError(
            "--parquet needs pyarrow, which is not installed: pip install pyarrow (or use --csv)"
        ) from err
    table = pa.table({n: pa.array(data[:, i], pa.float64()) for i, n in enumerate(names)})
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, str(path))
    except OSError as err:
        raise ConfigError(f"{path}: cannot write: {err}") from err


def write_can_log(path: Path, frames: RecordedFrames) -> None:
    """Write ``frames`` to a CAN log file, its format by its suffix (python-can's writers).

    Each frame keeps its id, flags, data, direction and time (``timestamp``: s since the
    epoch, the log's absolute ``log_time``).  The frames of :func:`recorded_frames` carry
    no channel, so they go on python-can's default one: ``vcan0`` in candump ``.log``,
    channel 1 in ``.asc`` and ``.blf`` (the recording's bus name is no Vector channel).

    Raises
    ------
    ConfigError
        Not a CAN log suffix, or the file cannot be written.
    """
    import can

    can_log_suffix(path)
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with can.Logger(str(path)) as writer:
            for msg in frames.messages:
                writer.on_message_received(msg)
    except OSError as err:
        raise ConfigError(f"{path}: cannot write: {err.strerror or err}") from err
