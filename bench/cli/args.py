"""Arguments shared by the subcommands, and what they turn into (a scenario, link overrides)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from bench.config import Override, Scenario, check_duration, link_overrides, load_scenario
from bench.errors import ConfigError


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of the commands that run a scenario."""
    parser.add_argument("scenario", help="built-in name (paper-a, paper-b, paper-c) or a YAML path")
    parser.add_argument(
        "--controller",
        metavar="NAME",
        help="controller: a built-in or installed name, or a plugin as package.module:Class "
        "(default: the scenario's); the scenario's block is kept for its own law, its "
        "switching-mode keys for another",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="simulated seconds")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a scenario key by dotted path (repeatable), e.g. controller.kp_nms=5000",
    )
    parser.add_argument("--csv", type=Path, metavar="PATH", help="write one row per control step")
    parser.add_argument("--metrics", type=Path, metavar="PATH", help="write the metrics JSON")


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """The link impairment flags (the command path) and the control period."""
    parser.add_argument(
        "--control-period-ms", type=float, metavar="MS", help="control period (default: scenario's)"
    )
    link = parser.add_argument_group(
        "link impairments (command path, controller → plant; the measurement path: "
        "--set link.measurement.latency_s=…)"
    )
    link.add_argument("--latency-ms", type=float, metavar="MS", help="fixed latency")
    link.add_argument("--jitter-ms", type=float, metavar="MS", help="uniform jitter [0, MS]")
    link.add_argument("--drop", type=float, metavar="P", help="drop probability [0, 1)")
    link.add_argument("--torque-lsb-nm", type=float, metavar="Q", help="torque quantisation step")


def positive(value: float | None, flag: str) -> None:
    """Refuse a flag's value unless it is absent or a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{flag} must be > 0, got {value}")


def check_controller(name: str, flag: str) -> None:
    """Refuse a controller name given on the command line, blaming the flag (not the file)."""
    import controllers
    from bench.config import external_controller

    if external_controller(name) is not None:
        raise ConfigError(
            f"{flag} {name}: an external controller runs only in drillbench run --node plant "
            f"(the bench's plant, the controller on the bus)"
        )
    try:
        controllers.controller_class(name)
    except ConfigError as err:
        raise ConfigError(f"{flag} {name}: {err}") from err


def controller_block(scenario: str, name: str) -> dict:
    """The controller block ``--controller NAME`` gives ``scenario``.

    The scenario's own law keeps its whole block (``--controller stiff_pi`` on a file
    that tunes stiff_pi runs those gains).  Another law keeps the keys every law shares
    (the switching mode's: :class:`controllers.base.ControllerParams`); the old law's own
    parameters do not apply to it, and the command says which it dropped.
    """
    from controllers.base import ControllerParams

    plain = load_scenario(scenario)
    given = dict(plain.controller_params)
    if name == plain.controller_name:
        return {"name": name, **given}
    shared = {f.name for f in dataclasses.fields(ControllerParams)}
    dropped = sorted(k for k in given if k not in shared)
    if dropped:
        print(
            f"drillbench: --controller {name}: {plain.controller_name}'s "
            f"{', '.join(f'{k}={given[k]!r}' for k in dropped)} from {scenario} left out "
            f"(--set controller.KEY=VALUE to give {name} a parameter)",
            file=sys.stderr,
        )
    return {"name": name, **{k: v for k, v in given.items() if k in shared}}


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario with ``--controller``, ``--set`` and the link flags (where the command
    has them) applied, in that order: a flag wins over a ``--set`` of the same key."""
    positive(args.duration, "--duration")
    overrides: list[Override] = []
    if args.controller:
        check_controller(args.controller, "--controller")
        overrides.append(("controller", controller_block(args.scenario, args.controller)))
    overrides += args.overrides
    if hasattr(args, "latency_ms"):
        overrides += link_overrides(
            latency_ms=args.latency_ms,
            jitter_ms=args.jitter_ms,
            drop=args.drop,
            torque_lsb_nm=args.torque_lsb_nm,
        )
        positive(args.control_period_ms, "--control-period-ms")
        if args.control_period_ms is not None:
            overrides.append(("control_period_s", args.control_period_ms / 1e3))
    scenario = load_scenario(args.scenario, overrides)
    if args.duration is not None:
        check_duration(scenario, args.duration)
    return scenario
