"""Aarsnes & Shor (2018) off-bottom torsional model: a faithful numpy port of their code.

Source: repository Open-Source-Drilling-Community/Aarsnes-and-Shor-Torsional-Model,
``MAIN.m``, ``parameters_WellB.m`` and ``torsionalWaveStep.m`` (commit 75afae4), checked
line by line against the Python port of its pull request 1 (``python/*.py``).  Their
names are kept (``Palpha``, ``PThreshold``, ``p.f_tRat`` …) so the two read side by side.
It is independent of the plant (:mod:`plant_emulator.model`): it imports nothing of it, and
the plant imports nothing of it (the tests and ``drillbench perf plant`` do).

What was generalised: ``parameters_WellB`` hard-codes Well B's numbers; here
:class:`Parameters` takes them as arguments (its body is theirs) and
:func:`parameters_well_b` passes Well B's, so a second well runs through the same code.
:func:`run_main` is ``MAIN.m``'s loop (their PI, their set-point filter) without the
plots; :func:`run_open_loop` is the same loop with a given motor torque instead of the PI.

Quirks, kept on purpose (docs/plant/aarsnes-shor.md says what each does to the results):

* **Damping per grid.**  ``Pvf = dt·kt·(β+α)`` is already a speed change, yet it enters
  the update as ``dt·S`` with ``S = Pvf + …``: the damping is ``dt²·kt·2ω`` a sub-step,
  an effective ``ω_t = −k·ω`` with ``k = 2·kt·dt``, where ``dt`` is the *sub-step*
  (CFL-bound).  Their Well B (kt = 50, 1000 cells, 12 sub-steps of 10 ms) gets
  k = 2·50·(0.01/12) = 0.0833 1/s; halve the cells and k doubles.
* **Collar.**  ``p.Jc`` carries an extra factor π (``pi*sum(LcV.*pi.*(OD⁴−ID⁴)/32)``):
  the collar's polar moment is π times its section's.  The averages divide by
  ``sum(LcV)`` = 259.08 m while the collar is ``p.Lc`` = 230 m long.  The collar's waves
  travel at the pipe's ``c_t = sqrt(Gp/rho)`` while its torque (interface, output) is
  ``Jc·Gc·strain``: that is a collar of density ``rho·Gc/Gp`` (inertia ``Jc·rho·Gc/Gp``
  per metre) — except in the friction, which is divided by ``Jc·rho``.  So a stuck
  collar holds a torque gradient of up to ``(Gc/Gp)·C_thresProfile``: 9.8 % more than
  the torque-per-metre profile it is given, and than ``MAIN.m``'s analytic ``tauMax``.
* **Free bit end.**  ``CbetaPp1 = Calpha(end) − 2·tb·c_t/(Jc·Gc)`` with ``tb = 0``: no
  lumped BHA inertia and no bit torque; the bit is the last collar cell.
* **Stick/slip test.**  On the cell speed *before* the sub-step: below ``o_thres`` the
  friction is whatever holds the cell still, clipped at the static level (so a cell
  sliding slower than ``o_thres`` is braked at the *static* level); at or above it,
  ``f_tRat`` × static against the motion.  The static level ``P_thresProfile`` is
  ``g·sin(θ)·rho·A·r_o·mu``: weight in air (no buoyancy), no tension or dogleg term.
* **Grid.**  First-order upwind at CFL ``c_t·dt/dx`` = 0.99·(sub-steps wanted)/(ceil of
  it): 0.929 for Well B — numerical diffusion ``c_t·dx·(1−CFL)/2`` ≈ 250 m²/s.  The
  inclination is sampled at ``linspace(0, Lp, Pp)`` (spacing ``Lp/(Pp−1)``, the cell
  length is ``Lp/Pp``); the last pipe point and the first collar point are both at Lp.
* **Top drive.**  Explicit Euler on the pipe torque of the first cell *after* the
  update; the top boundary value ``α₀ = 2·Otd − β₁`` uses the speed before it.
* **PI** (``MAIN.m``): ``u = 38e3·(ω_sp − Otd) + 100e3·II`` with ``II`` the integral of
  the errors of the *previous* steps (updated after ``u``); no torque limit.  The
  set-point is filtered, ``ω_sp += (ω_stat − ω_sp)·dt/1 s``, from 0 at t = 0.
"""

from __future__ import annotations

import math

import numpy as np

