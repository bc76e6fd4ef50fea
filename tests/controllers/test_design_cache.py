"""The disk cache of law designs: read back to the bit, keyed by everything it depends on,
and never in the way (damaged files, read-only folders, ``off``)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.config import load_scenario
from bench.errors import ConfigError
from controllers import design_cache, mid_design
from controllers.design_cache import design_key, remembered
from controllers.mid_design import _design, design_mid
from tests.controllers.helpers import single_section

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv(design_cache.ENV, str(tmp_path / "designs"))
    mid_design._design_memo.cache_clear()  # the in-process memo would answer first
    yield tmp_path / "designs"
    mid_design._design_memo.cache_clear()


def test_a_design_read_back_is_the_computed_one_to_the_bit(folder):
    string = load_scenario("paper-c").string
    fresh = _design(string, "auto")
    first = design_mid(string)  # computed, stored
    (stored,) = folder.glob("mid-*.json")
    mid_design._design_memo.cache_clear()
    again = design_mid(string)  # read back
    for gains in (first, again):
        for name, value in dataclasses.asdict(gains).items():
            assert type(value) is float
            assert value.hex() == float(getattr(fresh, name)).hex(), name
    assert json.loads(stored.read_text())["inputs"] == repr((string, "auto"))


def test_the_file_answers_without_computing_and_a_damaged_one_is_computed_anew(folder):
    calls = []

    def compute():
        calls.append(1)
        return {"x": 0.1}

    sources = [Path(mid_design.__file__)]
    assert remembered("t", "a", sources, compute) == {"x": 0.1}
    assert remembered("t", "a", sources, compute) == {"x": 0.1}
    assert len(calls) == 1
    (path,) = folder.glob("t-*.json")
    for damage in ("{not json", json.dumps({"key": "another", "result": {"x": 9.0}}), "[]"):
        path.write_text(damage)
        assert remembered("t", "a", sources, compute) == {"x": 0.1}
    assert len(calls) == 4
    assert json.loads(path.read_text())["result"] == {"x": 0.1}  # rewritten
    assert not list(folder.glob(".tmp-*"))


def test_the_key_changes_with_the_inputs_and_with_the_code(tmp_path):
    code = tmp_path / "design.py"
    code.write_text("x = 1\n")
    base = design_key("mid", "inputs", [code])
    assert design_key("mid", "inputs", [code]) == base
    assert design_key("mid", "inputs2", [code]) != base
    assert design_key("other", "inputs", [code]) != base
    code.write_text("x = 2\n")
    assert design_key("mid", "inputs", [code]) != base
    # the design's own code and what it computes with are in its key
    names = {p.name for p in mid_design._SOURCES}
    assert {"mid_design.py", "mid_neutral.py", "transfer.py", "params.py"} <= names


def test_a_refusal_is_remembered_as_the_same_refusal(folder):
    string = single_section(1500.0)
    with pytest.raises(ConfigError) as fresh:
        _design(string, "nope")
    for _ in range(2):
        mid_design._design_memo.cache_clear()
        with pytest.raises(ConfigError) as again:
            design_mid(string, "nope")
        assert str(again.value) == str(fresh.value)
    assert len(list(folder.glob("mid-*.json"))) == 1


def test_a_folder_that_cannot_be_made_costs_the_cache_not_the_design(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(design_cache.ENV, str(blocker / "designs"))  # under a file
    assert remembered("t", "a", [], lambda: {"x": 1.0}) == {"x": 1.0}


def test_simulate_from_the_command_line_stores_its_design_and_off_stores_none(tmp_path):
    """``drillbench simulate`` twice with the cache and once without: one design file, and
    the three runs' CSVs are the same."""
    designs = tmp_path / "designs"
    outs = []
    for k, setting in enumerate([str(designs), str(designs), "off"]):
        csv = tmp_path / f"run{k}.csv"
        env = {**os.environ, design_cache.ENV: setting}
        done = subprocess.run(
            [sys.executable, "-m", "bench.cli", "simulate", "paper-c", "--duration", "2",
             "--csv", str(csv), "--quiet"],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=300, check=False,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        outs.append(csv.read_text())
        assert len(list(designs.glob("mid-*.json"))) == 1
    assert outs[0] == outs[1] == outs[2]
