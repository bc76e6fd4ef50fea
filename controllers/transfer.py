"""The string's transfer functions as quasi-polynomials, for the model-based controllers.

Everything here is design-time model arithmetic on :class:`~plant_emulator.params.StringParams`
(the scenario's description), never on the plant.  Invariants and impedances as in
docs/background/observer.md.

Transfer matrix of one lossless section
---------------------------------------
With the invariants ``alpha = omega + tau/zeta`` (down at c) and ``beta = omega − tau/zeta``
(up at c), a section of transport time ``t`` gives, from its bottom end to its top end,
``alpha_top(t) = alpha_bot(t + t_i)`` and ``beta_top(t) = beta_bot(t − t_i)``; in the Laplace
domain, in ``(omega, tau)`` coordinates (continuous across junctions, so the junction
matrix is the identity):

    [omega_top]   [cosh(t s)         sinh(t s)/zeta] [omega_bot]
    [tau_top  ] = [zeta·sinh(t s)    cosh(t s)     ] [tau_bot  ]

This is the paper's ``D̄_i(s)`` (eqs 33-34) written in the physical variables, so the
junction coefficients of eqs 19-21 need not be carried (their printed ``Z`` is inverted).
At the bottom the lumped BHA with the bit off-bottom gives ``tau(L) = I_BHA·s·omega_DH``
(plus, optionally, the string's viscous damping lumped there, ``k_t·I_string·omega_DH``,
as the paper's d(t) of eq. 10 lumps it).  At the top ``u = I_TD·s·omega_TD + tau(0)``
(eq. 7), which is the paper's ``A(s)`` of eq. 37.  Products of ``e^{±t_i s}`` expand into
sums of shifted terms: :class:`QuasiPolynomial` keeps them as ``Σ p_m(s)·e^{λ_m s}``, so a
transfer applied to a smooth planned reference is a finite sum of shifted reference
values and derivatives (future values where ``λ_m > 0``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from bench.errors import ConfigError
from controllers.reference import ReferenceSchedule
from plant_emulator.params import StringParams

_SHIFT_TOLERANCE_S = 1e-9  # shifts closer than this are one (sums of the same t_i)


class QuasiPolynomial:
    """``Σ_m p_m(s)·exp(λ_m·s)``: polynomials in ``s`` times exponentials of shifts.

    Parameters
    ----------
    terms : mapping of float to sequence of float
        Shift ``λ`` in s -> polynomial coefficients in ascending powers of ``s``.
        A positive shift is a time advance (future values), a negative one a delay.
    """

    __slots__ = ("terms",)

    def __init__(self, terms: Mapping[float, Iterable[float]] | None = None) -> None:
        merged: dict[float, np.ndarray] = {}
        for shift, coeffs in sorted((terms or {}).items()):
            c = np.asarray(list(coeffs), dtype=float)
            # shifts are sums of transport times: merge those equal up to rounding
            key = next((k for k in merged if abs(k - shift) <= _SHIFT_TOLERANCE_S), None)
            if key is None:
                merged[float(shift)] = c
            else:
                merged[key] = _padd(merged[key], c)
        self.terms = {k: _trim(v) for k, v in sorted(merged.items()) if np.any(v != 0)}

    @classmethod
    def constant(cls, value: float) -> QuasiPolynomial:
        """The constant ``value``."""
        return cls({0.0: [value]})

    @classmethod
    def monomial(cls, coeff: float, power: int, shift: float = 0.0) -> QuasiPolynomial:
        """``coeff·s^power·exp(shift·s)``."""
        return cls({shift: [0.0] * power + [coeff]})

    def __add__(self, other: QuasiPolynomial) -> QuasiPolynomial:
        return QuasiPolynomial._from_pairs([*self.terms.items(), *other.terms.items()])

    @classmethod
    def _from_pairs(cls, pairs: list[tuple[float, np.ndarray]]) -> QuasiPolynomial:
        pairs = sorted(pairs, key=lambda p: p[0])
        merged: list[tuple[float, np.ndarray]] = []
        for shift, coeffs in pairs:
            if merged and abs(merged[-1][0] - shift) <= _SHIFT_TOLERANCE_S:
                merged[-1] = (merged[-1][0], _padd(merged[-1][1], coeffs))
            else:
                merged.append((shift, np.asarray(coeffs, dtype=float)))
        return cls(dict(merged))

    def __sub__(self, other: QuasiPolynomial) -> QuasiPolynomial:
        return self + other.scaled(-1.0)

    def __mul__(self, other: QuasiPolynomial) -> QuasiPolynomial:
        return QuasiPolynomial._from_pairs(
            [
                (k1 + k2, np.convolve(v1, v2))
                for k1, v1 in self.terms.items()
                for k2, v2 in other.terms.items()
            ]
        )

    def scaled(self, factor: float) -> QuasiPolynomial:
        """``factor`` times this quasi-polynomial."""
        return QuasiPolynomial({k: factor * v for k, v in self.terms.items()})

    def shifted(self, shift: float) -> QuasiPolynomial:
        """This times ``exp(shift·s)``."""
        return QuasiPolynomial({k + shift: v for k, v in self.terms.items()})

    def times_s(self, power: int = 1) -> QuasiPolynomial:
        """This times ``s^power`` (the time derivative of what it is applied to)."""
        return QuasiPolynomial(
            {k: np.concatenate([np.zeros(power), v]) for k, v in self.terms.items()}
        )

    @property
    def degree(self) -> int:
        """Highest power of ``s``."""
        return max((len(v) - 1 for v in self.terms.values()), default=0)

    @property
    def shifts(self) -> tuple[float, ...]:
        """The shifts ``λ_m``, ascending, s."""
        return tuple(self.terms)

    def __call__(self, s: complex, derivative: int = 0) -> complex:
        """Value (or the ``derivative``-th derivative in ``s``) at the complex point ``s``."""
        total = 0j
        for shift, coeffs in self.terms.items():
            # d^n/ds^n [p(s) e^{λs}] = Σ_j C(n,j) p^{(j)}(s) λ^{n-j} e^{λs}
            poly = np.polynomial.Polynomial(coeffs)
            acc = 0j
            for j in range(derivative + 1):
                pj = poly.deriv(j) if j else poly
                acc += math.comb(derivative, j) * pj(s) * shift ** (derivative - j)
            total += acc * np.exp(shift * s)
        return complex(total)

    def evaluate(self, s: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Vectorised :meth:`__call__` at an array of complex points."""
        s = np.asarray(s, dtype=complex)
        total = np.zeros_like(s)
        poly = np.polynomial.polynomial
        for shift, coeffs in self.terms.items():
            acc = np.zeros_like(s)
            for j in range(derivative + 1):
                pj = poly.polyder(coeffs, j) if j else coeffs
                acc += math.comb(derivative, j) * poly.polyval(s, pj) * shift ** (derivative - j)
            total += acc * np.exp(shift * s)
        return total

    def __repr__(self) -> str:
        parts = [
            f"({np.array2string(v, precision=4)})·e^({k:+.4f}s)" for k, v in self.terms.items()
        ]
        return "QuasiPolynomial(" + " + ".join(parts) + ")"


