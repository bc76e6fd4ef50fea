"""Reference trajectories for the downhole speed: the mollifier step and schedules of them.

The mollifier ``m`` (paper eqs 29-31) is the normalised integral of the bump function
``phi(xi) = exp(-1/(1 - xi²))`` on (-1, 1), mapped so that ``m(0) = 0`` and ``m(1) = 1``:

    m(u) = ∫_{-1}^{2u-1} phi(xi) dxi / ∫_{-1}^{1} phi(xi) dxi ,   u in [0, 1].

All its derivatives vanish at both ends, so a step from ``w0`` to ``w1`` starting at
``at_s`` and lasting ``ramp_s`` seconds is ``w0 + (w1 - w0)·m((t - at_s)/ramp_s)``.
The first derivatives are analytic; ``m`` itself is tabulated once (read-only, module
level) and interpolated with cubic Hermite polynomials on its analytic slope, which
keeps it accurate to ~1e-12.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bench.errors import ConfigError

_TABLE_POINTS = 4097


def _bump(xi: np.ndarray) -> np.ndarray:
    xi = np.asarray(xi, dtype=float)
    out = np.zeros_like(xi)
    inside = np.abs(xi) < 1.0
    out[inside] = np.exp(-1.0 / (1.0 - xi[inside] ** 2))
    return out


_U = np.linspace(0.0, 1.0, _TABLE_POINTS)


def _tabulate() -> tuple[np.ndarray, float]:
    """Cumulative integral of 2·phi(2u-1) on the table, and the bump's total integral."""
    # Gauss-Legendre on each table interval: the integrand is smooth, so this is exact
    # to rounding.
    nodes, weights = np.polynomial.legendre.leggauss(12)
    a, b = _U[:-1], _U[1:]
    mid, half = (a + b) / 2, (b - a) / 2
    u = mid[:, None] + half[:, None] * nodes[None, :]
    slope = 2.0 * _bump(2.0 * u - 1.0)
    pieces = (slope * weights[None, :]).sum(axis=1) * half
    table = np.concatenate([[0.0], np.cumsum(pieces)])
    return table / table[-1], float(table[-1])


_M_TABLE, _BUMP_NORM = _tabulate()
_M_TABLE.setflags(write=False)


