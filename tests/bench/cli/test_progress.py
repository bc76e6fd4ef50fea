"""Progress: a bar on a terminal; off a terminal (CI, ``2>file``) a plain line on stderr
every ``DRILLBENCH_PROGRESS_S`` seconds, never a flood — in run, simulate, compare,
campaign and replay."""

from __future__ import annotations

import io
import re

import pytest
import yaml

from bench.cli.console import ProgressBar, progress_lines_s
from bench.errors import ConfigError
from tests.bench.campaign.helpers import write_campaign
from tests.bench.session.helpers import run_cli


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_a_line_per_interval_at_most_and_a_last_one():
    clock, out = _Clock(), io.StringIO()
    bar = ProgressBar("job", stream=out, lines_s=2.0, clock=clock)
    for k in range(160):  # 160 updates over 10 s: a line every 2 s, no more
        clock.now += 0.0625
        bar.update(k / 160, f"step {k}")
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 5 + 1
    assert lines[0] == "job:  19.4% step 31"  # the first after 2 s
    assert lines[-1] == "job: done in 10.0 s"
    assert "\r" not in out.getvalue()


def test_a_short_job_off_a_terminal_prints_nothing():
    clock, out = _Clock(), io.StringIO()
    bar = ProgressBar("job", stream=out, lines_s=5.0, clock=clock)
    clock.now += 1.0
    bar.update(0.5)
    bar.close()
    assert out.getvalue() == ""


def test_on_a_terminal_a_bar_redrawn_in_place():
    clock, out = _Clock(), _Tty()
    bar = ProgressBar("job", stream=out, clock=clock)
    bar.update(0.5, "half")
    clock.now += 1.0
    bar.update(1.0, "all")
    bar.close()
    text = out.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n")
    assert "[############............]  50.0% half" in text


def test_quiet_and_zero_show_nothing():
    clock, out = _Clock(), io.StringIO()
    for bar in (
        ProgressBar("job", stream=out, enabled=False, clock=clock),
        ProgressBar("job", stream=out, lines_s=0.0, clock=clock),
    ):
        assert not bar.enabled
        clock.now += 100
        bar.update(0.5)
        bar.close()
    assert out.getvalue() == ""


def test_the_interval_comes_from_the_environment():
    assert progress_lines_s({}) == 5.0
    assert progress_lines_s({"DRILLBENCH_PROGRESS_S": "0.5"}) == 0.5
    assert progress_lines_s({"DRILLBENCH_PROGRESS_S": "0"}) == 0.0
    for bad in ("-1", "soon", "nan"):
        with pytest.raises(ConfigError, match="DRILLBENCH_PROGRESS_S"):
            progress_lines_s({"DRILLBENCH_PROGRESS_S": bad})


# ----------------------------------------------------------------------------- the commands
#: A line every 50 ms: a 60 s simulate takes well under a second on a quiet machine now.
INTERVAL_S = 0.05
FAST = {"DRILLBENCH_PROGRESS_S": str(INTERVAL_S)}
PERCENT = re.compile(r"^\S+: +\d+\.\d% ")


def _progress_lines(text: str, prefix: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(prefix)]


def _check(cli, prefix: str, wall_s_max: float) -> list[str]:
    assert cli.proc.returncode == 0, cli.err_text
    lines = _progress_lines(cli.err_text, prefix)
    assert lines, cli.err_text
    assert len(lines) <= wall_s_max / INTERVAL_S + 2, lines  # never a flood
    assert "\r" not in cli.err_text and "\x1b[" not in cli.err_text
    return lines


@pytest.mark.slow
def test_simulate_and_run_print_progress_lines_off_a_terminal(tmp_path):
    sim = run_cli(["simulate", "paper-b", "--duration", "60"], env=FAST)
    lines = _check(sim, "paper-b/stiff_pi:", 120)
    assert PERCENT.match(lines[0]) and " rpm " in lines[0]
    assert lines[-1].startswith("paper-b/stiff_pi: done in ")
    run = run_cli(
        ["run", "paper-a", "--bus", "remote", "--duration", "12", "--out", str(tmp_path / "r")],
        env=FAST,
    )
    lines = _check(run, "paper-a/stiff_pi:", 120)
    assert any(" frames " in line for line in lines)
    replay = run_cli(["replay", str(tmp_path / "r"), "--bus", "remote", "--speed", "4"], env=FAST)
    lines = _check(replay, "replay:", 60)
    assert re.search(r"replay: +\d+\.\d% \d+ frames", lines[0])


@pytest.mark.slow
def test_compare_and_campaign_print_progress_lines_off_a_terminal(tmp_path):
    cmp = run_cli(
        ["compare", "--scenarios", "paper-a", "--controllers", "stiff_pi", "ztorque",
         "--duration", "30", "--jobs", "1", "--out", str(tmp_path / "cmp")],
        env=FAST,
    )  # fmt: skip
    lines = _check(cmp, "compare:", 240)
    assert any(re.search(r"\d/2 runs", line) for line in lines)
    path = write_campaign(tmp_path, matrix={"scenario": ["paper-a"], "controller": ["stiff_pi"]})
    doc = yaml.safe_load(path.read_text())
    doc["defaults"]["duration_s"] = 20
    path.write_text(yaml.safe_dump(doc))
    camp = run_cli(
        ["campaign", str(path), "--out", str(tmp_path / "c"), "--workers", "1"], env=FAST
    )
    lines = _check(camp, "campaign:", 240)
    assert re.match(r"campaign: 0/1 done after \d+ s; running 1: paper-a/stiff_pi \d+s", lines[0])
