"""controllers/filters.py: each filter against an independent reference (scipy.signal's
design with lfilter, or the analytic response), and the module's convention itself
(output timing, start value, the delay attribute equal to the measured DC group delay)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ConfigError
from controllers.filters import (
    BilinearLowPass2,
    ButterworthLowPass,
    FirstOrderLowPass,
    binomial_weights,
)

PERIOD = 0.01


def run(filt, x) -> tuple[np.ndarray, np.ndarray]:
    """Outputs (and rates; NaN for a filter without one) of ``filt`` fed ``x``."""
    y, rate = [], []
    for v in x:
        out = filt.step(float(v))
        if isinstance(out, tuple):
            y.append(out[0])
            rate.append(out[1])
        else:
            y.append(out)
            rate.append(math.nan)
    return np.array(y), np.array(rate)


def zoh_reference(order: int, cutoff_hz: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """scipy's analog Butterworth, discretised for a held input: (b, a) in z⁻¹."""
    b, a = scipy.signal.butter(order, 2 * math.pi * cutoff_hz, analog=True)
    bd, ad, _ = scipy.signal.cont2discrete((b, a), h, method="zoh")
    return bd.ravel(), ad


def make(kind: str, order: int, cutoff_hz: float, h: float = PERIOD):
    """One of the filters and its (b, a) by scipy's own design."""
    if kind == "bilinear":
        return BilinearLowPass2(cutoff_hz, h), scipy.signal.butter(2, cutoff_hz, fs=1 / h)
    if kind == "first":
        return FirstOrderLowPass(cutoff_hz, h), zoh_reference(1, cutoff_hz, h)
    return ButterworthLowPass(order, cutoff_hz, h), zoh_reference(order, cutoff_hz, h)


#: (kind, order, cut-off Hz): every filter, a few designs each.
CASES = [
    ("zoh", 1, 1.3),
    ("zoh", 2, 5.0),
    ("zoh", 3, 0.7),
    ("zoh", 4, 6.0),
    ("zoh", 4, 20.0),
    ("first", 1, 0.02),
    ("first", 1, 1.0),
    ("bilinear", 2, 5.0),
    ("bilinear", 2, 30.0),
]


# ---------------------------------------------------------------- against references
@pytest.mark.parametrize(("kind", "order", "cutoff_hz"), CASES)
def test_each_filter_is_lfilter_of_scipys_design(kind, order, cutoff_hz):
    filt, (b, a) = make(kind, order, cutoff_hz)
    x = np.random.default_rng(5).normal(size=1500)
    y, _ = run(filt, x)
    want = scipy.signal.lfilter(b, a, x)
    # the companion-form matrix exponential keeps ~1e-9 at ω_c·h ≈ 1.3 (4th order, 20 Hz)
    assert np.max(np.abs(y - want)) <= 1e-8 * np.max(np.abs(want))


@pytest.mark.parametrize(("kind", "order", "cutoff_hz"), [d for d in CASES if d[0] != "bilinear"])
def test_the_rate_is_the_slope_of_the_continuous_output_at_the_start_of_the_period(
    kind, order, cutoff_hz
):
    """scipy's own state-space realisation, propagated exactly over each held period."""
    filt, _ = make(kind, order, cutoff_hz)
    b, a = scipy.signal.butter(order, 2 * math.pi * cutoff_hz, analog=True)
    am, bm, cm, _ = scipy.signal.tf2ss(b, a)
    phi = scipy.linalg.expm(am * PERIOD)
    gamma = np.linalg.solve(am, (phi - np.eye(order)) @ bm)
    x = np.random.default_rng(9).normal(size=400)
    state = np.zeros((order, 1))
    want_y, want_rate = [], []
    for v in x:
        want_y.append((cm @ state).item())
        want_rate.append((cm @ (am @ state + bm * v)).item())
        state = phi @ state + gamma * v
    y, rate = run(filt, x)
    scale = 2 * math.pi * cutoff_hz
    # within 1e-8 of the output's ~1 (see the lfilter test for the 20 Hz design)
    assert y == pytest.approx(want_y, abs=1e-8)
    assert rate == pytest.approx(want_rate, abs=1e-8 * scale)


def test_the_first_order_step_response_is_the_exponential():
    w = 2 * math.pi * 1.3
    y, rate = run(FirstOrderLowPass(1.3, PERIOD), np.ones(300))
    t = np.arange(300) * PERIOD
    assert y == pytest.approx(1 - np.exp(-w * t), abs=1e-13)
    assert rate == pytest.approx(w * np.exp(-w * t), rel=1e-12)