def _padd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(len(a), len(b))
    return np.pad(a, (0, n - len(a))) + np.pad(b, (0, n - len(b)))


def _trim(c: np.ndarray) -> np.ndarray:
    nz = np.nonzero(c)[0]
    return c[: nz[-1] + 1] if len(nz) else c[:1]


def _cosh_sinh(t: float) -> tuple[QuasiPolynomial, QuasiPolynomial]:
    return (
        QuasiPolynomial({t: [0.5], -t: [0.5]}),
        QuasiPolynomial({t: [0.5], -t: [-0.5]}),
    )


def string_inertia_kgm2(string: StringParams) -> float:
    """Rotational inertia of the pipe and collar sections, Σ J·rho·l, kg·m²."""
    return sum(s.inertia_per_length_kgm * s.length_m for s in string.sections)


@dataclass(frozen=True)
class StringTransfer:
    """Top-drive quantities per unit of downhole speed, as quasi-polynomials in ``s``.

    ``omega_td(s)·ω_DH(s)`` is the top-drive speed, ``tau_td`` the pipe torque at the top,
    ``torque`` the motor torque (the paper's ``A(s)``) that make the BHA follow ``ω_DH``
    exactly (lossless sections, lumped BHA, bit off-bottom, no disturbance).

    Parameters
    ----------
    omega_td, tau_td, torque : QuasiPolynomial
        The three transfers.
    """

    omega_td: QuasiPolynomial
    tau_td: QuasiPolynomial
    torque: QuasiPolynomial

    @classmethod
    def of(cls, string: StringParams, lumped_damping: bool = False) -> StringTransfer:
        """Build the transfers of ``string`` (see the module docstring).

        Parameters
        ----------
        string : StringParams
            The string description.
        lumped_damping : bool
            Lump the string's viscous damping ``k_t·I_string`` at the BHA.
        """
        damping = string.damping_per_s * string_inertia_kgm2(string) if lumped_damping else 0.0
        omega = QuasiPolynomial.constant(1.0)
        tau = QuasiPolynomial({0.0: [damping, string.bha_inertia_kgm2]})
        for section in reversed(string.sections):
            ch, sh = _cosh_sinh(section.transport_time_s)
            z = section.impedance_nms
            omega, tau = ch * omega + sh.scaled(1.0 / z) * tau, sh.scaled(z) * omega + ch * tau
        torque = omega.times_s().scaled(string.top_drive_inertia_kgm2) + tau
        return cls(omega, tau, torque)


