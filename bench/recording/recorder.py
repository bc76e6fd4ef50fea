"""Record a run: one MCAP file (protobuf, zstd chunks) and optionally a Rerun stream.

The orchestrator owns one :class:`Recorder` and feeds it from its own process — never
from a node's control loop (a chunk close stalls for about a millisecond):

>>> with Recorder(run_dir, RunInfo.from_scenario(scenario, clock="lockstep")) as rec:
...     rec.frame(msg, sim_ns)                       # every CAN frame seen on the bus
...     rec.plant(sim_ns, PlantTruth(k, t, ...))     # control rate, from the plant's side channel
...     rec.profile(sim_ns, k, x_m, omega, tau)      # ~10 Hz
...     rec.internals(sim_ns, k, ctrl.internals())   # control rate
...     rec.controller_io(sim_ns, ControllerIO(k, t, ...))  # control rate: the law's view
...     rec.bus_stats(sim_ns, BusStats(...))         # ~1 Hz
...     rec.finish(metrics)                          # metadata, summary, footer

Leaving the ``with`` block always finalises the file; on an exception the error is
recorded in the ``drillbench.result`` metadata first (status ``error``, or
``interrupted`` for Ctrl-C).

Clocks and timestamps (integer nanoseconds)
-------------------------------------------
``log_time`` and ``publish_time`` are absolute (ns since the Unix epoch), so Foxglove and
any other MCAP tool show the run at the hour it ran: the run's wall-clock start
(``origin_utc``, ``log_time_origin_ns`` in the ``drillbench.run`` metadata) plus

``lockstep``
    the simulation time at which the recorder saw the message (the ``sim_ns`` argument)
    for ``log_time``, the sender's simulation time (``sent_sim_ns``, default the same) for
    ``publish_time``, so a delayed TORQUE_CMD shows its latency as ``log_time −
    publish_time``: a lockstep run's log spans its simulated duration, however fast it ran;
``realtime``
    the monotonic time of reception since the run's origin (``recv_ns``, an absolute
    ``time.monotonic_ns()`` stamp, default: now) for ``log_time``, the sender's monotonic
    stamp (``sent_ns``) since the same origin for ``publish_time``.

``recv_ns`` and ``sent_ns`` are monotonic stamps and count only in realtime;
``sent_sim_ns`` counts only in lockstep — so a caller may pass all three whatever the clock.
Every message also carries ``sim_time_ns``, so the simulation time is in the log whichever
clock drives ``log_time``; ``log_time − log_time_origin_ns`` is the time since the start.
The ``drillbench.run`` metadata says which clock it is (``log_time_clock``).

Channels: see :data:`TOPICS` and docs/background/recording.md.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import operator
import os
import platform
import struct
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml
from cantools.database.errors import DecodeError as CanDecodeError

from bench import __version__
from bench.errors import ConfigError
from bench.recording.foxglove_log import FoxgloveLogSchema
from bench.recording.mcap_schema import (
    DbcFrameSchema,
    Kind,
    MessageSchema,
    bools_payload,
    bus_stats_schema,
    can_frame_schema,
    controller_io_schema,
    dbc_schemas,
    floats_payload,
    internals_schema,
    len_field,
    plant_schema,
    profile_schema,
)
from bench.recording.mcap_writer import McapFileWriter, RecordingClosedError
from bench.recording.records import (
    LOG_FORMAT_VERSION,
    MCAP_FILE,
    RRD_FILE,
    TOPICS,
    BusStats,
    ControllerIO,
    PlantTruth,
)
from bench.recording.rerun_sink import RERUN_MODES, RerunMode, RerunSink
from bench.recording.runinfo import RunInfo, git_commit, metadata_json, package_versions
from bench.units import NS_PER_S

_BATCH = 64  # messages queued before they are encoded


_QUEUE_NS = 200_000_000  # …or after this long, ns


class _DbcChannel(NamedTuple):
    channel_id: int
    spec: DbcFrameSchema
    message: Any  # cantools Message
    int_fields: tuple[bool, ...]
    values: Callable[[Mapping[str, Any]], tuple]  # the signals, in schema order
    pack: Callable[[Sequence[Any]], bytes]


def _getter(names: Sequence[str]) -> Callable[[Mapping[str, Any]], tuple]:
    if len(names) == 1:
        get = operator.itemgetter(names[0])
        return lambda d: (get(d),)
    return operator.itemgetter(*names) if names else lambda d: ()


def _convert(target: _DbcChannel, decoded: Mapping[str, Any]) -> list:
    return [
        int(decoded[n]) if is_int else float(decoded[n])
        for n, is_int in zip(target.spec.signals, target.int_fields, strict=True)
    ]


class Recorder:
    """Fan a run's signals out to an MCAP file and, optionally, a Rerun stream.

    Parameters
    ----------
    out_dir : path
        Run folder (created): holds ``run.mcap`` and, with ``rerun="save"``, ``run.rrd``.
    info : RunInfo
        Written as metadata and attachments at once (a killed run keeps them).
    rerun : {"off", "save", "spawn", "serve"}
        Rerun output.
    origin_monotonic_ns : int, optional
        Realtime clock origin (``time.monotonic_ns()`` at the run's start; default: now).
    chunk_bytes, flush_interval_s
        MCAP chunk bound, bytes, and the wall time between two flushes, s: a killed run
        loses at most ``flush_interval_s`` of data.
    rerun_interval_s : float
        Wall time between two Rerun sends, s.

    Notes
    -----
    Single-threaded by design: call it from the orchestrator's loop only.  Methods called
    after :meth:`finish` raise :class:`~bench.recording.mcap_writer.RecordingClosedError`.
    """

    def __init__(
        self,
        out_dir: str | Path,
        info: RunInfo,
        *,
        rerun: RerunMode = "off",
        origin_monotonic_ns: int | None = None,
        chunk_bytes: int = 512 * 1024,
        flush_interval_s: float = 1.0,
        rerun_interval_s: float = 0.25,
        rerun_ports: tuple[int | None, int | None] = (None, None),
    ) -> None:
        if rerun not in RERUN_MODES:
            raise ConfigError(f"--rerun must be one of {', '.join(RERUN_MODES)}, got {rerun!r}")
        self.out_dir = Path(out_dir)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"{self.out_dir}: cannot create the run folder: {err}") from err
        self.info = info
        self.realtime = info.clock == "realtime"
        self.origin_ns = time.monotonic_ns() if origin_monotonic_ns is None else origin_monotonic_ns
        #: The wall clock at the origin, ns since the epoch: what log_time counts from.
        self.epoch_ns = time.time_ns() - (time.monotonic_ns() - self.origin_ns)
        self._origin_utc = dt.datetime.fromtimestamp(self.epoch_ns / NS_PER_S, dt.UTC)
        self._wall_t0 = time.monotonic()
        self.mcap_path = self.out_dir / MCAP_FILE
        self.rrd_path: Path | None = self.out_dir / RRD_FILE if rerun == "save" else None
        self._writer = McapFileWriter(
            self.mcap_path, chunk_bytes=chunk_bytes, flush_interval_s=flush_interval_s
        )
        self._finished = False
        self._closed = False
        self._steps = 0
        self._frames = 0
        self._undecodable = 0
        self._channel_names: dict[Any, bytes] = {}
        self._pending: list[tuple[Callable[..., None], tuple]] = []
        self._queued_at_ns = 0
        self._metadata_written: set[str] = set()
        self.rerun: RerunSink | None = None
        try:
            self._open_channels()
            self._write_run_metadata()
            if rerun != "off":
                self.rerun = RerunSink(
                    rerun,
                    rrd_path=self.rrd_path,
                    recording_name=self.out_dir.name,
                    realtime=self.realtime,
                    send_interval_s=rerun_interval_s,
                    grpc_port=rerun_ports[0],
                    web_port=rerun_ports[1],
                    log_dir=self.out_dir,
                )
        except BaseException:
            self._writer.finish()
            raise

    # ------------------------------------------------------------------ setup
    def _schema_channel(self, schema: MessageSchema, topic: str, meta: dict[str, str]) -> int:
        sid = self._writer.register_schema(schema.full_name, "protobuf", schema.data)
        return self._writer.register_channel(topic, "protobuf", sid, meta)

    def _open_channels(self) -> None:
        self._raw = can_frame_schema()
        self._data_key = self._raw.key("data")
        self._raw_id = self._schema_channel(self._raw, TOPICS["raw"], {"units": "{}"})
        self._plant = plant_schema()
        self._plant_pack = self._plant.pack
        self._add = self._writer.add
        self._plant_id = self._schema_channel(
            self._plant,
            TOPICS["plant"],
            {
                "units": metadata_json(
                    {"t_s": "s", "omega": "rad/s", "tau": "N.m", "stuck_fraction": "1"}
                )
            },
        )
        self._profile = profile_schema()
        self._profile_id = self._schema_channel(
            self._profile,
            TOPICS["profile"],
            {"units": metadata_json({"x_m": "m", "omega_rad_s": "rad/s", "tau_nm": "N.m"})},
        )
        self._io = controller_io_schema()
        self._io_pack = self._io.pack
        self._io_id = self._schema_channel(
            self._io,
            TOPICS["io"],
            {
                "units": metadata_json(
                    {"t_s": "s", "omega": "rad/s", "tau": "N.m", "torque_nm": "N.m"}
                )
            },
        )
        self._bus = bus_stats_schema()
        self._bus_id = self._schema_channel(self._bus, TOPICS["bus"], {})
        self._event = FoxgloveLogSchema()
        self._event_id = self._schema_channel(self._event, TOPICS["events"], {})
        self._internals: MessageSchema | None = None  # fixed at the first step
        self._internals_id = 0
        self._internals_names: tuple[str, ...] = ()
        self._dbc: dict[int, _DbcChannel | None] = {}
        self._dbc_specs: dict[int, DbcFrameSchema] = {}
        self._dbc_messages: dict[int, Any] = {}
        if self.info.dbc_file is not None:
            from drivers.codec import load_database

            database = load_database(self.info.dbc_file)
            self._dbc_specs = {
                base + self.info.node_offset: spec for base, spec in dbc_schemas(database).items()
            }
            self._dbc_messages = {
                msg.frame_id + self.info.node_offset: msg for msg in database.messages
            }

    def _write_run_metadata(self) -> None:
        info = self.info
        commit = git_commit()
        run = {
            "log_format_version": LOG_FORMAT_VERSION,
            "scenario": info.scenario,
            "controller": info.controller,
            "controller_origin": metadata_json(info.controller_origin),
            "clock": info.clock,
            "log_time_clock": "origin_utc + monotonic time since the origin"
            if self.realtime
            else "origin_utc + simulation time",
            "log_time_origin_ns": str(self.epoch_ns),
            "control_period_s": repr(info.control_period_s),
            "bus": info.bus,
            "node_offset": str(info.node_offset),
            "origin_utc": self._origin_utc.isoformat(),
            "origin_monotonic_ns": str(self.origin_ns),
            "drillbench_version": __version__,
            "git_commit": commit[0] if commit else "unknown",
            "git_dirty": str(commit[1]).lower() if commit else "unknown",
            "host": platform.node(),
            "platform": platform.platform(),
            "pid": str(os.getpid()),
            "command": metadata_json(list(info.command or sys.argv)),
            "topics": metadata_json(TOPICS),
            "extra": metadata_json(info.extra),
        }
        self._writer.add_metadata("drillbench.run", run)
        self._writer.add_metadata("drillbench.versions", package_versions())
        self._writer.add_metadata(
            "drillbench.scenario",
            {
                "scenario_json": metadata_json(info.scenario_document),
                "controller": info.controller,
                "controller_params_json": metadata_json(info.controller_params),
                "link_json": metadata_json(info.link),
                "seeds_json": metadata_json(info.seeds),
            },
        )
        if info.scenario_document:
            resolved = yaml.safe_dump(
                json.loads(metadata_json(info.scenario_document)), sort_keys=False
            )
            self._writer.add_attachment(
                "scenario.resolved.yaml", "application/yaml", resolved.encode()
            )
        for path, media in (
            (info.scenario_file, "application/yaml"),
            (info.survey_file, "text/csv"),
            (info.tally_file, "text/csv"),
            (info.dbc_file, "text/plain"),
        ):
            if path is None:
                continue
            try:
                data = Path(path).read_bytes()
            except OSError as err:
                raise ConfigError(f"{path}: cannot attach to the log: {err.strerror}") from err
            self._writer.add_attachment(Path(path).name, media, data)

    # ------------------------------------------------------------------ clock
    def _stamp(
        self, sim_ns: int, recv_ns: int | None, sent_ns: int | None, sent_sim_ns: int | None
    ) -> tuple[int, int]:
        # every signal method starts here: refuse a finished recording, then (log, publish)
        if self._finished:
            self._check()
        epoch = self.epoch_ns
        if self.realtime:
            log = (time.monotonic_ns() if recv_ns is None else recv_ns) - self.origin_ns
            pub = log if sent_ns is None else sent_ns - self.origin_ns
            return epoch + max(log, 0), epoch + max(pub, 0)
        return epoch + sim_ns, epoch + (sim_ns if sent_sim_ns is None else max(sent_sim_ns, 0))

    def _check(self) -> None:
        if self._finished:
            raise RecordingClosedError(f"{self.mcap_path}: the recording is finished")

    # ------------------------------------------------------------------ signals
    # Each call only stamps the message and queues it; every _BATCH messages the queue is
    # encoded in one tight loop.  In a control loop the recorder's code runs cold after
    # the plant's numpy work, and costs 3-5x what it does hot: batching keeps it hot.
    # Order is kept (one queue), and the queue drains before any flush, so the 1 s bound
    # on what a kill loses holds (plus at most _BATCH messages).

    def _queue(self, encode: Callable[..., None], args: tuple) -> None:
        pending = self._pending
        pending.append((encode, args))
        if len(pending) >= _BATCH:
            self._drain()
        elif len(pending) == 1:
            self._queued_at_ns = time.monotonic_ns()
        elif time.monotonic_ns() - self._queued_at_ns > _QUEUE_NS:
            self._drain()  # a quiet bus: do not hold messages back

    def _drain(self) -> None:
        pending, self._pending = self._pending, []
        for encode, args in pending:
            encode(*args)

    def frame(
        self,
        msg: Any,
        sim_ns: int,
        *,
        recv_ns: int | None = None,
        sent_ns: int | None = None,
        sent_sim_ns: int | None = None,
        decoded: Mapping[str, Any] | None = None,
        rejected: bool = False,
    ) -> None:
        """One CAN frame seen on the bus (a ``can.Message``), raw and decoded through the DBC.

        Parameters
        ----------
        msg : can.Message
            The frame as python-can gives it (kept, unchanged, until it is encoded a few
            dozen messages later: do not reuse the object).
        sim_ns : int
            Simulation time, ns (the step the frame belongs to, or the plant's time now).
        recv_ns, sent_ns : int, optional
            Realtime: absolute ``time.monotonic_ns()`` stamps of reception and sending.
        sent_sim_ns : int, optional
            Lockstep: the sender's simulation time, ns (see the module docstring).
        decoded : mapping, optional
            Signal values already decoded (``drivers.codec.DecodedFrame.values``), to save
            decoding twice; decoded here with cantools otherwise.
        rejected : bool
            The receiver refused the frame (its length, a range or its CRC): it goes to
            ``/can/raw`` only, never ``/can/decoded/``, which holds frames that decode by the
            contract (the caller's ``/events`` entry says why it was refused).
        """
        log, pub = self._stamp(sim_ns, recv_ns, sent_ns, sent_sim_ns)
        self._frames += 1
        self._queue(self._encode_frame, (msg, sim_ns, log, pub, decoded, rejected))

    def _encode_frame(
        self,
        msg: Any,
        sim_ns: int,
        log: int,
        pub: int,
        decoded: Mapping[str, Any] | None,
        rejected: bool = False,
    ) -> None:
        data = bytes(msg.data)
        body = self._raw.pack(
            (
                sim_ns,
                msg.arbitration_id,
                msg.is_extended_id,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.is_fd,
                msg.bitrate_switch,
                msg.error_state_indicator,
                msg.is_rx,
                msg.dlc,
                msg.timestamp,
            )
        ) + len_field(self._data_key, data)
        channel = msg.channel
        if channel is not None:
            key = self._channel_names.get(channel)
            if key is None:
                key = len_field(self._raw.key("channel"), str(channel).encode())
                self._channel_names[channel] = key
            body += key
        self._add(self._raw_id, log, pub, body)
        if rejected or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        fid = msg.arbitration_id
        target = self._dbc.get(fid, False)
        if target is False:
            target = self._open_dbc_channel(fid)
        if target is None:
            self._undecodable += 1
            return
        if decoded is None:
            try:
                decoded = target.message.decode(data, decode_choices=False)
            except (CanDecodeError, ValueError, KeyError, IndexError) as err:
                self._undecodable += 1
                self._encode_event(
                    sim_ns,
                    log,
                    "warning",
                    "recorder",
                    "undecodable",
                    target.spec.frame_name,
                    f"cannot decode {target.spec.frame_name}: {err}",
                )
                return
        try:
            # fast path: cantools (and the codec) give ints for integer signals already
            body = target.pack((sim_ns, fid, *target.values(decoded)))
        except (struct.error, KeyError, TypeError):
            try:
                body = target.pack((sim_ns, fid, *_convert(target, decoded)))
            except (KeyError, TypeError, ValueError):
                self._undecodable += 1
                return
        self._add(target.channel_id, log, pub, body)

    def _open_dbc_channel(self, fid: int) -> _DbcChannel | None:
        spec = self._dbc_specs.get(fid)
        if spec is None:
            self._dbc[fid] = None
            return None
        meta = {
            "frame_id": f"0x{fid:03X}",
            "dbc_frame_id": f"0x{spec.base_id:03X}",
            "units": metadata_json(spec.units),
            "choices": metadata_json(spec.choices),
        }
        cid = self._schema_channel(spec.schema, TOPICS["decoded"] + spec.frame_name, meta)
        kinds = {f.name: f.kind for f in spec.schema.fields}
        target = _DbcChannel(
            cid,
            spec,
            self._dbc_messages[fid],
            tuple(kinds[name] is Kind.INT for name in spec.signals),
            _getter(spec.signals),
            spec.schema.pack,
        )
        self._dbc[fid] = target
        return target

    def plant(
        self,
        sim_ns: int,
        truth: PlantTruth,
        *,
        recv_ns: int | None = None,
        sent_ns: int | None = None,
        sent_sim_ns: int | None = None,
    ) -> None:
        """Plant truth of one control step (one message per step on ``/plant/truth``)."""
        log, pub = self._stamp(sim_ns, recv_ns, sent_ns, sent_sim_ns)
        self._steps += 1
        self._queue(self._encode_plant, (sim_ns, log, pub, truth))

    def _encode_plant(self, sim_ns: int, log: int, pub: int, truth: PlantTruth) -> None:
        row = (sim_ns, *truth)
        self._add(self._plant_id, log, pub, self._plant_pack(row))
        if self.rerun is not None:
            self.rerun.plant(log - self.epoch_ns, row)

    def profile(
        self,
        sim_ns: int,
        step: int,
        x_m: np.ndarray,
        omega_rad_s: np.ndarray,
        tau_nm: np.ndarray,
        stuck: np.ndarray | None = None,
        *,
        recv_ns: int | None = None,
        sent_ns: int | None = None,
        sent_sim_ns: int | None = None,
    ) -> None:
        """Speed and torque along the string (cell centres, top to bottom), ~10 Hz.

        ``x_m`` is measured depth, m; ``omega_rad_s`` rad/s; ``tau_nm`` N·m; ``stuck``
        the cells held by static friction.  Stored as float32.  The arrays are kept
        until encoded (a few dozen messages later): pass arrays nobody changes.
        """
        log, pub = self._stamp(sim_ns, recv_ns, sent_ns, sent_sim_ns)
        self._queue(self._encode_profile, (sim_ns, step, log, pub, x_m, omega_rad_s, tau_nm, stuck))

    def _encode_profile(
        self,
        sim_ns: int,
        step: int,
        log: int,
        pub: int,
        x_m: np.ndarray,
        omega_rad_s: np.ndarray,
        tau_nm: np.ndarray,
        stuck: np.ndarray | None,
    ) -> None:
        p = self._profile
        body = (
            p.pack((sim_ns, step))
            + len_field(p.key("x_m"), floats_payload(x_m))
            + len_field(p.key("omega_rad_s"), floats_payload(omega_rad_s))
            + len_field(p.key("tau_nm"), floats_payload(tau_nm))
        )
        if stuck is not None:
            body += len_field(p.key("stuck"), bools_payload(stuck))
        self._add(self._profile_id, log, pub, body)
        if self.rerun is not None:
            self.rerun.profile(sim_ns, log - self.epoch_ns, x_m, omega_rad_s, tau_nm)

    def internals(
        self,
        sim_ns: int,
        step: int,
        values: Mapping[str, float],
        compute_ns: int = -1,
        *,
        recv_ns: int | None = None,
        sent_ns: int | None = None,
        sent_sim_ns: int | None = None,
    ) -> None:
        """The controller's internal terms of one step (names fixed at the first call).

        Names missing later are recorded as NaN; names that appear later go to the
        message's ``extra`` map.  ``values`` is read at once (a live mapping is fine).
        """
        log, pub = self._stamp(sim_ns, recv_ns, sent_ns, sent_sim_ns)
        self._queue(
            self._encode_internals,
            (sim_ns, step, compute_ns, log, pub, tuple(values), tuple(values.values())),
        )

    def _encode_internals(
        self,
        sim_ns: int,
        step: int,
        compute_ns: int,
        log: int,
        pub: int,
        keys: tuple[str, ...],
        values: tuple[float, ...],
    ) -> None:
        schema = self._internals
        if schema is None:
            schema = internals_schema(list(keys))
            self._internals = schema
            self._internals_names = schema.scalar_names[3:]
            self._internals_id = self._schema_channel(schema, TOPICS["internals"], {})
        names = self._internals_names
        row = (sim_ns, step, compute_ns, *values)
        if keys == names:  # the usual case: same terms, same order as step 0
            self._add(self._internals_id, log, pub, schema.pack(row))
        else:
            terms = dict(zip(keys, values, strict=True))
            body = schema.encode(
                {
                    "sim_time_ns": sim_ns,
                    "step": step,
                    "compute_ns": compute_ns,
                    **{n: float(terms.get(n, math.nan)) for n in names},
                    "extra": {k: float(v) for k, v in terms.items() if k not in names},
                }
            )
            self._add(self._internals_id, log, pub, body)
        if self.rerun is not None:
            self.rerun.internals(log - self.epoch_ns, keys, row)

    def controller_io(
        self,
        sim_ns: int,
        io: ControllerIO,
        *,
        recv_ns: int | None = None,
        sent_ns: int | None = None,
        sent_sim_ns: int | None = None,
    ) -> None:
        """What the law got and answered at one step (one message per step, ``/controller/io``)."""
        log, pub = self._stamp(sim_ns, recv_ns, sent_ns, sent_sim_ns)
        self._queue(self._encode_io, (sim_ns, log, pub, io))

    def _encode_io(self, sim_ns: int, log: int, pub: int, io: ControllerIO) -> None:
        self._add(self._io_id, log, pub, self._io_pack((sim_ns, *io)))

    def bus_stats(self, sim_ns: int, stats: BusStats, *, recv_ns: int | None = None) -> None:
        """A bus statistics snapshot (``undecodable`` is the recorder's own count)."""
        log, pub = self._stamp(sim_ns, recv_ns, None, None)
        self._queue(self._encode_bus, (sim_ns, log, pub, stats))

    def _encode_bus(self, sim_ns: int, log: int, pub: int, stats: BusStats) -> None:
        row = (sim_ns, *stats, self._undecodable)
        self._add(self._bus_id, log, pub, self._bus.pack(row))
        if self.rerun is not None:
            self.rerun.bus_stats(log - self.epoch_ns, row)

    def event(
        self,
        sim_ns: int,
        text: str,
        *,
        level: str = "info",
        source: str = "bench",
        kind: str = "",
        frame: str = "",
        recv_ns: int | None = None,
    ) -> None:
        """A discrete event on ``/events``: a frame fault, a state change, an error."""
        log, _pub = self._stamp(sim_ns, recv_ns, None, None)
        self._queue(self._encode_event, (sim_ns, log, level, source, kind, frame, text))

    def _encode_event(
        self, sim_ns: int, log: int, level: str, source: str, kind: str, frame: str, text: str
    ) -> None:
        body = self._event.encode(
            log_time_ns=log,
            sim_time_ns=sim_ns,
            level=level,
            source=source,
            text=text,
            kind=kind,
            frame=frame,
        )
        self._add(self._event_id, log, log, body)
        if self.rerun is not None:
            self.rerun.event(sim_ns, log - self.epoch_ns, f"[{source}] {text}", level)

    def poll(self) -> None:
        """Flush what is due (MCAP about once a second, Rerun a few times a second).

        Writing already flushes as it goes; call this when the orchestrator is idle so a
        quiet spell does not hold data back.
        """
        if self._finished:
            return
        self._drain()
        self._writer.poll()
        if self.rerun is not None:
            self.rerun.poll()

    # ------------------------------------------------------------------ end
    @property
    def finished(self) -> bool:
        """Whether the MCAP file is finalised."""
        return self._finished

    @property
    def steps(self) -> int:
        """Plant truth messages recorded."""
        return self._steps

    @property
    def frames(self) -> int:
        """Raw frames recorded."""
        return self._frames

    @property
    def max_flush_s(self) -> float:
        """Longest MCAP chunk close so far, s."""
        return self._writer.max_flush_s

    def finish(
        self,
        metrics: Mapping[str, Any] | None = None,
        *,
        status: str = "completed",
        error: BaseException | str | None = None,
    ) -> Path:
        """Write the metrics and the result, finalise the MCAP file, close the .rrd.

        Idempotent: the first call wins.  Returns the MCAP path.  A ``serve`` server keeps
        running until :meth:`close`.
        """
        if self._finished:
            return self.mcap_path
        problems: list[BaseException] = []
        try:
            self._drain()
            if metrics is not None:
                flat = {
                    k: metadata_json(v)
                    for k, v in metrics.items()
                    if not isinstance(v, Mapping | list)
                }
                self._writer.add_metadata(
                    "drillbench.metrics", {"metrics_json": metadata_json(metrics), **flat}
                )
            result = {
                "status": status,
                "steps": str(self._steps),
                "frames": str(self._frames),
                "undecodable_frames": str(self._undecodable),
                "messages": str(self._writer.message_count),
                "wall_s": f"{time.monotonic() - self._wall_t0:.3f}",
                "ended_utc": dt.datetime.now(dt.UTC).isoformat(),
                "max_chunk_flush_ms": f"{self._writer.max_flush_s * 1e3:.3f}",
            }
            if error is not None:
                result["error"] = (
                    f"{type(error).__name__}: {error}"
                    if isinstance(error, BaseException)
                    else str(error)
                )
            self._writer.add_metadata("drillbench.result", result)
        except BaseException as err:  # the file must be finalised whatever happens
            problems.append(err)
        finally:
            self._finished = True
            self._writer.finish()
            if self.rerun is not None:
                try:
                    self.rerun.close(stop_server=False)
                except BaseException as err:
                    problems.append(err)
        if problems:
            raise problems[0]
        return self.mcap_path

    def close(self) -> None:
        """Finish (status ``aborted`` if :meth:`finish` was not called) and stop the servers."""
        if self._closed:
            return
        self._closed = True
        try:
            if not self._finished:
                self.finish(status="aborted")
        finally:
            if self.rerun is not None:
                self.rerun.stop_server()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc is not None and not self._finished:
                status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
                self.finish(status=status, error=exc)
        finally:
            self.close()