def test_the_scalar_first_order_low_pass_is_the_order_1_butterworth():
    """ZTorque's and MID's per-step bands: the same exact ZOH filter, without numpy."""
    general, scalar = ButterworthLowPass(1, 1.3, PERIOD), FirstOrderLowPass(1.3, PERIOD)
    for x in np.random.default_rng(7).normal(size=2000):
        assert scalar.step(float(x)) == pytest.approx(general.step(float(x)), rel=1e-12, abs=1e-12)
    assert scalar.group_delay_s == pytest.approx(general.group_delay_s, rel=1e-12)
    assert scalar.prototype_delay_s == pytest.approx(general.prototype_delay_s, rel=1e-12)


def test_the_first_order_low_pass_value_one_period_on_is_the_next_output():
    """``next_value`` (the recursive law's error filter, the truth disturbance's smoothing)
    is y(t_{k+1}): the output the next step returns, the exact step response there."""
    w = 2 * np.pi * 0.7
    filt = FirstOrderLowPass(0.7, PERIOD)
    filt.reset(2.0)
    for k in range(1, 200):
        filt.step(-1.0)
        expected = -1.0 + 3.0 * np.exp(-w * k * PERIOD)
        assert filt.next_value == pytest.approx(expected, rel=1e-12)
    ahead = filt.next_value
    assert filt.step(5.0)[0] == ahead


def test_the_band_is_a_4th_order_butterworth():
    """The wave prediction's band: |H| of the Butterworth times the hold's sinc."""
    for f_hz, expected in ((2.0, 1.0 / math.sqrt(1 + (2 / 6) ** 8)), (12.0, 1 / math.sqrt(257))):
        band = ButterworthLowPass(4, 6.0, PERIOD)
        y, _ = run(band, np.sin(2 * math.pi * f_hz * np.arange(3000) * PERIOD))
        amplitude = 0.5 * np.ptp(y[1000:])
        hold = abs(math.sin(math.pi * f_hz * PERIOD) / (math.pi * f_hz * PERIOD))
        assert amplitude == pytest.approx(expected * hold, rel=0.02)


# ---------------------------------------------------------------- the convention
@pytest.mark.parametrize(("kind", "order", "cutoff_hz"), CASES)
def test_output_timing_hold_filters_do_not_feed_through_the_bilinear_one_does(
    kind, order, cutoff_hz
):
    filt, (b, _) = make(kind, order, cutoff_hz)
    impulse = np.zeros(5)
    impulse[0] = 1.0
    y, rate = run(filt, impulse)
    if kind == "bilinear":
        assert y[0] == pytest.approx(b[0], rel=1e-12) and y[0] > 0
    else:
        # y_0 = y(t_0) is what the (zero) past left; the input held from t_0 shows in
        # the value one period later (and, for order 1, in the slope at once)
        assert y[0] == 0.0 and y[1] > 0
        assert (rate[0] > 0) if order == 1 else (rate[0] == 0.0 and rate[1] > 0)


@pytest.mark.parametrize(("kind", "order", "cutoff_hz"), CASES)
def test_a_filter_starts_at_rest_at_zero_and_reset_starts_it_on_a_value(kind, order, cutoff_hz):
    filt, (b, _) = make(kind, order, cutoff_hz)
    y, _ = run(filt, np.full(3, 7.0))
    assert y[0] == pytest.approx(7.0 * b[0], abs=1e-12)  # not 7: the state was zero
    fresh, _ = make(kind, order, cutoff_hz)
    fresh.reset(7.0)
    y, rate = run(fresh, np.full(500, 7.0))
    assert y == pytest.approx(np.full(500, 7.0), rel=1e-9)
    if kind != "bilinear":
        assert np.max(np.abs(rate)) <= 1e-9 * 7.0 * 2 * math.pi * cutoff_hz


@pytest.mark.parametrize(("kind", "order", "cutoff_hz"), CASES)
def test_group_delay_is_the_measured_dc_group_delay(kind, order, cutoff_hz):
    filt, (b, a) = make(kind, order, cutoff_hz)
    # scipy's group delay of the reference transfer function near DC, in samples
    _, gd = scipy.signal.group_delay((b, a), w=[1e-6])
    assert filt.group_delay_s == pytest.approx(gd[0] * PERIOD, rel=1e-6)
    # and on a slow ramp in steady state the output lags by it
    steps = int(60 * filt.group_delay_s / PERIOD) + 200
    t = np.arange(steps) * PERIOD
    y, _ = run(filt, 0.3 * t)
    assert t[-1] - y[-1] / 0.3 == pytest.approx(filt.group_delay_s, rel=1e-6)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6])
