"""The docs: the README stays a front page with the commands CI runs, the repository cites
no design document it does not hold, and the generated reference matches the code
(docs/development/docs.md)."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys

import pytest

from tests.paths import REPO

README = REPO / "README.md"
#: The front page's budget, bytes.
README_MAX_BYTES = 10 * 1024
#: Written in two pieces so that this file does not cite it.
DESIGN_DOC = "DESIGN" + ".md"


def _gen_reference():
    spec = importlib.util.spec_from_file_location(
        "gen_reference", REPO / "scripts" / "gen_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["gen_reference"] = module
    spec.loader.exec_module(module)
    return module


gen = _gen_reference()


def _repository_files() -> list[str]:
    """Tracked files and new files git would add (not the ignored .venv, logs, build …)."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    ).stdout
    return [p for p in out.decode().split("\0") if p and (REPO / p).is_file()]


def test_readme_is_a_front_page():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, (
        f"README.md is {size} bytes, over {README_MAX_BYTES}: move the detail into docs/"
    )


def test_readme_holds_the_test_command_ci_runs():
    ci = (REPO / ".ci" / "run").read_text()
    lines = [ln for ln in ci.splitlines() if ".venv/bin/python -m pytest" in ln]
    assert len(lines) == 1, f".ci/run: expected one pytest command line, found {lines}"
    command = lines[0].strip().replace("pip install -q ", "pip install ")
    assert command == (
        "python3 -m venv .venv && .venv/bin/pip install -e '.[test]' && "
        ".venv/bin/python -m pytest -n auto --dist loadfile"
    )
    assert command in README.read_text(), "README.md lost the test command .ci/run runs"


def test_readme_holds_the_set_up_command():
    assert (
        "python3 -m venv .venv && .venv/bin/pip install -e . && "
        ".venv/bin/drillbench run paper-b --controller ztorque_ff"
    ) in README.read_text()


def test_nothing_cites_a_design_document_the_repository_does_not_hold():
    assert not (REPO / DESIGN_DOC).exists()
    citing = []
    for path in _repository_files():
        try:
            text = (REPO / path).read_text()
        except UnicodeDecodeError:
            continue  # figures and other binary files
        citing += [
            f"{path}:{n}" for n, line in enumerate(text.splitlines(), 1) if DESIGN_DOC in line
        ]
    assert not citing, (
        f"{DESIGN_DOC} is not in this repository; say what the reader needs instead: "
        + ", ".join(citing)
    )


def test_the_generated_reference_is_up_to_date():
    stale = [str(p.relative_to(REPO)) for p in gen.stale_pages()]
    assert not stale, f"out of date: {', '.join(stale)}: run python scripts/gen_reference.py"


def test_a_traced_reader_records_kind_default_bounds_and_optional_keys():
    from bench.config import DocumentReader
    from scripts.reference.keys import trace_keys

    with trace_keys() as keys:
        r = DocumentReader({"duration_s": 3.0, "grid": {"cells": 20}}, "x.yaml")
        r.number("duration_s")
        r.integer("seed", 0)
        if r.has("grid"):
            r.child("grid").integer("cells")
        r.optional_number("control_period_s")
    # the bounds are those the loader checks (bench/bounds.py)
    assert {k: (v.kind, v.required, v.default, v.bounds) for k, v in keys.items()} == {
        "duration_s": ("number", True, None, "> 0, ≤ 10000"),
        "seed": ("integer", False, 0, "≥ 0, ≤ 9.22337e+18"),
        "grid": ("mapping", False, None, ""),
        "grid.cells": ("integer", True, None, "≥ 10, ≤ 20000"),
        "control_period_s": ("number", False, None, "≥ 0.0001, ≤ 1"),
    }
    # the reader is itself again afterwards
    assert DocumentReader.number.__qualname__ == "DocumentReader.number"


def test_a_scenario_key_without_prose_stops_the_generator(monkeypatch):
    from scripts.reference import config_pages
    from scripts.reference.common import ProseError

    prose = dict(config_pages.SCENARIO_DOC)
    del prose["grid.cells"]
    monkeypatch.setattr(config_pages, "SCENARIO_DOC", prose)
    with pytest.raises(ProseError, match=r"grid\.cells"):
        config_pages.render_scenario()


def test_prose_for_a_key_the_code_does_not_read_stops_the_generator(monkeypatch):
    from scripts.reference import config_pages
    from scripts.reference.common import ProseError

    prose = {**config_pages.CAMPAIGN_DOC, "defaults.colour": "no"}
    monkeypatch.setattr(config_pages, "CAMPAIGN_DOC", prose)
    with pytest.raises(ProseError, match=r"defaults\.colour"):
        config_pages.render_campaign()


def test_the_cli_reference_lists_every_subcommand_and_flag():
    from bench.cli.main import build_parser

    page = (REPO / "docs" / "reference" / "cli.md").read_text()
    from scripts.reference.interface_pages import subcommands

    for name, sub in subcommands(build_parser()).items():
        assert re.search(rf"^## {name}$", page, re.M), name
        for action in sub._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help"):
                    assert f"`{flag}" in page, f"{name} {flag}"


def test_the_scenario_reference_lists_every_key_of_the_built_in_scenarios():
    from bench.config import builtin_names, load_document, resolve_scenario_path

    page = (REPO / "docs" / "reference" / "scenario.md").read_text()

    def paths(node, prefix=""):
        if isinstance(node, dict):
            for key, value in node.items():
                path = f"{prefix}.{key}" if prefix else key
                if prefix != "controller":  # the law's own keys: controllers.md
                    yield path
                    yield from paths(value, path)
        elif isinstance(node, list):
            for item in node:
                yield from paths(item, prefix + "[]")

    for name in builtin_names():
        label, path = resolve_scenario_path(name)
        for key in paths(load_document(path, label)):
            assert f"`{key}`" in page, f"{name}: {key}"
