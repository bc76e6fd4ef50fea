"""Campaign YAML: a pass/fail test matrix, parsed once into frozen dataclasses.

A campaign states a specification once and gets a verdict per case::

    name: paper
    description: the paper's three scenarios x every controller
    matrix:                         # the cases are the product of these lists
      scenario: [paper-a, paper-b]  # built-in names or YAML paths (next to this file),
                                    # or {population: {seed: 1, wells: 60}}: generated wells
      controller: [ztorque_ff, mid]
      latency_ms: [0, 20]           # the link's command path (as drillbench run's flags)
      jitter_ms: [0]
      torque_lsb_nm: [0, 100]
      disturbance_rejection: [auto] # auto (on where there is friction) | on | off
      friction.mu_static: [0.45]    # any dotted scenario path, as for --set
    ecus:                           # ECUs the bench starts (controller: external:NAME,
      plc1:                         # on bus: remote or socketcan:IFACE), in this folder
        command: ["{python}", ecu.py, --channel, "{channel}"]  # also {interface}, {node_offset}
        exit_timeout_s: 10          # after STOP; then killed, the case an error
    defaults:                       # every case (all optional)
      clock: lockstep               # lockstep | realtime (realtime: HIL buses only)
      bus: virtual                  # virtual (in-process) | none | remote | socketcan:IFACE
      control_period_ms: 10
      duration_s: 100
      timeout_s: 600                # wall time per case
      profile_hz: 10                # string profiles recorded per simulated second
      disturbance_rejection: auto
      set: {grid.cells: 300}        # scenario overrides for every case
    criteria:                       # run metrics: {max: …} and/or {min: …}
      residual_osc_rpm: {max: 5}
      stick_slip_events: {max: 0}
    overrides:                      # for the cases matching a partial case (list: any of)
      - match: {scenario: paper-b}
        criteria: {overshoot_pct: null}        # null drops a criterion
        set: {disturbance_rejection: on}       # case settings or dotted scenario paths
    expect_fail:                    # partial cases expected to fail (reason optional)
      - {scenario: paper-c, controller: mid, reason: "residual 7.4 rpm on the first plateau"}
    report:                         # how drillbench report draws it (optional)
      heatmaps: [{x: latency_ms, y: torque_lsb_nm, panel: controller, metric: rmse_rpm}]

Every problem raises :class:`~bench.errors.ConfigError` with one line naming the file and
the dotted key; unknown keys are errors.  :func:`expand` turns a :class:`Campaign` into
its :class:`Case` list (each scenario resolved and validated, so a bad case fails before
anything runs); :func:`evaluate` gives a case's verdict from its metrics.

Disturbance rejection: ``auto`` turns it on where the scenario has friction, as
``drillbench compare`` does; every law then runs with its defaults (their scenario-dependent
choices follow from the string and the friction), and the scenario's own law with the
scenario file's controller block.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench import bounds
from bench.bounds import CAMPAIGN, METRIC_RANGES
from bench.campaign.case import IN_PROCESS_BUS, check_bus
from bench.campaign.ecus import check_externals, read_ecus
from bench.campaign.population import PopulationSpec
from bench.config import external_controller, load_document, packaged_names, resolve_packaged
from bench.document import DocumentReader, check_tree, shown_key
from bench.errors import ConfigError
from bench.schema import choices, shown
from bench.session.ecu import EcuCommand

#: Metrics a criterion may name (top level of :func:`bench.session.metrics.compute_metrics`).
METRICS = (
    "overshoot_pct",
    "settling_time_s",
    "residual_osc_rpm",
    "plateau_offset_rpm",
    "stick_slip_events",
    "peak_torque_nm",
    "rms_torque_nm",
    "energy_j",
    "torque_rate_rms_nm_s",
    "torque_limit_fraction",
    "torque_hf_pp_nm",
    "rmse_rpm",
    "compute_us_median",
    "compute_us_p99",
)


#: Matrix keys besides dotted scenario paths.
CASE_KEYS = ("scenario", "controller")


LINK_KEYS = ("latency_ms", "jitter_ms", "torque_lsb_nm")


SETTING_KEYS = (*LINK_KEYS, "disturbance_rejection")


DR_MODES = ("auto", "on", "off")


#: Top-level keys of a scenario: where a scenario path may start.
SCENARIO_KEYS = (
    "name", "description", "string", "friction", "grid", "reference", "duration_s",
    "control_period_s", "seed", "actuator", "controller", "link",
)  # fmt: skip


CLOCKS = ("lockstep", "realtime")


#: Verdicts; the first two meet their expectation.
PASS, XFAIL, FAIL, XPASS, ERROR = "pass", "xfail", "fail", "xpass", "error"


MET = (PASS, XFAIL)


#: Bumped when a case's results would change for the same configuration (resume).
CASE_FORMAT = "1"


#: A scenario path as ``--set`` takes it (``reference``, ``string.sections[1].length_m``).
_SCENARIO_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+|\[\d+\])*$")


# --------------------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class Criterion:
    """A bound on one metric (``None``: no bound on that side)."""

    metric: str
    max: float | None = None
    min: float | None = None


@dataclass(frozen=True)
class Check:
    """A criterion against a run's value.

    ``value`` is ``None`` for "never" (a settling time that never came: +infinity).
    """

    metric: str
    bound: str
    limit: float
    value: float | None
    ok: bool

    def describe(self) -> str:
        """``residual_osc_rpm = 6.80 > max 5``."""
        shown = "never" if self.value is None else format_number(self.value)
        op = (
            {"max": "<=", "min": ">="}[self.bound]
            if self.ok
            else {"max": ">", "min": "<"}[self.bound]
        )
        return f"{self.metric} = {shown} {op} {self.bound} {format_number(self.limit)}"


@dataclass(frozen=True)
class Match:
    """A partial case: each key one of its values (matrix axes only)."""

    terms: tuple[tuple[str, tuple[Any, ...]], ...]

    def matches(self, params: Mapping[str, Any]) -> bool:
        """Whether a case's matrix point is covered."""
        return all(any(_same(params.get(k), v) for v in values) for k, values in self.terms)


