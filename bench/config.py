"""Scenario YAML: parsed once, validated, turned into frozen dataclasses.

Every problem raises :class:`~bench.errors.ConfigError` with one line that names the
file and the dotted key (``paper-b.yaml: string.sections[1].length_m: must be …``).
The keys are in docs/reference/scenario.md; unknown keys are errors, so a misspelt or
wrongly-unitted key (``length_ft``) never passes silently.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from bench import bounds
from bench.bounds import SCENARIO
from bench.document import (
    DocumentLimitError,
    DocumentReader,
    check_tree,
    load_document,
    parse_yaml,
    shown_key,
    yaml_problem,
)
from bench.errors import ConfigError, UnknownNameError
from bench.schema import choices, parse_params, shown
from bench.units import RPM_PER_RAD_S, rad_s_to_rpm, rpm_to_rad_s  # noqa: F401 - re-exported
from bench.well import read_friction, read_sections
from controllers.reference import ReferenceSchedule, ReferenceStep
from drivers.impairments import LinkImpairments, PathImpairment
from plant_emulator.model import make_grid
from plant_emulator.params import DriveParams, StringParams


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (SI units inside; the YAML speaks rpm for the reference)."""

    name: str
    source: str
    description: str
    string: StringParams
    grid_cells: int
    reference: ReferenceSchedule
    duration_s: float
    torque_limit_nm: float
    #: The top drive's torque path (``actuator.drive``); ``None``: the command is applied.
    drive: DriveParams | None
    control_period_s: float
    controller_name: str
    controller_params: Mapping[str, Any]
    link: LinkImpairments
    seed: int
    #: The resolved document (after ``--set``), as recorded in logs.
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)
    survey_path: Path | None = None
    tally_path: Path | None = None

    def with_external(self, label: str) -> Scenario:
        """The same scenario credited to an external controller (``external[:NAME]``, see
        :func:`external_controller`): no law of the bench, no parameters."""
        name = external_controller(label)
        if name is None:
            raise ConfigError(f"controller {label!r}: an external controller is external[:NAME]")
        doc = copy.deepcopy(dict(self.document))
        doc["controller"] = {"name": name}
        return dataclasses.replace(
            self, controller_name=name, controller_params=types.MappingProxyType({}), document=doc
        )

    def with_controller(self, name: str, params: Mapping[str, Any] | None = None) -> Scenario:
        """The same scenario driven by another controller (its parameters validated)."""
        doc = copy.deepcopy(dict(self.document))
        block = {"name": name, **(params or {})}
        doc["controller"] = block
        return build_scenario(doc, self.source)


#: ``--controller external[:NAME]``: a controller outside the bench (an ECU, a PLC, a drive)
#: that speaks the CAN contract; no law of the bench runs (docs/howto/external-ecu.md).
EXTERNAL_CONTROLLER = "external"
_EXTERNAL_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$")


def external_controller(name: str) -> str | None:
    """``name`` as an external controller's label (``external`` or ``external:NAME``), or
    ``None`` when it names a law.

    Raises
    ------
    ConfigError
        ``external:`` with a NAME that is empty or not letters, digits, ``_``, ``.``, ``-``.
    """
    head, sep, rest = name.partition(":")
    if head != EXTERNAL_CONTROLLER:
        return None
    if not sep:
        return EXTERNAL_CONTROLLER
    if not _EXTERNAL_NAME.match(rest):
        raise ConfigError(
            f"controller {shown(name, 60)}: external:NAME takes a NAME of up to 40 letters, "
            f"digits, '_', '.', '-'"
        )
    return f"{EXTERNAL_CONTROLLER}:{rest}"


