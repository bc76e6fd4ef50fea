"""Controllers × scenarios: the closed-loop runs behind ``drillbench compare``.

Each case is one :func:`bench.session.loop.run_loop` run (no bus) with its metrics.  On a
scenario with friction every controller runs twice, without and with the switching-mode
disturbance rejection (DR), so the table shows what the rejection buys.  Every law runs
with its defaults, whose scenario-dependent choices follow from the string and the
friction (each rule beside its law); the one law the scenario file itself configures
(its ``controller`` block: paper-c.yaml low-pass filters MID's feedback, as the paper
does in C) runs with that block, listed under the table.  Cases run in worker
processes; results come back in case order, so the table is the same whatever the
number of workers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

from bench.config import load_scenario
from bench.errors import ConfigError
from bench.result import RunResult
from bench.session.loop import LoopOptions, run_loop

#: Wall time between two progress calls while the cases run, s.
PROGRESS_TICK_S = 0.5

#: Controllers compared by default (open_loop plays a torque table; it is no controller).
EXCLUDED = ("open_loop",)

#: Metric columns of the table: (key, header, format).
COLUMNS = (
    ("overshoot_pct", "overshoot %", "{:.1f}"),
    ("settling_time_s", "settling s", "{:.1f}"),
    ("residual_osc_rpm", "residual rpm", "{:.2f}"),
    ("plateau_offset_rpm", "offset rpm", "{:.2f}"),
    ("stick_slip_events", "stick-slip", "{:d}"),
    ("peak_torque_nm", "peak kN·m", "{:.1f}"),
    ("rms_torque_nm", "RMS kN·m", "{:.1f}"),
    ("rmse_rpm", "RMSE rpm", "{:.2f}"),
    ("torque_rate_rms_nm_s", "dτ/dt RMS kN·m/s", "{:.0f}"),
    ("torque_limit_fraction", "at limit", "{:.1%}"),
    ("torque_hf_pp_nm", "τ p-p >1 Hz kN·m", "{:.2f}"),
    ("compute_us_median", "µs/step", "{:.0f}"),
)


@dataclass(frozen=True)
class Case:
    """One run: a scenario, a controller, DR on or off, the parameters the scenario's
    own controller block gives that controller, and the ``--set`` overrides every run of
    the comparison shares (``settings``, outside the controller block)."""

    scenario: str
    controller: str
    disturbance_rejection: bool
    params: tuple[tuple[str, Any], ...] = ()
    settings: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """``controller`` or ``controller + DR``."""
        return self.controller + (" + DR" if self.disturbance_rejection else "")

    @property
    def overrides(self) -> list[str]:
        """``--set`` style overrides for :func:`bench.config.load_scenario`."""
        block = {"name": self.controller, **dict(self.params)}
        if self.disturbance_rejection:
            block["disturbance_rejection"] = True
        elif "disturbance_rejection" in block:
            block["disturbance_rejection"] = False
        inner = ", ".join(f"{k}: {_yaml(v)}" for k, v in block.items())
        return [*self.settings, f"controller={{{inner}}}"]


def _yaml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def default_controllers() -> list[str]:
    """Every registered controller except :data:`EXCLUDED`."""
    import controllers

    return [n for n in controllers.names() if n not in EXCLUDED]


def make_cases(
    scenarios: Sequence[str],
    controller_names: Sequence[str],
    disturbance_rejection: str = "auto",
    settings: Sequence[str] = (),
) -> list[Case]:
    """The cases of a comparison.

    Parameters
    ----------
    scenarios, controller_names : sequence of str
        What to run.
    disturbance_rejection : str
        ``"auto"``: off on frictionless scenarios, off and on where there is friction;
        ``"off"``, ``"on"``, ``"both"``: as said, everywhere.
    settings : sequence of str
        ``KEY=VALUE`` overrides for every scenario (``--set``), e.g. ``actuator.drive={}``;
        not the controller block, which the comparison sets per case.

    Raises
    ------
    ConfigError
        A setting of the controller block, or one a scenario refuses.
    """
    for item in settings:
        key = item.partition("=")[0].strip()
        if key == "controller" or key.startswith("controller."):
            raise ConfigError(
                f"--set {item}: compare sets each run's controller block itself; use "
                f"--controllers and --disturbance-rejection (or a scenario file's block)"
            )
    cases = []
    for name in scenarios:
        scenario = load_scenario(name, list(settings))
        if disturbance_rejection == "auto":
            dr_settings = (False, True) if scenario.string.friction is not None else (False,)
        else:
            dr_settings = {"off": (False,), "on": (True,), "both": (False, True)}[
                disturbance_rejection
            ]
        for ctrl in controller_names:
            # the scenario's own block for its law (its switching-mode setting is the case's)
            given = scenario.controller_params if ctrl == scenario.controller_name else {}
            own = {k: v for k, v in given.items() if k != "disturbance_rejection"}
            for dr in dr_settings:
                cases.append(Case(name, ctrl, dr, tuple(sorted(own.items())), tuple(settings)))
    return cases


def run_case(case: Case, duration_s: float | None = None) -> tuple[dict[str, Any], RunResult]:
    """Simulate one case; its metrics and signals."""
    scenario = load_scenario(case.scenario, case.overrides)
    outcome = run_loop(scenario, LoopOptions(duration_s=duration_s))
    result, metrics = outcome.result, outcome.metrics
    result.controller = case.label
    metrics["controller"] = case.label
    metrics["params"] = dict(case.params)
    return metrics, result


def _run(args: tuple[Case, float | None]) -> tuple[dict[str, Any], RunResult]:
    return run_case(*args)


def run_cases(
    cases: Sequence[Case],
    duration_s: float | None = None,
    jobs: int | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> list[tuple[Case, dict[str, Any], RunResult]]:
    """Run every case (``jobs`` worker processes; 1: in this process).

    ``on_progress(done, total)`` is called as cases finish and, while they run, about
    every :data:`PROGRESS_TICK_S`.
    """
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(cases)))
    work = [(c, duration_s) for c in cases]
    total = len(work)
    tick = on_progress or (lambda done, total: None)
    outputs: list[Any] = [None] * total
    if jobs == 1:
        for i, w in enumerate(work):
            tick(i, total)
            outputs[i] = _run(w)
    else:
        with ProcessPoolExecutor(jobs) as pool:
            futures = {pool.submit(_run, w): i for i, w in enumerate(work)}
            pending = set(futures)
            while pending:
                tick(total - len(pending), total)
                done, pending = wait(pending, timeout=PROGRESS_TICK_S, return_when=FIRST_COMPLETED)
                for future in done:
                    outputs[futures[future]] = future.result()
    tick(total, total)
    return [(c, m, r) for c, (m, r) in zip(cases, outputs, strict=True)]


def metric_cell(key: str, fmt: str, value: Any) -> str:
    """A metric as the tables show it: ``never`` for a settling time that never came, ``–``
    for another missing value, torques in kN·m, ``fmt`` applied."""
    if value is None:
        return "never" if key == "settling_time_s" else "–"
    if key.endswith(("_nm", "_nm_s")):
        value = value / 1000.0
    if isinstance(value, float) and not math.isfinite(value):
        return "–"
    return fmt.format(value)


def markdown_table(rows: Sequence[tuple[Case, Mapping[str, Any]]]) -> str:
    """One line per case, the columns of :data:`COLUMNS` (worst window of each run)."""
    header = ["scenario", "controller", *[h for _, h, _ in COLUMNS]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for case, metrics in rows:
        cells = [case.scenario, case.label]
        cells += [metric_cell(k, f, metrics.get(k)) for k, _, f in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    notes = sorted({(c.scenario, c.controller, c.params) for c, _ in rows if c.params})
    if notes:
        lines.append("")
        for scenario, controller, params in notes:
            given = ", ".join(f"{k}={v}" for k, v in params)
            lines.append(f"* {scenario}, {controller}: {given} (the scenario file's block)")
    settings = sorted({item for c, _ in rows for item in c.settings})
    if settings:
        lines += ["", "* every run: " + ", ".join(f"`--set {item}`" for item in settings)]
    return "\n".join(lines)
