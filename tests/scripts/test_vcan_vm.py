"""The VM harness's budget (scripts/vcan_vm.py ``run_vm``), with a stand-in for QEMU: a
child that prints console lines as the guest would."""

from __future__ import annotations

import importlib.util
import sys
import textwrap

import pytest

from tests.paths import REPO
from tests.timing import scaled


@pytest.fixture(scope="module")
def vcan_vm():
    spec = importlib.util.spec_from_file_location("vcan_vm", REPO / "scripts" / "vcan_vm.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["vcan_vm"] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    yield module
    del sys.modules["vcan_vm"]


def _guest(tests: int, every_s: float, then_hang: bool) -> list[str]:
    """A stand-in console: root ready, then a test ending every ``every_s``."""
    code = f"""
        import time
        print("DRILLBENCH-VM: root ready at uptime 1.0 s", flush=True)
        for i in range({tests}):
            time.sleep({every_s})
            print(f"tests/x.py::test_{{i}} PASSED    [ 50%]", flush=True)
        if {then_hang}:
            time.sleep(3600)
        print("DRILLBENCH-VM: pytest exit status 0 at uptime 9.0 s", flush=True)
    """
    return [sys.executable, "-c", textwrap.dedent(code)]


def _run(vcan_vm, tmp_path, cmd, budget_s, progress_s):
    console = vcan_vm.Console(tmp_path / "console.log", echo=False)
    try:
        return vcan_vm.run_vm(cmd, console, budget_s, budget_s, progress_s, 2 * budget_s)
    finally:
        console.close()


def test_a_run_whose_tests_keep_ending_goes_on_past_its_budget(vcan_vm, tmp_path):
    budget = scaled(1.0)
    # tests end every budget/4 for 1.5 budgets: past the budget, within twice it
    outcome, times = _run(vcan_vm, tmp_path, _guest(6, budget / 4, False), budget, budget)
    assert outcome == "exited", outcome
    assert "extended" in times and "pytest" in times


def test_a_run_gone_quiet_is_stopped_at_its_budget(vcan_vm, tmp_path):
    budget = scaled(1.0)
    outcome, times = _run(vcan_vm, tmp_path, _guest(2, budget / 4, True), budget, budget / 2)
    assert outcome.startswith("did not finish within"), outcome
    assert "no test had ended for" in outcome
    assert times["total"] < 2 * budget  # not the extension's limit: it had gone quiet
