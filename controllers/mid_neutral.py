"""The neutral part of MID's closed loop: its root chains, and the α2 that moves them left.

MID's closed loop ``L(s) = e^{−t_tot s}A(s) + (α0 + α1 s + α2 s²)·e^{−2 t_tot s}``
(controllers/mid_design.py) is a neutral quasi-polynomial: its roots of large modulus
follow those of the difference operator ``D``, the ``s²`` coefficients of L.  With
``z_i = e^{−2 t_i s}`` per section, every section's transfer matrix times ``e^{−t_i s}`` is
``½[[1+z_i, (1−z_i)/ζ_i], [ζ_i(1−z_i), 1+z_i]]`` (the cosh/sinh matrix of
controllers/transfer.py), so

    D(z) = I_TD·I_BHA·[M_1(z_1)···M_N(z_N)]_{12} + α2·z_1···z_N ,

a multi-affine polynomial in the z_i, built here section by section: sections of equal
or commensurate transport times stay separate variables.  That is the robust (strong)
sense of stability (Hale & Verduyn Lunel): the closed loop keeps its neutral chains in
the half-plane ``Re s < c`` for every small change of the transport times — what a
string whose lengths are known to a few metres needs, and what the plant's rounding of
lengths to whole cells does anyway — iff D has no zero with ``|z_i| = e^{−2 t_i c'}`` for
any ``c' ≥ c``, whatever the phases of the z_i.

The zero search (:func:`neutral_abscissa`).  Write ``D = A0 + w·A1 + v·(B0 + w·B1)`` with
``w``, ``v`` the last two sections' variables and A0…B1 polynomials in the others.  For
given phases of the others, ``v = −(A0 + w A1)/(B0 + w B1)`` is a Möbius map of w, and
``|A0 + wA1| = R·|B0 + wB1|`` has a solution on ``|w| = ρ`` iff

    |K| ≤ 2ρ·|Ā0·A1 − R²·B̄0·B1|,   K = |A0|² − R²|B0|² + ρ²(|A1|² − R²|B1|²)

(ρ, R the radii of w and v): the last two phases in closed form, a grid over the others
(none for two sections: exact; one for three).  The grid is what grows with the number
of sections, so it has a budget (:data:`POINTS_BUDGET`): the phases per section shrink
with N, and a string that would need fewer than :data:`MIN_PHASES` per section is
refused, naming the budget, rather than searched for minutes.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from bench.errors import ConfigError
from plant_emulator.params import StringParams

#: Phase points of the grid over the sections besides the last two (shared out per section).
GRID_POINTS_BUDGET = 1 << 12
#: Trial real parts of the scan, from the bound down (common to every α2 and grid point).
SCAN_POINTS = 48
#: Fewest grid phases per section the search accepts (below: refused, over budget).
MIN_PHASES = 6
#: Phases per section when the budget allows more (three sections: one grid axis).
MAX_PHASES = 1024
#: Refinement of the highest bracket: levels, and sub-brackets per level (8^14: the
#: abscissa to ~1e-13 of a scan step).
REFINE_LEVELS = 14
REFINE_SPLIT = 8
#: Trial α2 of the coarse search, and the golden-section steps after it.
ALPHA2_GRID = 25
ALPHA2_GOLDEN_STEPS = 20


@dataclass(frozen=True)
class MultiAffine:
    """``Σ_S c_S·Π_{i∈S} z_i``: coefficients by the set S, as bits over the sections."""

    n: int
    coeffs: dict[tuple[int, ...], float]

    @classmethod
    def constant(cls, n: int, value: float) -> MultiAffine:
        return cls(n, {(0,) * n: value})

    def __add__(self, other: MultiAffine) -> MultiAffine:
        out = dict(self.coeffs)
        for bits, value in other.coeffs.items():
            out[bits] = out.get(bits, 0.0) + value
        return MultiAffine(self.n, out)

    def __mul__(self, other: MultiAffine) -> MultiAffine:
        """Product of polynomials in disjoint variables (each z_i in at most one factor)."""
        out: dict[tuple[int, ...], float] = {}
        for (b1, v1), (b2, v2) in itertools.product(self.coeffs.items(), other.coeffs.items()):
            if any(x and y for x, y in zip(b1, b2, strict=True)):
                raise ValueError("MultiAffine product would square a variable")
            bits = tuple(x | y for x, y in zip(b1, b2, strict=True))
            out[bits] = out.get(bits, 0.0) + v1 * v2
        return MultiAffine(self.n, out)

    def scaled(self, factor: float) -> MultiAffine:
        return MultiAffine(self.n, {b: factor * v for b, v in self.coeffs.items()})


def _section_matrix(n: int, i: int, zeta: float) -> list[list[MultiAffine]]:
    """``½[[1+z_i, (1−z_i)/ζ], [ζ(1−z_i), 1+z_i]]``: a section's matrix times e^{−t_i s}."""
    off = tuple(1 if j == i else 0 for j in range(n))
    zero = (0,) * n
    plus = MultiAffine(n, {zero: 0.5, off: 0.5})
    minus = MultiAffine(n, {zero: 0.5, off: -0.5})
    return [[plus, minus.scaled(1.0 / zeta)], [minus.scaled(zeta), plus]]


