"""Read a drillbench MCAP log back: metadata, attachments, and each topic as columns.

One front-to-back pass, record by record (:mod:`bench.recording.mcap_scan`: no summary,
no index needed), so a log whose writer was killed is read as far as it goes
(:attr:`RunLog.truncated`, and :attr:`RunLog.warnings` says where it stopped), and a log
damaged inside is read around the damage (:attr:`RunLog.damaged`: a chunk whose CRC fails
is named with its place, its time span and the messages lost).  The messages are kept
as bytes and decoded per topic on first use, with the message classes built from the
log's own schemas (protobuf ``FileDescriptorSet``), so a log written by another version
of the bench reads as long as its topics and fields are there.

>>> log = open_log("logs/run/run.mcap")              # doctest: +SKIP
>>> truth = log.table("/plant/truth")                 # columns, one row per message
>>> truth["omega_dh_rad_s"], truth.log_time_ns        # numpy arrays, SI units
>>> result = log.run_result()                         # the CSV's table (a RunResult)
>>> scenario = log.scenario()                         # rebuilt from the log alone

Not MCAP, or an MCAP file some other program wrote: :class:`~bench.errors.LogFormatError`
(exit 2) with one line saying which.
"""

from __future__ import annotations

import json
import mmap
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import LogFormatError
from bench.recording.columns import RawMessage, Table, concat_columns, decode_columns, message_class
from bench.recording.mcap_scan import Damage, ScanResult, scan, summary_intact
from bench.recording.mcap_schema import PLANT_FIELDS
from bench.recording.records import LOG_FORMAT_VERSION, MCAP_FILE, TOPICS
from bench.units import NS_PER_S

#: The 8 bytes every MCAP file starts with.
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Damaged parts named one by one in the warnings (the rest are counted).
MAX_DAMAGE_LINES = 5


@dataclass(frozen=True)
class ChannelInfo:
    """One MCAP channel: its topic, schema (id and name), encodings and metadata."""

    id: int
    schema_id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    metadata: Mapping[str, str]