class ShiftedSum:
    """Apply several quasi-polynomials to a reference in the time domain, sharing the work.

    Each output is ``Σ_m Σ_k p_{m,k}·r^{(k)}(t + λ_m)``; the reference values and
    derivatives at the distinct ``(λ_m, k)`` are computed once per call.

    Parameters
    ----------
    transfers : sequence of QuasiPolynomial
        The transfers to realise (at most third order in ``s``: the reference offers
        derivatives up to order 3).
    """

    def __init__(self, transfers: Iterable[QuasiPolynomial]) -> None:
        transfers = list(transfers)
        keys = sorted(
            {(shift, k) for q in transfers for shift, c in q.terms.items() for k in range(len(c))}
        )
        if any(k > 3 for _, k in keys):
            raise ValueError("a transfer needs a reference derivative above order 3")
        index = {key: i for i, key in enumerate(keys)}
        self.keys = tuple(keys)
        self.matrix = np.zeros((len(transfers), len(keys)))
        for row, q in enumerate(transfers):
            for shift, coeffs in q.terms.items():
                for k, c in enumerate(coeffs):
                    self.matrix[row, index[(shift, k)]] += c
        self.matrix.setflags(write=False)
        self._rows = [list(r) for r in self.matrix]
        self._span = (min(s for s, _ in keys), max(s for s, _ in keys)) if keys else (0.0, 0.0)

    @property
    def max_advance_s(self) -> float:
        """How far into the future of the reference the realisation looks, s."""
        return max((shift for shift, _ in self.keys), default=0.0)

    def __call__(self, reference: ReferenceSchedule, t_s: float) -> list[float]:
        """The outputs at time ``t_s`` for the planned reference."""
        lo, hi = self._span
        if reference.flat_on(t_s + lo, t_s + hi):
            # what the derivatives give where nothing moves, without asking each one
            level = reference.value(t_s + lo)
            values = [level if k == 0 else 0.0 for _, k in self.keys]
        else:
            values = [reference.derivative(t_s + shift, k) for shift, k in self.keys]
        return [sum(c * v for c, v in zip(row, values, strict=True)) for row in self._rows]


@functools.lru_cache(maxsize=64)
def first_torsional_frequency_rad_s(string: StringParams) -> float:
    """Lowest natural angular frequency of the string with a fixed (stiff) top drive, rad/s.

    The mode shape satisfies ``omega_TD = 0`` at the top with the BHA inertia at the bottom:
    the first positive root Ω of ``omega_td(jΩ) = 0`` (transfer-matrix method, lossless).
    ``omega_td(jΩ)`` is real for real Ω (cos terms on the diagonal, j·sin off it).

    Raises
    ------
    ConfigError
        No root below four times the whole string's quarter-wave frequency (no string the
        schema accepts has one; the scan is bounded either way).
    """
    w = StringTransfer.of(string).omega_td

    def f(omega: float) -> float:
        return w(1j * omega).real

    # the quarter-wave frequency of the whole string bounds the first root from above for
    # a uniform pipe; impedance steps move it, so the scan reaches four times as far
    upper = math.pi / (2 * string.total_transport_time_s)
    grid = np.linspace(1e-6, 4.0 * upper, 1600)
    values = w.evaluate(1j * grid).real
    if values[0] == 0.0:
        return float(grid[0])
    change = np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) <= 0)[0]
    if not len(change):
        raise ConfigError(
            "no torsional frequency found below four times the string's quarter-wave "
            f"frequency ({4.0 * upper:.4g} rad/s)"
        )
    i = int(change[0])
    if values[i + 1] == 0.0:
        return float(grid[i + 1])
    from scipy.optimize import brentq  # scipy costs ~0.3 s: only when tuning

    return float(brentq(f, grid[i], grid[i + 1], xtol=1e-12))


def friction_torque_nm(string: StringParams, static: bool) -> float:
    """Side-force friction torque of the whole string sliding (or breaking loose), N·m.

    ``∫_0^L r_o(x)·μ·F_N(x) dx`` with μ the static or kinetic factor: the surface torque
    that breaks the string loose (Aarsnes & Shor 2018) or the constant lumped disturbance
    d once every cell slides (paper §III-C).  Zero for a frictionless string.  The normal
    force is piecewise linear, so the trapezoid rule on its breakpoints is exact.
    """
    f = string.friction
    if f is None:
        return 0.0
    mu = f.mu_static if static else f.mu_kinetic
    total = 0.0
    depths = string.junction_depths_m
    md = np.asarray(f.normal_force.md_m, dtype=float)  # once, not a Python loop a section
    for section, top, bottom in zip(string.sections, depths[:-1], depths[1:], strict=True):
        x = np.concatenate(([top], md[(md > top) & (md < bottom)], [bottom]))
        fn = f.normal_force.at(x)
        total += section.outer_radius_m * mu * float(np.sum(0.5 * (fn[1:] + fn[:-1]) * np.diff(x)))
    return total
