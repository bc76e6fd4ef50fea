"""The drillstring plant: multi-section torsional waves with distributed Coulomb friction.

Model (docs/background/model.md: the paper's eqs 2-28 with its typos corrected).  Per
section, Riemann invariants ``alpha = omega + tau/zeta`` (travels down at c) and
``beta = omega − tau/zeta`` (travels up) obey ``alpha_t + c alpha_x = −S``,
``beta_t − c beta_x = −S`` with the source ``S = k_t·omega + F/(J·rho)``;
``omega = (alpha + beta)/2``, ``tau = zeta(alpha − beta)/2``.

Numerics
--------
* **Exact transport.**  Every section's cell length is ``c_i·dt``, so one time step moves
  each invariant exactly one cell (CFL = 1): no numerical diffusion, wave arrival times
  exact to the step.  The step is ``dt = control_period / m`` with the integer ``m``
  that brings the total cell count closest to ``grid.cells``; each section then gets
  ``n_i = max(1, round(t_i/dt))`` cells, i.e. **its length is rounded to a whole number
  of cells** (error at most half a cell, ``c_i·dt/2``; :attr:`Grid.effective_lengths_m`
  reports the lengths simulated).  A control period is always a whole number of steps.
* **Boundaries.**  Top drive ``I_TD ω̇ = u − zeta_1(ω − beta(0))`` and lumped BHA
  ``I_BHA ω̇ = zeta_N(alpha(L) − ω)`` are integrated with the trapezoidal rule, and the
  reflected invariant uses the same mid-step speed (``alpha(0) = 2ω_mid − beta(0)``).
  With that pairing the discrete energy is conserved exactly when u = 0 and there is no
  friction or damping (tests/plant check it).  Junctions transmit and reflect with the
  coefficients of docs/background/model.md, which conserve power exactly.
* **Sources** (damping and side-force friction) are integrated with the trapezoidal rule
  *along the characteristics*: each invariant carries half of the source of the cell it
  leaves (explicit) and takes half of the source of the cell it enters (implicit).  A
  plain splitting (transport, then source in place) would let the torque diffuse through
  a stuck region at a rate ``c²·dt/2`` (about 100 m in a second here); with the
  trapezoidal pairing the torque held by a stuck region stays put, as ``tau_t = −JG ω_x``
  demands.  The implicit half is the friction inclusion, a projection per cell: with
  ``ω*`` the cell speed after transport and the explicit half, ``Δ_s = dt·r_o·μ_s·F_N/(J·rho)``
  and ``Δ_k`` likewise with μ_k, if ``|ω*| <= ω_c`` static friction holds the cell
  (``ω = 0`` exactly when ``|ω*| <= Δ_s/2``, else it slows by ``Δ_s/2``); otherwise kinetic
  friction slows it by ``Δ_k/2``; damping's half is implicit too.  Friction changes speed
  only, never torque.  A stuck cell is exactly still: the string cannot creep.
* **Cell coupling.**  With exact transport the cells at time step n split into two
  interleaved sets (``i + n`` even or odd) that exchange nothing but at junctions and
  ends; the per-cell stick/slip rule lets them drift apart, and neighbouring cells then
  alternate (a line at ``1/(2·dt)`` in the top torque).  So before the friction step, the
  speeds of neighbouring cells that both bear side force, lie in one section and both
  slid in the last step exchange ``coupling/4`` of their difference (a momentum flux:
  angular momentum kept, torque untouched, energy only lost).  That damps the sets'
  difference by ``coupling`` a step and is a shear viscosity ``coupling·c·dx/4`` on the
  resolved waves; a frictionless string, a stuck region and the cells without side
  force keep exact transport.  Why this coupling and this size: docs/plant/cell-coupling.md.
* **Drive.**  Without drive dynamics the top drive's torque is the command, held for the
  period.  With them (:class:`~plant_emulator.params.DriveParams`) the command passes
  through the drive's limits, slew and torque loop (:mod:`plant_emulator.drive`), integrated
  exactly over each time step; the top-drive update takes the torque's mean over the step.
  The output's ``tau_motor_nm`` is then the mean torque applied over the control period,
  ``tau_command_nm`` the command (docs/plant/drive-dynamics.md).

The time steps run compiled: :mod:`plant_emulator.kernel`, built ahead of time by
:mod:`plant_emulator.compiled` (docs/performance.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.errors import ConfigError, InputError, SimulationError
from bench.units import NS_PER_S
from plant_emulator import kernel_args
from plant_emulator.compiled import advance_function
from plant_emulator.drive import Drive
from plant_emulator.params import DriveParams, StringParams, junction_coefficients

__all__ = [
    "CELL_COUPLING",
    "DrillStringPlant",
    "Grid",
    "PlantOutput",
    "PlantState",
    "Profile",
    "junction_coefficients",
    "make_grid",
]

#: Default cell coupling: the share of the speed difference of two neighbouring sliding
#: cells removed in a step is ``CELL_COUPLING`` for the alternating pattern (the module
#: docstring; docs/plant/cell-coupling.md for the choice of 0.1).
CELL_COUPLING = 0.1


@dataclass(frozen=True)
class Grid:
    """Space-time discretisation of a string (see the module docstring for the rule)."""

    dt_s: float
    substeps_per_period: int
    cells: tuple[int, ...]
    effective_lengths_m: tuple[float, ...]

    @property
    def total_cells(self) -> int:
        """Number of cells along the whole string."""
        return sum(self.cells)


def make_grid(string: StringParams, period_s: float, cells: int = 500) -> Grid:
    """Choose the time step and cells per section for a control period.

    Parameters
    ----------
    string : StringParams
        The string to discretise.
    period_s : float
        Control period, s; the time step divides it exactly.
    cells : int
        Wanted total number of cells (the result is the closest the rule allows).
    """
    if not (math.isfinite(period_s) and period_s > 0):
        raise ConfigError(f"control period must be > 0, got {period_s!r}")
    if cells < 1:
        raise ConfigError(f"grid.cells must be >= 1, got {cells!r}")
    times = string.transport_times_s

    def counts(m: int) -> tuple[int, ...]:
        dt = period_s / m
        return tuple(max(1, round(t / dt)) for t in times)

    guess = max(1, round(cells * period_s / sum(times)))
    candidates = [m for m in (guess - 1, guess, guess + 1) if m >= 1]
    m = min(candidates, key=lambda k: (abs(sum(counts(k)) - cells), k))
    dt = period_s / m
    n = counts(m)
    lengths = tuple(k * s.wave_speed_m_s * dt for k, s in zip(n, string.sections, strict=True))
    return Grid(dt_s=dt, substeps_per_period=m, cells=n, effective_lengths_m=lengths)


@dataclass(frozen=True, slots=True)
class PlantOutput:
    """What the plant shows after a step (SI units).

    Parameters
    ----------
    t_s : float
        Simulation time at the end of the step, s.
    omega_td_rad_s : float
        Top-drive speed, rad/s.
    tau_td_nm : float
        Pipe torque at the top of the string (mid-step value of the last time step), N·m.
    omega_dh_rad_s : float
        Downhole (BHA) speed, rad/s.
    tau_motor_nm : float
        Motor torque applied during the step, N·m: its mean over the step (with drive
        dynamics it varies within the step; without, it is the command).
    disturbance_nm : float
        Lumped disturbance d(t): side-force friction plus viscous damping torque
        integrated along the string during the last time step, N·m.
    stuck_fraction : float
        Fraction of the cells held still by static friction.
    tau_command_nm : float
        The motor torque commanded over the step, N·m.
    """

    t_s: float
    omega_td_rad_s: float
    tau_td_nm: float
    omega_dh_rad_s: float
    tau_motor_nm: float
    disturbance_nm: float
    stuck_fraction: float
    tau_command_nm: float = 0.0


@dataclass
class PlantState:
    """The plant's complete state: restoring it reproduces the run exactly."""

    alpha: np.ndarray
    beta: np.ndarray
    omega_td_rad_s: float
    omega_dh_rad_s: float
    substeps: int
    stuck: np.ndarray
    #: (dt/2)·source of each cell from the last step (speed change, rad/s): the explicit
    #: half of the next step's trapezoidal source update.
    half_source: np.ndarray
    tau_td_nm: float = 0.0
    #: Mean torque applied over the last step, and the command held over it, N·m.
    tau_motor_nm: float = 0.0
    tau_command_nm: float = 0.0
    disturbance_nm: float = 0.0
    #: The drive's state (with drive dynamics): its slew-limited reference and the
    #: torque it applies now, N·m.
    drive_reference_nm: float = 0.0
    drive_torque_nm: float = 0.0

    def copy(self) -> PlantState:
        """A deep copy (arrays included)."""
        return PlantState(
            self.alpha.copy(),
            self.beta.copy(),
            self.omega_td_rad_s,
            self.omega_dh_rad_s,
            self.substeps,
            self.stuck.copy(),
            self.half_source.copy(),
            self.tau_td_nm,
            self.tau_motor_nm,
            self.tau_command_nm,
            self.disturbance_nm,
            self.drive_reference_nm,
            self.drive_torque_nm,
        )


