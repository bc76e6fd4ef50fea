"""The run's table keeps two blocks in memory and the rest on disk, and reads back exactly
what was put, whatever the block size."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.config import load_scenario
from bench.session import spill
from bench.session.loop import simulate
from bench.session.spill import FIRST_CAPACITY, SpilledColumns


@settings(max_examples=60, deadline=None)
@given(
    block=st.integers(1, 40),
    rows=st.lists(
        st.tuples(st.integers(0, 3), st.floats(allow_nan=False), st.booleans()),
        min_size=0,
        max_size=200,
    ),
)
@pytest.mark.parametrize("first", [1, FIRST_CAPACITY])
def test_reads_back_what_was_put_in_step_order(first, block, rows):
    """Steps advance by 0-3 (a repeated step overwrites); a column may appear late.  With
    ``first`` 1 a block grows while it fills (from 1 step, doubling, to ``block``)."""
    with mock.patch.object(spill, "FIRST_CAPACITY", first):
        _reads_back_what_was_put(block, rows)


def _reads_back_what_was_put(block, rows):
    cols = SpilledColumns(("a",), block_steps=block)
    want: dict[int, dict[str, float]] = {}
    k = 0
    for dk, value, extra in rows:
        k += dk
        values = {"a": value, "b": -value} if extra else {"a": value}
        cols.put(k, values)
        want.setdefault(k, {}).update(values)
    steps, got = cols.read()
    assert steps.tolist() == sorted(want)
    for i, step in enumerate(steps.tolist()):
        assert got["a"][i] == want[step]["a"]
        if "b" in got:
            expected = want[step].get("b", np.nan)
            assert got["b"][i] == expected or (np.isnan(expected) and np.isnan(got["b"][i]))
    assert len(cols._blocks) <= 2  # the rest is on disk
    cols.close()


def test_a_long_table_keeps_two_blocks_in_memory():
    cols = SpilledColumns(("x", "y"), block_steps=100)
    for k in range(10_000):
        cols.put(k, (float(k), 2.0 * k))
        assert len(cols._blocks) <= 2
    steps, got = cols.read()
    np.testing.assert_array_equal(steps, np.arange(10_000))
    np.testing.assert_array_equal(got["y"], 2.0 * np.arange(10_000))
    cols.close()


def test_a_run_spilled_to_disk_gives_the_same_table(monkeypatch):
    scenario = load_scenario("paper-b")
    whole = simulate(scenario, 5.0)
    monkeypatch.setattr(SpilledColumns.__init__, "__defaults__", ((), np.float64, 7))
    spills = []
    original = SpilledColumns._spill
    monkeypatch.setattr(
        SpilledColumns, "_spill", lambda self, b: (spills.append(b), original(self, b))
    )
    spilled = simulate(scenario, 5.0)
    assert len(spills) > 100  # blocks of 7 steps went to disk
    for name in ("t_s", "omega_dh_rad_s", "tau_motor_nm", "stuck_fraction", "compute_ns"):
        a, b = getattr(whole, name), getattr(spilled, name)
        assert len(a) == len(b) == 500
        if name != "compute_ns":
            np.testing.assert_array_equal(a, b)
    assert whole.internals.keys() == spilled.internals.keys()
    for name in whole.internals:
        np.testing.assert_array_equal(whole.internals[name], spilled.internals[name])


@settings(max_examples=40, deadline=None)
@given(
    block=st.integers(1, 16),
    chunks=st.lists(
        st.tuples(st.lists(st.integers(0, 3), min_size=1, max_size=30), st.booleans()),
        max_size=6,
    ),
)
def test_put_columns_is_put_many_of_its_rows(block, chunks):
    """Columns put at once read back as the same rows put one by one (repeats: the later)."""
    with mock.patch.object(spill, "FIRST_CAPACITY", 2):
        _put_columns_is_put_many(block, chunks)


def _put_columns_is_put_many(block, chunks):
    by_rows = SpilledColumns(("a",), block_steps=block)
    by_columns = SpilledColumns(("a",), block_steps=block)
    k = 0
    for deltas, extra in chunks:
        steps = []
        for dk in deltas:
            k += dk
            steps.append(k)
        names = ("a", "b") if extra else ("a",)
        table = np.array([[float(s) + 0.5 * j for j in range(len(steps))] for s in range(2)])
        table = table[: len(names)]
        by_rows.put_many(steps, [tuple(row) for row in table.T.tolist()], names)
        by_columns.put_columns(np.array(steps), table, names)
    (steps_a, a), (steps_b, b) = by_rows.read(), by_columns.read()
    np.testing.assert_array_equal(steps_a, steps_b)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
