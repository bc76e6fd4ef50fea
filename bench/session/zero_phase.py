"""A zero-phase second-order Butterworth high-pass of a record, without scipy.

What ``scipy.signal.sosfiltfilt(butter(2, wn, "highpass", output="sos"), x)`` computes
(odd padding of three filter lengths, each pass started in its steady state), for the
one filter the metrics use: importing ``scipy.signal`` costs a run 0.4–1.5 s natively
and minutes under the vcan VM's emulation, for a 2×2 solve and a biquad.
tests/bench/session/test_zero_phase.py holds it to scipy.
"""

from __future__ import annotations

import math

import numpy as np

#: Samples of odd padding at each end: scipy's default, three times the filter's taps.
PAD = 9


def butter2_highpass(wn: float) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """Coefficients ``(b0, b1, b2), (a1, a2)`` of a second-order Butterworth high-pass.

    Parameters
    ----------
    wn : float
        Corner over the Nyquist frequency, in (0, 1).

    The bilinear transform of the analogue prototype, pre-warped at the corner (as
    ``scipy.signal.butter``).
    """
    if not 0.0 < wn < 1.0:
        raise ValueError(f"corner {wn!r} of the Nyquist frequency: must be in (0, 1)")
    k = math.tan(math.pi * wn / 2.0)
    norm = 1.0 + math.sqrt(2.0) * k + k * k
    b0 = 1.0 / norm
    a1 = 2.0 * (k * k - 1.0) / norm
    a2 = (1.0 - math.sqrt(2.0) * k + k * k) / norm
    return (b0, -2.0 * b0, b0), (a1, a2)


def _biquad(
    b: tuple[float, float, float], a: tuple[float, float], x: list[float], z0: float, z1: float
) -> list[float]:
    """One pass of the biquad (direct form II transposed) from state ``(z0, z1)``."""
    b0, b1, b2 = b
    a1, a2 = a
    out: list[float] = []
    append = out.append  # a sample of the run each: the bound method looked up once
    for v in x:
        y = b0 * v + z0
        z0 = b1 * v - a1 * y + z1
        z1 = b2 * v - a2 * y
        append(y)
    return out


def highpass_zero_phase(x: np.ndarray, wn: float) -> np.ndarray:
    """``x`` through :func:`butter2_highpass` forwards then backwards (zero phase).

    Parameters
    ----------
    x : numpy.ndarray
        The record (1-D), any unit; longer than :data:`PAD` samples.
    wn : float
        Corner over the Nyquist frequency, in (0, 1).

    Returns
    -------
    numpy.ndarray
        The high-passed record, same length and unit.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or len(x) <= PAD:
        raise ValueError(f"a record of {x.shape} samples: needs one dimension, > {PAD} samples")
    b, a = butter2_highpass(wn)
    # Steady state for a unit step, (I - A) z = B (scipy.signal.lfilter_zi for a biquad).
    a1, a2 = a
    c0, c1 = b[1] - a1 * b[0], b[2] - a2 * b[0]
    zi0 = (c0 + c1) / (1.0 + a1 + a2)
    zi1 = c1 - a2 * zi0
    ext = np.concatenate((2 * x[0] - x[PAD:0:-1], x, 2 * x[-1] - x[-2 : -PAD - 2 : -1])).tolist()
    y = _biquad(b, a, ext, zi0 * ext[0], zi1 * ext[0])
    y.reverse()
    y = _biquad(b, a, y, zi0 * y[0], zi1 * y[0])
    y.reverse()
    return np.array(y[PAD:-PAD])