@dataclass(frozen=True)
class Profile:
    """Speed and torque along the string at one instant (cell centres, top to bottom)."""

    x_m: np.ndarray
    omega_rad_s: np.ndarray
    tau_nm: np.ndarray
    stuck: np.ndarray = field(repr=False)


class DrillStringPlant:
    """Virtual top drive and drillstring; a plain steppable object (no bus, no clock).

    Parameters
    ----------
    string : StringParams
        The string, with its friction (or none).
    period_s : float
        Control period, s: :meth:`step` advances by multiples of it or of :attr:`dt_s`.
    cells : int
        Wanted total number of cells (see :func:`make_grid`).
    coupling : float
        Cell coupling in [0, 1] (the module docstring); 0 is the uncoupled scheme.
    drive : DriveParams, optional
        The top drive's torque path; ``None``: the torque applied is the command.
    """

    def __init__(
        self,
        string: StringParams,
        period_s: float,
        cells: int = 500,
        coupling: float = CELL_COUPLING,
        drive: DriveParams | None = None,
    ) -> None:
        if not (math.isfinite(coupling) and 0.0 <= coupling <= 1.0):
            raise ConfigError(f"plant: coupling must be in [0, 1], got {coupling!r}")
        self.string = string
        self.grid = make_grid(string, period_s, cells)
        self.dt_s = self.grid.dt_s
        sec = string.sections
        n = self.grid.cells
        total = self.grid.total_cells
        self._starts = np.cumsum((0, *n[:-1]))
        self._ends = np.cumsum(n) - 1
        idx = np.repeat(np.arange(len(n)), n)
        self.zeta_cells = np.array([s.impedance_nms for s in sec])[idx]
        self.dx_cells = np.array([s.wave_speed_m_s * self.dt_s for s in sec])[idx]
        edges = np.concatenate([[0.0], np.cumsum(self.dx_cells)])
        self.x_cells = 0.5 * (edges[:-1] + edges[1:])
        inertia_per_length = np.array([s.inertia_per_length_kgm for s in sec])[idx]  # J·rho
        # rotational inertia of each cell, kg·m²: J·rho·dx = zeta·dt
        self._cell_inertia = inertia_per_length * self.dx_cells
        self._zeta_top = sec[0].impedance_nms
        self._zeta_bottom = sec[-1].impedance_nms
        # trapezoidal coupling of the top drive and the BHA to the string, per half step
        self._h_top = 0.5 * self.dt_s * self._zeta_top / string.top_drive_inertia_kgm2
        self._h_bha = 0.5 * self.dt_s * self._zeta_bottom / string.bha_inertia_kgm2
        junctions = []
        for i in range(len(sec) - 1):
            z = sec[i + 1].impedance_nms / sec[i].impedance_nms
            junctions.append(
                (int(self._ends[i]), int(self._starts[i + 1]), *junction_coefficients(z))
            )
        self._junction_cells = np.array([j[:2] for j in junctions], np.int64).reshape(-1, 2)
        self._junction_coefficients = np.array([j[2:] for j in junctions]).reshape(-1, 4)
        implicit_damping = 1.0 / (1.0 + 0.5 * string.damping_per_s * self.dt_s)
        f = string.friction
        nothing = np.zeros(0)
        self._half_static_dw = self._half_kinetic_dw = self._face_weight = nothing
        omega_c = 0.0
        if f is not None:
            radius = np.array([s.outer_radius_m for s in sec])[idx]
            fn = f.normal_force.at(self.x_cells)
            per_cell = self.dt_s * radius * fn / inertia_per_length
            static_dw = per_cell * f.mu_static
            # each half of the trapezoidal source step may use half the capacity
            self._half_static_dw = 0.5 * static_dw
            self._half_kinetic_dw = 0.5 * per_cell * f.mu_kinetic
            omega_c = f.omega_c_rad_s
            grips = static_dw > 0  # cells with no side force cannot stick
            self.static_torque_cells_nm = radius * f.mu_static * fn * self.dx_cells
            self.kinetic_torque_cells_nm = radius * f.mu_kinetic * fn * self.dx_cells
            # faces between two cells with side force in one section carry the coupling
            same_section = idx[:-1] == idx[1:]
            faces = same_section & grips[:-1] & grips[1:]
            if coupling > 0 and faces.any():
                self._face_weight = 0.25 * coupling * faces
        else:
            self.static_torque_cells_nm = np.zeros(total)
            self.kinetic_torque_cells_nm = np.zeros(total)
        self._has_source = f is not None or string.damping_per_s > 0
        self._flags = (self._has_source, f is not None, len(self._face_weight) > 0)
        scalars = np.zeros(7)
        scalars[kernel_args.DT] = self.dt_s
        scalars[kernel_args.H_TOP] = self._h_top
        scalars[kernel_args.H_BHA] = self._h_bha
        scalars[kernel_args.ZETA_TOP] = self._zeta_top
        scalars[kernel_args.I_TD] = string.top_drive_inertia_kgm2
        scalars[kernel_args.DAMPING] = implicit_damping
        scalars[kernel_args.OMEGA_C] = omega_c
        self._scalars = scalars
        self.drive = Drive(drive, self.dt_s) if drive is not None else None
        self.state = PlantState(
            alpha=np.zeros(total),
            beta=np.zeros(total),
            omega_td_rad_s=0.0,
            omega_dh_rad_s=0.0,
            substeps=0,
            stuck=np.zeros(total, bool),
            half_source=np.zeros(total),
        )
        # load the compiled kernel now (no time step), not in the first step of a run
        self._kernel = advance_function()
        self._advance(0, 0.0)

    # ------------------------------------------------------------------ public API
    @property
    def t_s(self) -> float:
        """Simulation time, s."""
        return self.state.substeps * self.dt_s

    @property
    def t_ns(self) -> int:
        """Simulation time, integer nanoseconds (for logs)."""
        return round(self.state.substeps * self.dt_s * NS_PER_S)

    def step(self, tau_motor_nm: float, dt_s: float) -> PlantOutput:
        """Advance by ``dt_s`` with the motor torque command held constant (zero-order hold).

        Parameters
        ----------
        tau_motor_nm : float
            Motor torque commanded, N·m: applied as it is, or through the drive's dynamics.
        dt_s : float
            Duration, s: a positive whole multiple of :attr:`dt_s`.
        """
        if not math.isfinite(tau_motor_nm):
            raise InputError(f"plant: motor torque must be finite, got {tau_motor_nm!r}")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise InputError(f"plant: dt must be > 0, got {dt_s!r}")
        k = round(dt_s / self.dt_s)
        if k < 1 or abs(k * self.dt_s - dt_s) > 1e-9 * max(dt_s, 1.0):
            raise InputError(
                f"plant: dt={dt_s!r} s is not a whole multiple of the plant step {self.dt_s!r} s"
            )
        tau = float(tau_motor_nm)
        st = self.state
        drive = self.drive
        if drive is None:
            finite = self._advance(k, tau)
            st.tau_motor_nm = tau
        else:
            r, u = st.drive_reference_nm, st.drive_torque_nm
            first = spread = 0.0
            finite = True
            for i in range(k):
                r, u, mean = drive.advance(r, u, tau, st.omega_td_rad_s)
                finite = self._advance(1, mean) and finite
                if i == 0:
                    first = mean
                else:
                    spread += mean - first
            st.drive_reference_nm, st.drive_torque_nm = r, u
            # the mean over the steps, exactly the torque when it is constant
            st.tau_motor_nm = first + spread / k
        st.tau_command_nm = tau
        if self._has_source:
            # source torque of each cell = inertia × 2·(half-step speed change) / dt
            st.disturbance_nm = 2.0 * float(np.dot(self._cell_inertia, st.half_source)) / self.dt_s
        if not (finite and math.isfinite(st.omega_td_rad_s) and math.isfinite(st.omega_dh_rad_s)):
            raise SimulationError(f"plant: state became non-finite at t={self.t_s:.6f} s")
        return self.output()

    def output(self) -> PlantOutput:
        """The current outputs (pure: does not change the state)."""
        st = self.state
        return PlantOutput(
            t_s=self.t_s,
            omega_td_rad_s=st.omega_td_rad_s,
            tau_td_nm=st.tau_td_nm,
            omega_dh_rad_s=st.omega_dh_rad_s,
            tau_motor_nm=st.tau_motor_nm,
            disturbance_nm=st.disturbance_nm,
            stuck_fraction=np.count_nonzero(st.stuck) / st.stuck.size,
            tau_command_nm=st.tau_command_nm,
        )

    def profile(self) -> Profile:
        """Speed and torque per cell (copies; pure)."""
        a, b = self.state.alpha, self.state.beta
        return Profile(
            x_m=self.x_cells.copy(),
            omega_rad_s=0.5 * (a + b),
            tau_nm=0.5 * self.zeta_cells * (a - b),
            stuck=self.state.stuck.copy(),
        )

    def energy_j(self) -> float:
        """Kinetic plus elastic energy of string, top drive and BHA, J."""
        st = self.state
        string = 0.25 * float(np.sum(self._cell_inertia * (st.alpha**2 + st.beta**2)))
        return string + 0.5 * (
            self.string.top_drive_inertia_kgm2 * st.omega_td_rad_s**2
            + self.string.bha_inertia_kgm2 * st.omega_dh_rad_s**2
        )

    def snapshot(self) -> PlantState:
        """A copy of the full state."""
        return self.state.copy()

    def restore(self, state: PlantState) -> None:
        """Continue from a state taken with :meth:`snapshot` (copied in)."""
        if state.alpha.shape != self.state.alpha.shape:
            raise InputError("plant: state has a different grid")
        self.state = state.copy()

    def set_uniform_rotation(self, omega_rad_s: float) -> None:
        """Start from a rigid rotation at ``omega_rad_s`` with no twist (for tests)."""
        st = self.state
        st.alpha[:] = omega_rad_s
        st.beta[:] = omega_rad_s
        st.omega_td_rad_s = st.omega_dh_rad_s = float(omega_rad_s)

    # ------------------------------------------------------------------ numerics
    def _advance(self, steps: int, torque_nm: float) -> bool:
        """``steps`` time steps of ``torque_nm`` (:func:`plant_emulator.kernel.advance`);
        whether the invariants stayed finite."""
        st = self.state
        has_source, friction, coupling = self._flags
        w_td, w_dh, tau_td, finite = self._kernel(
            st.alpha, st.beta, st.half_source, st.stuck, steps, torque_nm,
            st.omega_td_rad_s, st.omega_dh_rad_s, self._scalars, self._junction_cells,
            self._junction_coefficients, self._half_static_dw, self._half_kinetic_dw,
            self._face_weight, has_source, friction, coupling,
        )  # fmt: skip
        st.omega_td_rad_s, st.omega_dh_rad_s, st.tau_td_nm = w_td, w_dh, tau_td
        st.substeps += steps
        return finite
