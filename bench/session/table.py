"""The run's table and its log, fed one step's rows at a time: one feed for every transport.

``simulate``, a campaign's in-process case and the orchestrator of ``drillbench run`` all
hand their :class:`~bench.session.rows.PlantRow` and :class:`~bench.session.rows.ControllerRow`
to a :class:`StepTable`.  It keeps the columns by step (growing arrays of floats, not
Python objects), sends each row to the recorder as it comes (plant truth, string profile,
the law's internals and I/O), and at the end gives the :class:`~bench.result.RunResult`.
:func:`bus_summary` is the one schema of ``metrics["bus"]``.

Row k holds the torque commanded over ``[t_k, t_k+1)`` and the torque the plant applied
over it.  The plant reports the latter only after the step, in its output at ``t_k+1``
(row k+1's ``tau_motor_meas_nm``; after the last step, :meth:`StepTable.plant_end`), so
row k's plant truth goes to the recorder when row k+1 (or the end) arrives.  Without drive
dynamics the two torques are the same number.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.config import Scenario
from bench.result import RunResult
from bench.session.progress import Progress
from bench.session.rows import ControllerRow, PlantRow, Profile
from bench.session.spill import BLOCK_STEPS, SpilledColumns
from bench.units import NS_PER_S
from drivers.faults import IGNORED_KINDS

if TYPE_CHECKING:
    from plant_emulator.model import PlantOutput

#: Plant columns kept per step, in PlantRow's names.
_PLANT = (
    "t_s",
    "omega_td_rad_s",
    "omega_dh_rad_s",
    "tau_td_nm",
    "torque_nm",
    "disturbance_nm",
    "stuck_fraction",
)
#: What :meth:`StepTable.step` keeps of a step before the law's terms: PlantRow's first
#: nine fields (step to torque_nm, in its order), then ControllerRow's compute_ns.
_STEP = (*PlantRow._fields[:9], "compute_ns")
_MOTOR = _STEP.index("tau_motor_meas_nm")
_COMPUTE = _STEP.index("compute_ns")
#: Controller columns kept per step (the table of a controller-only run).
_CONTROLLER = (
    "t_s",
    "omega_td_rad_s",
    "omega_dh_rad_s",
    "tau_td_nm",
    "tau_motor_nm",
    "disturbance_nm",
    "torque_nm",
)


class StepTable:
    """One run's rows by step, and the recorder they go to.

    Parameters
    ----------
    scenario : Scenario
        What runs (its reference, period and names go into the table).
    steps : int
        Steps the run is meant to have (the arrays grow past it if a peer runs longer).
    recorder : bench.recording.recorder.Recorder, optional
        Where each row is also written, as it comes.
    """

    def __init__(self, scenario: Scenario, steps: int, recorder: Any = None) -> None:
        self.scenario = scenario
        self.steps = steps
        self.recorder = recorder
        self.period_s = scenario.control_period_s
        self.period_ns = round(self.period_s * NS_PER_S)
        # the rows are put as they come: each column's place in its record
        self._plant = SpilledColumns(_PLANT, fields=_fields(PlantRow, _PLANT))
        self._applied = SpilledColumns(("tau_motor_nm",))
        #: The last plant row, its truth not yet recorded: it waits for its applied torque.
        self._pending: PlantRow | None = None
        self._controller = SpilledColumns(_CONTROLLER, fields=_fields(ControllerRow, _CONTROLLER))
        self._compute = SpilledColumns(
            ("compute_ns",), np.int64, fields=_fields(ControllerRow, ("compute_ns",))
        )
        self._internals = SpilledColumns()
        self._plant_done = 0
        self._latest: PlantRow | ControllerRow | None = None
        self._plant_rows = 0
        self._controller_rows = 0
        self._controller_done = 0
        self._reference = scenario.reference.value
        #: The values of the steps :meth:`step` has not put into the columns yet, one flat
        #: list (:data:`_STEP` then the terms' values, a step after the other), and the
        #: terms' names; ``_extend`` is the list's bound ``extend`` (the list is cleared,
        #: never replaced).
        self._step_values: list[float] = []
        self._extend = self._step_values.extend if recorder is None else _rows_wanted
        self._step_names: tuple[str, ...] = ()
        self._step_width = len(_STEP)
        self._step_limit = BLOCK_STEPS * self._step_width

    # ------------------------------------------------------------------ feed
    def plant(self, row: PlantRow, profile: Profile | None = None) -> None:
        """Add the plant's row of step k (and the string profile at t_k, if taken).

        Its ``tau_motor_meas_nm`` is the torque applied over the row before: that row is
        complete now, and its truth is recorded.
        """
        self._put_steps()
        k = row.step
        self._settle(k, row.tau_motor_meas_nm)
        self._plant.put(k, row)
        self._plant_rows += 1
        self._plant_done = max(self._plant_done, k + 1)
        self._latest = row
        self._pending = row
        if profile is not None:
            self.profile(profile)

    def plant_end(self, step: int, tau_motor_nm: float) -> None:
        """The plant's output after its last step: at t_step, with ``tau_motor_nm`` the
        torque it applied over the step before (which completes the last row)."""
        self._put_steps()
        self._settle(step, tau_motor_nm)

    def flush(self) -> None:
        """Record the last row's truth if the plant never reported its applied torque (the
        run stopped first): the command stands in for it, as in :meth:`result`."""
        self._put_steps()
        row = self._pending
        if row is not None:
            self._pending = None
            self._record(row, row.torque_nm)

    def _settle(self, step: int, applied_nm: float) -> None:
        row = self._pending
        if row is None or row.step >= step:
            return
        self._pending = None
        self._applied.put(row.step, (applied_nm,))
        self._record(row, applied_nm)

    def _record(self, row: PlantRow, applied_nm: float) -> None:
        rec = self.recorder
        if rec is None:
            return
        from bench.recording.records import PlantTruth

        truth = PlantTruth(
            row.step, row.t_s, self._reference(row.t_s), row.omega_td_rad_s, row.omega_dh_rad_s,
            row.tau_td_nm, applied_nm, row.disturbance_nm, row.stuck_fraction, row.torque_nm,
        )  # fmt: skip
        sent = row.deadline_ns if row.deadline_ns is not None else row.decided_ns
        rec.plant(row.step * self.period_ns, truth, recv_ns=row.decided_ns, sent_ns=sent)

    def profile(self, p: Profile) -> None:
        """Record the string profile of step ``p.step``."""
        if self.recorder is not None:
            self.recorder.profile(
                p.step * self.period_ns, p.step, p.x_m, p.omega_rad_s, p.tau_nm, p.stuck
            )

    def controller(self, row: ControllerRow, terms: Mapping[str, float]) -> None:
        """Add the law's row of step k and its internal terms."""
        self._put_steps()
        k = row.step
        if k < 0:
            return
        if not self._plant_rows:  # only a run without a plant's rows builds its table from these
            self._controller.put(k, row)
        self._compute.put(k, row)
        if terms:
            self._internals.put(k, terms)  # its values taken now
        self._controller_rows += 1
        self._controller_done = max(self._controller_done, k + 1)
        if self._plant_rows == 0:
            self._latest = row
        rec = self.recorder
        if rec is None:
            return
        from bench.recording.records import ControllerIO

        sim_ns = k * self.period_ns
        rec.internals(sim_ns, k, terms, row.compute_ns, recv_ns=row.received_ns)
        rec.controller_io(sim_ns, ControllerIO(*row[:8]), recv_ns=row.received_ns)

    def step(
        self,
        k: int,
        t_s: float,
        output: PlantOutput,
        torque_nm: float,
        compute_ns: int,
        terms: Mapping[str, float],
    ) -> None:
        """Step k of the bus-less loop in a table without a recorder, both sides at once
        and in step order: what :meth:`plant` of its :class:`PlantRow` (``output`` the
        plant at ``t_s``, ``torque_nm`` the torque commanded over the step) then
        :meth:`controller` of its :class:`ControllerRow` (of which the table keeps only
        ``compute_ns``) and ``terms`` would put, without making either row.

        The numbers go onto one flat list of floats and into the columns a block at a time
        (or when the table is next fed or read, :meth:`_put_steps`): two list extends a
        step instead of two records, a tuple and four column writes, and nothing the
        garbage collector has to walk.  It runs every control step, and the loop's
        overhead counts against the law's own time (docs/performance.md).  ``terms``'
        values are taken now.  A table with a recorder is fed :meth:`plant` and
        :meth:`controller` (the log wants the rows).
        """
        names = tuple(terms)
        if names != self._step_names:
            self._put_steps()
            self._step_names = names
            self._step_width = len(_STEP) + len(names)
            self._step_limit = BLOCK_STEPS * self._step_width
        # in _STEP's order: PlantRow's first nine fields, then compute_ns; then the terms
        self._extend(
            (k, t_s, output.omega_td_rad_s, output.tau_td_nm, output.omega_dh_rad_s,
             output.tau_motor_nm, output.disturbance_nm, output.stuck_fraction, torque_nm,
             compute_ns)
        )  # fmt: skip
        self._extend(terms.values())
        if len(self._step_values) >= self._step_limit:
            self._put_steps()

    def _put_steps(self) -> None:
        """The values :meth:`step` keeps, into the columns (what :meth:`plant` and
        :meth:`controller` would have put, row by row), a column at a time."""
        values = self._step_values
        if not values:
            return
        n = len(values) // self._step_width
        table = np.fromiter(values, np.float64, len(values)).reshape(n, self._step_width).T
        values.clear()
        steps = table[0].astype(np.int64)
        # the torque applied over each row is the next row's measured motor torque
        motor = table[_MOTOR]
        pending = self._pending
        if pending is not None and pending.step < steps[0]:
            self._applied.put(pending.step, (float(motor[0]),))
        self._applied.put_columns(steps[:-1], motor[None, 1:])
        last = table[: _MOTOR + 4, -1].tolist()  # PlantRow's first nine fields, as floats
        self._pending = self._latest = PlantRow(int(last[0]), *last[1:])
        self._plant.put_columns(steps, table[list(_fields(PlantRow, _PLANT))])
        self._compute.put_columns(steps, table[_COMPUTE : _COMPUTE + 1].astype(np.int64))
        if self._step_names:
            self._internals.put_columns(steps, table[len(_STEP) :], self._step_names)
        self._plant_rows += n
        self._controller_rows += n
        self._plant_done = max(self._plant_done, int(steps[-1]) + 1)
        self._controller_done = max(self._controller_done, int(steps[-1]) + 1)

    def _buffered(self) -> int:
        """Steps :meth:`step` holds, not yet in the columns."""
        return len(self._step_values) // self._step_width

    # ------------------------------------------------------------------ read
    @property
    def plant_rows(self) -> int:
        """Plant rows fed so far."""
        return self._plant_rows + self._buffered()

    @property
    def controller_rows(self) -> int:
        """Controller rows fed so far."""
        return self._controller_rows + self._buffered()

    @property
    def latest(self) -> PlantRow | ControllerRow | None:
        """The latest row: the plant's, or the controller's without any."""
        if self._step_values:
            last = self._step_values[-self._step_width :][: _MOTOR + 4]
            return PlantRow(int(last[0]), *last[1:])
        return self._latest

    @property
    def done(self) -> int:
        """Steps the plant has run (the controller's, without a plant)."""
        if self._step_values:
            return max(self._plant_done, int(self._step_values[-self._step_width]) + 1)
        return self._plant_done if self._plant_rows else self._controller_done

    @property
    def controller_done(self) -> int:
        """Steps the law has answered (the highest step + 1)."""
        if self._step_values:
            return max(self._controller_done, int(self._step_values[-self._step_width]) + 1)
        return self._controller_done

    def progress(self, wall_s: float, frames: int = 0, faults: int = 0) -> Progress | None:
        """The progress line of the latest step (``None`` before the first)."""
        r = self.latest
        if r is None:
            return None
        t = r.t_s + self.period_s
        motor = r.torque_nm
        return Progress(
            t_s=t,
            fraction=min(1.0, (r.step + 1) / self.steps),
            realtime_factor=t / max(wall_s, 1e-9),
            omega_td_rad_s=r.omega_td_rad_s,
            omega_dh_rad_s=r.omega_dh_rad_s,
            tau_motor_nm=motor,
            frames=frames,
            faults=faults,
        )

    def result(self, completed: bool) -> RunResult:
        """The table so far: the plant's rows, or the controller's without any.

        A row whose applied torque the plant never reported (the run stopped before its
        next output) has the command in its place.  Without a plant (an external one), the
        torque applied over step k is the next measurement's ``tau_motor`` and the command
        the law's answer, so the last step, with no next one, is left out.
        """
        self._put_steps()
        sc = self.scenario
        if self._plant_rows:
            steps, cols = self._plant.read()
            command = cols["torque_nm"]
            applied = _at(steps, *self._applied.read())["tau_motor_nm"]
            missing = np.isnan(applied)
            applied[missing] = command[missing]
        else:
            steps, cols = self._controller.read()
            applied = cols["tau_motor_nm"][1:]
            steps = steps[:-1]
            cols = {name: v[: len(steps)] for name, v in cols.items()}
            command = cols["torque_nm"]
            cols["stuck_fraction"] = np.full(len(steps), np.nan)
        compute = _at(steps, *self._compute.read())["compute_ns"]
        internals = _at(steps, *self._internals.read())
        t = cols["t_s"]
        return RunResult(
            scenario=sc.name,
            controller=sc.controller_name,
            period_s=self.period_s,
            t_s=t,
            omega_ref_rad_s=sc.reference.values(t) if len(t) else np.zeros(0),
            omega_td_rad_s=cols["omega_td_rad_s"],
            omega_dh_rad_s=cols["omega_dh_rad_s"],
            tau_td_nm=cols["tau_td_nm"],
            tau_motor_nm=applied,
            tau_command_nm=command,
            disturbance_nm=cols["disturbance_nm"],
            stuck_fraction=cols["stuck_fraction"],
            compute_ns=compute.astype(np.int64),
            internals=internals,
            completed=completed,
        )