@dataclass(frozen=True)
class Override:
    """Criteria (merged per metric; ``None`` drops one) and settings for matching cases."""

    match: Match
    criteria: tuple[tuple[str, Criterion | None], ...] = ()
    settings: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class ExpectFail:
    """Cases expected to fail, and why."""

    match: Match
    reason: str = ""


@dataclass(frozen=True)
class Heatmap:
    """A heat map for ``drillbench report``: ``metric`` over ``x`` × ``y``, one per ``panel``."""

    x: str
    y: str
    metric: str
    panel: str | None = None


@dataclass(frozen=True)
class RunDefaults:
    """How every case runs (the campaign's ``defaults``)."""

    clock: str = "lockstep"
    bus: str = IN_PROCESS_BUS
    control_period_ms: float | None = None
    duration_s: float | None = None
    timeout_s: float = 600.0
    profile_hz: float = 10.0
    disturbance_rejection: str = "off"
    settings: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class Axis:
    """One matrix key and its values."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file."""

    name: str
    source: str
    label: str
    description: str
    matrix: tuple[Axis, ...]
    defaults: RunDefaults
    criteria: tuple[Criterion, ...]
    overrides: tuple[Override, ...] = ()
    expect_fail: tuple[ExpectFail, ...] = ()
    heatmaps: tuple[Heatmap, ...] = ()
    population: PopulationSpec | None = None
    ecus: tuple[tuple[str, EcuCommand], ...] = ()
    document: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def ecu(self, controller: str) -> EcuCommand | None:
        """How to start the ECU of an ``external:NAME`` case (``None``: not external)."""
        name = external_controller(controller)
        return dict(self.ecus).get(name.partition(":")[2]) if name else None

    @property
    def axes(self) -> tuple[str, ...]:
        """The matrix keys, in file order."""
        return tuple(a.key for a in self.matrix)


# --------------------------------------------------------------------------- loading
def builtin_names() -> list[str]:
    """Names of the campaigns shipped as package data."""
    return packaged_names("bench.campaigns")


def resolve_campaign_path(name_or_path: str) -> tuple[str, Path]:
    """A built-in name or a path to a YAML file → (label, path)."""
    return resolve_packaged("bench.campaigns", "campaign", name_or_path)


