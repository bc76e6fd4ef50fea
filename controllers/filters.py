"""The discrete filters of the control laws and the observer, all on one convention.

Convention (every steppable filter here follows it; the tests check each point)
--------------------------------------------------------------------------------
* **Timing.**  ``step(x)`` takes the input sample ``x_k`` of control step k and returns
  the output ``y_k`` of the same step: the sequence ``scipy.signal.lfilter(b, a, x)``
  gives for the filter's discrete transfer function ``H(z) = B(z)/A(z)``.  The
  hold-equivalent (ZOH) filters take ``x_k`` as held over ``[t_k, t_{k+1})`` and return
  ``y_k = y(t_k)``, the value the earlier inputs left: no direct feedthrough (b₀ = 0).
  Their rate output is ``ẏ(t_k⁺)``, the slope at the start of the period with ``x_k``
  held (for order 1 it depends on ``x_k``).  The bilinear filter feeds through (b₀ ≠ 0).
* **Start.**  At rest at zero (lfilter's zero initial conditions), so a filter is linear
  and time-invariant from its first sample.  ``reset(value)`` puts it in the steady state
  of a constant input ``value`` (output ``value``, rate 0): a caller that wants to start
  on a signal's first value says so at the call site.
* **Delay.**  ``group_delay_s`` is the DC group delay of ``H(z)``, ``−dφ/dω`` at ω → 0,
  in seconds: in steady state a slow ramp comes out that much later
  (``y_k = r·(t_k − group_delay_s)`` for ``x_k = r·t_k``).  A ZOH filter also states
  ``prototype_delay_s``, the DC group delay of its continuous prototype: the lag of its
  continuous output (value and rate over each period) behind the held input.  The
  sampled delay is that plus the hold's half period, up to O(h²).
* **Units.**  Cut-offs in Hz (the −3 dB point of the Butterworth prototype), periods and
  delays in s; outputs in the input's units, rates in those per second.

:func:`binomial_weights` is no steppable filter but a zero-phase window, applied centred
(the output at k is ``w @ x[k−M … k+M]``): group delay 0, real gain in [0, 1].
"""

from __future__ import annotations

import math

import numpy as np

from bench.errors import ConfigError