class RunLog:
    """A drillbench log read back (see the module docstring); use :func:`open_log`.

    Attributes
    ----------
    path : Path
        The MCAP file.
    library : str
        The writer named in the MCAP header (``drillbench/<version>``).
    metadata : dict of str to dict
        Every metadata record (``drillbench.run``, ``drillbench.scenario``, …).
    attachments : dict of str to bytes
        Every attachment (the scenario YAML, the survey, the DBC).
    channels : dict of str to ChannelInfo
        Channels by topic.
    truncated : bool
        The file ends before its footer: the writer was killed (not set for a damaged
        file whose end is intact).
    damaged : list of Damage
        Parts that could not be read (a chunk whose CRC fails, a record that does not
        parse) and were skipped: where, how many bytes, the time span and messages lost.
    warnings : list of str
        One line per problem met while reading (the CLI prints them).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.channels: dict[str, ChannelInfo] = {}
        self.truncated = False
        self.damaged: list[Damage] = []
        self.warnings: list[str] = []
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._by_id: dict[int, ChannelInfo] = {}
        self._raw: dict[int, RawMessage] = {}
        self._tables: dict[str, Table] = {}
        self._classes: dict[int, Any] = {}
        self.message_count = 0
        self.last_log_time_ns = 0
        self._messages_read = False
        self._written: int | None = None  # messages the summary counts

    # ------------------------------------------------------------------ reading
    def _read_index(self) -> bool:
        """Metadata, attachments and channels from the summary (no messages): True if done.

        A log without a summary (truncated) returns False; read it front to back then.
        """
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as fh:
                if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    return False
                with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
                    if not summary_intact(data, len(data)):
                        return False  # the front-to-back pass names the damage
                fh.seek(0)
                reader = SeekingReader(fh)
                summary = reader.get_summary()
                if summary is None:
                    return False
                header = reader.get_header()
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        except Exception:  # no footer, a damaged summary …: the front-to-back pass decides
            return False
        self.library = header.library
        self.metadata = metadata
        self.attachments = attachments
        for sid, schema in summary.schemas.items():
            self._schemas[sid] = (schema.name, schema.encoding, schema.data)
        for channel in summary.channels.values():
            self._channel(channel)
        if summary.statistics is not None:
            self.message_count = summary.statistics.message_count
            self.last_log_time_ns = summary.statistics.message_end_time
        self._check()
        return True

    def _ensure_messages(self) -> None:
        if not self._messages_read:
            self._read()

    def _read(self) -> None:
        from mcap import records as r

        self._messages_read = True
        self.message_count = 0
        self.last_log_time_ns = 0
        self.damaged = []
        try:
            fh = open(self.path, "rb")  # noqa: SIM115 - closed below, after the generator
        except OSError as err:
            raise LogFormatError(f"{self.path}: cannot read: {err.strerror}") from err
        with fh:
            head = fh.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                shown = head[:8]
                raise LogFormatError(
                    f"{self.path}: not an MCAP file (its first bytes are {shown!r}; an MCAP "
                    f"file starts with {MCAP_MAGIC!r})"
                )
            scanned = ScanResult()
            for rec in scan(fh, scanned):
                if isinstance(rec, r.Message):
                    raw = self._raw.get(rec.channel_id)
                    if raw is None:
                        raw = self._raw[rec.channel_id] = RawMessage()
                    raw.log.append(rec.log_time)
                    raw.pub.append(rec.publish_time)
                    raw.data.append(rec.data)
                    self.message_count += 1
                    self.last_log_time_ns = max(self.last_log_time_ns, rec.log_time)
                elif isinstance(rec, r.Channel):
                    self._channel(rec)
                elif isinstance(rec, r.Schema):  # the first: the summary repeats them
                    self._schemas.setdefault(rec.id, (rec.name, rec.encoding, rec.data))
                elif isinstance(rec, r.Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, r.Attachment):
                    self.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, r.Header):
                    self.library = rec.library
                elif isinstance(rec, r.Statistics):
                    self._written = rec.message_count
        self._report(scanned)
        self._check()

    def _report(self, scanned: ScanResult) -> None:
        """The warnings of a read: each damaged part, then a cut or missing end."""
        self.damaged = list(scanned.damage)
        shown = self.damaged[:MAX_DAMAGE_LINES]
        self.warnings += [f"{self.path}: {d.describe()}" for d in shown]
        if len(self.damaged) > len(shown):
            self.warnings.append(
                f"{self.path}: {len(self.damaged) - len(shown)} more damaged parts"
            )
        unknown = any(d.messages is None and not d.in_summary for d in self.damaged)
        if unknown and self._written is not None and self._written >= self.message_count:
            self.warnings.append(
                f"{self.path}: in all {self._written - self.message_count} of the "
                f"{self._written} messages written are lost (the summary's count)"
            )
        if scanned.data_crc_ok is False and not self.lost_data:
            self.warnings.append(
                f"{self.path}: the data section's CRC does not match: a record outside the "
                "chunks (metadata?) is damaged though it reads"
            )
        read = (
            f"read {self.message_count} messages up to "
            f"{self._since_start_ns(self.last_log_time_ns) / NS_PER_S:.3f} s into the run"
        )
        if scanned.truncated_at is not None:
            self.truncated = True
            self.warnings.append(
                f"{self.path}: truncated (the writer was killed?): the file ends at byte "
                f"{scanned.size} inside a {scanned.truncated_what} that starts at byte "
                f"{scanned.truncated_at}; {read}"
            )
        elif not scanned.footer and not scanned.tail_intact:
            self.truncated = True
            self.warnings.append(f"{self.path}: no footer (the writer was killed?); {read}")

    def _channel(self, rec: Any) -> None:
        if rec.id in self._by_id:
            return  # the summary section repeats the channels
        name, encoding, _ = self._schemas.get(rec.schema_id, ("", "", b""))
        info = ChannelInfo(
            rec.id,
            rec.schema_id,
            rec.topic,
            name,
            encoding,
            rec.message_encoding,
            dict(rec.metadata),
        )
        self._by_id[rec.id] = info
        self.channels.setdefault(rec.topic, info)

    def _check(self) -> None:
        run = self.metadata.get("drillbench.run")
        if run is None:
            writer = self.library or "an unnamed writer"
            cut = " (and it is truncated)" if self.truncated else ""
            if self.damaged:
                cut += f" ({len(self.damaged)} damaged parts, from byte {self.damaged[0].offset})"
            raise LogFormatError(
                f"{self.path}: an MCAP file written by {writer!r}, not a drillbench log "
                f"(no drillbench.run metadata){cut}"
            )
        version = run.get("log_format_version", "")
        if version.split(".")[0] != LOG_FORMAT_VERSION.split(".")[0]:
            raise LogFormatError(
                f"{self.path}: log format version {version!r}; this drillbench reads "
                f"version {LOG_FORMAT_VERSION}"
            )

    @property
    def lost_data(self) -> bool:
        """Whether messages or records were lost to damage (a damaged index is not)."""
        return any(not d.in_summary for d in self.damaged)

    # ------------------------------------------------------------------ topics
    def has(self, topic: str) -> bool:
        """Whether the log holds at least one message on ``topic``."""
        self._ensure_messages()
        return any(c.topic == topic and self._raw.get(c.id) for c in self._by_id.values())

    def table(self, topic: str) -> Table:
        """Every message of ``topic`` as columns (decoded on first use, then cached).

        Raises
        ------
        LogFormatError
            The topic is not in the log, or a message does not decode.
        """
        cached = self._tables.get(topic)
        if cached is not None:
            return cached
        self._ensure_messages()
        ids = [c.id for c in self._by_id.values() if c.topic == topic]
        if not ids:
            raise LogFormatError(
                f"{self.path}: no channel {topic}; channels: {', '.join(sorted(self.channels))}"
            )
        logs: list[int] = []
        pubs: list[int] = []
        parts: list[dict[str, np.ndarray]] = []
        for cid in ids:
            raw = self._raw.get(cid, RawMessage())
            info = self._by_id[cid]
            if info.message_encoding != "protobuf":
                raise LogFormatError(
                    f"{self.path}: {topic} is {info.message_encoding!r}, not protobuf"
                )
            cls = self._classes.get(cid)
            if cls is None:
                schema = self._schemas.get(info.schema_id)
                if schema is None:
                    raise LogFormatError(f"{self.path}: {topic} has no schema")
                try:
                    cls = self._classes[cid] = message_class(schema[0], schema[2])
                except LogFormatError as err:
                    raise LogFormatError(f"{self.path}: {topic}: {err}") from err
            parts.append(decode_columns(cls, raw.data, topic))
            logs += raw.log
            pubs += raw.pub
        columns = parts[0] if len(parts) == 1 else concat_columns(parts)
        table = Table(topic, np.array(logs, np.int64), np.array(pubs, np.int64), columns)
        self._tables[topic] = table
        return table

    def schema_fields(self, schema_name: str) -> list[str]:
        """The field names of the log's schema ``schema_name``, in order (empty without it)."""
        for name, _encoding, data in self._schemas.values():
            if name == schema_name:
                return [f.name for f in message_class(name, data).DESCRIPTOR.fields]
        return []

    def decoded_frames(self) -> list[str]:
        """Names of the DBC frames with a decoded channel in the log."""
        prefix = TOPICS["decoded"]
        return sorted(t[len(prefix) :] for t in self.channels if t.startswith(prefix))

    # ------------------------------------------------------------------ metadata
    def _since_start_ns(self, log_time_ns: int) -> int:
        """A log time as time since the run's start (format 1.1 logs are absolute)."""
        origin = self.metadata.get("drillbench.run", {}).get("log_time_origin_ns", "0")
        try:
            return log_time_ns - int(origin)
        except ValueError:
            return log_time_ns

    @property
    def run_info(self) -> dict[str, str]:
        """The ``drillbench.run`` record (scenario, controller, clock, bus …)."""
        return self.metadata["drillbench.run"]

    @property
    def scenario_name(self) -> str:
        """The scenario's name."""
        return self.run_info.get("scenario", "?")

    @property
    def controller_name(self) -> str:
        """The recorded controller's name."""
        return self.run_info.get("controller", "?")

    @property
    def clock(self) -> str:
        """``lockstep`` or ``realtime``."""
        return self.run_info.get("clock", "lockstep")

    @property
    def bus(self) -> str:
        """The bus the run used (``none (simulate)`` without one)."""
        return self.run_info.get("bus", "none")

    @property
    def on_bus(self) -> bool:
        """Whether the run went over a bus (``drillbench run``), not ``simulate``."""
        return not self.bus.startswith("none")

    @property
    def node_offset(self) -> int:
        """Bench number n (frame ids are the DBC's + n)."""
        return int(self.run_info.get("node_offset", "0") or 0)

    @property
    def period_s(self) -> float:
        """The control period, s."""
        try:
            return float(self.run_info["control_period_s"])
        except (KeyError, ValueError) as err:
            raise LogFormatError(f"{self.path}: drillbench.run has no control_period_s") from err

    def _json(self, record: str, key: str, default: Any) -> Any:
        text = self.metadata.get(record, {}).get(key)
        if text is None:
            return default
        try:
            return json.loads(text)
        except json.JSONDecodeError as err:
            raise LogFormatError(f"{self.path}: {record}.{key} is not JSON: {err}") from err

    def scenario_document(self) -> dict[str, Any]:
        """The resolved scenario as recorded (after ``--set``)."""
        doc = self._json("drillbench.scenario", "scenario_json", None)
        if not doc:
            raise LogFormatError(f"{self.path}: no recorded scenario (drillbench.scenario)")
        return doc

    def controller_params(self) -> dict[str, Any]:
        """The recorded controller's validated parameters."""
        return self._json("drillbench.scenario", "controller_params_json", {})

    def link(self) -> dict[str, Any]:
        """The recorded link impairments."""
        return self._json("drillbench.scenario", "link_json", {})

    def metrics(self) -> dict[str, Any] | None:
        """The final metrics (``None`` when the run did not get to write them)."""
        return self._json("drillbench.metrics", "metrics_json", None)

    @property
    def status(self) -> str:
        """``completed``, ``interrupted``, ``error`` … (``truncated`` without a result)."""
        result = self.metadata.get("drillbench.result")
        return result.get("status", "?") if result else "truncated"

    def scenario(self, overrides: Sequence[str] = ()) -> Any:
        """The run's scenario rebuilt from the log alone, with ``--set`` ``overrides``.

        The survey, the tally and other files attached to the log are written next to a copy of the
        recorded scenario in a temporary folder, so the scenario resolves them there
        whichever machine and bus recorded it (the folder is gone afterwards: the
        scenario's ``survey_path`` names a file that no longer exists).

        Raises
        ------
        ConfigError
            An override is bad, or the recorded scenario does not validate here (names
            the key).
        """
        from bench.config import apply_override, build_scenario
        from bench.well import localise_data_files

        doc = self.scenario_document()
        label = f"{self.path.name} (recorded scenario {self.scenario_name})"
        for item in overrides:
            apply_override(doc, item, label)
        with tempfile.TemporaryDirectory(prefix="drillbench-log-") as tmp:
            base = Path(tmp)
            for name, data in self.attachments.items():
                (base / Path(name).name).write_bytes(data)
            for written in localise_data_files(doc):  # where the document names them
                name = Path(written).name
                if name in self.attachments:
                    target = base / written
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.write_bytes(self.attachments[name])
            return build_scenario(doc, str(base / "scenario.resolved.yaml"), label=label)

    # ------------------------------------------------------------------ the run's table
    def run_result(self) -> Any:
        """The per-step table (:class:`bench.result.RunResult`) of the run.

        From ``/plant/truth`` (one message per step), with compute times and internals
        from ``/controller/internals``; a controller-only run (external plant) has no
        plant truth and is built from ``/controller/io`` instead (the torque applied over
        step k being the next measurement's ``tau_motor``, the command the law's answer).
        """
        from bench.result import RunResult

        if self.has(TOPICS["plant"]):
            p = self.table(TOPICS["plant"])
            order = np.argsort(p["step"], kind="stable")
            step = p["step"][order]
            fields = {k: k for k in PLANT_FIELDS[1:]}  # RunResult's columns, after step
            if "tau_command_nm" not in p:  # format < 1.2: no drive, the command was applied
                fields["tau_command_nm"] = "tau_motor_nm"
            cols = {k: p[f][order] for k, f in fields.items()}
        elif self.has(TOPICS["io"]):
            io = self.table(TOPICS["io"])
            order = np.argsort(io["step"], kind="stable")
            step = io["step"][order]
            t = io["t_s"][order]
            tm = io["tau_motor_nm"][order]
            ref = self.scenario().reference.values(t) if len(t) else np.zeros(0)
            cols = {
                "t_s": t,
                "omega_ref_rad_s": ref,
                "omega_td_rad_s": io["omega_td_rad_s"][order],
                "omega_dh_rad_s": io["omega_dh_rad_s"][order],
                "tau_td_nm": io["tau_td_nm"][order],
                "tau_motor_nm": np.append(tm[1:], np.nan) if len(tm) else tm,
                "tau_command_nm": io["torque_nm"][order],
                "disturbance_nm": io["disturbance_nm"][order],
                "stuck_fraction": np.full(len(t), np.nan),
            }
        else:
            raise LogFormatError(
                f"{self.path}: neither {TOPICS['plant']} nor {TOPICS['io']} in the log: "
                "no per-step table to build"
            )
        compute = np.zeros(len(step), dtype=np.int64)
        internals: dict[str, np.ndarray] = {}
        if self.has(TOPICS["internals"]):
            c = self.table(TOPICS["internals"])
            rows = step_rows(step, c["step"])
            ok = rows >= 0
            compute[rows[ok]] = c["compute_ns"][ok]
            for name, values in c.columns.items():
                if name in ("sim_time_ns", "step", "compute_ns") or values.dtype == object:
                    continue
                col = np.full(len(step), np.nan)
                col[rows[ok]] = values[ok]
                internals[name] = col
        return RunResult(
            scenario=self.scenario_name,
            controller=self.controller_name,
            period_s=self.period_s,
            **cols,  # both branches: exactly RunResult's per-step columns
            compute_ns=compute,
            internals=internals,
            completed=self._reached_its_end() and not self.truncated and not self.lost_data,
        )

    def _reached_its_end(self) -> bool:
        # a disturbed run may or may not have: its metrics say
        if self.status == "disturbed":
            return bool((self.metrics() or {}).get("completed"))
        return self.status == "completed"