def load_campaign(name_or_path: str) -> Campaign:
    """Read and validate a campaign (a built-in name or a YAML path)."""
    label, path = resolve_campaign_path(name_or_path)
    doc = load_document(path, label, kind="campaign")
    return build_campaign(doc, str(path), label)


def build_campaign(doc: Mapping[str, Any], source: str, label: str) -> Campaign:
    """Validate a campaign document into a :class:`Campaign`."""
    check_tree(doc, label)
    top = DocumentReader(dict(doc), label, table=CAMPAIGN)
    name = top.text("name")
    if not name.strip():
        raise top.error("must not be empty", "name")
    description = top.text("description", "")
    matrix, population = _matrix(top.child("matrix"), label)
    axes = {a.key: a for a in matrix}
    ecus = read_ecus(top.child("ecus", {}), Path(source).parent)
    defaults = _defaults(top.child("defaults", {}), label)
    controllers = axes["controller"].values if "controller" in axes else ()
    check_externals(controllers, ecus, defaults.bus, label)
    criteria = tuple(
        c for c in _criteria(top.raw("criteria", {}), label, "criteria").values() if c is not None
    )
    overrides = tuple(
        _override(item, label, key, axes) for key, item in _list(top, "overrides", label)
    )
    expect = tuple(
        _expect(item, label, key, axes) for key, item in _list(top, "expect_fail", label)
    )
    heatmaps: tuple[Heatmap, ...] = ()
    if top.has("report"):
        report = top.child("report")
        heatmaps = tuple(
            _heatmap(item, label, key, axes) for key, item in _list(report, "heatmaps", label)
        )
        report.finish()
    top.finish()
    return Campaign(
        name=name,
        source=source,
        label=label,
        description=description,
        matrix=matrix,
        defaults=defaults,
        criteria=criteria,
        overrides=overrides,
        expect_fail=expect,
        heatmaps=heatmaps,
        population=population,
        ecus=tuple(ecus.items()),
        document=dict(doc),
    )


def reseeded(campaign: Campaign, seed: int) -> Campaign:
    """The campaign over another draw of its population: the same size, ``seed``.

    Raises
    ------
    ConfigError
        The campaign has no generated population, or the seed is negative.
    """
    if campaign.population is None:
        raise ConfigError(
            f"--seed {seed}: {campaign.label} has no generated population "
            "(matrix.scenario: {population: {seed: …, wells: …}})"
        )
    population = PopulationSpec(seed, campaign.population.wells)
    matrix = tuple(
        Axis(a.key, population.names) if a.key == "scenario" else a for a in campaign.matrix
    )
    return dataclasses.replace(campaign, population=population, matrix=matrix)


def _list(r: DocumentReader, key: str, label: str) -> list[tuple[str, Any]]:
    value = r.raw(key, [])
    if value is None:
        return []
    if not isinstance(value, list):
        raise r.error(f"expected a list, got {type(value).__name__}", r.path(key))
    r.check_length(value, r.path(key))
    return [(f"{r.path(key)}[{i}]", v) for i, v in enumerate(value)]


def _is_axis_key(key: str) -> bool:
    if key in CASE_KEYS or key in SETTING_KEYS:
        return True
    head = re.split(r"[.\[]", key, maxsplit=1)[0]
    return bool(_SCENARIO_PATH.match(key)) and head in SCENARIO_KEYS


def _matrix(r: DocumentReader, label: str) -> tuple[tuple[Axis, ...], PopulationSpec | None]:
    if not r.data:
        raise r.error("expected at least the key scenario")
    axes = []
    cases = 1
    population = None
    for key, values in r.data.items():
        where = shown_key(r.path(str(key)))
        if key == "scenario" and isinstance(values, dict):
            population = _population(r.child("scenario"))
            axes.append(Axis(key, population.names))
            cases *= population.wells
            continue
        if not isinstance(key, str) or not _is_axis_key(key):
            valid = choices((*CASE_KEYS, *SETTING_KEYS), str(key), limit=90)
            raise ConfigError(
                f"{label}: {where}: unknown key; valid: {valid} or a scenario path "
                f"(string.sections[1].length_m, controller.kp_nms)"
            )
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{label}: {where}: expected a non-empty list of values")
        r.check_length(values, r.path(key))
        cases *= len(values)
        if cases > bounds.MAX_CASES:
            raise ConfigError(
                f"{label}: {where}: the matrix has {cases} cases so far; at most {bounds.MAX_CASES}"
            )
        checked = tuple(_setting(key, v, label, f"{where}[{i}]") for i, v in enumerate(values))
        if len({json.dumps(canonical(v), sort_keys=True) for v in checked}) != len(checked):
            raise ConfigError(f"{label}: {where}: a value is listed twice")
        axes.append(Axis(key, checked))
        r.used.add(key)
    if "scenario" not in r.data:
        raise r.error("missing required key", r.path("scenario"))
    return tuple(axes), population