def mollifier(u: float) -> float:
    """Smooth step m(u): 0 for u <= 0, 1 for u >= 1, C-infinity in between."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    h = _U[1] - _U[0]
    k = min(int(u / h), _TABLE_POINTS - 2)
    s = (u - _U[k]) / h
    m0, m1 = _M_TABLE[k], _M_TABLE[k + 1]
    d0, d1 = mollifier_derivative(_U[k], 1) * h, mollifier_derivative(_U[k + 1], 1) * h
    s2, s3 = s * s, s * s * s
    return (
        (2 * s3 - 3 * s2 + 1) * m0
        + (s3 - 2 * s2 + s) * d0
        + (-2 * s3 + 3 * s2) * m1
        + (s3 - s2) * d1
    )


def mollifier_derivative(u: float, order: int) -> float:
    """Derivative of order 1, 2 or 3 of m with respect to u (zero outside (0, 1))."""
    if order == 0:
        return mollifier(u)
    if not 0.0 < u < 1.0:
        return 0.0
    xi = 2.0 * u - 1.0
    q = 1.0 - xi * xi
    phi = math.exp(-1.0 / q)
    # d/dxi of exp(-1/q) with q = 1 - xi²: phi * (-2 xi / q²)
    g1 = -2.0 * xi / (q * q)
    if order == 1:
        return 2.0 * phi / _BUMP_NORM
    if order == 2:
        return 4.0 * phi * g1 / _BUMP_NORM
    if order == 3:
        # d/dxi [phi g1] = phi (g1² + g1'),  g1' = -2/q² - 8 xi²/q³
        g1p = -2.0 / (q * q) - 8.0 * xi * xi / (q * q * q)
        return 8.0 * phi * (g1 * g1 + g1p) / _BUMP_NORM
    raise ValueError(f"mollifier derivative order must be 0..3, got {order}")


@dataclass(frozen=True)
class ReferenceStep:
    """A smooth change of the downhole speed set-point.

    Parameters
    ----------
    at_s : float
        Time the change starts, s.
    to_rad_s : float
        Target speed after the change, rad/s.
    ramp_s : float
        Switching duration, s (0 gives a hard step).
    """

    at_s: float
    to_rad_s: float
    ramp_s: float

    def __post_init__(self) -> None:
        for name in ("at_s", "to_rad_s", "ramp_s"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"reference {name} must be finite")
        if self.ramp_s < 0 or self.at_s < 0:
            raise ConfigError(f"reference at_s and ramp_s must be >= 0, got {self}")


class ReferenceSchedule:
    """Downhole speed reference made of mollifier steps (rad/s); pure and stateless.

    Parameters
    ----------
    steps : sequence of ReferenceStep
        Changes in time order; the speed starts at ``initial_rad_s``.
    initial_rad_s : float
        Speed before the first change, rad/s.
    """

    def __init__(self, steps: Sequence[ReferenceStep], initial_rad_s: float = 0.0) -> None:
        self.steps = tuple(steps)
        self.initial_rad_s = float(initial_rad_s)
        for earlier, later in zip(self.steps, self.steps[1:], strict=False):
            if later.at_s < earlier.at_s:
                raise ConfigError("reference steps must be in time order (at_s increasing)")
        levels = [self.initial_rad_s, *(s.to_rad_s for s in self.steps)]
        self._deltas = tuple(b - a for a, b in itertools.pairwise(levels))
        # (at_s, ramp_s, delta) per change: what value() reads, without an attribute lookup
        # (it runs a few times every control step, and once per row of a run's table)
        self._plan = tuple(
            (s.at_s, s.ramp_s, d) for s, d in zip(self.steps, self._deltas, strict=True)
        )

    def value(self, t_s: float) -> float:
        """Reference speed at time ``t_s``, rad/s."""
        w = self.initial_rad_s
        for at_s, ramp_s, delta in self._plan:
            if t_s <= at_s:
                break
            w += delta * (1.0 if ramp_s == 0 else mollifier((t_s - at_s) / ramp_s))
        return w

    def derivative(self, t_s: float, order: int = 1) -> float:
        """Time derivative of the given order (1..3) at ``t_s``, rad/s^(order+1)."""
        if order == 0:
            return self.value(t_s)
        total = 0.0
        for at_s, ramp_s, delta in self._plan:
            if ramp_s == 0 or not at_s < t_s < at_s + ramp_s:
                continue
            u = (t_s - at_s) / ramp_s
            total += delta * mollifier_derivative(u, order) / ramp_s**order
        return total

    def flat_on(self, a_s: float, b_s: float) -> bool:
        """Whether the reference is flat on ``[a_s, b_s]``: :meth:`value` gives one number
        there and every :meth:`derivative` exactly 0.0 (no change under way, none starting).

        Lets a caller that needs many shifted values skip them where nothing moves
        (:class:`~controllers.transfer.ShiftedSum`).
        """
        for at_s, ramp_s, _ in self._plan:
            if b_s <= at_s:
                return True  # this change and every later one are still ahead
            # over for every point, by the tests value() and derivative() make
            over = (
                a_s > at_s if ramp_s == 0 else a_s >= at_s + ramp_s and (a_s - at_s) / ramp_s >= 1.0
            )
            if not over:
                return False
        return True

    def values(self, t_s: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`value` for an array of times, rad/s.

        :meth:`value` of each time, except where its answer is known without the loop
        (the same number): up to the first change the initial speed, and where every
        change is over (each factor exactly 1.0) the last level.
        """
        times = np.ravel(np.asarray(t_s, dtype=np.float64))
        out = np.full(times.shape, self.initial_rad_s)
        if self._plan:
            busy = ~(times <= self._plan[0][0])  # NaN too: value() says what it gives
            over = np.ones(times.shape, dtype=bool)
            for at_s, ramp_s, _ in self._plan:
                with np.errstate(invalid="ignore"):
                    done = (times > at_s) & (ramp_s == 0 or (times - at_s) / ramp_s >= 1.0)
                over &= done
            if over.any():
                out[over] = self._final_rad_s()
            rest = busy & ~over
            # floats, not numpy scalars
            out[rest] = [self.value(t) for t in times[rest].tolist()]
        return out.reshape(np.shape(t_s))

    def _final_rad_s(self) -> float:
        """:meth:`value` once every change is over: the same sums, each factor 1.0."""
        w = self.initial_rad_s
        for _, _, delta in self._plan:
            w += delta * 1.0
        return w

    def changes(self) -> list[tuple[float, float, float, float]]:
        """``(start_s, ramp_s, target_rad_s, delta_rad_s)`` per change, for the metrics."""
        return [
            (s.at_s, s.ramp_s, s.to_rad_s, d) for s, d in zip(self.steps, self._deltas, strict=True)
        ]