def step_rows(steps: np.ndarray, wanted: Sequence[int] | np.ndarray) -> np.ndarray:
    """The row of each ``wanted`` step in ``steps`` (the last one if repeated), -1 if absent.

    Lines one topic's messages up with another's by their ``step`` field (int64 array).
    """
    index = {int(s): i for i, s in enumerate(steps)}
    return np.array([index.get(int(s), -1) for s in wanted], dtype=np.int64)


def resolve_log_path(path: str | Path) -> Path:
    """A log file, or a run folder holding ``run.mcap``."""
    p = Path(path)
    if p.is_dir():
        candidate = p / MCAP_FILE
        if not candidate.is_file():
            raise LogFormatError(f"{p}: a folder without {MCAP_FILE}")
        return candidate
    if not p.exists():
        raise LogFormatError(f"{p}: no such file")
    return p


def find_logs(paths: Sequence[str | Path]) -> list[Path]:
    """Every log named by ``paths``: a ``.mcap`` file, a run folder (its ``run.mcap``), or
    any other folder (every ``.mcap`` below it, sorted: e.g. a campaign's output)."""
    out: list[Path] = []
    for item in paths:
        p = Path(item)
        if p.is_dir() and not (p / MCAP_FILE).is_file():
            found = sorted(p.rglob("*.mcap"))
            if not found:
                raise LogFormatError(f"{p}: no .mcap file in this folder")
            out += found
        else:
            out.append(resolve_log_path(p))
    return out


def open_log(path: str | Path, *, lazy: bool = False) -> RunLog:
    """Read a drillbench log (a ``.mcap`` file, or a run folder holding ``run.mcap``).

    ``lazy=True`` reads only the metadata, attachments and channels from the summary of
    a finished log (milliseconds), and the messages on first use; a log without a
    summary is read at once.

    Raises
    ------
    LogFormatError
        Not MCAP, an MCAP file another program wrote, an unknown log format version, or
        unreadable.  A truncated log is not an error: see :attr:`RunLog.warnings`.
    """
    log = RunLog(resolve_log_path(path))
    if not (lazy and log._read_index()):
        log._read()
    return log
