"""The plant's time steps, compiled: transport, boundaries, junctions, coupling, friction.

:class:`plant_emulator.model.DrillStringPlant` calls :func:`advance` once per control
period (once per time step with drive dynamics); its module docstring says what a step
computes, this module only how.  Each step is two passes over the cells, in the order and
with the floating-point operations of the array formulation it replaced, so the results
are that formulation's to the bit.  Compiled with numba: ahead of time into an extension
module a run loads without numba (:mod:`plant_emulator.compiled`), or just in time and
cached on disk (``cache=True``) where that module cannot be built (docs/performance.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from plant_emulator.kernel_args import DAMPING, DT, H_BHA, H_TOP, I_TD, OMEGA_C, ZETA_TOP


@njit(cache=True, inline="always")
def friction_change(w: float, half_static: float, half_kinetic: float, omega_c: float) -> float:
    """Speed change side-force friction makes in one half step of one cell, rad/s.

    In the static band (``|w| <= omega_c``) whatever holds the cell still, up to
    ``half_static``; above it ``half_kinetic`` against the motion, never more than the
    speed itself.
    """
    speed = abs(w)
    if speed <= omega_c:
        return min(max(w, -half_static), half_static)
    return np.copysign(min(half_kinetic, speed), w)


@njit(cache=True)
def friction_projection(
    omega_star: np.ndarray, static_dw: np.ndarray, kinetic_dw: np.ndarray, omega_c_rad_s: float
) -> np.ndarray:
    """:func:`friction_change` of each cell (arrays of speeds and limits, rad/s)."""
    out = np.empty_like(omega_star)
    for i in range(omega_star.shape[0]):
        out[i] = friction_change(omega_star[i], static_dw[i], kinetic_dw[i], omega_c_rad_s)
    return out


@njit(cache=True)
def advance(
    alpha: np.ndarray,
    beta: np.ndarray,
    half_source: np.ndarray,
    stuck: np.ndarray,
    steps: int,
    torque_nm: float,
    omega_td_rad_s: float,
    omega_dh_rad_s: float,
    scalars: np.ndarray,
    junction_cells: np.ndarray,
    junction_coefficients: np.ndarray,
    half_static_dw: np.ndarray,
    half_kinetic_dw: np.ndarray,
    face_weight: np.ndarray,
    has_source: bool,
    friction: bool,
    coupling: bool,
) -> tuple[float, float, float, bool]:
    """Advance the plant's state in place by ``steps`` time steps of the torque ``torque_nm``.

    Parameters
    ----------
    alpha, beta, half_source : ndarray of float64
        The invariants and the explicit half of the last source per cell, rad/s (changed).
    stuck : ndarray of bool
        The cells static friction held in the last step (changed).
    steps : int
        Time steps to take.
    torque_nm : float
        Motor torque applied at the top over every step, N·m.
    omega_td_rad_s, omega_dh_rad_s : float
        Top-drive and BHA speeds, rad/s.
    scalars : ndarray
        ``dt``, the top drive's and the BHA's trapezoidal coupling per half step, the top
        impedance, the top drive's inertia, the implicit damping factor and ``omega_c``
        (indices in :mod:`plant_emulator.kernel_args`).
    junction_cells : ndarray of int64, shape (J, 2)
        Per junction: last cell above, first cell below.
    junction_coefficients : ndarray, shape (J, 4)
        Per junction: transmission and reflection coefficients (``junction_coefficients``).
    half_static_dw, half_kinetic_dw, face_weight : ndarray
        With friction: each half step's static and kinetic speed-change capacity per cell,
        rad/s, and the coupling weight of each face between two cells (0: uncoupled).
    has_source, friction, coupling : bool
        Whether there is damping or friction, friction, and a coupled face.

    Returns
    -------
    tuple
        Top-drive speed, BHA speed, rad/s; the pipe torque at the top (mid-step), N·m;
        whether the invariants are all finite.
    """
    n = alpha.shape[0]
    dt = scalars[DT]
    h_top, h_bha = scalars[H_TOP], scalars[H_BHA]
    zeta_top, i_td = scalars[ZETA_TOP], scalars[I_TD]
    damping, omega_c = scalars[DAMPING], scalars[OMEGA_C]
    n_junctions = junction_cells.shape[0]
    arrivals = np.empty((n_junctions, 2))
    tau_td = 0.0
    for _ in range(steps):
        # explicit half of the last source, then transport by one cell
        if has_source:
            beta_top = beta[0] - half_source[0]
            alpha_bottom = alpha[n - 1] - half_source[n - 1]
            for j in range(n_junctions):
                e, s = junction_cells[j, 0], junction_cells[j, 1]
                arrivals[j, 0] = alpha[e] - half_source[e]
                arrivals[j, 1] = beta[s] - half_source[s]
            for i in range(n - 1, 0, -1):
                alpha[i] = alpha[i - 1] - half_source[i - 1]
            for i in range(n - 1):
                beta[i] = beta[i + 1] - half_source[i + 1]
        else:
            beta_top = beta[0]
            alpha_bottom = alpha[n - 1]
            for j in range(n_junctions):
                arrivals[j, 0] = alpha[junction_cells[j, 0]]
                arrivals[j, 1] = beta[junction_cells[j, 1]]
            for i in range(n - 1, 0, -1):
                alpha[i] = alpha[i - 1]
            for i in range(n - 1):
                beta[i] = beta[i + 1]

        # top drive and BHA (trapezoidal), junctions
        w_old = omega_td_rad_s
        w_new = (w_old * (1 - h_top) + dt * (torque_nm + zeta_top * beta_top) / i_td) / (1 + h_top)
        w_mid = 0.5 * (w_old + w_new)
        alpha[0] = 2 * w_mid - beta_top
        omega_td_rad_s = w_new
        tau_td = zeta_top * (w_mid - beta_top)
        v_old = omega_dh_rad_s
        v_new = (v_old * (1 - h_bha) + 2 * h_bha * alpha_bottom) / (1 + h_bha)
        beta[n - 1] = (v_old + v_new) - alpha_bottom
        omega_dh_rad_s = v_new
        for j in range(n_junctions):
            a_in, b_in = arrivals[j, 0], arrivals[j, 1]
            c = junction_coefficients[j]
            alpha[junction_cells[j, 1]] = c[0] * a_in + c[1] * b_in
            beta[junction_cells[j, 0]] = c[2] * a_in + c[3] * b_in

        if not has_source:
            continue
        # sources: coupling flux, friction inclusion, implicit damping, one pass.
        # flux_i flows from cell i+1 into cell i; it reads the stuck flags of the last
        # step, which the pass overwrites only behind it.
        flux_before = 0.0  # the face above cell i
        w_next = 0.5 * (alpha[0] + beta[0])
        for i in range(n):
            w = w_next
            loss = 0.0
            if coupling:
                flux = 0.0
                if i < n - 1:
                    w_next = 0.5 * (alpha[i + 1] + beta[i + 1])
                    flux = (w_next - w) * face_weight[i]
                    if stuck[i] or stuck[i + 1]:
                        flux = 0.0
                loss = flux_before - flux if i > 0 else 0.0 - flux
                flux_before = flux
                w -= loss
            elif i < n - 1:
                w_next = 0.5 * (alpha[i + 1] + beta[i + 1])
            if friction:
                change = friction_change(w, half_static_dw[i], half_kinetic_dw[i], omega_c)
                stuck[i] = change == w and half_static_dw[i] > 0
                h = w - change
            else:
                h = w
            h *= damping  # ω_new
            h = w - h  # the implicit half: ω* − ω_new
            half_source[i] = h
            if coupling:
                h = h + loss
            alpha[i] -= h
            beta[i] -= h
    finite = True
    for i in range(n):
        if not np.isfinite(alpha[i]):
            finite = False
    return omega_td_rad_s, omega_dh_rad_s, tau_td, finite
