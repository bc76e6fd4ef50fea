"""A campaign's matrix expanded into cases.

Each case gets a name, a hash of its resolved configuration (what ``--resume`` matches) and
the overrides that resolve its scenario; ``--filter`` selects among them.
"""

from __future__ import annotations

import fnmatch
import hashlib
import itertools
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench import __version__
from bench.campaign.case import CaseSpec
from bench.campaign.spec import (
    CASE_FORMAT,
    CASE_KEYS,
    LINK_KEYS,
    Campaign,
    Criterion,
    RunDefaults,
    canonical,
    format_number,
)
from bench.config import Override as ScenarioOverride
from bench.config import (
    load_scenario,
)
from bench.errors import ConfigError

_NAME_SAFE = re.compile(r"[^A-Za-z0-9._=-]+")


@dataclass(frozen=True)
class Case:
    """One resolved case of a campaign.

    Attributes
    ----------
    index : int
        Position in the expansion (file order of the matrix).
    params : tuple of (key, value)
        Its matrix point, in axis order.
    name : str
        ``scenario/controller [+ DR] key=value …``.
    scenario, controller : str
        As given in the matrix (a scenario name or path) and the controller's name.
    disturbance_rejection : bool
        Whether the rejection is on.
    overrides : tuple of str
        The ``--set`` overrides that resolve its scenario, in order.
    criteria : tuple of Criterion
        After the campaign's overrides.
    expected_failure : str, optional
        The reason, if the case is expected to fail ("" when none was given).
    spec : CaseSpec
        What runs (resolved scenario document, bus, clock, timeout, hash).
    """

    index: int
    params: tuple[tuple[str, Any], ...]
    name: str
    scenario: str
    controller: str
    disturbance_rejection: bool
    overrides: tuple[ScenarioOverride, ...]
    criteria: tuple[Criterion, ...]
    expected_failure: str | None
    spec: CaseSpec

    @property
    def case_id(self) -> str:
        """Folder name of the case (``<slug>-<hash>``)."""
        return self.spec.case_id

    @property
    def config_hash(self) -> str:
        """Hash of the resolved configuration."""
        return self.spec.config_hash

    def param(self, key: str, default: Any = None) -> Any:
        """The value of a matrix axis."""
        return dict(self.params).get(key, default)


#: Where a campaign's generated wells are written (one folder per seed and size).
POPULATION_ROOT = Path("logs/populations")


# --------------------------------------------------------------------------- expansion
def _scenario_ref(name: str, base: Path, wells: Path | None = None) -> str:
    """A scenario as the matrix names it: a built-in, a path relative to the campaign, or
    a generated well of the campaign's population (in ``wells``)."""
    if wells is not None:
        return str(wells / f"{name}.yaml")
    candidate = Path(name)
    if candidate.suffix in (".yaml", ".yml") and not candidate.is_absolute():
        beside = base / candidate
        if beside.is_file():
            return str(beside)
    return name


