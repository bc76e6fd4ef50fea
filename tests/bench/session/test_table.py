"""The bus-less loop's feed, :meth:`StepTable.step` (the step's numbers, no rows), gives the
table :meth:`StepTable.plant` then :meth:`StepTable.controller` of the rows gives."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.config import load_scenario
from bench.session.loop import simulate
from bench.session.table import StepTable


def _same(a, b) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "internals":
            assert list(x) == list(y)
            for name in x:
                np.testing.assert_array_equal(x[name], y[name])
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


@pytest.mark.parametrize("name", ["paper-a", "paper-c"])
def test_step_is_plant_then_controller(name):
    scenario = load_scenario(name)
    samples = []
    simulate(scenario, 3.0, observer=samples.append)
    steps = len(samples)
    by_rows, by_step = StepTable(scenario, steps), StepTable(scenario, steps)
    for i, s in enumerate(samples):
        by_rows.plant(s.plant_row)
        by_rows.controller(s.controller_row, s.internals)
        by_step.step(
            s.step, s.t_s, s.output, s.plant_row.torque_nm, s.controller_row.compute_ns, s.internals
        )
        if i % 97 == 0:  # what a progress line or the orchestrator reads, mid-run
            assert by_step.latest == by_rows.latest
            assert by_step.done == by_rows.done
            assert by_step.controller_done == by_rows.controller_done
            assert (by_step.plant_rows, by_step.controller_rows) == (
                by_rows.plant_rows,
                by_rows.controller_rows,
            )
            assert by_step.progress(1.0) == by_rows.progress(1.0)
    for table in (by_rows, by_step):
        table.plant_end(steps, samples[-1].output.tau_motor_nm)
    _same(by_rows.result(True), by_step.result(True))


def test_a_table_with_a_recorder_wants_the_rows():
    scenario = load_scenario("paper-a")
    samples = []
    simulate(scenario, 0.05, observer=samples.append)
    s = samples[0]
    table = StepTable(scenario, 5, recorder=object())
    with pytest.raises(RuntimeError, match="recorder"):
        table.step(s.step, s.t_s, s.output, 0.0, 0, s.internals)
