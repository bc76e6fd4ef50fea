"""The metrics' zero-phase high-pass against scipy.signal (the independent reference)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import butter, sosfiltfilt

from bench.session.zero_phase import PAD, butter2_highpass, highpass_zero_phase


@given(wn=st.floats(1e-4, 0.99))
def test_the_coefficients_are_scipys_butterworth(wn):
    sos = butter(2, wn, btype="highpass", output="sos")[0]
    b, a = butter2_highpass(wn)
    np.testing.assert_allclose(b, sos[:3], rtol=1e-12)
    np.testing.assert_allclose(a, sos[4:], rtol=1e-12, atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(PAD + 1, 3000),
    wn=st.floats(1e-3, 0.9),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_record_is_scipys_sosfiltfilt(n, wn, seed):
    rng = np.random.default_rng(seed)
    # a torque record: an offset, a slow swing, chatter and noise
    t = np.arange(n)
    x = (
        2e4
        + 5e3 * np.sin(2 * np.pi * t / 700)
        + 800 * np.sign(np.sin(t / 3))
        + rng.normal(0, 50, n)
    )
    want = sosfiltfilt(butter(2, wn, btype="highpass", output="sos"), x)
    got = highpass_zero_phase(x, wn)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.max(np.abs(x)))


@pytest.mark.parametrize(
    ("x", "wn"), [(np.zeros(PAD), 0.1), (np.zeros((20, 2)), 0.1), (np.zeros(50), 1.0)]
)
def test_what_it_cannot_filter_is_refused(x, wn):
    with pytest.raises(ValueError):
        highpass_zero_phase(x, wn)