def _check_cutoff(cutoff_hz: float, period_s: float, what: str) -> None:
    if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ConfigError(f"{what}: cutoff {cutoff_hz!r} Hz: must be a positive frequency")
    if not (math.isfinite(period_s) and period_s > 0):
        raise ConfigError(f"{what}: period {period_s!r} s: must be positive")


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential (scaling and squaring with a Taylor series; small matrices)."""
    norm = float(np.max(np.sum(np.abs(m), axis=1)))
    squarings = max(0, math.ceil(math.log2(norm)) + 4) if norm > 0 else 0
    a = m / (2.0**squarings)
    out = np.eye(len(m))
    term = np.eye(len(m))
    for k in range(1, 20):
        term = term @ a / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


class ButterworthLowPass:
    """Butterworth low-pass of any order with its rate, exact for a held input (ZOH).

    Controllable canonical form of the analog prototype (poles
    ``ω_c·e^{jπ(2k+n−1)/(2n)}``, unit DC gain), discretised through the augmented matrix
    exponential.  Module convention: :meth:`step` returns ``(y(t_k), ẏ(t_k⁺))``.

    Parameters
    ----------
    order : int
        n (≥ 1).
    cutoff_hz : float
        −3 dB frequency of the prototype, Hz.
    period_s : float
        Sample period h, s.
    """

    __slots__ = (
        "_ad",
        "_bd",
        "_c",
        "_ca",
        "_cb",
        "_rest",
        "_x",
        "group_delay_s",
        "prototype_delay_s",
    )

    def __init__(self, order: int, cutoff_hz: float, period_s: float) -> None:
        if order < 1:
            raise ConfigError(f"Butterworth order {order!r}: must be >= 1")
        _check_cutoff(cutoff_hz, period_s, f"Butterworth low-pass of order {order}")
        wc = 2.0 * math.pi * cutoff_hz
        k = np.arange(1, order + 1)
        den = np.poly(wc * np.exp(1j * math.pi * (2 * k + order - 1) / (2 * order))).real
        a = np.zeros((order, order))
        a[0] = -den[1:]
        a[1:, :-1] = np.eye(order - 1)
        b = np.zeros(order)
        b[0] = 1.0
        c = np.zeros(order)
        c[-1] = wc**order  # unit gain at DC
        aug = np.zeros((order + 1, order + 1))
        aug[:order, :order] = a * period_s
        aug[:order, order] = b * period_s
        e = _expm(aug)
        self._c = c
        self._ca, self._cb = c @ a, float(c @ b)  # the rate, ẏ = c·(A·x + b·u)
        self._ad, self._bd = e[:order, :order], e[:order, order]
        self._rest = np.linalg.solve(-a, b)  # steady state per unit of constant input
        self._x = np.zeros(order)
        # H(z) = c (zI − A_d)⁻¹ b_d: −H'(1)/H(1) periods
        once = np.linalg.solve(np.eye(order) - self._ad, self._bd)
        twice = np.linalg.solve(np.eye(order) - self._ad, once)
        #: DC group delay of the sampled filter, s (module convention).
        self.group_delay_s = float(c @ twice) / float(c @ once) * period_s
        #: DC group delay of the analog prototype, s (den[-2]/den[-1]: the numerator is
        #: a constant).
        self.prototype_delay_s = float(den[-2] / den[-1])

    def reset(self, value: float = 0.0) -> None:
        """Put the filter in the steady state of the constant input ``value``."""
        self._x = self._rest * value

    def step(self, x: float) -> tuple[float, float]:
        """Take ``x_k`` (held over the coming period); return ``(y(t_k), ẏ(t_k⁺))``."""
        state = self._x
        y = float(self._c @ state)
        rate = float(self._ca @ state) + self._cb * x
        self._x = self._ad @ state + self._bd * x
        return y, rate


class FirstOrderLowPass:
    """:class:`ButterworthLowPass` of order 1 in scalar arithmetic (for per-step use).

    ``τ·ẏ = x − y`` with ``τ = 1/(2π f_c)``, exact for an input held over the period:
    ``H(z) = g·z⁻¹/(1 − (1 − g)·z⁻¹)``, ``g = 1 − e^{−h/τ}``.  Same convention and the
    same numbers as the general class, at a fraction of its cost per step (no numpy).

    Parameters
    ----------
    cutoff_hz : float
        −3 dB frequency of the prototype, Hz.
    period_s : float
        Sample period h, s.
    """

    __slots__ = ("_gain", "_rate_per_s", "_y", "group_delay_s", "prototype_delay_s")

    def __init__(self, cutoff_hz: float, period_s: float) -> None:
        _check_cutoff(cutoff_hz, period_s, "first-order low-pass")
        self._rate_per_s = 2.0 * math.pi * cutoff_hz
        self._gain = -math.expm1(-self._rate_per_s * period_s)
        self._y = 0.0
        #: DC group delay of the sampled filter, s: h/g (module convention).
        self.group_delay_s = period_s / self._gain
        #: DC group delay of the analog prototype, τ, s.
        self.prototype_delay_s = 1.0 / self._rate_per_s

    def reset(self, value: float = 0.0) -> None:
        """Put the filter in the steady state of the constant input ``value``."""
        self._y = value

    def step(self, x: float) -> tuple[float, float]:
        """Take ``x_k`` (held over the coming period); return ``(y(t_k), ẏ(t_k⁺))``."""
        y = self._y
        self._y = y + self._gain * (x - y)
        return y, self._rate_per_s * (x - y)

    @property
    def next_value(self) -> float:
        """``y(t_{k+1})``: where the output goes once :meth:`step` took ``x_k`` (for a
        smoothed value used within the step that took its input)."""
        return self._y


class BilinearLowPass2:
    """Second-order Butterworth low-pass by the bilinear transform (prewarped).

    ``scipy.signal.butter(2, cutoff_hz, fs=1/h)``, run in transposed direct form II
    (lfilter's own form).  It feeds through (b₀ ≠ 0); its DC group delay is that of the
    prewarped prototype, ``√2·h/(2·tan(π f_c h))`` (≈ ``√2/(2π f_c)``): for smooth
    signals the filter acts as that delay.

    Parameters
    ----------
    cutoff_hz : float
        −3 dB frequency, Hz (below the Nyquist frequency).
    period_s : float
        Sample period h, s.
    """

    __slots__ = ("_a1", "_a2", "_b0", "_b1", "_b2", "_s1", "_s2", "group_delay_s")

    def __init__(self, cutoff_hz: float, period_s: float) -> None:
        _check_cutoff(cutoff_hz, period_s, "bilinear low-pass")
        if not cutoff_hz < 0.5 / period_s:
            raise ConfigError(
                f"cutoff {cutoff_hz!r} Hz must lie between 0 and the Nyquist frequency "
                f"{0.5 / period_s:g} Hz"
            )
        k = math.tan(math.pi * cutoff_hz * period_s)
        q = math.sqrt(2.0)
        norm = 1.0 / (1.0 + q * k + k * k)
        self._b0 = k * k * norm
        self._b1 = 2.0 * self._b0
        self._b2 = self._b0
        self._a1 = 2.0 * (k * k - 1.0) * norm
        self._a2 = (1.0 - q * k + k * k) * norm
        self._s1 = 0.0
        self._s2 = 0.0
        #: DC group delay, s (module convention): the prewarped prototype's √2/ω_a,
        #: ω_a = 2k/h, which the bilinear map keeps at DC.
        self.group_delay_s = q * period_s / (2.0 * k)

    def reset(self, value: float = 0.0) -> None:
        """Put the filter in the steady state of the constant input ``value``."""
        # steady state of DF2T: y = x = value; s1 = value - b0 x, s2 = b2 x - a2 y
        self._s1 = value * (1.0 - self._b0)
        self._s2 = value * (self._b2 - self._a2)

    def step(self, x: float) -> float:
        """Take ``x_k``; return ``y_k``."""
        y = self._b0 * x + self._s1
        self._s1 = self._b1 * x - self._a1 * y + self._s2
        self._s2 = self._b2 * x - self._a2 * y
        return y


def binomial_weights(cutoff_hz: float, period_s: float) -> np.ndarray:
    """Zero-phase binomial smoothing window with its −3 dB point at or below ``cutoff_hz``.

    The window ``C(2M, M+m)/4^M`` (m = −M … M), applied centred, has the real frequency
    response ``cos^{2M}(π f h)``; M is the smallest whole number that brings the gain at
    ``cutoff_hz`` to 1/√2 or below (at least 1).  Being real and between 0 and 1 it never
    turns a compensation into an amplification (``|1 − F| ≤ 1``), unlike a causal filter.

    Parameters
    ----------
    cutoff_hz : float
        Frequency where the gain must be 1/√2 or less, Hz.
    period_s : float
        Sample period h, s.

    Returns
    -------
    numpy.ndarray
        The 2M + 1 weights, oldest sample first (symmetric, summing to 1).
    """
    c = math.cos(math.pi * min(cutoff_hz * period_s, 0.5))
    half = 1 if c <= 0 else max(1, math.ceil(math.log(1 / math.sqrt(2)) / (2 * math.log(c))))
    w = np.array([math.comb(2 * half, k) for k in range(2 * half + 1)], dtype=float)
    return w / w.sum()
