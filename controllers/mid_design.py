"""MID (multiplicity-induced dominancy) gains of the neutral time-delay design, and checks.

Paper §IV.  Multiplying the motor-torque transfer (eq. 37) ``u = A(s)·ω_DH`` by
``e^{−t_tot s}`` removes every advance; the law (43)

    u(t) = −(α0 + α1 s + α2 s²)·e^{−t_tot s}·ω_DH

(downhole speed, acceleration and jerk delayed by the total transport time t_tot) closes
the loop on the quasi-polynomial

    L(s) = e^{−t_tot s}·A(s) + (α0 + α1 s + α2 s²)·e^{−2 t_tot s} .

For one section ``2·e^{−t s}A(s) = P(s) − P̃(s)e^{−2ts}`` with
``P = ζ + (I_TD+I_BHA)s + (I_TD I_BHA/ζ)s²`` and ``P̃ = ζ − (I_TD+I_BHA)s + (I_TD I_BHA/ζ)s²``
(eq. 42 with ζ = JG/c).  The gains are found here by imposing a root of multiplicity four,
``L(s0) = L'(s0) = L''(s0) = L'''(s0) = 0``: for a trial s0 the first three conditions are
a 3×3 linear solve for (α0, α1, α2); the fourth is then a scalar equation in s0, solved by
bracketing.  (The printed gain formulas (45) are garbled; this derivation replaces them.)
For one section the s0 equation reduces (normalising ``z = 2t(s − s0)``, eqs 46-47) to
the quadratic in ``Z = t·s0``

    4Z² + (12 + 4tζΣ)Z + 6 + 6tζΣ + 4t²ζ²/(I_TD I_BHA) = 0,   Σ = 1/I_TD + 1/I_BHA,

(the corrected eq. 44), with ``ρ = 6 + 4Z + 2tζΣ``; s0 = Z1/t for the right root Z1 is
dominant when ``2√3 < ρ < 4`` (Proposition 1).  With the paper's inertias and pipe that
holds up to ~900 m of pipe (600 m: ρ = 3.71); a 1500 m pipe gives ρ = 4.80: the quadruple
root still exists and the loop is stable, but a neutral root chain lies to its right.

Several sections (the paper: "we solve the problem numerically, assuming Proposition 1
extends").  The same four conditions still have a real solution, but for pipe + collar it
does not stabilise: the neutral (difference) part of L, the ``s²`` coefficients
``a_S·e^{−2 Σ_{i∈S} t_i s}`` over sets S of sections, is a multi-affine polynomial in
``z_i = e^{−2 t_i s}`` whose root chains stay in the left half-plane only for
``0 < α2 ≲ 130`` N·m·s³/rad here (:func:`difference_abscissa`, the search of
controllers/mid_neutral.py: exact for two sections, any number of sections and equal or
commensurate transport times within a budget), while the four conditions ask α2 ≈ 755-800: chains at
Re s ≈ +1.0 to +1.9 1/s (scenarios C, A), i.e. an unstable loop, confirmed by counting
roots (argument principle) and in simulation.  :func:`design_constrained` is the
numerical extension used instead ("auto"): α2 minimises the difference operator's
abscissa (≈ 113, chains at −0.30/−0.20/−0.13 1/s in A/B/C), and α0, α1 place a **triple**
real root s0 (three conditions): −0.61, −0.53, −0.46 1/s in A, B, C.  It is stable (no
root right of half the chain abscissa) but s0 is not dominant: the high-frequency chain
sits to its right, damped further in practice by the derivative filter.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import plant_emulator.params
from bench.errors import ConfigError
from controllers import mid_neutral, transfer
from controllers.design_cache import remembered
from controllers.mid_neutral import check_budget, neutral_abscissa, neutral_alpha2
from controllers.transfer import QuasiPolynomial, StringTransfer
from plant_emulator.params import StringParams


@dataclass(frozen=True)
class MIDGains:
    """Gains of law (43) and the root they place.

    Parameters
    ----------
    alpha0_nms : float
        Gain on the delayed downhole speed error, N·m·s/rad.
    alpha1_kgm2 : float
        Gain on its rate, N·m·s²/rad (kg·m²).
    alpha2_kgm2s : float
        Gain on its second derivative, N·m·s³/rad.
    s0_per_s : float
        The quadruple real root, 1/s (negative: the decay rate of the closed loop).
    delay_s : float
        The delay of the law, t_tot, s.
    """

    alpha0_nms: float
    alpha1_kgm2: float
    alpha2_kgm2s: float
    s0_per_s: float
    delay_s: float

    @property
    def q(self) -> QuasiPolynomial:
        """``(α0 + α1 s + α2 s²)·e^{−2 t_tot s}``, the law's part of L."""
        return QuasiPolynomial(
            {-2 * self.delay_s: [self.alpha0_nms, self.alpha1_kgm2, self.alpha2_kgm2s]}
        )


