"""``drillbench compare``: every controller on every scenario, one markdown table and one
figure per scenario (speeds and motor torque against time, like the paper's Figures 6-8)."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from bench.cli.args import check_controller
from bench.cli.console import ProgressBar
from bench.errors import ConfigError
from bench.output import write_json

#: What ``compare`` runs by default: the three scenarios of the paper the laws come from.
PAPER_SCENARIOS = ("paper-a", "paper-b", "paper-c")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``drillbench compare``."""
    parser.add_argument(
        "--scenarios",
        nargs="+",
        metavar="NAME",
        help="built-in names or YAML paths, or 'all' for every built-in (default: the "
        "paper's scenarios, " + ", ".join(PAPER_SCENARIOS) + "; the other built-ins are the "
        "plant's reference wells)",
    )
    parser.add_argument(
        "--controllers",
        nargs="+",
        metavar="NAME",
        help="controllers to compare (default: every registered one but open_loop)",
    )
    parser.add_argument(
        "--disturbance-rejection",
        choices=("auto", "off", "on", "both"),
        default="auto",
        help="auto: off and on where the scenario has friction, off elsewhere",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a key of every scenario (repeatable), e.g. 'actuator.drive={}' (the "
        "drive's dynamics on); not the controller block, which compare sets per run",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="simulated seconds")
    parser.add_argument("--jobs", type=int, metavar="N", help="worker processes (default: CPUs)")
    parser.add_argument("--quiet", action="store_true", help="no progress")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("logs/compare"),
        metavar="DIR",
        help="where metrics.md, metrics.json and <scenario>.png go (default logs/compare)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the comparison, write the table and figures, print the table."""
    from bench.campaign.compare import default_controllers, make_cases, markdown_table, run_cases
    from bench.config import builtin_names

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be > 0, got {args.duration}")
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    names = args.controllers or default_controllers()
    for name in names:
        check_controller(name, "--controllers")  # unknown names fail before any run
    scenarios = args.scenarios or list(PAPER_SCENARIOS)
    if scenarios == ["all"]:
        scenarios = builtin_names()
    cases = make_cases(scenarios, names, args.disturbance_rejection, args.overrides)
    start = time.monotonic()
    bar = ProgressBar("compare", enabled=False if args.quiet else None)

    def progress(done: int, total: int) -> None:
        bar.update(done / total, f"{done}/{total} runs, {time.monotonic() - start:.0f} s")

    try:
        outputs = run_cases(cases, args.duration, args.jobs, on_progress=progress)
    finally:
        bar.close()
    table = markdown_table([(c, m) for c, m, _ in outputs])
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.md").write_text(table + "\n")
    except OSError as err:
        raise ConfigError(f"{out}: cannot write: {err.strerror}") from err
    write_json(out / "metrics.json", {"runs": [m for _, m, _ in outputs]})
    from bench.review.plots import plot_runs

    figures = []
    for scenario in scenarios:
        runs = [r for c, _, r in outputs if c.scenario == scenario]
        with_dr = [r for c, _, r in outputs if c.scenario == scenario and c.disturbance_rejection]
        # as in the paper: with friction, the runs with the disturbance rejection
        shown = with_dr or runs
        stem = Path(scenario).stem
        figures.append(plot_runs(shown, out / f"{stem}.png", f"{stem}: speeds and torques"))
    print(table)
    print(
        f"\n{len(cases)} runs in {time.monotonic() - start:.1f} s; wrote {out / 'metrics.md'}, "
        f"{out / 'metrics.json'}, " + ", ".join(str(f) for f in figures)
    )
    return 0