# Well B (parameters_WellB.m): BHA components, m; pipe OD/ID, m; inclination profile
WELL_B = {
    "LcV": (48.700, 114.800, 56.700, 38.880),
    "ODV": (0.150473, 0.187322, 0.209550, 0.247280),
    "IDV": (0.096207, 0.098912, 0.071438, 0.123391),
    "Lc": 230.0,
    "pipe_OD": 0.146529,
    "pipe_ID": 0.123024,
    "MD_prof": (0, 500, 1600, 4000),
    "inc_prof": (0, 0, 60, 60),
    "Gp": 61e9,
    "Gc": 67e9,
    "rho": 7850.0,
    "I_TD": 2900.0,
    "kt": 50.0,
    "Pt": 1000,
}


class Parameters:
    """``parameters_WellB.m`` with the well's numbers as arguments (its body is theirs).

    Parameters
    ----------
    MD : float
        Measured depth of the bit, m.
    mu : float
        Static friction factor.
    fRat : float
        Ratio of kinetic to static friction.
    oThres : float
        Speed below which a cell is under the static inclusion, rad/s.
    well : dict
        The well's numbers, keys as in :data:`WELL_B` (lengths, diameters m; G Pa;
        rho kg/m³; I_TD kg·m²; kt as theirs; MD_prof m; inc_prof deg; Pt cells).
    """

    def __init__(self, MD: float, mu: float, fRat: float, oThres: float, well: dict) -> None:
        LcV = np.array(well["LcV"], dtype=float)
        ODV = np.array(well["ODV"], dtype=float)
        IDV = np.array(well["IDV"], dtype=float)

        # Averaged polar moment of inertia and cross sectional area for BHA
        self.Ac = np.sum(LcV * math.pi * ((ODV / 2) ** 2 - (IDV / 2) ** 2)) / np.sum(LcV)
        self.Jc = math.pi * np.sum(LcV * math.pi * (ODV**4 - IDV**4) / 32) / np.sum(LcV)
        self.Cro = np.sum(LcV * ODV / 2) / np.sum(LcV)

        # Pipe (their comments swap "inner" and "outer"; Pro is the outer radius)
        self.Pro = well["pipe_OD"] / 2
        self.Pri = well["pipe_ID"] / 2
        self.Jp = math.pi / 2 * (self.Pro**4 - self.Pri**4)
        self.Ap = math.pi * (self.Pro**2 - self.Pri**2)

        self.Gp = well["Gp"]
        self.Gc = well["Gc"]
        self.rho = well["rho"]
        self.I_TD = well["I_TD"]
        self.kt = well["kt"]

        # computed quantities
        self.c_t = math.sqrt(self.Gp / self.rho)

        # Length parameters
        self.Lc = well["Lc"]
        self.Lp = MD - self.Lc

        # Numerics params
        Pt = well["Pt"]
        self.Pp = round(Pt * self.Lp / (self.Lp + self.Lc))
        self.Pc = Pt - self.Pp

        self.xp = np.linspace(0, self.Lp, self.Pp)
        self.xc = self.Lp + np.linspace(0, self.Lc, self.Pc)

        # Inclination vectors
        MD_prof = np.array(well["MD_prof"], dtype=float)
        inc_prof = np.array(well["inc_prof"], dtype=float)
        self.PthetaVec = np.interp(self.xp, MD_prof, inc_prof) * math.pi / 180
        self.CthetaVec = np.interp(self.xc, MD_prof, inc_prof) * math.pi / 180

        # Coulomb friction params
        self.f_thres = mu
        self.f_tRat = fRat
        self.o_thres = oThres

        g = 9.81
        self.P_thresProfile = g * np.sin(self.PthetaVec) * self.rho * self.Ap * self.Pro * mu
        self.C_thresProfile = g * np.sin(self.CthetaVec) * self.rho * self.Ac * self.Cro * mu

        # MAIN.m: p.dt = .01
        self.dt = 0.01


def parameters_well_b(MD: float, mu: float, fRat: float, oThres: float) -> Parameters:
    """``parameters_WellB(MD, mu, fRat, oThres)``."""
    return Parameters(MD, mu, fRat, oThres, WELL_B)


def sub_steps(p: Parameters) -> tuple[int, float]:
    """Number of sub-steps in ``p.dt`` and their length, s (torsionalWaveStep.m's rule)."""
    dxp = p.Lp / p.Pp
    dtp = dxp / p.c_t * 0.99
    dxc = p.Lc / p.Pc
    dtc = dxc / p.c_t * 0.99
    n = math.ceil(p.dt / min(dtp, dtc))
    return n, p.dt / n


def effective_damping_per_s(p: Parameters) -> float:
    """The ``k`` of ``ω_t = −k·ω`` that their damping term amounts to, 1/s: 2·kt·dt."""
    return 2 * p.kt * sub_steps(p)[1]