def plant_quasi_polynomial(string: StringParams) -> QuasiPolynomial:
    """``e^{−t_tot s}·A(s)`` of the lossless string (shifts in [−2 t_tot, 0])."""
    transfer = StringTransfer.of(string, lumped_damping=False)
    return transfer.torque.shifted(-string.total_transport_time_s)


def closed_loop(string: StringParams, gains: MIDGains) -> QuasiPolynomial:
    """The closed-loop characteristic quasi-polynomial L(s)."""
    return plant_quasi_polynomial(string) + gains.q


def _conditions(
    e: QuasiPolynomial, delay: float, s0: np.ndarray, powers: int = 3, orders: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Per s0: the matrix of the law's basis derivatives (orders × powers) and the
    right-hand side ``−e^{(k)}(s0)``, both scaled by ``e^{2 t s0}`` (vectorised in s0)."""
    s0 = np.atleast_1d(np.asarray(s0, dtype=float))
    scale = np.exp(2 * delay * s0)
    basis = [QuasiPolynomial.monomial(1.0, j, -2 * delay) for j in range(powers)]
    m = np.stack(
        [np.stack([b.evaluate(s0, k).real * scale for b in basis], -1) for k in range(orders)],
        -2,
    )
    rhs = np.stack([-e.evaluate(s0, k).real * scale for k in range(orders)], -1)
    return m, rhs


def _solve_and_residual(m: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve the first ``powers`` conditions; the relative residual of the last one (NaN
    where the conditions are singular at that s0)."""
    n = m.shape[-1]
    square = m[..., :n, :]
    singular = np.abs(np.linalg.det(square)) <= 1e-300
    square = np.where(singular[..., None, None], np.eye(n), square)
    alpha = np.linalg.solve(square, rhs[..., :n, None])[..., 0]
    last = (m[..., n, :] * alpha).sum(-1) - rhs[..., n]
    terms = np.abs(m[..., n, :] * alpha).sum(-1) + np.abs(rhs[..., n])
    with np.errstate(invalid="ignore", divide="ignore"):
        residual = np.where(singular, np.nan, last / terms)
    return alpha, residual


def _gains_at(e: QuasiPolynomial, delay: float, s0: float) -> np.ndarray:
    m, rhs = _conditions(e, delay, s0)
    return _solve_and_residual(m, rhs)[0][0]


def _residual(e: QuasiPolynomial, delay: float, s0: np.ndarray) -> np.ndarray:
    """The fourth condition after the first three are met, relative to its terms."""
    m, rhs = _conditions(e, delay, s0)
    return _solve_and_residual(m, rhs)[1]


#: Trial points of the s0 scans (Z = t_tot·s0 on the z range), a fixed budget.
ROOT_SCAN_POINTS = 2000


def _scan_roots(f, lo: float, hi: float, n: int = ROOT_SCAN_POINTS) -> list[float]:
    """Roots of a vectorised scalar function on [lo, hi]: sign changes, then Brent."""
    from scipy.optimize import brentq  # scipy.optimize costs ~0.5 s: only when MID designs

    zs = np.linspace(lo, hi, n)
    values = f(zs)
    roots = []
    for a, b, fa, fb in zip(zs[:-1], zs[1:], values[:-1], values[1:], strict=True):
        if np.isfinite(fa) and np.isfinite(fb) and fa * fb < 0:
            g = lambda z: float(f(np.array([z]))[0])  # noqa: E731
            try:
                roots.append(float(brentq(g, a, b, xtol=1e-14, maxiter=200)))
            except (ValueError, RuntimeError):  # not a clean sign change at full precision
                continue
    return roots


def design_quadruple(
    string: StringParams, z_range: tuple[float, float] = (-20.0, -1e-3)
) -> MIDGains:
    """Gains with a root of multiplicity four at the right-most admissible real s0.

    Proposition 1 for one section; for several sections the paper's numerical
    extension (the same four conditions).

    Raises
    ------
    ConfigError
        If no s0 with ``Z = t_tot·s0`` in ``z_range`` satisfies the four conditions.
    """
    delay = string.total_transport_time_s
    e = plant_quasi_polynomial(string)
    roots = _scan_roots(lambda z: _residual(e, delay, z / delay), *z_range)
    if not roots:
        raise ConfigError(
            "mid: no real s0 with t_tot·s0 in [-20, 0) gives a root of multiplicity four "
            "(the quadruple design does not exist for this string)"
        )
    s0 = max(roots) / delay
    a0, a1, a2 = _gains_at(e, delay, s0)
    return MIDGains(float(a0), float(a1), float(a2), float(s0), delay)


def difference_abscissa(string: StringParams, alpha2_kgm2s: float) -> float:
    """Supremum of the real parts of the neutral root chains, 1/s (strong sense: robust to
    small changes of the transport times; :func:`controllers.mid_neutral.neutral_abscissa`)."""
    return neutral_abscissa(string, alpha2_kgm2s)


def design_constrained(
    string: StringParams,
    alpha2_kgm2s: float | None = None,
    z_range: tuple[float, float] = (-20.0, -1e-3),
) -> MIDGains:
    """α2 fixed for a stable neutral part; α0, α1 place a triple real root at s0.

    The multi-section variant used when the four-condition gains make the difference
    operator unstable (see :func:`design_mid`).

    Raises
    ------
    ConfigError
        No α2 puts the neutral chains in the left half-plane (``Re s < 0``: MID cannot
        hold this string), or no real triple root exists with that α2.
    """
    delay = string.total_transport_time_s
    e = plant_quasi_polynomial(string)
    if alpha2_kgm2s is None:
        a2, abscissa = neutral_alpha2(string)
        if not abscissa < 0:
            raise ConfigError(
                f"mid: no jerk gain α2 puts this string's neutral root chains in the left "
                f"half-plane (best α2 = {a2:.4g} N·m·s³/rad leaves them at Re s = "
                f"{abscissa:+.3g} 1/s): MID's loop on ω_DH one transport time back cannot "
                "be made stable here"
            )
    else:
        a2 = alpha2_kgm2s
    fixed = e + QuasiPolynomial.monomial(a2, 2, -2 * delay)

    def solve(s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, rhs = _conditions(fixed, delay, s0, powers=2, orders=3)
        return _solve_and_residual(m, rhs)

    roots = _scan_roots(lambda z: solve(z / delay)[1], *z_range)
    if not roots:
        raise ConfigError(
            f"mid: with α2 = {a2:.4g} N·m·s³/rad no real s0 with t_tot·s0 in [-20, 0) gives "
            "a triple root (the constrained design does not exist for this string)"
        )
    s0 = max(roots) / delay
    a0, a1 = solve(np.array([s0]))[0][0]
    return MIDGains(float(a0), float(a1), float(a2), float(s0), delay)


def design_mid(string: StringParams, method: str = "auto") -> MIDGains:
    """MID gains for ``string`` (:func:`_design`), remembered per string and method — a
    refusal too, so a string MID cannot hold costs its search once."""
    outcome = _design_memo(string, method)
    if isinstance(outcome, ConfigError):
        raise ConfigError(str(outcome))
    return outcome


#: The code a design comes from (the disk cache's key: controllers/design_cache.py).
_SOURCES = (
    Path(__file__),
    Path(mid_neutral.__file__),
    Path(transfer.__file__),
    Path(plant_emulator.params.__file__),
)


@functools.lru_cache(maxsize=64)
def _design_memo(string: StringParams, method: str) -> MIDGains | ConfigError:
    def compute() -> dict[str, Any]:
        try:
            return {k: float(v) for k, v in dataclasses.asdict(_design(string, method)).items()}
        except ConfigError as err:
            return {"refused": str(err)}

    # the same dict whether computed or read back: the same floats either way
    outcome = remembered("mid", repr((string, method)), _SOURCES, compute)
    if "refused" in outcome:
        return ConfigError(outcome["refused"])
    return MIDGains(**outcome)


def _design(string: StringParams, method: str = "auto") -> MIDGains:
    """MID gains for ``string``.

    Parameters
    ----------
    string : StringParams
        The string (the design is lossless).
    method : str
        ``"quadruple"``: the four conditions (Proposition 1 and the paper's numerical
        extension); ``"constrained"``: :func:`design_constrained`; ``"auto"``: the
        quadruple design unless it does not exist or its difference operator is
        unstable (then constrained).

    Raises
    ------
    ConfigError
        No design of the method exists for this string, or the neutral-chain search is
        beyond its budget (:func:`controllers.mid_neutral.check_budget`); the message
        says which.
    """
    if method == "quadruple":
        return design_quadruple(string)
    if method == "constrained":
        return design_constrained(string)
    if method != "auto":
        raise ConfigError(f"mid: unknown design method {method!r}")
    check_budget(len(string.sections))
    try:
        gains = design_quadruple(string)
    except ConfigError:
        return design_constrained(string)
    if len(string.sections) == 1 or difference_abscissa(string, gains.alpha2_kgm2s) < 0:
        return gains
    return design_constrained(string)


def single_section_closed_form(string: StringParams) -> tuple[float, float, float]:
    """``(Z1, Z2, ρ)`` of Proposition 1 (corrected eq. 44 and ρ) for a one-section string."""
    if len(string.sections) != 1:
        raise ValueError("the closed form is for one section")
    t = string.total_transport_time_s
    z = string.sections[0].impedance_nms
    i_td, i_bha = string.top_drive_inertia_kgm2, string.bha_inertia_kgm2
    sigma = 1 / i_td + 1 / i_bha
    a, b = 4.0, 12 + 4 * t * z * sigma
    c = 6 + 6 * t * z * sigma + 4 * t * t * z * z / (i_td * i_bha)
    disc = b * b - 4 * a * c
    if disc < 0:
        raise ValueError("R(Z) has no real roots: Proposition 1 does not apply")
    z1 = (-b + math.sqrt(disc)) / (2 * a)
    z2 = (-b - math.sqrt(disc)) / (2 * a)
    rho = 6 + 4 * z1 + 2 * t * z * sigma
    return z1, z2, rho


def normalised(rho: float, z: complex) -> complex:
    """The normalised quasi-polynomial L̃(z) of eq. 46."""
    return (
        z * z
        + (rho - 6) * z
        - 3 * rho
        + 12
        + ((rho / 2 - 1) * z * z + (2 * rho - 6) * z + 3 * rho - 12) * np.exp(-z)
    )


def count_roots_right_of(
    q: QuasiPolynomial,
    sigma_left: float,
    sigma_right: float,
    omega_max: float,
    points_per_side: int = 20000,
) -> int:
    """Number of roots of ``q`` in the rectangle ``(sigma_left, sigma_right) × (−Ω, Ω)``.

    The argument principle: the winding number of ``q`` along the rectangle's boundary,
    from the unwrapped phase on a fine polygon (refined where the phase moves fast).
    """
    corners = [
        complex(sigma_left, -omega_max),
        complex(sigma_right, -omega_max),
        complex(sigma_right, omega_max),
        complex(sigma_left, omega_max),
    ]
    total = 0.0
    for a, b in zip(corners, [*corners[1:], corners[0]], strict=True):
        total += _phase_change(q, a, b, points_per_side)
    return round(total / (2 * math.pi))


def _phase_change(q: QuasiPolynomial, a: complex, b: complex, n: int) -> float:
    s = a + (b - a) * np.linspace(0.0, 1.0, n)
    values = q.evaluate(s)
    if np.any(values == 0):
        raise ValueError("a root lies on the contour")
    steps = np.angle(values[1:] / values[:-1])
    big = np.abs(steps) > 0.5
    if np.any(big):  # refine the segments where the phase moves fast
        total = float(steps[~big].sum())
        for i in np.nonzero(big)[0]:
            total += _phase_change(q, s[i], s[i + 1], 64)
        return total
    return float(steps.sum())