def neutral_polynomial(string: StringParams, alpha2_kgm2s: float) -> MultiAffine:
    """D(z) of the module docstring, N·m·s³/rad."""
    n = len(string.sections)
    product = [
        [MultiAffine.constant(n, 1.0), MultiAffine.constant(n, 0.0)],
        [MultiAffine.constant(n, 0.0), MultiAffine.constant(n, 1.0)],
    ]
    for i, section in enumerate(string.sections):
        m = _section_matrix(n, i, section.impedance_nms)
        product = [
            [product[r][0] * m[0][c] + product[r][1] * m[1][c] for c in range(2)] for r in range(2)
        ]
    inertias = string.top_drive_inertia_kgm2 * string.bha_inertia_kgm2
    return product[0][1].scaled(inertias) + MultiAffine(n, {(1,) * n: alpha2_kgm2s})


def phases_per_section(n: int) -> int:
    """Grid phases per grid section for an N-section string (the budget shared out)."""
    if n <= 2:
        return 1
    return min(MAX_PHASES, math.floor(GRID_POINTS_BUDGET ** (1.0 / (n - 2)) + 1e-9))


def check_budget(n: int) -> None:
    """Refuse a string whose neutral-chain search would not fit :data:`GRID_POINTS_BUDGET`."""
    if n > 2 and phases_per_section(n) < MIN_PHASES:
        raise ConfigError(
            f"mid: the neutral root-chain search over {n} sections needs at least "
            f"{MIN_PHASES}^{n - 2} phase points, beyond its budget of {GRID_POINTS_BUDGET}; "
            f"the MID design handles up to {max_sections()} sections (merge sections of "
            "equal impedance, or use another law)"
        )


def max_sections() -> int:
    """The most sections the search's budget allows."""
    n = 2
    while phases_per_section(n + 1) >= MIN_PHASES:
        n += 1
    return n


def _contract(tensor: np.ndarray, z: list[np.ndarray]) -> np.ndarray:
    """``Σ_b tensor[b]·Π_k z_k^{b_k}`` on the product grid of the z_k, C-ordered, flat."""
    value = tensor
    for k, zk in enumerate(z):  # axis k holds bit k; replace it by the grid axis of z_k
        basis = np.stack([np.ones_like(zk), zk], axis=1)  # (phases, 2)
        value = np.moveaxis(np.tensordot(basis, value, axes=([1], [k])), 0, k)
    return np.asarray(value).ravel()


