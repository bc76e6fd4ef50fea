"""The scenario, controller and campaign reference pages."""

from __future__ import annotations

import copy
import dataclasses
import inspect
import re
import typing
from typing import Any

import controllers
from bench.campaign import spec
from bench.config import (
    build_scenario,
    builtin_names,
    load_document,
    resolve_scenario_path,
)
from scripts.reference.common import (
    BANNER,
    REPO,
    code,
    first_doc_line,
    rst_to_md,
    table,
    yaml_value,
)
from scripts.reference.keys import Key, check_prose, key_rows, trace_keys
from scripts.reference.prose import CAMPAIGN_DOC, SCENARIO_DEFAULT_NOTES, SCENARIO_DOC


# --------------------------------------------------------------------------- scenario
def scenario_documents() -> list[tuple[str, dict[str, Any]]]:
    """The built-in scenarios, and variants that reach every branch of the reader."""
    docs = []
    for name in builtin_names():
        label, path = resolve_scenario_path(name)
        docs.append((str(path), load_document(path, label)))
    with_friction = next(d for _, d in docs if d.get("friction"))
    variant = copy.deepcopy(with_friction)
    variant["friction"] = {
        k: v for k, v in variant["friction"].items() if k not in ("survey", "mud_density_kg_m3")
    }
    variant["friction"]["normal_force_n_per_m"] = [[0, 100.0], [5000, 100.0]]
    variant["link"] = {"command": {}, "measurement": {}}
    variant["actuator"] = {**variant["actuator"], "drive": {}}
    source = next(p for p, d in docs if d is with_friction)
    docs.append((source, variant))
    # a user's well: a tally and an MWD survey (docs/examples/well/), and mud as an SG
    example = REPO / "docs" / "examples" / "well" / "ex-1.yaml"
    well = load_document(example, example.name)
    docs.append((str(example), well))
    sg = copy.deepcopy(well)
    sg["friction"] = {k: v for k, v in sg["friction"].items() if k != "mud_density_ppg"}
    sg["friction"]["mud_density_sg"] = 1.26
    sg["friction"]["survey"]["md_unit"] = "ft"
    sg["friction"]["survey"]["tvd_tolerance_m"] = 2.0
    sg["string"]["tally"].update(diameter_unit="in", length_unit="ft", min_section_m=10)
    docs.append((str(example), sg))
    return docs


def scenario_keys() -> dict[str, Key]:
    with trace_keys() as keys:
        for source, doc in scenario_documents():
            build_scenario(doc, source)
    return dict(sorted(keys.items(), key=lambda kv: _key_order(kv[0])))


def _key_order(path: str) -> list[int]:
    """Keys in the order the prose lists them (the order a scenario file reads)."""
    order = list(SCENARIO_DOC) + list(CAMPAIGN_DOC)
    return [order.index(path) if path in order else len(order)]


def render_scenario() -> str:
    keys = scenario_keys()
    check_prose(keys, SCENARIO_DOC, "scenario keys")
    builtins = []
    for name in builtin_names():
        label, path = resolve_scenario_path(name)
        doc = load_document(path, label)
        builtins.append((code(name), doc.get("description", "")))
    out = [
        BANNER,
        "# Scenario keys\n\n",
        (
            "A scenario is a YAML file (or a built-in name). Every key below is read by "
            "`bench/config.py`; an unknown key, a missing required one or a value of the wrong "
            "kind is one line naming the file and the dotted key, exit 2. SI units, named by "
            "the key's suffix (`_s`, `_m`, `_nm`, `_rad_s`, …); the reference speaks rpm. "
            "`--set key.path=value` overrides any key, list items by index "
            "(`string.sections[1].length_m=150`).\n\n"
        ),
        "## Built-in scenarios\n\n",
        table(("name", "description"), builtins),
        "\n## Keys\n\n",
        "`[]` stands for every item of a list.\n\n",
        table(
            ("key", "kind", "unit", "default", "bounds", "meaning"),
            key_rows(keys, SCENARIO_DOC, SCENARIO_DEFAULT_NOTES),
        ),
        (
            "\nThe parameters of the `controller:` block depend on `controller.name`: "
            "[Controller parameters](controllers.md).\n"
        ),
    ]
    return "".join(out)