def packaged_names(package: str) -> list[str]:
    """Names of the YAML files shipped as package data in ``package``, sorted."""
    folder = resources.files(package)
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def resolve_packaged(package: str, kind: str, name_or_path: str) -> tuple[str, Path]:
    """A YAML path, or the name of one shipped in ``package`` → (label, path).

    The label is the path as given (its tail when long), or ``<name>.yaml`` for a shipped
    one; ``kind`` (``scenario``, ``campaign``) names what is looked for in the errors.
    """
    candidate = Path(name_or_path)
    try:
        # A folder that shares a built-in's name (./wells of an earlier run) is not a file
        # asked for: only a YAML name, a path with a separator or an existing file is.
        is_path = (
            candidate.suffix in (".yaml", ".yml") or "/" in name_or_path or candidate.is_file()
        )
        is_file = is_path and candidate.is_file()
    except (OSError, ValueError) as err:  # a name too long, a NUL byte
        raise ConfigError(f"{short_label(name_or_path)}: not a {kind} file ({err})") from err
    if is_path:
        if not is_file:
            raise ConfigError(f"{short_label(name_or_path)}: no such {kind} file")
        return short_label(str(candidate)), candidate
    names = packaged_names(package)
    if name_or_path not in names:
        raise UnknownNameError(kind, shown_key(name_or_path, 60), names)
    return f"{name_or_path}.yaml", Path(str(resources.files(package) / f"{name_or_path}.yaml"))


def short_label(path: str, limit: int = 60) -> str:
    """A file as errors name it: the path as given, or its tail when it is long."""
    path = shown_key(path, 10**6)
    return path if len(path) <= limit else f"…{path[-(limit - 1) :]}"


def builtin_names() -> list[str]:
    """Names of the scenarios shipped as package data."""
    return packaged_names("bench.scenarios")


def resolve_scenario_path(name_or_path: str) -> tuple[str, Path]:
    """A built-in name or a path to a YAML file → (label, path); the label is the file name."""
    _, path = resolve_packaged("bench.scenarios", "scenario", name_or_path)
    return short_label(path.name), path


#: One ``--set``: ``"key.path=value"`` (the value parsed as YAML) or ``(key_path, value)``.
Override = str | tuple[str, Any]


def load_scenario(
    name_or_path: str,
    overrides: Sequence[Override] = (),
    *,
    cache: dict[str, tuple[str, Path, dict[str, Any]]] | None = None,
) -> Scenario:
    """Load, override and validate a scenario.

    ``cache`` keeps each file's parsed document by name (a campaign resolves many cases
    of one scenario: the YAML is read once, each case overrides a copy).
    """
    found = cache.get(name_or_path) if cache is not None else None
    if found is None:
        label, path = resolve_scenario_path(name_or_path)
        found = (label, path, load_document(path, label))
        if cache is not None:
            cache[name_or_path] = found
    label, path, doc = found[0], found[1], copy.deepcopy(found[2])
    for item in overrides:
        apply_override(doc, item, label)
    return build_scenario(doc, str(path), label=label)


def override_text(item: Override) -> str:
    """An override as ``--set`` spells it (``key.path=value``, the value as flow YAML)."""
    if isinstance(item, str):
        return item
    key, value = item
    if isinstance(value, Mapping):
        inner = ", ".join(f"{k}: {json.dumps(v, default=str)}" for k, v in value.items())
        return f"{key}={{{inner}}}"
    return f"{key}={json.dumps(value, default=str)}"


def parse_override(item: str) -> tuple[str, Any]:
    """``"key.path=value"`` → ``(key_path, value)``, the value parsed as YAML (a value
    that is not YAML is the string as given)."""
    try:
        size = len(item.encode("utf-8"))
    except UnicodeEncodeError as err:
        raise ConfigError(f"--set {shown(item)}: not UTF-8 text") from err
    if size > bounds.MAX_DOCUMENT_BYTES:
        raise ConfigError(f"--set {shown(item)}: longer than {bounds.MAX_DOCUMENT_BYTES} bytes")
    key, sep, raw = item.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set {shown(item)}: expected key.path=value")
    try:
        value = parse_yaml(raw) if raw.strip() else None
    except DocumentLimitError as err:
        raise ConfigError(f"--set {shown_key(key)}: {yaml_problem(err)[1]}") from err
    except yaml.YAMLError:
        value = raw
    return key, value


