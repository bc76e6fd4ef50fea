"""``ReferenceSchedule.values`` is :meth:`value` of each time, to the bit, with its shortcuts
(before the first change, after the last) taken where they apply."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.reference import ReferenceSchedule, ReferenceStep

changes = st.lists(
    st.tuples(
        st.sampled_from([0.0, 0.5, 3.0]) | st.floats(0.0, 20.0),
        st.floats(-20.0, 20.0),
        st.sampled_from([0.0, 1e-9, 10.0]) | st.floats(0.0, 15.0),
    ),
    max_size=4,
)


@settings(max_examples=80, deadline=None)
@given(changes=changes, initial=st.floats(-5.0, 5.0), scale=st.sampled_from([1.0, 0.37]))
def test_values_is_value_of_each_time(changes, initial, scale):
    steps, at = [], 0.0
    for gap, to, ramp in changes:
        at += gap
        steps.append(ReferenceStep(at, to, ramp))
    ref = ReferenceSchedule(steps, initial)
    edges = [s.at_s for s in steps] + [s.at_s + s.ramp_s for s in steps]
    t = np.concatenate([np.arange(0.0, 60.0, 0.01) * scale, edges, [np.inf, -np.inf, -1.0]])
    want = np.array([ref.value(x) for x in t.tolist()])
    assert ref.values(t).tobytes() == want.tobytes()
    assert ref.values(t.reshape(-1, 1)).shape == (len(t), 1)


def test_values_of_nothing_and_of_nan():
    ref = ReferenceSchedule([ReferenceStep(1.0, 2.0, 1.0)])
    assert ref.values(np.zeros(0)).dtype == np.float64
    with pytest.raises(ValueError):  # as value(nan) does
        ref.values(np.array([0.5, np.nan]))


def _schedule(changes, initial):
    steps, at = [], 0.0
    for gap, to, ramp in changes:
        at += gap
        steps.append(ReferenceStep(at, to, ramp))
    return ReferenceSchedule(steps, initial)


@settings(max_examples=120, deadline=None)
@given(
    changes=changes,
    initial=st.floats(-5.0, 5.0),
    a=st.floats(-1.0, 70.0),
    width=st.sampled_from([0.0, 0.3]) | st.floats(0.0, 10.0),
)
def test_flat_on_is_said_only_where_nothing_moves(changes, initial, a, width):
    """Where ``flat_on`` says so, every point has the value of the window's start to the
    bit and every derivative is 0.0: what ShiftedSum takes without asking."""
    ref = _schedule(changes, initial)
    b = a + width
    if not ref.flat_on(a, b):
        return
    edges = [x for s in ref.steps for x in (s.at_s, s.at_s + s.ramp_s) if a <= x <= b]
    level = ref.value(a)
    for t in [*np.linspace(a, b, 50).tolist(), *edges, b]:
        assert ref.value(t) == level
        assert all(ref.derivative(t, k) == 0.0 for k in (1, 2, 3))


def test_flat_on_finds_the_plateaus_and_not_the_ramps():
    ref = ReferenceSchedule([ReferenceStep(5.0, 2.0, 2.0), ReferenceStep(10.0, 3.0, 0.0)], 1.0)
    flat = [(0.0, 4.9), (0.0, 5.0), (7.0, 9.0), (7.0, 10.0), (10.001, 99.0)]
    moving = [(4.0, 6.0), (6.0, 6.5), (6.9, 7.5), (9.0, 10.5), (10.0, 11.0)]
    assert all(ref.flat_on(a, b) for a, b in flat)
    assert not any(ref.flat_on(a, b) for a, b in moving)


def test_a_shifted_sum_is_the_sum_over_each_derivative_to_the_bit():
    """The plan of the MID and ZTorque + FF laws on the paper's reference, every 10 ms
    across its plateaus and ramps, against the sums written out over every derivative."""
    from controllers.transfer import ShiftedSum, StringTransfer
    from tests.controllers.helpers import paper_reference, single_section

    t = StringTransfer.of(single_section(1500.0))
    plan = ShiftedSum((t.omega_td, t.tau_td, t.torque))
    ref = paper_reference()
    shortcuts = 0
    for when in np.arange(0.0, 120.0, 0.01).tolist():
        values = [ref.derivative(when + shift, k) for shift, k in plan.keys]
        want = [sum(c * v for c, v in zip(row, values, strict=True)) for row in plan._rows]
        assert np.array(plan(ref, when)).tobytes() == np.array(want).tobytes()
        lo, hi = min(s for s, _ in plan.keys), max(s for s, _ in plan.keys)
        shortcuts += ref.flat_on(when + lo, when + hi)
    assert shortcuts > 5000  # the plateaus took the shortcut