def torsional_wave_step(p: Parameters, x0: np.ndarray, tau_Motor: float) -> np.ndarray:
    """``torsionalWaveStep.m``: advance the state ``x0`` by ``p.dt`` at motor torque
    ``tau_Motor`` (N·m).  State: pipe strain, collar strain, pipe speed, collar speed
    (per cell), top-drive speed (their comment says bit angular position: it is not).

    ``x0`` may carry a leading axis of runs (``tau_Motor`` one value per run): every
    operation acts along the cells, so each row evolves as it would alone.
    """
    dxp = p.Lp / p.Pp
    dxc = p.Lc / p.Pc
    n, dt = sub_steps(p)

    Pt = p.Pp + p.Pc
    fp = x0[..., 0 : p.Pp]
    fc = x0[..., p.Pp : Pt]
    op = x0[..., Pt : Pt + p.Pp]
    oc = x0[..., Pt + p.Pp : Pt + p.Pp + p.Pc]
    Otd = x0[..., 2 * Pt]

    # Compute Riemann invariants (the collar's with the pipe's c_t)
    Palpha = op + p.c_t * fp
    Pbeta = op - p.c_t * fp
    Calpha = oc + p.c_t * fc
    Cbeta = oc - p.c_t * fc
    for _ in range(n):
        op = 1 / 2 * (Pbeta + Palpha)
        oc = 1 / 2 * (Cbeta + Calpha)

        # Topside BC
        Palpha0 = -Pbeta[..., 0] + 2 * Otd

        # Bit rock interaction (off bottom: free end)
        tb = 0
        CbetaPp1 = Calpha[..., p.Pc - 1] - 2 * tb * p.c_t / (p.Jc * p.Gc)

        # Pipe - collar interface
        Zbar = p.Jc * p.Gc / (p.Jp * p.Gp)
        PbetaPp1 = 1 / (1 + Zbar) * (Palpha[..., p.Pp - 1] * (1 - Zbar) + 2 * Zbar * Cbeta[..., 0])
        Calpha0 = 1 / (1 + Zbar) * (2 * Palpha[..., p.Pp - 1] - Cbeta[..., 0] * (1 - Zbar))

        # Augment Riemann invariants with interface values
        Palpha_pad = np.concatenate((Palpha0[..., None], Palpha), axis=-1)
        Pbeta_pad = np.concatenate((Pbeta, PbetaPp1[..., None]), axis=-1)
        Calpha_pad = np.concatenate((Calpha0[..., None], Calpha), axis=-1)
        Cbeta_pad = np.concatenate((Cbeta, CbetaPp1[..., None]), axis=-1)

        # Source terms
        Pvf = dt * p.kt * (Pbeta + Palpha)  # Pipe viscous friction
        Cvf = dt * p.kt * (Cbeta + Calpha)

        # Pipe Coulomb inclusion as torque per meter source terms
        Pci = (
            Palpha / dt
            - 1 / dxp * p.c_t * np.diff(Palpha_pad)
            + Pbeta / dt
            + 1 / dxp * p.c_t * np.diff(Pbeta_pad)
            - 2 * Pvf
        ) / 2
        Pci = Pci * p.Jp * p.rho
        PThreshold = p.P_thresProfile
        PipeFc = (np.abs(op) < p.o_thres) * np.maximum(np.minimum(Pci, PThreshold), -PThreshold) + (
            np.abs(op) >= p.o_thres
        ) * np.sign(op) * PThreshold * p.f_tRat

        # Collar Coulomb inclusion as torque per meter source terms
        Cci = (
            Calpha / dt
            - 1 / dxc * p.c_t * np.diff(Calpha_pad)
            + Cbeta / dt
            + 1 / dxc * p.c_t * np.diff(Cbeta_pad)
            - 2 * Cvf
        ) / 2
        Cci = Cci * p.Jc * p.rho
        CThreshold = p.C_thresProfile
        CollarFc = (np.abs(oc) < p.o_thres) * np.maximum(
            np.minimum(Cci, CThreshold), -CThreshold
        ) + (np.abs(oc) >= p.o_thres) * np.sign(oc) * CThreshold * p.f_tRat

        # Riemann source terms
        S_P = Pvf + PipeFc / (p.Jp * p.rho)
        S_C = Cvf + CollarFc / (p.Jc * p.rho)

        # 1st order Upwind
        Palpha = Palpha - dt / dxp * p.c_t * np.diff(Palpha_pad) - dt * S_P
        Pbeta = Pbeta + dt / dxp * p.c_t * np.diff(Pbeta_pad) - dt * S_P
        Calpha = Calpha - dt / dxc * p.c_t * np.diff(Calpha_pad) - dt * S_C
        Cbeta = Cbeta + dt / dxc * p.c_t * np.diff(Cbeta_pad) - dt * S_C

        # Solve ODE for top drive
        tauTD = p.Jp * p.Gp / (2 * p.c_t) * (Palpha[..., 0] - Pbeta[..., 0])
        Otd = Otd + 1 / p.I_TD * dt * (tau_Motor - tauTD)

    x = np.zeros(np.shape(x0))
    x[..., 0 : p.Pp] = 1 / (2 * p.c_t) * (Palpha - Pbeta)
    x[..., p.Pp : Pt] = 1 / (2 * p.c_t) * (Calpha - Cbeta)
    x[..., Pt : Pt + p.Pp] = 1 / 2 * (Pbeta + Palpha)
    x[..., Pt + p.Pp : Pt + p.Pp + p.Pc] = 1 / 2 * (Cbeta + Calpha)
    x[..., 2 * Pt] = Otd
    return x