def test_the_prototype_delay_and_the_half_period_of_the_hold(order):
    """Butterworth prototype: DC group delay 1/(ω_c·sin(π/2n)); sampled: + h/2, O(h²)."""
    cutoff_hz = 3.0
    wc = 2 * math.pi * cutoff_hz
    filt = ButterworthLowPass(order, cutoff_hz, PERIOD)
    assert filt.prototype_delay_s == pytest.approx(1 / (wc * math.sin(math.pi / (2 * order))))
    assert abs(filt.group_delay_s - filt.prototype_delay_s - PERIOD / 2) <= wc * PERIOD**2


# ---------------------------------------------------------------- properties
ZOH_ORDERS = st.integers(min_value=1, max_value=5)
CUTOFFS_HZ = st.floats(min_value=0.5, max_value=20.0)
SIGNALS = st.lists(st.floats(min_value=-1e3, max_value=1e3), min_size=1, max_size=40)


@settings(max_examples=40, deadline=None)
@given(order=ZOH_ORDERS, cutoff_hz=CUTOFFS_HZ, x1=SIGNALS, x2=SIGNALS, scale=st.floats(-5, 5))
def test_linear_and_time_invariant_from_rest(order, cutoff_hz, x1, x2, scale):
    n = max(len(x1), len(x2))
    u1, u2 = np.zeros(n), np.zeros(n)
    u1[: len(x1)], u2[: len(x2)] = x1, x2
    for kind in ("zoh", "bilinear"):

        def f(u, kind=kind):
            return run(make(kind, order, cutoff_hz)[0], u)

        y1, r1 = f(u1)
        y2, r2 = f(u2)
        y, r = f(scale * u1 + u2)
        tol = 1e-9 * (1 + abs(scale)) * (1 + np.max(np.abs(np.r_[u1, u2])))
        assert np.max(np.abs(y - (scale * y1 + y2))) <= tol
        if kind == "zoh":
            assert np.max(np.abs(r - (scale * r1 + r2))) <= tol * 2 * math.pi * cutoff_hz
        delayed, _ = f(np.r_[np.zeros(3), u1])
        assert np.max(np.abs(delayed[3:] - y1)) <= tol


@settings(max_examples=30, deadline=None)
@given(order=ZOH_ORDERS, cutoff_hz=CUTOFFS_HZ, value=st.floats(-1e3, 1e3))
def test_unit_dc_gain(order, cutoff_hz, value):
    """From rest, a constant input comes out whole (the slowest design settles in 20 s)."""
    for kind in ("zoh", "first", "bilinear"):
        filt, _ = make(kind, order, cutoff_hz)
        y, _ = run(filt, np.full(2000, value))
        assert y[-1] == pytest.approx(value, rel=1e-6, abs=1e-9)


# ---------------------------------------------------------------- the binomial window
@pytest.mark.parametrize("cutoff_hz", [2.0, 5.0, 10.0, 30.0])
def test_the_binomial_window_is_zero_phase_with_the_cos_power_response(cutoff_hz):
    w = binomial_weights(cutoff_hz, PERIOD)
    half = len(w) // 2
    m = np.arange(-half, half + 1)
    assert w.sum() == pytest.approx(1.0) and np.array_equal(w, w[::-1])
    for f_hz in np.linspace(0.0, 50.0, 26):
        response = np.sum(w * np.exp(-2j * np.pi * f_hz * PERIOD * m))  # centred
        assert abs(response.imag) <= 1e-12  # zero phase
        expected = math.cos(math.pi * f_hz * PERIOD) ** (2 * half)
        assert response.real == pytest.approx(expected, abs=1e-12)
        assert -1e-12 <= response.real <= 1.0 + 1e-12
    # the shortest window that reaches 1/√2 at the cut-off
    c = math.cos(math.pi * cutoff_hz * PERIOD)
    assert c ** (2 * half) <= 1 / math.sqrt(2) + 1e-12
    assert half == 1 or c ** (2 * (half - 1)) > 1 / math.sqrt(2)


# ---------------------------------------------------------------- bad designs
def test_bad_designs_are_refused_naming_the_value():
    with pytest.raises(ConfigError, match="cutoff 0"):
        FirstOrderLowPass(0, PERIOD)
    with pytest.raises(ConfigError, match="cutoff nan"):
        ButterworthLowPass(2, math.nan, PERIOD)
    with pytest.raises(ConfigError, match="order 0"):
        ButterworthLowPass(0, 1.0, PERIOD)
    with pytest.raises(ConfigError, match=r"period -0\.01"):
        ButterworthLowPass(2, 1.0, -PERIOD)
    with pytest.raises(ConfigError, match="Nyquist frequency 50 Hz"):
        BilinearLowPass2(60.0, PERIOD)
