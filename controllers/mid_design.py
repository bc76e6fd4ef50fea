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
``0 < α2 ≲ 130`` N·m·s³/rad here (exact condition for two sections in
:func:`difference_abscissa`), while the four conditions ask α2 ≈ 755-800: chains at
Re s ≈ +1.0 to +1.9 1/s (scenarios C, A), i.e. an unstable loop, confirmed by counting
roots (argument principle) and in simulation.  :func:`design_constrained` is the
numerical extension used instead ("auto"): α2 minimises the difference operator's
abscissa (≈ 113, chains at −0.30/−0.20/−0.13 1/s in A/B/C), and α0, α1 place a **triple**
real root s0 (three conditions): −0.61, −0.53, −0.46 1/s in A, B, C.  It is stable (no
root right of half the chain abscissa) but s0 is not dominant: the high-frequency chain
sits to its right, damped further in practice by the derivative filter.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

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
    """Solve the first ``powers`` conditions; the relative residual of the last one."""
    n = m.shape[-1]
    alpha = np.linalg.solve(m[..., :n, :], rhs[..., :n, None])[..., 0]
    last = (m[..., n, :] * alpha).sum(-1) - rhs[..., n]
    terms = np.abs(m[..., n, :] * alpha).sum(-1) + np.abs(rhs[..., n])
    return alpha, last / terms


def _gains_at(e: QuasiPolynomial, delay: float, s0: float) -> np.ndarray:
    m, rhs = _conditions(e, delay, s0)
    return _solve_and_residual(m, rhs)[0][0]


def _residual(e: QuasiPolynomial, delay: float, s0: np.ndarray) -> np.ndarray:
    """The fourth condition after the first three are met, relative to its terms."""
    m, rhs = _conditions(e, delay, s0)
    return _solve_and_residual(m, rhs)[1]


def _scan_roots(f, lo: float, hi: float, n: int = 2000) -> list[float]:
    """Roots of a vectorised scalar function on [lo, hi]: sign changes, then Brent."""
    zs = np.linspace(lo, hi, n)
    values = f(zs)
    return [
        float(brentq(lambda z: float(f(np.array([z]))[0]), a, b, xtol=1e-14))
        for a, b, fa, fb in zip(zs[:-1], zs[1:], values[:-1], values[1:], strict=True)
        if fa * fb < 0
    ]


def design_quadruple(
    string: StringParams, z_range: tuple[float, float] = (-20.0, -1e-3)
) -> MIDGains:
    """Gains with a root of multiplicity four at the right-most admissible real s0.

    Proposition 1 for one section; for several sections the paper's numerical
    extension (the same four conditions).

    Raises
    ------
    ValueError
        If no s0 with ``Z = t_tot·s0`` in ``z_range`` satisfies the four conditions.
    """
    delay = string.total_transport_time_s
    e = plant_quasi_polynomial(string)
    roots = _scan_roots(lambda z: _residual(e, delay, z / delay), *z_range)
    if not roots:
        raise ValueError("no real quadruple root of the MID conditions found")
    s0 = max(roots) / delay
    a0, a1, a2 = _gains_at(e, delay, s0)
    return MIDGains(float(a0), float(a1), float(a2), float(s0), delay)


def difference_operator(string: StringParams, alpha2_kgm2s: float) -> QuasiPolynomial:
    """The neutral (difference) part of L: the ``s²`` coefficients of each shifted term.

    Its root chains are where L's roots go as ``|Im s| → ∞``; the closed loop can only be
    stable if they lie in the left half-plane (strong stability, Hale & Verduyn Lunel).
    """
    e = plant_quasi_polynomial(string)
    terms = {k: [v[2] if len(v) > 2 else 0.0] for k, v in e.terms.items()}
    return QuasiPolynomial(terms) + QuasiPolynomial(
        {-2 * string.total_transport_time_s: [alpha2_kgm2s]}
    )