def apply_override(doc: dict[str, Any], item: Override, label: str = "--set") -> None:
    """Apply one override in place: ``"dotted.path=value"`` or ``(dotted_path, value)``.

    List elements are addressed by index: ``string.sections.1.length_m=130`` or
    ``string.sections[1].length_m=130``.  A value given as a pair is used as it is (a
    number stays the number the caller computed).
    """
    key, value = parse_override(item) if isinstance(item, str) else item
    parts = key.replace("[", ".").replace("]", "").split(".")
    if len(parts) > bounds.MAX_DEPTH:
        raise ConfigError(f"--set {shown_key(key)}: deeper than {bounds.MAX_DEPTH} levels")
    node: Any = doc
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        here = shown_key(".".join(parts[: depth + 1]))
        if isinstance(node, list):
            if not (part.isascii() and part.isdigit()) or int(part) >= len(node):
                raise ConfigError(
                    f"--set {shown_key(key)}: {here} is not an index of a list of {len(node)}"
                )
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                if node.get(part) is None:
                    node[part] = {}
                node = node[part]
        else:
            above = shown_key(".".join(parts[:depth]))
            raise ConfigError(f"--set {shown_key(key)}: {above} is not a mapping in {label}")


def link_overrides(
    *,
    latency_ms: float | None = None,
    jitter_ms: float | None = None,
    drop: float | None = None,
    torque_lsb_nm: float | None = None,
    path: str = "command",
) -> list[tuple[str, float]]:
    """Overrides of the scenario's ``link.<path>`` block for the flags and campaign keys
    that speak milliseconds (the one place they become the schema's seconds)."""
    out = []
    for key, value, scale in (
        ("latency_s", latency_ms, 1e-3),
        ("jitter_s", jitter_ms, 1e-3),
        ("drop_probability", drop, 1.0),
        ("torque_lsb_nm", torque_lsb_nm, 1.0),
    ):
        if value is not None:
            out.append((f"link.{path}.{key}", value * scale))
    return out


def _drive(actuator: DocumentReader, limit: float) -> DriveParams | None:
    """``actuator.drive``: the drive's dynamics, each key defaulting to
    :class:`DriveParams`' value; the block left out (or null): none."""
    if not actuator.has("drive") or actuator.raw("drive") is None:
        actuator.raw("drive", None)
        return None
    r = actuator.child("drive")
    defaults = DriveParams(limit)
    values = {
        name: r.number(name, getattr(defaults, name))
        for name in ("time_constant_s", "slew_nm_per_s", "power_limit_w")
    }
    r.finish()
    return DriveParams(limit, **values)


def _impairment(r: DocumentReader | None, label: str, key: str) -> PathImpairment:
    if r is None:
        return PathImpairment()
    values = {
        name: r.number(name, 0.0)
        for name in (
            "latency_s",
            "jitter_s",
            "drop_probability",
            "torque_lsb_nm",
            "speed_lsb_rad_s",
        )
    }
    r.finish()
    try:
        return PathImpairment(**values)
    except ConfigError as err:
        raise ConfigError(f"{label}: {key}: {err}") from err


def build_scenario(doc: Mapping[str, Any], source: str, label: str | None = None) -> Scenario:
    """Validate a scenario document (already overridden) into a :class:`Scenario`."""
    label = label or Path(source).name
    check_tree(doc, label)  # before anything recurses into it
    doc = copy.deepcopy(dict(doc))
    top = DocumentReader(doc, label)
    name = top.text("name")
    description = top.text("description", "")

    base_dir = Path(source).parent
    s = top.child("string")
    sections, tally_path = read_sections(s, base_dir)
    td_inertia = s.number("top_drive_inertia_kgm2")
    bha_inertia = s.number("bha_inertia_kgm2")
    damping = s.number("damping_per_s", 0.0)
    s.finish()

    friction = None
    survey_path = None
    if top.has("friction") and top.raw("friction") is not None:
        friction, survey_path = read_friction(top.child("friction"), sections, base_dir)
    else:
        top.raw("friction", None)

    string = StringParams(sections, td_inertia, bha_inertia, damping, friction)

    grid = top.child("grid", {})
    cells = grid.integer("cells", 500)
    grid.finish()

    steps = []
    for key, item in top.items("reference"):
        step = DocumentReader(item, label, key)
        steps.append(
            ReferenceStep(
                at_s=step.number("at_s"),
                to_rad_s=rpm_to_rad_s(step.number("to_rpm")),
                ramp_s=step.number("ramp_s"),
            )
        )
        step.finish()
        if len(steps) > 1 and steps[-1].at_s < steps[-2].at_s:
            raise top.error("steps must be in time order", f"{key}.at_s")
    reference = ReferenceSchedule(steps)

    duration = top.number("duration_s")
    period = top.number("control_period_s", 0.01)
    if period > duration:
        raise top.error(f"exceeds duration_s={duration}", "control_period_s")
    check_budget(string, cells, period, duration, label)
    seed = top.integer("seed", 0)

    actuator = top.child("actuator")
    limit = actuator.number("torque_limit_nm")
    drive = _drive(actuator, limit)
    actuator.finish()

    ctrl = top.child("controller")
    controller_name = ctrl.text("name")
    controller_params = {k: v for k, v in ctrl.data.items() if k != "name"}
    ctrl.used.update(controller_params)
    _validate_controller(controller_name, controller_params, label)

    link_doc = top.child("link", {})
    command = _impairment(
        link_doc.child("command") if link_doc.has("command") else None, label, "link.command"
    )
    measurement = _impairment(
        link_doc.child("measurement") if link_doc.has("measurement") else None,
        label,
        "link.measurement",
    )
    link_seed = link_doc.integer("seed", seed)
    link_doc.finish()
    top.finish()

    return Scenario(
        name=name,
        source=str(source),
        description=description,
        string=string,
        grid_cells=cells,
        reference=reference,
        duration_s=duration,
        torque_limit_nm=limit,
        drive=drive,
        control_period_s=period,
        controller_name=controller_name,
        controller_params=types.MappingProxyType(controller_params),
        link=LinkImpairments(command, measurement, link_seed),
        seed=seed,
        document=types.MappingProxyType(doc),
        survey_path=survey_path,
        tally_path=tally_path,
    )


