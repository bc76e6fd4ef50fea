"""The command-line, CAN and recording reference pages."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

import cantools

from bench.cli.console import PROGRESS_ENV, PROGRESS_LINES_S
from bench.cli.main import build_parser
from bench.recording import mcap_schema
from bench.recording.foxglove_log import FoxgloveLogSchema
from bench.recording.records import TOPICS
from bench.result import CSV_COLUMNS, EXTRA_COLUMNS
from scripts.reference.common import BANNER, DBC, ProseError, code, table

#: Rate of each topic (``TOPICS`` key); the fields come from the schemas.
TOPIC_RATES = {
    "raw": "every frame",
    "decoded": "every frame of that type",
    "plant": "each control step",
    "profile": "`profile_hz` (10 Hz)",
    "internals": "each control step",
    "io": "each control step",
    "bus": "about 1 Hz",
    "events": "when they happen",
}


#: The schema of each topic (``TOPICS`` key); ``decoded`` is one schema per DBC frame.
TOPIC_SCHEMAS: dict[str, Callable[[], Any]] = {
    "raw": mcap_schema.can_frame_schema,
    "plant": mcap_schema.plant_schema,
    "profile": mcap_schema.profile_schema,
    "internals": lambda: mcap_schema.internals_schema([]),
    "io": mcap_schema.controller_io_schema,
    "bus": mcap_schema.bus_stats_schema,
    "events": FoxgloveLogSchema,
}


# --------------------------------------------------------------------------- CLI
def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    # argparse has no public way to walk a parser; its action lists are stable since 3.2
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _metavar(action: argparse.Action) -> str:
    if action.nargs == 0:
        return ""
    if action.choices is not None and action.metavar is None:
        return "{" + ",".join(map(str, action.choices)) + "}"
    name = action.metavar or (action.dest if not action.option_strings else action.dest.upper())
    if action.nargs == "?":
        return f"[{name}]"
    if action.nargs == "*":
        return f"[{name} …]"
    if action.nargs == "+":
        return f"{name} [{name} …]"
    return str(name)


def _usage(name: str, parser: argparse.ArgumentParser) -> str:
    parts = [f"drillbench {name}"]
    exclusive = {a: g for g in parser._mutually_exclusive_groups for a in g._group_actions}
    done = set()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action in done:
            continue
        if not action.option_strings:
            parts.append(_metavar(action))
            continue
        group = exclusive.get(action)
        members = group._group_actions if group else [action]
        done.update(members)
        text = " | ".join(
            " ".join(filter(None, (a.option_strings[-1], _metavar(a)))) for a in members
        )
        parts.append(f"[{text}]")
    return " ".join(parts)


def _help(action: argparse.Action, prog: str) -> str:
    if not action.help:
        return ""
    params = {k: v for k, v in vars(action).items() if v is not argparse.SUPPRESS}
    params["prog"] = prog
    if params.get("choices") is not None:
        params["choices"] = ", ".join(map(str, params["choices"]))
    return action.help % params


def _argument_row(action: argparse.Action, prog: str) -> tuple[str, ...]:
    flag = ", ".join(action.option_strings) or (action.metavar or action.dest)
    default = action.default
    unset = default is None or default is False or default in ([], argparse.SUPPRESS)
    value = code(_metavar(action)) if action.option_strings else ""
    return (code(flag), value, "" if unset else code(default), _help(action, prog))


def render_cli() -> str:
    parser = build_parser()
    subs = subcommands(parser)
    out = [
        BANNER,
        "# Command line\n\n",
        (
            "`drillbench SUBCOMMAND …`; every subcommand's `--help` says what its section here "
            "says (both are read from the same parser). Exit codes: 0 success, 1 a run or a "
            "case failed, 2 bad usage or bad input (one line naming the file and the key, "
            "never a traceback), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).\n\n"
            "Progress goes to stderr: a status line on a terminal; elsewhere (CI, `2>file`) a "
            f"plain line every {PROGRESS_LINES_S:g} s, or every `{PROGRESS_ENV}` seconds when "
            "that variable is set (`0`: none). `--quiet` turns both off.\n\n"
        ),
        table(
            ("command", "what it does"),
            [(f"[`{n}`](#{n})", p.description) for n, p in subs.items()],
        ),
    ]
    for name, sub in subs.items():
        out += [f"\n## {name}\n\n{sub.description}\n\n```\n{_usage(name, sub)}\n```\n\n"]
        exclusive = [
            " / ".join(a.option_strings[-1] for a in g._group_actions)
            for g in sub._mutually_exclusive_groups
        ]
        # positionals and options in one table, then each titled group
        groups: dict[str, list[argparse.Action]] = {}
        for group in sub._action_groups:
            title = group.title
            if title in ("positional arguments", "options", "optional arguments"):
                title = ""
            groups.setdefault(title, []).extend(
                a for a in group._group_actions if not isinstance(a, argparse._HelpAction)
            )
        for title, actions in groups.items():
            if not actions:
                continue
            if title:
                out.append(f"*{title}:*\n\n")
            rows = [_argument_row(a, sub.prog) for a in actions]
            out.append(table(("argument", "value", "default", "meaning"), rows) + "\n")
        if exclusive:
            out.append("Mutually exclusive: " + "; ".join(exclusive) + ".\n")
    return "".join(out)


# --------------------------------------------------------------------------- CAN
def render_can() -> str:
    db = cantools.database.load_file(str(DBC))
    nodes = [(code(n.name), n.comment or "") for n in db.nodes]
    frames = [
        (
            code(f"0x{m.frame_id:03X}"),
            code(m.name),
            m.length,
            ", ".join(m.senders),
            ", ".join(sorted(m.receivers)),
            f"{m.cycle_time} ms" if m.cycle_time else "",
            m.comment or "",
        )
        for m in db.messages
    ]
    out = [
        BANNER,
        "# CAN frames\n\n",
        (
            "Every frame of `drivers/drillbench.dbc` is listed here "
            "as cantools reads it. Classical CAN 2.0A, 11-bit ids; the ids are bench 0's: bench "
            "n (node offset 0-15, `--node-offset`) adds n to every id. Every frame is encoded "
            "and decoded through this file, strict range checks included, so "
            "`candump vcan0 | python -m cantools decode drivers/drillbench.dbc` reads a live "
            "bench. How the frames are used: [The CAN layer](../background/can.md).\n\n"
        ),
        "## Nodes\n\n",
        table(("node", "what it is"), nodes),
        "\n## Frames\n\n",
        table(("id", "frame", "bytes", "from", "to", "cycle", "what it is"), frames),
    ]
    for m in db.messages:
        rows = []
        for s in m.signals:
            signed = "signed" if s.is_signed else "unsigned"
            order = "Intel" if s.byte_order == "little_endian" else "Motorola"
            rng = "" if s.minimum is None else f"{_num(s.minimum)} … {_num(s.maximum)}"
            choices = ", ".join(f"{k} {v}" for k, v in sorted((s.choices or {}).items()))
            rows.append(
                (
                    code(s.name),
                    f"{s.start} / {s.length}",
                    f"{signed}, {order}",
                    _num(s.scale),
                    _num(s.offset),
                    rng,
                    s.unit or "",
                    "; ".join(filter(None, (choices, s.comment or ""))),
                )
            )
        out += [
            f"\n## `{m.name}` (0x{m.frame_id:03X})\n\n",
            f"{m.length} bytes, from {', '.join(m.senders)}. {m.comment or ''}\n\n",
            table(
                (
                    "signal",
                    "start / bits",
                    "encoding",
                    "scale",
                    "offset",
                    "range",
                    "unit",
                    "meaning",
                ),
                rows,
            ),
        ]
    return "".join(out)


def _num(value: Any) -> str:
    value = float(value)
    return str(int(value)) if value.is_integer() else f"{value:g}"


# --------------------------------------------------------------------------- recording
def _fields(schema: Any) -> str:
    return ", ".join(f"`{f.name}` ({f.kind.value})" for f in schema.fields)


def render_recording() -> str:
    unknown = sorted(set(TOPICS) - set(TOPIC_SCHEMAS) - {"decoded"})
    if unknown or set(TOPIC_RATES) != set(TOPICS):
        raise ProseError(
            f"scripts/gen_reference.py: topics {unknown or sorted(set(TOPICS) ^ set(TOPIC_RATES))} "
            "need a schema in TOPIC_SCHEMAS and a rate in TOPIC_RATES"
        )
    rows = []
    for key, topic in TOPICS.items():
        if key == "decoded":
            rows.append(
                (
                    code(topic + "<FRAME>"),
                    code(mcap_schema.DBC_PACKAGE + ".<FRAME>"),
                    TOPIC_RATES[key],
                    (
                        "`sim_time_ns`, `arbitration_id`, then one field per DBC signal in "
                        "physical units (not the CRC: it stays in the raw frame); below"
                    ),
                )
            )
            continue
        schema = TOPIC_SCHEMAS[key]()
        rows.append((code(topic), code(schema.full_name), TOPIC_RATES[key], schema.comment))
    db = cantools.database.load_file(str(DBC))
    frames = []
    for spec_ in mcap_schema.dbc_schemas(db).values():
        frames.append((code(TOPICS["decoded"] + spec_.frame_name), _fields(spec_.schema)))
    fixed = [
        (code(TOPICS[key]), _fields(TOPIC_SCHEMAS[key]())) for key in TOPICS if key != "decoded"
    ]
    out = [
        BANNER,
        "# Log topics\n\n",
        (
            "A run's `run.mcap`: every channel carries protobuf messages whose schema (a "
            "`FileDescriptorSet`) is built in code at run time and stored in the file, so any "
            "MCAP reader decodes it. Topics from `bench.recording.records.TOPICS`, schemas from "
            "`bench.recording.mcap_schema`. Every message carries `sim_time_ns` (first, but in "
            "`/events`: `foxglove.Log` starts with Foxglove's fields). "
            "Timestamps, metadata and attachments: [Recording](../background/recording.md).\n\n"
        ),
        table(("topic", "schema", "rate", "what it holds"), rows),
        "\n## Fields\n\n",
        (
            f"`{TOPICS['internals']}` has the fixed fields below, then one `double` per term the "
            "controller reports, named at the first step (later names go to `extra`).\n\n"
        ),
        table(("topic", "fields (protobuf type)"), fixed + frames),
        "\n## The per-step CSV\n\n",
        "`--csv` (`simulate`, `run`, `export`) writes one row per control step k: the "
        "measurement at t_k, the reference at t_k and the motor torque the plant applied over "
        "[t_k, t_k+1), speeds in rpm: "
        + ", ".join(map(code, CSV_COLUMNS + EXTRA_COLUMNS))
        + " (`bench.result.CSV_COLUMNS`, `EXTRA_COLUMNS`).\n",
    ]
    return "".join(out)