def _rows_wanted(values: object) -> None:
    raise RuntimeError("StepTable.step: a table with a recorder is fed plant() and controller()")


def _fields(record: type, names: tuple[str, ...]) -> tuple[int, ...]:
    """Where each of ``names`` sits in the named tuple ``record``."""
    return tuple(record._fields.index(name) for name in names)


def _at(steps: np.ndarray, have: np.ndarray, cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``cols`` (given at the steps ``have``) at ``steps``: NaN, or 0 for integers, elsewhere.

    ``cols`` as they are where ``have`` is ``steps`` (every row has them: the usual case);
    the columns of :meth:`SpilledColumns.read` are the caller's own copies.
    """
    if len(have) == len(steps) and np.array_equal(have, steps):
        return dict(cols)
    pos = np.minimum(np.searchsorted(have, steps), max(len(have) - 1, 0))
    hit = (have[pos] == steps) if len(have) else np.zeros(len(steps), dtype=bool)
    out = {}
    for name, values in cols.items():
        column = np.full(len(steps), np.nan if values.dtype.kind == "f" else 0, values.dtype)
        column[hit] = values[pos[hit]]
        out[name] = column
    return out


def bus_summary(
    *,
    bus: str,
    clock: str,
    frames: int = 0,
    faults: Mapping[str, Mapping[str, int]] | None = None,
    fault_totals: Mapping[str, int] | None = None,
    dropped: int = 0,
    retries: int = 0,
    log_warnings: int = 0,
) -> dict[str, Any]:
    """``metrics["bus"]``: what the bus did in a run, the same keys for every transport.

    Parameters
    ----------
    bus : str
        The bus used (``none`` without one).
    clock : str
        ``lockstep`` or ``realtime``.
    frames : int
        Frames seen on the bus.
    faults : mapping
        Frame faults by node (``plant``, ``controller``, ``bench``) and kind; the totals
        leave out the kinds that are not this bench's business (frames of another bench).
    fault_totals : mapping, optional
        A node's total where its faults by kind are not known (a node that crashed
        before its final report: the count of its last heartbeat).
    dropped : int
        Frames the link dropped on purpose (impairments).
    retries : int
        Lockstep steps the plant sent again.
    log_warnings : int
        Warnings the nodes logged.
    """
    faults = {node: dict(kinds) for node, kinds in (faults or {}).items()}
    for node in ("plant", "controller", "bench"):
        faults.setdefault(node, {})
    totals = {
        node: sum(n for kind, n in kinds.items() if kind not in IGNORED_KINDS)
        for node, kinds in faults.items()
    }
    for node, total in (fault_totals or {}).items():
        if not faults.get(node):
            totals[node] = total
    return {
        "bus": bus,
        "clock": clock,
        "frames": frames,
        "faults_plant": totals["plant"],
        "faults_controller": totals["controller"],
        "faults": faults,
        "dropped": dropped,
        "retries": retries,
        "log_warnings": log_warnings,
    }