def case_hash(spec_fields: Mapping[str, Any]) -> str:
    """Hash of a resolved case configuration (what a result depends on), 12 hex digits."""
    text = json.dumps(canonical(spec_fields), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _shown(value: Any) -> str:
    """A matrix value as case names and folders show it (``20``, ``0.5``, ``[1, 2]``)."""
    return format_number(value) if isinstance(value, float) else str(canonical(value))


def _slug(params: Sequence[tuple[str, Any]]) -> str:
    parts = []
    for key, value in params:
        if key == "scenario":
            parts.append(Path(str(value)).stem)
        elif key == "controller":
            parts.append(str(value))
        else:
            parts.append(f"{key.split('.')[-1]}={_shown(value)}")
    return _NAME_SAFE.sub("-", "_".join(parts))[:80].strip("-_")


def _case_name(params: Sequence[tuple[str, Any]], controller: str, dr: bool) -> str:
    d = dict(params)
    head = f"{Path(str(d['scenario'])).stem}/{controller}" + (" + DR" if dr else "")
    rest = [
        f"{k}={_shown(v)}" for k, v in params if k not in CASE_KEYS and k != "disturbance_rejection"
    ]
    return " ".join([head, *rest])


def expand(campaign: Campaign, population_root: Path | None = None) -> list[Case]:
    """Every case of the campaign (the product of the matrix), resolved and validated.

    A campaign over a generated population writes its wells first, under
    ``population_root`` (default :data:`POPULATION_ROOT`; reused when already there).

    Raises
    ------
    ConfigError
        A case's scenario does not load or validate (names the campaign file and the case).
    """
    base = Path(campaign.source).parent
    wells = None
    if campaign.population is not None:
        from bench.campaign.population import write_population

        root = POPULATION_ROOT if population_root is None else population_root
        wells = write_population(campaign.population, root)
    defaults = campaign.defaults
    scenarios: dict[str, Any] = {}
    documents: dict[str, Any] = {}  # each scenario file parsed once
    cases: list[Case] = []
    seen: dict[str, str] = {}
    axes = campaign.matrix
    for index, combo in enumerate(itertools.product(*(a.values for a in axes))):
        params = tuple((a.key, v) for a, v in zip(axes, combo, strict=True))
        point = dict(params)
        # settings: defaults, then the matrix point, then the overrides that match it
        settings: dict[str, Any] = {"disturbance_rejection": defaults.disturbance_rejection}
        settings.update(defaults.settings)
        settings.update({k: v for k, v in params if k not in CASE_KEYS})
        criteria: dict[str, Criterion | None] = {c.metric: c for c in campaign.criteria}
        for override in campaign.overrides:
            if override.match.matches(point):
                criteria.update(override.criteria)
                settings.update(override.settings)
        scenario_ref = _scenario_ref(str(point["scenario"]), base, wells)
        slug = _slug(params)
        where = f"{campaign.label}: case {index} ({slug})"
        try:
            if scenario_ref not in scenarios:
                scenarios[scenario_ref] = load_scenario(scenario_ref, cache=documents)
            plain = scenarios[scenario_ref]
            controller = str(point.get("controller", plain.controller_name))
            ecu = campaign.ecu(controller)
            dr_mode = settings.pop("disturbance_rejection")
            dr = dr_mode == "on" or (dr_mode == "auto" and plain.string.friction is not None)
            dr = dr and ecu is None  # an ECU runs its own law: no bench setting of a law's
            overrides = _overrides(plain, None if ecu else controller, dr, defaults, settings)
            scenario = load_scenario(scenario_ref, overrides, cache=documents)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from err
        resolved = {
            "format": CASE_FORMAT,
            "drillbench": __version__,
            "scenario": dict(scenario.document),
            "bus": defaults.bus,
            "clock": defaults.clock,
            "profile_hz": defaults.profile_hz,
        }
        if ecu is not None:  # resume reruns a case whose ECU is started otherwise
            resolved["ecu"] = {"controller": controller, "argv": list(ecu.argv),
                               "cwd": ecu.cwd, "exit_timeout_s": ecu.exit_timeout_s}  # fmt: skip
        digest = case_hash(resolved)
        case_id = f"{slug}-{digest[:8]}"
        name = _case_name(params, controller, dr)
        if digest in seen:
            raise ConfigError(
                f"{where}: resolves to the same configuration as {seen[digest]} "
                f"(an axis value has no effect?)"
            )
        seen[digest] = name
        expected = next((e for e in campaign.expect_fail if e.match.matches(point)), None)
        spec = CaseSpec(
            case_id=case_id,
            name=name,
            config_hash=digest,
            scenario_document=dict(scenario.document),
            scenario_source=scenario.source,
            bus=defaults.bus,
            clock=defaults.clock,
            timeout_s=defaults.timeout_s,
            profile_hz=defaults.profile_hz,
            external=controller if ecu is not None else None,
            ecu=ecu,
        )
        cases.append(
            Case(
                index=index,
                params=params,
                name=name,
                scenario=str(point["scenario"]),
                controller=controller,
                disturbance_rejection=dr,
                overrides=tuple(overrides),
                criteria=tuple(c for c in criteria.values() if c is not None),
                expected_failure=expected.reason if expected is not None else None,
                spec=spec,
            )
        )
    return cases


def _overrides(
    plain: Any,
    controller: str | None,
    dr: bool,
    defaults: RunDefaults,
    settings: Mapping[str, Any],
) -> list[ScenarioOverride]:
    """The overrides that resolve one case's scenario (order matters: later wins);
    ``controller`` ``None``: an ECU's case (the scenario's controller block stays: no law
    of the bench runs, the run is credited to the ECU)."""
    from bench.config import link_overrides

    out: list[ScenarioOverride] = []
    if controller is not None:
        block: dict[str, Any] = {"name": controller}
        if controller == plain.controller_name:
            block.update(plain.controller_params)  # the scenario's own parameters for its law
        if dr:
            block["disturbance_rejection"] = True
        elif block.get("disturbance_rejection"):
            block["disturbance_rejection"] = False  # the case's setting, not the file's
        out.append(("controller", canonical(block)))
    if defaults.control_period_ms is not None:
        out.append(("control_period_s", defaults.control_period_ms / 1000.0))
    if defaults.duration_s is not None:
        out.append(("duration_s", defaults.duration_s))
    out += link_overrides(
        latency_ms=settings.get("latency_ms"),
        jitter_ms=settings.get("jitter_ms"),
        torque_lsb_nm=settings.get("torque_lsb_nm"),
    )
    out += [(k, canonical(v)) for k, v in settings.items() if k not in LINK_KEYS]
    return out


# --------------------------------------------------------------------------- filtering
def parse_filter(expr: str) -> list[tuple[str, bool, tuple[str, ...]]]:
    """``--filter`` terms: ``KEY=GLOB[,GLOB…]``, ``KEY!=GLOB…``, or a bare glob on the name.

    Terms are separated by spaces and must all hold.
    """
    terms = []
    for word in expr.split():
        key, op, rest = None, "", word
        for sep in ("!=", "="):
            if sep in word:
                key, _, rest = word.partition(sep)
                op = sep
                break
        if op and not key:
            raise ConfigError(f"--filter {expr!r}: {word!r} has no key before {op}")
        globs = tuple(g for g in rest.split(",") if g)
        if not globs:
            raise ConfigError(f"--filter {expr!r}: {word!r} has no value")
        terms.append((key or "", op == "!=", globs))
    if not terms:
        raise ConfigError("--filter: empty expression")
    return terms


def select(cases: Sequence[Case], expr: str | None, axes: Iterable[str]) -> list[Case]:
    """The cases ``--filter EXPR`` keeps (all without one).

    Raises
    ------
    ConfigError
        A term names a key that is not a matrix key, or nothing matches.
    """
    if not expr:
        return list(cases)
    terms = parse_filter(expr)
    valid = set(axes) | {"name", "id", "verdict_expected"}
    for key, _, _ in terms:
        if key and key not in valid:
            raise ConfigError(
                f"--filter: {key!r} is not a matrix key; valid: {', '.join(sorted(valid))}"
            )
    kept = [c for c in cases if all(_term(c, *t) for t in terms)]
    if not kept:
        raise ConfigError(f"--filter {expr!r}: no case matches (of {len(cases)})")
    return kept


def _term(case: Case, key: str, negate: bool, globs: tuple[str, ...]) -> bool:
    if not key or key == "name":
        text = case.name
    elif key == "id":
        text = case.case_id
    elif key == "verdict_expected":
        text = "fail" if case.expected_failure is not None else "pass"
    else:
        value = case.param(key)
        text = format_number(value) if isinstance(value, float) else str(value)
    hit = any(
        fnmatch.fnmatchcase(text, g if key else f"*{g}*")
        or (_number(text) is not None and _number(text) == _number(g))
        for g in globs
    )
    return hit != negate


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None