def _population(outer: DocumentReader) -> PopulationSpec:
    """``{population: {seed: S, wells: N}}``: the wells of a generated population (their
    bounds: :data:`bench.bounds.CAMPAIGN`)."""
    r = outer.child("population")
    outer.finish()
    seed = r.integer("seed")
    wells = r.integer("wells")
    r.finish()
    return PopulationSpec(seed, wells)


def _setting(key: str, value: Any, label: str, where: str) -> Any:
    """Check one value of a case key (matrix, ``set``, ``match``)."""
    if key in CASE_KEYS:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{label}: {where}: expected a name, got {shown(value)}")
        return value
    if key in LINK_KEYS:
        reader = DocumentReader({}, label, table=CAMPAIGN)
        return reader.check_number(value, where, bound_key=key)
    if key == "disturbance_rejection":
        return _dr_mode(value, label, where)
    return value  # a dotted scenario path: the scenario's own validation checks it


def _dr_mode(value: Any, label: str, where: str) -> str:
    # YAML 1.1 reads on/off/true/false as booleans
    if value is True:
        return "on"
    if value is False:
        return "off"
    if value not in DR_MODES:
        raise ConfigError(
            f"{label}: {where}: expected one of {', '.join(DR_MODES)}, got {shown(value)}"
        )
    return str(value)


def _defaults(r: DocumentReader, label: str) -> RunDefaults:
    clock = r.text("clock", "lockstep")
    if clock not in CLOCKS:
        raise r.error(f"expected one of {', '.join(CLOCKS)}, got {shown(clock)}", r.path("clock"))
    bus = r.text("bus", IN_PROCESS_BUS)
    try:
        check_bus(bus, clock)
    except ConfigError as err:
        raise r.error(str(err), r.path("bus")) from err
    period = r.optional_number("control_period_ms")
    duration = r.optional_number("duration_s")
    timeout = r.number("timeout_s", 600.0)
    profile = r.number("profile_hz", 10.0)
    dr = _dr_mode(r.raw("disturbance_rejection", "off"), label, r.path("disturbance_rejection"))
    settings = _settings(r.raw("set", {}), label, r.path("set"))
    r.finish()
    return RunDefaults(clock, bus, period, duration, timeout, profile, dr, settings)


def _settings(value: Any, label: str, where: str) -> tuple[tuple[str, Any], ...]:
    if value is None:
        return ()
    if not isinstance(value, dict):
        raise ConfigError(f"{label}: {where}: expected a mapping of key: value")
    out = []
    for key, v in value.items():
        here = shown_key(f"{where}.{key}")
        if not isinstance(key, str) or key in CASE_KEYS or not _is_axis_key(key):
            raise ConfigError(
                f"{label}: {here}: unknown key; valid: {', '.join(SETTING_KEYS)} or a "
                "scenario path (string.sections[1].length_m)"
            )
        out.append((key, _setting(key, v, label, here)))
    return tuple(out)