# --------------------------------------------------------------------------- controllers
def numpydoc_parameters(cls: type) -> dict[str, str]:
    """``name -> description`` from the ``Parameters`` sections of ``cls`` and its bases."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        doc = inspect.getdoc(klass) or ""
        match = re.search(r"^Parameters\n-+\n(.*?)(?:\n\n[A-Z][a-z]+\n-+\n|\Z)", doc, re.S | re.M)
        if not match:
            continue
        name_lines: list[str] = []
        for line in match.group(1).splitlines():
            if line and not line.startswith(" "):
                name_lines = [n.strip() for n in line.split(":")[0].split(",")]
                for n in name_lines:
                    out[n] = ""
            elif line.strip():
                for n in name_lines:
                    out[n] = (out[n] + " " + line.strip()).strip()
    return {name: rst_to_md(text) for name, text in out.items()}


def type_name(hint: Any) -> str:
    text = str(hint).replace("<class '", "").replace("'>", "").replace("typing.", "")
    return text.replace(" | None", " or null")


def render_controllers() -> str:
    out = [
        BANNER,
        "# Controller parameters\n\n",
        (
            "The keys of a scenario's `controller:` block besides `name`, from each law's "
            "parameter dataclass (`controllers.CONTROLLERS`); a key the law does not have or a "
            "value of the wrong type is an error naming it. Set them in the scenario or with "
            "`--set controller.KEY=VALUE`. Every law also takes the switching-mode disturbance "
            "rejection's keys (`disturbance_rejection`, `break_torque_nm`, …): "
            "[the contract](../background/controllers.md).\n\n"
        ),
        table(
            ("name", "class", "what it is"),
            [
                (code(name), code(target), first_doc_line(controllers.controller_class(name)))
                for name, target in sorted(controllers.CONTROLLERS.items())
            ],
        ),
    ]
    common = controllers.ControllerParams
    out += [
        "\n## Every law\n\n",
        f"{first_doc_line(common)} (`{common.__module__}.{common.__qualname__}`)\n\n",
        table(("key", "type", "default", "meaning"), param_rows(common, ())),
    ]
    shared = {f.name for f in dataclasses.fields(common)}
    for name in sorted(controllers.CONTROLLERS):
        cls = controllers.controller_class(name)
        rows = param_rows(cls.Params, shared)
        out += [
            f"\n## `{name}`\n\n",
            (
                f"{first_doc_line(cls)} (`{cls.Params.__module__}.{cls.Params.__qualname__}`; "
                "and the keys of every law)\n\n"
            ),
            table(("key", "type", "default", "meaning"), rows) if rows else "No keys of its own.\n",
        ]
    return "".join(out)


def param_rows(params: type, skip: Any) -> list[tuple[str, ...]]:
    """One row per field of a parameter dataclass, less the names in ``skip``."""
    hints = typing.get_type_hints(params)
    docs = numpydoc_parameters(params)
    rows = []
    for f in dataclasses.fields(params):
        if f.name in skip:
            continue
        if f.default is not dataclasses.MISSING:
            default = code(yaml_value(_plain(f.default)))
        elif f.default_factory is not dataclasses.MISSING:
            default = code(yaml_value(_plain(f.default_factory())))
        else:
            default = "required"
        rows.append((code(f.name), type_name(hints[f.name]), default, docs.get(f.name, "")))
    return rows


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


# --------------------------------------------------------------------------- campaign
def campaign_document() -> dict[str, Any]:
    """A campaign that reaches every key of the reader."""
    return {
        "name": "reference",
        "description": "every key",
        "matrix": {"scenario": ["paper-a"], "controller": ["stiff_pi", "external:plc1"]},
        "ecus": {"plc1": {"command": ["{python}", "ecu.py"], "exit_timeout_s": 10}},
        "defaults": {"bus": "remote"},
        "criteria": {"residual_osc_rpm": {"max": 5, "min": 0}},
        "overrides": [
            {"match": {"scenario": "paper-a"}, "criteria": {}, "set": {"seed": 1}},
        ],
        "expect_fail": [{"controller": "stiff_pi", "reason": "a reason"}],
        "report": {
            "heatmaps": [
                {"x": "scenario", "y": "controller", "panel": "scenario", "metric": "rmse_rpm"}
            ]
        },
    }


def campaign_keys() -> dict[str, Key]:
    with trace_keys() as keys:
        spec.build_campaign(campaign_document(), str(REPO / "reference.yaml"), "reference.yaml")
    # a criterion's reader is keyed by the metric's name: one row for every metric
    out: dict[str, Key] = {}
    for key in keys.values():
        key.path = re.sub(r"^criteria\.[a-z_]+\.", "criteria.<metric>.", key.path)
        key.path = re.sub(r"^ecus\.[^.]+(\.|$)", r"ecus.<NAME>\1", key.path)
        out.setdefault(key.path, key)
    return dict(sorted(out.items(), key=lambda kv: _key_order(kv[0])))


def render_campaign() -> str:
    keys = campaign_keys()
    check_prose(keys, CAMPAIGN_DOC, "campaign keys")
    example = (inspect.getdoc(spec) or "").split("::", 1)[1].split("\n\n")[1]
    out = [
        BANNER,
        "# Campaign keys\n\n",
        "A campaign is a YAML file (or a built-in name: "
        + ", ".join(code(n) for n in spec.builtin_names())
        + "), read by `bench/campaign/spec.py`. Every case's scenario is resolved and "
        "validated before anything runs; an unknown key or a wrong value is one line naming "
        "the file and the key, exit 2. How campaigns run: "
        "[Campaigns](../background/campaigns.md).\n\n",
        "## A campaign file\n\n```yaml\n",
        inspect.cleandoc(example),
        "\n```\n\n## Keys\n\n",
        table(
            ("key", "kind", "unit", "default", "bounds", "meaning"),
            key_rows(keys, CAMPAIGN_DOC, {}),
        ),
        "\n## Values\n\n",
        table(
            ("what", "values"),
            [
                ("matrix keys besides scenario paths", ", ".join(map(code, spec.CASE_KEYS))),
                (
                    "setting keys (matrix, `set`, `match`)",
                    ", ".join(map(code, spec.SETTING_KEYS)),
                ),
                (
                    "link keys (the command path, in ms and N·m)",
                    ", ".join(map(code, spec.LINK_KEYS)),
                ),
                (
                    "where a scenario path may start",
                    ", ".join(map(code, spec.SCENARIO_KEYS)),
                ),
                ("`disturbance_rejection`", ", ".join(map(code, spec.DR_MODES))),
                ("`clock`", ", ".join(map(code, spec.CLOCKS))),
                ("metrics a criterion or heat map may name", ", ".join(map(code, spec.METRICS))),
                (
                    "verdicts",
                    ", ".join(
                        map(code, (spec.PASS, spec.XFAIL, spec.FAIL, spec.XPASS, spec.ERROR))
                    ),
                ),
            ],
        ),
        "\nThe metrics are defined in [Run metrics](metrics.md).\n",
    ]
    return "".join(out)