def basic_analytics(p: Parameters) -> tuple[float, float]:
    """``MAIN.m``'s "Basic analytics": ``(tauMax(1), tauMin)``, N·m.

    ``tauMax(1)`` is the torque-per-metre profile integrated (trapezoid on the points
    ``[xp; xc]``) over the string, the break-off torque they draw as a dashed line;
    ``tauMin = tauMax(1)·(1 − 2·(1 − fRat))`` the swing's lower line.
    """
    x = np.concatenate((p.xp, p.xc))[::-1]
    y = -np.concatenate((p.P_thresProfile, p.C_thresProfile))[::-1]
    tau_max = float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))
    return tau_max, tau_max * (1 - 2 * (1 - p.f_tRat))


def _record(p: Parameters, T1: float, runs: tuple[int, ...], motor) -> dict[str, np.ndarray]:
    """MAIN.m's time loop from rest over ``0:p.dt:T1``; ``motor(k, Otd)`` gives the torque.

    ``runs`` is ``()`` for one run or ``(n,)`` for n side by side.  Row k holds the state
    at ``t(k)`` and the motor torque over ``[t(k), t(k) + dt)``; arrays are ``(Nt, *runs)``.
    """
    t = np.arange(0.0, T1 + 0.5 * p.dt, p.dt)
    Nt = len(t)
    Pt = p.Pp + p.Pc
    x = np.zeros((*runs, 2 * Pt + 1))  # at rest, untwisted
    names = ("tau_motor", "omega_td", "omega_bit", "tau_td")
    rows = {name: np.empty((Nt, *runs)) for name in names}
    for k in range(Nt):
        Otd = x[..., 2 * Pt]
        u = motor(k, Otd)
        rows["tau_motor"][k] = u
        rows["omega_td"][k] = Otd
        rows["omega_bit"][k] = x[..., 2 * Pt - 1]  # the last collar cell
        rows["tau_td"][k] = x[..., 0] * p.Jp * p.Gp  # pipe torque of the first cell
        x = torsional_wave_step(p, x, u)
    rows["t"] = t
    return rows


def run_main(p: Parameters, omega_stat, T1: float) -> dict[str, np.ndarray]:
    """``MAIN.m``'s simulation under their PI towards ``omega_stat`` (rad/s) for ``T1`` s.

    ``omega_stat`` is one set-point or a 1-D array of them (runs side by side).  Returns
    arrays ``t`` (s), ``tau_motor`` (N·m), ``omega_td``, ``omega_bit`` (rad/s) and
    ``tau_td`` (pipe torque at the top, N·m), one row per ``p.dt``.
    """
    omega_stat = np.asarray(omega_stat, dtype=float)
    omega_sp = np.zeros(omega_stat.shape)
    II = np.zeros(omega_stat.shape)

    def pi(k: int, Otd: np.ndarray) -> np.ndarray:
        nonlocal omega_sp, II
        omega_sp = omega_sp + (omega_stat - omega_sp) / (1 / p.dt)
        u = (omega_sp - Otd) * 38e3 + II * 100e3
        II = II + p.dt * (omega_sp - Otd)
        return u

    return _record(p, T1, omega_stat.shape, pi)


def run_open_loop(p: Parameters, torque, T1: float) -> dict[str, np.ndarray]:
    """The same loop, one run, with the motor torque ``torque(t)`` (N·m) instead of the PI."""
    return _record(p, T1, (), lambda k, Otd: np.asarray(float(torque(k * p.dt))))