def _criteria(value: Any, label: str, where: str) -> dict[str, Criterion | None]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{label}: {where}: expected a mapping of metric: {{max: …, min: …}}")
    out: dict[str, Criterion | None] = {}
    for metric, limits in value.items():
        here = shown_key(f"{where}.{metric}")
        if metric not in METRICS:
            raise ConfigError(f"{label}: {here}: unknown metric; valid: {choices(METRICS, metric)}")
        if limits is None:
            out[metric] = None
            continue
        r = DocumentReader(limits, label, f"{where}.{metric}", CAMPAIGN)
        hi = r.optional_number("max")
        lo = r.optional_number("min")
        r.finish()
        if hi is None and lo is None:
            raise r.error("give max, min or both")
        if hi is not None and lo is not None and lo > hi:
            raise r.error(f"min={lo:g} exceeds max={hi:g}")
        low, high = METRIC_RANGES[metric]
        if hi is not None and hi < low:
            raise r.error(f"max={hi:g} can never be met: {metric} is >= {low:g}", r.path("max"))
        if lo is not None and lo > high:
            raise r.error(f"min={lo:g} can never be met: {metric} is <= {high:g}", r.path("min"))
        out[metric] = Criterion(metric, hi, lo)
    return out


def _match(value: Any, label: str, where: str, axes: Mapping[str, Axis]) -> Match:
    if not isinstance(value, dict) or not value:
        raise ConfigError(f"{label}: {where}: expected a partial case, e.g. {{scenario: paper-c}}")
    terms = []
    for key, raw in value.items():
        here = shown_key(f"{where}.{key}")
        axis = axes.get(key)
        if axis is None:
            raise ConfigError(
                f"{label}: {here}: not a matrix key; valid: {choices(axes, key) or 'none'}"
            )
        values = raw if isinstance(raw, list) else [raw]
        checked = []
        for i, given in enumerate(values):
            v = _setting(key, given, label, f"{here}[{i}]" if isinstance(raw, list) else here)
            if not any(_same(v, a) for a in axis.values):
                listed = choices((str(a) for a in axis.values), limit=100)
                raise ConfigError(f"{label}: {here}: {shown(v)} is not in matrix.{key} ({listed})")
            checked.append(v)
        terms.append((key, tuple(checked)))
    return Match(tuple(terms))


def _override(item: Any, label: str, where: str, axes: Mapping[str, Axis]) -> Override:
    r = DocumentReader(item, label, where, CAMPAIGN)
    match = _match(r.raw("match"), label, r.path("match"), axes)
    criteria = _criteria(r.raw("criteria", {}), label, r.path("criteria"))
    settings = _settings(r.raw("set", {}), label, r.path("set"))
    r.finish()
    if not criteria and not settings:
        raise r.error("give criteria, set or both")
    return Override(match, tuple(criteria.items()), settings)


def _expect(item: Any, label: str, where: str, axes: Mapping[str, Axis]) -> ExpectFail:
    if not isinstance(item, dict):
        raise ConfigError(f"{label}: {where}: expected a partial case, e.g. {{controller: x}}")
    reason = item.get("reason", "")
    if not isinstance(reason, str):
        raise ConfigError(f"{label}: {where}.reason: expected a string, got {shown(reason)}")
    terms = {k: v for k, v in item.items() if k != "reason"}
    return ExpectFail(_match(terms, label, where, axes), reason.strip())


def _heatmap(item: Any, label: str, where: str, axes: Mapping[str, Axis]) -> Heatmap:
    r = DocumentReader(item, label, where, CAMPAIGN)
    keys = {}
    for name in ("x", "y", "panel"):
        value = r.text(name, None) if r.has(name) or name != "panel" else None
        r.used.add(name)
        if value is not None and value not in axes:
            raise r.error(
                f"{shown(value)} is not a matrix key ({choices(axes, value)})", r.path(name)
            )
        keys[name] = value
    metric = r.text("metric")
    if metric not in METRICS:
        raise r.error(f"unknown metric; valid: {choices(METRICS, metric)}", r.path("metric"))
    r.finish()
    if keys["x"] is None or keys["y"] is None:
        raise r.error("give x and y (matrix keys)")
    return Heatmap(keys["x"], keys["y"], metric, keys["panel"])


def _same(a: Any, b: Any) -> bool:
    """Case values compare as numbers when both are numbers (20 is 20.0)."""
    if (
        isinstance(a, int | float)
        and isinstance(b, int | float)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        return float(a) == float(b)
    return a == b


def canonical(value: Any) -> Any:
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    return value


def format_number(value: float) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if float(value).is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:.4g}" if abs(value) >= 1e-3 else f"{value:.3g}"