def check_budget(
    string: StringParams, cells: int, period_s: float, duration_s: float, label: str
) -> None:
    """The bounds on what a run costs (:mod:`bench.bounds`): the string's length, the
    control steps, the grid's cells after its rounding, and the plant's cell updates.

    Raises
    ------
    ConfigError
        One line naming the file, the key to change and the bound.
    """
    where = DocumentReader({}, label)
    length = string.length_m
    if length > bounds.MAX_STRING_LENGTH_M:
        raise where.error(
            f"the string is {length:g} m long; at most {bounds.MAX_STRING_LENGTH_M:g} m",
            "string.sections",
        )
    steps = duration_s / period_s
    if steps > bounds.MAX_CONTROL_STEPS:
        raise where.error(
            f"{duration_s:g} s at control_period_s={period_s:g} is {steps:.3g} control steps; "
            f"at most {bounds.MAX_CONTROL_STEPS:g}",
            "duration_s",
        )
    grid = make_grid(string, period_s, cells)
    if grid.total_cells > bounds.MAX_GRID_CELLS:
        raise where.error(
            f"the grid has {grid.total_cells} cells at control_period_s={period_s:g} (at least "
            f"one per period of wave travel); at most {bounds.MAX_GRID_CELLS}: a longer "
            "period or a shorter string",
            "grid.cells",
        )
    work = grid.total_cells * duration_s / grid.dt_s
    if work > bounds.MAX_PLANT_WORK:
        raise where.error(
            f"{grid.total_cells} cells x {duration_s / grid.dt_s:.3g} plant steps is {work:.3g} "
            f"cell updates; at most {bounds.MAX_PLANT_WORK:.3g}: fewer cells or a shorter "
            "duration_s",
            "grid.cells",
        )


def check_duration(scenario: Scenario, duration_s: float, flag: str = "--duration") -> None:
    """A run length given outside the scenario (``--duration``), within the same bounds."""
    bound = SCENARIO["duration_s"]
    problem = bound.problem(duration_s) if math.isfinite(duration_s) else "must be finite"
    if problem is not None:
        raise ConfigError(f"{flag}: {problem}")
    check_budget(scenario.string, scenario.grid_cells, scenario.control_period_s, duration_s, flag)


def _validate_controller(name: str, params: Mapping[str, Any], label: str) -> None:
    import controllers

    try:
        cls = controllers.controller_class(name)
        parse_params(cls.Params, params, "controller")
    except UnknownNameError as err:
        raise ConfigError(
            f"{label}: controller.name: unknown {err.kind} {shown(name, 60)}; valid: "
            f"{choices(err.valid, name)}"
        ) from err
    except ConfigError as err:
        raise ConfigError(f"{label}: {err}") from err