def difference_abscissa(string: StringParams, alpha2_kgm2s: float, grid: int = 1024) -> float:
    """Supremum of the real parts of the roots of :func:`difference_operator`, 1/s.

    Each shift is ``−2·Σ_{i∈S} t_i`` for a set S of sections, so the operator is a
    multi-affine polynomial ``p(z_1..z_N)`` in ``z_i = e^{−2 t_i s}``.  For incommensurate
    t_i the phases of the z_i fill the torus, so ``D`` has roots with real part c iff
    ``p = 0`` somewhere on ``|z_i| = e^{−2 t_i c}``: solving p for ``z_N`` (affine in it),
    iff ``|A(z')| − |z_N|·|B(z')|`` changes sign over the other phases (a grid).  ``-inf``
    when no root exists at any c (a retarded loop).
    """
    times = string.transport_times_s
    n = len(times)
    d = difference_operator(string, alpha2_kgm2s)
    subsets = {
        bits: -2 * sum(t for t, b in zip(times, bits, strict=True) if b)
        for bits in np.ndindex(*(2,) * n)
    }
    sums = sorted(subsets.values())
    if any(b - a < 1e-9 for a, b in itertools.pairwise(sums)):
        raise ValueError("commensurate section delays: use count_roots_right_of")
    coeff: dict[tuple[int, ...], float] = {}
    for shift, value in d.terms.items():
        match = [bits for bits, total in subsets.items() if abs(total - shift) < 1e-9]
        if not match:
            raise ValueError(f"shift {shift} of the difference operator is not a delay sum")
        coeff[match[0]] = float(value[0])
    # no root where the leading term outweighs all the others: an upper bound
    lead = abs(coeff[(0,) * n])
    others = [
        (abs(v), sum(t for t, b in zip(times, bits, strict=True) if b))
        for bits, v in coeff.items()
        if any(bits)
    ]
    upper = 0.0
    while sum(v * math.exp(-2 * t * upper) for v, t in others) >= lead:
        upper += 1.0 / min(times)
    # r_i = e^{-2 t_i c} stays below e^{40} over the range
    cs = np.linspace(upper, -15.0 / max(times), 40001)
    if n == 1:
        a, b = coeff[(0,)], coeff.get((1,), 0.0)
        return math.log(abs(b) / abs(a)) / (2 * times[0]) if b else -math.inf
    if n == 2:
        # p = a + b·z1 + c·z2 + d·z1·z2; a root with |z_i| = r_i exists iff
        # |a + b r1 e^{jθ}| = r2·|c + d r1 e^{jθ}| for some θ; both sides squared are
        # linear in cos θ, so iff it holds between θ = 0 and θ = π.  Above the largest
        # real part where one of the four signed versions at θ = 0, π vanishes there is
        # no root; at it there is one: that is the abscissa
        a, b = coeff.get((0, 0), 0.0), coeff.get((1, 0), 0.0)
        c, d = coeff.get((0, 1), 0.0), coeff.get((1, 1), 0.0)

        def edge(x: np.ndarray, k: int) -> np.ndarray:
            r1, r2 = np.exp(-2 * times[0] * x), np.exp(-2 * times[1] * x)
            sign_theta = 1.0 if k < 2 else -1.0
            sign_side = 1.0 if k % 2 == 0 else -1.0
            return a + sign_theta * b * r1 - sign_side * r2 * (c + sign_theta * d * r1)

        best = -math.inf
        for k in range(4):
            values = edge(cs, k)
            change = np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) <= 0)[0]
            if len(change):
                i = change[0]
                root = brentq(lambda x, k=k: float(edge(np.array([x]), k)[0]), cs[i + 1], cs[i])
                best = max(best, root)
        return float(best)
    phases = np.exp(1j * np.linspace(0, 2 * np.pi, grid, endpoint=False))
    mesh = np.meshgrid(*([phases] * (n - 1)), indexing="ij")

    def has_root(x: float) -> bool:
        # p = A + z_N·B: a root with real part x iff |A| = r_N |B| somewhere on the torus
        radii = [math.exp(-2 * t * x) for t in times]
        a_, b_ = np.zeros(mesh[0].shape, complex), np.zeros(mesh[0].shape, complex)
        for bits, value in coeff.items():
            term = np.full(mesh[0].shape, value, dtype=complex)
            for i in range(n - 1):
                if bits[i]:
                    term = term * (radii[i] * mesh[i])
            if bits[-1]:
                b_ += term
            else:
                a_ += term
        h = np.abs(a_) - radii[-1] * np.abs(b_)
        return bool(h.min() <= 0 <= h.max())

    for upper_c, lower_c in itertools.pairwise(cs[::20]):
        if has_root(lower_c):
            hi, lo = float(upper_c), float(lower_c)
            for _ in range(50):
                mid = 0.5 * (hi + lo)
                hi, lo = (hi, mid) if has_root(mid) else (mid, lo)
            return lo
    return -math.inf


def neutral_alpha2(string: StringParams) -> float:
    """The α2 that moves the difference operator's root chains furthest left."""
    d0 = difference_operator(string, 0.0)
    span = 2.0 * max(abs(v[0]) for v in d0.terms.values())
    grid = np.linspace(0.0, span, 121)
    values = [difference_abscissa(string, a) for a in grid]
    best = int(np.argmin(values))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    for _ in range(30):  # golden section on the bracket around the best grid point
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if difference_abscissa(string, m1) < difference_abscissa(string, m2):
            hi = m2
        else:
            lo = m1
    return float(0.5 * (lo + hi))


def design_constrained(
    string: StringParams,
    alpha2_kgm2s: float | None = None,
    z_range: tuple[float, float] = (-20.0, -1e-3),
) -> MIDGains:
    """α2 fixed for a stable neutral part; α0, α1 place a triple real root at s0.

    The multi-section variant used when the four-condition gains make the difference
    operator unstable (see :func:`design_mid`).
    """
    delay = string.total_transport_time_s
    e = plant_quasi_polynomial(string)
    a2 = neutral_alpha2(string) if alpha2_kgm2s is None else alpha2_kgm2s
    fixed = e + QuasiPolynomial.monomial(a2, 2, -2 * delay)

    def solve(s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, rhs = _conditions(fixed, delay, s0, powers=2, orders=3)
        return _solve_and_residual(m, rhs)

    roots = _scan_roots(lambda z: solve(z / delay)[1], *z_range)
    if not roots:
        raise ValueError("no real triple root of the constrained MID conditions found")
    s0 = max(roots) / delay
    a0, a1 = solve(np.array([s0]))[0][0]
    return MIDGains(float(a0), float(a1), float(a2), float(s0), delay)


@functools.lru_cache(maxsize=64)
def design_mid(string: StringParams, method: str = "auto") -> MIDGains:
    """MID gains for ``string``.

    Parameters
    ----------
    string : StringParams
        The string (the design is lossless).
    method : str
        ``"quadruple"``: the four conditions (Proposition 1 and the paper's numerical
        extension); ``"constrained"``: :func:`design_constrained`; ``"auto"``: the
        quadruple design unless its difference operator is unstable (then constrained).
    """
    if method == "quadruple":
        return design_quadruple(string)
    if method == "constrained":
        return design_constrained(string)
    if method != "auto":
        raise ValueError(f"unknown MID design method {method!r}")
    gains = design_quadruple(string)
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
