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