def _contract_each(tensor: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The same at separate points: ``z`` (grid sections, points) → (points,)."""
    value = np.broadcast_to(tensor, (z.shape[1], *tensor.shape)).astype(complex)
    for k in range(z.shape[0]):  # contract the leading bit axis each time
        value = value[:, 0] + np.expand_dims(z[k], tuple(range(1, value.ndim - 1))) * value[:, 1]
    return value


class NeutralSearch:
    """The chain abscissa of ``D(z; α2)`` for one string, any α2 (module docstring).

    D is split as ``A0 + w·A1 + v·(B0 + w·B1)``, w and v the last two sections'
    variables; α2 enters B1 alone (``α2·Π z_grid``).  The parts over the phase grid of the
    other sections at the scan's trial real parts do not depend on α2 and are computed
    once (:data:`SCAN_POINTS` × grid points); each α2 then costs a few element-wise
    operations, and the refinement runs on the grid points whose zero is the highest only.

    Parameters
    ----------
    string : StringParams
        Two sections or more.
    alpha2_max_kgm2s : float
        The largest |α2| to be asked (the scan starts above every chain up to it).
    """

    def __init__(self, string: StringParams, alpha2_max_kgm2s: float) -> None:
        n = len(string.sections)
        if n < 2:
            raise ValueError("NeutralSearch needs two sections or more")
        check_budget(n)
        poly = neutral_polynomial(string, 0.0)
        self.times = np.array(string.transport_times_s)
        self.grid_dims = n - 2
        per = phases_per_section(n)
        self.unit = np.exp(2j * np.pi * np.arange(per) / per)
        points = per**self.grid_dims
        self.phase_index = (
            np.array(np.unravel_index(np.arange(points), (per,) * self.grid_dims))
            if self.grid_dims
            else np.zeros((0, 1), dtype=int)
        )
        shape = (2,) * self.grid_dims
        self.tensors = {key: np.zeros(shape) for key in itertools.product((0, 1), (0, 1))}
        for bits, value in poly.coeffs.items():
            self.tensors[(bits[-2], bits[-1])][bits[:-2]] += value
        self.top_tensor = np.zeros(shape)
        self.top_tensor[(1,) * self.grid_dims] = 1.0  # Π z_grid: where α2 enters
        bound_poly = MultiAffine(poly.n, dict(poly.coeffs))
        all_ones = (1,) * n
        bound_poly.coeffs[all_ones] = abs(poly.coeffs.get(all_ones, 0.0)) + abs(alpha2_max_kgm2s)
        top = _upper_bound(bound_poly, self.times)
        self.bottom = -15.0 / float(max(self.times))
        self.trials = np.linspace(top, self.bottom, SCAN_POINTS)
        parts = [self._grid_parts(float(c)) for c in self.trials]
        #: per part, (trials, grid points): A0, A1, B0, B1 at α2 = 0, Π z_grid
        self.cached = [np.array(x) for x in zip(*parts, strict=True)]

    def _grid_parts(self, c: float) -> tuple[np.ndarray, ...]:
        radii = np.exp(-2.0 * self.times * c)
        z = [radii[k] * self.unit for k in range(self.grid_dims)]
        keys = ((0, 0), (1, 0), (0, 1), (1, 1))
        return (*(_contract(self.tensors[k], z) for k in keys), _contract(self.top_tensor, z))

    def _point_parts(self, c: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, ...]:
        radii = np.exp(-2.0 * self.times[:, None] * c[None, :])
        z = radii[: self.grid_dims] * self.unit[self.phase_index[:, points]]
        keys = ((0, 0), (1, 0), (0, 1), (1, 1))
        return (*(_contract_each(self.tensors[k], z) for k in keys),
                _contract_each(self.top_tensor, z))  # fmt: skip

    def _gap_psi(self, c, parts, alpha2: float) -> tuple[np.ndarray, np.ndarray]:
        """``ln|A0| − ln(ρ|A1|)`` (0 where the numerator's zero crosses the w circle, ψ =
        −∞ there) and ``ψ = ln m + 2 t_v c`` (≤ 0 iff D vanishes), per point.

        m is the least ``|v| = |A0 + wA1|/|B0 + wB1|`` over ``|w| = ρ = e^{−2 t_w c}``:
        the smaller root u of ``(|B0|² − ρ²|B1|²)²u² + (8ρ²·Re(a·b̄) − 2PQ)·u +
        (|A0|² − ρ²|A1|²)² = 0`` (``a = Ā0A1``, ``b = B̄0B1``, ``P = |A0|² + ρ²|A1|²``,
        ``Q = |B0|² + ρ²|B1|²``): ``|K| ≤ 2ρ|a − u·b|`` solved for u = |v|².
        """
        a0, a1, b0, b1, top = parts
        b1 = b1 + alpha2 * top
        rho2 = np.exp(-4.0 * self.times[-2] * c)
        # u and the gap are ratios: scale the four parts alike so that the squares and
        # their products stay in range (radii up to e^30 per section at the scan's bottom)
        rho = np.sqrt(rho2)
        scale = np.maximum.reduce([np.abs(a0), rho * np.abs(a1), np.abs(b0), rho * np.abs(b1)])
        scale = np.where(scale > 0.0, scale, 1.0)
        a0, a1, b0, b1 = a0 / scale, a1 / scale, b0 / scale, b1 / scale
        sa0, sa1, sb0, sb1 = (np.abs(x) ** 2 for x in (a0, a1, b0, b1))
        p, q = sa0 + rho2 * sa1, sb0 + rho2 * sb1
        cross = np.real((np.conj(a0) * a1) * np.conj(np.conj(b0) * b1))
        qa = (sb0 - rho2 * sb1) ** 2
        qb = 8.0 * rho2 * cross - 2.0 * p * q
        qc = (sa0 - rho2 * sa1) ** 2
        root = np.sqrt(np.maximum(qb * qb - 4.0 * qa * qc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            gap = 0.5 * (np.log(sa0) - np.log(sa1)) + 2.0 * self.times[-2] * c
            # the smaller root, in the form without cancellation (qb <= 0 here)
            u = np.where(qc > 0.0, 2.0 * qc / (root - qb), 0.0)
            psi = 0.5 * np.log(u) + 2.0 * self.times[-1] * c
        return gap, psi

    def abscissa(self, alpha2_kgm2s: float) -> float:
        """Supremum of the chains' real parts at this α2, 1/s; ``-inf`` if none is above
        ``−15/max t_i``."""
        c = self.trials[:, None]
        gap, psi = self._gap_psi(c, self.cached, alpha2_kgm2s)
        # ψ dips to −∞ where the numerator's zero crosses the w circle, a narrow dip a scan
        # can step over: the first trial past such a crossing (gap <= 0) brackets ψ's
        # largest zero as well as one where ψ <= 0 does
        event = (gap <= 0.0) | (psi <= 0.0)
        event[0] = False  # the bound: no zero above it
        hit = np.where(event.any(axis=0), event.argmax(axis=0), len(self.trials))
        best = int(hit.min())
        if best >= len(self.trials):
            return -math.inf
        points = np.nonzero(hit == best)[0]
        hi, lo = float(self.trials[best - 1]), float(self.trials[best])
        # narrow the bracket: sub-trials for the points still in the race, keeping the
        # highest sub-bracket with an event and the points that have one there
        for _ in range(REFINE_LEVELS):
            cs = np.linspace(hi, lo, REFINE_SPLIT + 1)[1:-1]
            if not len(points):
                break
            c2 = np.repeat(cs, len(points))
            each = np.tile(points, len(cs))
            gap_s, psi_s = self._gap_psi(c2, self._point_parts(c2, each), alpha2_kgm2s)
            sub = ((gap_s <= 0.0) | (psi_s <= 0.0)).reshape(len(cs), len(points))
            rows = np.nonzero(sub.any(axis=1))[0]
            if not len(rows):  # every event is in the last sub-bracket
                hi = float(cs[-1])
                continue
            first = int(rows[0])
            hi, lo = (float(cs[first - 1]) if first else hi), float(cs[first])
            points = points[sub[first]]
        return lo


def _upper_bound(poly: MultiAffine, times: np.ndarray) -> float:
    """A real part above which D has no zero: the constant term outweighs the rest."""
    lead = abs(poly.coeffs.get((0,) * poly.n, 0.0))
    others = [(abs(v), float(np.dot(bits, times))) for bits, v in poly.coeffs.items() if any(bits)]
    if lead == 0.0:
        raise ConfigError("mid: the string's neutral operator has no constant term")
    c = 0.0
    while sum(v * math.exp(-2.0 * t * c) for v, t in others) >= lead:
        c += 1.0 / float(min(times))
    return c


def neutral_abscissa(string: StringParams, alpha2_kgm2s: float) -> float:
    """Supremum of the real parts of the neutral root chains, 1/s (strong sense).

    ``-inf`` where D has no zero down to ``−15/max t_i`` (a retarded loop, or chains
    further left than matters).

    Raises
    ------
    ConfigError
        The string has more sections than the search's budget allows.
    """
    if len(string.sections) == 1:
        poly = neutral_polynomial(string, alpha2_kgm2s)
        a, b = poly.coeffs.get((0,), 0.0), poly.coeffs.get((1,), 0.0)
        t = string.transport_times_s[0]
        return math.log(abs(b) / abs(a)) / (2.0 * t) if b else -math.inf
    return NeutralSearch(string, abs(alpha2_kgm2s)).abscissa(alpha2_kgm2s)


def neutral_alpha2(string: StringParams) -> tuple[float, float]:
    """The α2 that moves the neutral root chains furthest left, and their abscissa then.

    A grid of :data:`ALPHA2_GRID` values over ``[0, 2·max |coefficient of D at α2 = 0|]``,
    then golden-section steps on the bracket of the best one: a fixed number of
    abscissas, on one :class:`NeutralSearch`.
    """
    span = 2.0 * max(abs(v) for v in neutral_polynomial(string, 0.0).coeffs.values())
    if len(string.sections) == 1:

        def abscissa(a2: float) -> float:
            return neutral_abscissa(string, a2)
    else:
        abscissa = NeutralSearch(string, span).abscissa
    grid = np.linspace(0.0, span, ALPHA2_GRID)
    values = [abscissa(float(a)) for a in grid]
    best = int(np.argmin(values))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    for _ in range(ALPHA2_GOLDEN_STEPS):
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if abscissa(m1) < abscissa(m2):
            hi = m2
        else:
            lo = m1
    alpha2 = float(0.5 * (lo + hi))
    found = abscissa(alpha2)
    if values[best] < found:  # a plateau the golden steps left: keep the grid's best
        alpha2, found = float(grid[best]), values[best]
    return alpha2, found
