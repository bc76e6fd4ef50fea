"""The plant role and the protocol both roles speak: the lockstep handshake and the
realtime watchdog.

No physics and no control here: the plant role steps any object with
``output()`` and ``step(tau_motor_nm, dt_s)`` (returning objects with the attributes of
:class:`PlantSample`); the controller role (:mod:`drivers.controller_role`) calls any
function of a measurement frame returning a torque.  The adapters
``bench/session/plant_node.py`` and ``bench/session/controller_node.py`` bind the real ones.

Lockstep (deterministic, faster than real time)
    The plant sends PLANT_TRUTH(k) and PLANT_MEAS(k); the controller answers
    TORQUE_CMD with ``seq_echo = k mod 65536``, carrying whatever torque the link's
    latency releases at t_k; the plant applies it over [t_k, t_k+1) (zero-order hold)
    and steps.  No answer within ``retry_s``: the plant sends step k again (the
    controller answers a repeated measurement with its cached command, without
    stepping its law again); none within ``handshake_timeout_s``: the run stops with
    :class:`~bench.errors.HandshakeTimeoutError` naming the node and the step.

Realtime (wall clock, any controller that speaks the frames)
    At deadline k the plant applies the newest valid command received before that
    deadline to the period just ended (so a controller that answers within the period
    gives the lockstep result; a command that arrives after the deadline counts from the
    next period, never earlier), sends step k, and sleeps.  No valid command for
    ``watchdog_s``: motor torque zero and ``watchdog_tripped`` set, until valid commands
    return.

Bad frames are counted per kind by the port and ignored; the roles add ``stale`` and
``repeated`` (sequence and alive counters), and latch ``cmd_fault`` in PLANT_MEAS when a
command was rejected.  Each role resolves the full step of a frame from its counter's low
bits and checks the CRC over it (``crc`` when it fails: corrupted, replayed from another
step, from another run), and counts ``conflict`` for a second frame of a step it already
has with other bytes (two senders; a retry is the same bytes again).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from bench.errors import ConfigError, HandshakeTimeoutError, UnknownNameError
from bench.units import NS_PER_S, seconds_to_ns
from drivers.clocks import Schedule
from drivers.codec import DecodedFrame
from drivers.faults import (
    ConflictFrameError,
    FrameFaultError,
    RepeatedFrameError,
    StaleFrameError,
)
from drivers.link import CLOCKS
from drivers.port import Port
from drivers.runtime import NodeState, Role

logger = logging.getLogger(__name__)

#: PLANT_MEAS.seq and PLANT_TRUTH.seq count steps modulo 16 (TORQUE_CMD.seq_echo: the
#: codec's ``spec("TORQUE_CMD").step_modulo``, 65536).
SEQ_MODULO = 16
MODE_DISABLED = 0
MODE_TORQUE = 1
START_MODES = ("command", "peer", "now")
#: Accepted commands remembered per step, to tell a retry (same bytes) from a second
#: commander (other bytes) answering a step again.
_HISTORY = 64


def unwrap_step(seq: int, estimate: float, modulo: int = SEQ_MODULO) -> int:
    """The step k ≡ ``seq`` (mod ``modulo``) nearest to ``estimate``."""
    base = math.floor(estimate)
    k = base - ((base - seq) % modulo)
    if estimate - k > modulo / 2:
        k += modulo
    return k


class PlantSample(Protocol):
    """What the plant role reads from a plant's output (SI units)."""

    omega_td_rad_s: float
    tau_td_nm: float
    tau_motor_nm: float
    omega_dh_rad_s: float
    disturbance_nm: float
    stuck_fraction: float


class PlantModel(Protocol):
    """What the plant role steps (``plant_emulator.model.DrillStringPlant`` is one)."""

    def output(self) -> Any:
        """Outputs now (a :class:`PlantSample`)."""

    def step(self, tau_motor_nm: float, dt_s: float) -> Any:
        """Advance ``dt_s`` with the torque held; outputs after the step."""


@dataclass(frozen=True)
class PlantConfig:
    """How the plant node runs.

    Parameters
    ----------
    period_s : float
        Control period, s.
    steps : int, optional
        Steps to run (the plant stops, heartbeat STOPPED); ``None``: until STOP.
    clock : {"lockstep", "realtime"}
        Which clock.
    watchdog_s : float
        Realtime: torque to zero after this long without a valid command, s.
    retry_s : float
        Lockstep: send step k again after this long without its command, s.
    handshake_timeout_s : float
        Lockstep: give up on step k after this long, s.
    start : {"command", "peer", "now"}
        Start on BENCH_CTRL START, on the controller's first heartbeat, or at once.
    send_truth : bool
        Send the simulation-only PLANT_TRUTH frame.
    spin_s : float
        Realtime: poll without sleeping for this long before each deadline, s.
    """

    period_s: float
    steps: int | None = None
    clock: str = "lockstep"
    watchdog_s: float = 0.1
    retry_s: float = 0.1
    handshake_timeout_s: float = 2.0
    start: str = "command"
    send_truth: bool = True
    spin_s: float = 0.0002

    def __post_init__(self) -> None:
        check_clock(self.clock)
        if self.start not in START_MODES:
            raise UnknownNameError("plant start mode", self.start, START_MODES)
        for name in ("period_s", "watchdog_s", "retry_s", "handshake_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"plant node: {name} must be > 0, got {value!r}")
        if not (math.isfinite(self.spin_s) and 0 <= self.spin_s < self.period_s):
            raise ConfigError(f"plant node: spin_s must be in [0, period), got {self.spin_s!r}")
        if self.steps is not None and self.steps < 1:
            raise ConfigError(f"plant node: steps must be >= 1, got {self.steps!r}")


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One control step as the plant ran it.

    Attributes
    ----------
    step : int
        k.
    t_s : float
        t_k = k · period, s.
    output : PlantSample
        The plant's outputs at t_k (what PLANT_MEAS(k) carried, before encoding).
    torque_nm : float
        Motor torque applied over [t_k, t_k+1), N·m (after the link).
    watchdog_tripped : bool
        Realtime: the torque is zero because the watchdog tripped.
    decided_ns : int
        Monotonic time the torque was chosen.
    command_rx_ns : int, optional
        Monotonic time the command applied was received (``None``: none yet).
    deadline_ns : int, optional
        Realtime: the scheduled deadline at which the torque was chosen.
    """

    step: int
    t_s: float
    output: Any
    torque_nm: float
    watchdog_tripped: bool
    decided_ns: int
    command_rx_ns: int | None
    deadline_ns: int | None = None


def check_clock(clock: str) -> None:
    """Raise :class:`~bench.errors.UnknownNameError` unless ``clock`` is a clock of
    :data:`drivers.link.CLOCKS`."""
    if clock not in CLOCKS:
        raise UnknownNameError("clock", clock, CLOCKS)


# --------------------------------------------------------------------------- plant
class PlantRole(Role):
    """Common part of the lockstep and realtime plant roles (see :func:`plant_role`)."""

    node = "plant"
    heartbeat_frame = "HEARTBEAT_PLANT"

    def __init__(
        self,
        port: Port,
        plant: PlantModel,
        config: PlantConfig,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> None:
        super().__init__(port, config.clock)
        self.plant = plant
        self.config = config
        self.on_step = on_step
        self.period_ns = seconds_to_ns(config.period_s)
        self.k = 0
        self.output: Any = None
        self.started = False
        self.cmd_fault = False
        self.watchdog_tripped = False
        self.commands_accepted = 0
        self.peer_seen_ns: int | None = None
        self._last_alive: int | None = None
        self._last_echo: int | None = None  # the full step of the last accepted command
        self._accepted: dict[int, bytes] = {}  # step -> bytes of the command accepted
        #: step -> answers to the plant's own retries still expected (the same bytes again)
        self._retried: dict[int, int] = {}
        self._echo_modulo = port.codec.spec("TORQUE_CMD").step_modulo or SEQ_MODULO
        self._clamp_warned: set[str] = set()
        port.on_fault = self._on_fault

    @property
    def step_index(self) -> int:
        return self.k

    def _on_fault(self, fault: FrameFaultError) -> None:
        if fault.frame == "TORQUE_CMD":
            self.cmd_fault = True

    def begin(self, now_ns: int) -> None:
        super().begin(now_ns)
        if self.config.start == "now":
            self.start(now_ns)

    def start(self, now_ns: int) -> None:
        if self.started or self.done:
            return
        self.started = True
        self.state = NodeState.RUNNING
        self.output = self.plant.output()
        logger.info("plant: %s run started (period %.4g s)", self.clock, self.config.period_s)
        self._start(now_ns)

    def _start(self, now_ns: int) -> None:
        raise NotImplementedError

    def reset(self, now_ns: int) -> None:
        self.cmd_fault = False
        self._last_alive = None
        self._last_echo = None
        self._accepted.clear()
        self._retried.clear()

    def handle(self, frame: DecodedFrame, now_ns: int) -> None:
        if frame.name == "TORQUE_CMD":
            if self.started and not self.done:
                self._on_command(frame, now_ns)
        elif frame.name == "HEARTBEAT_CONTROLLER":
            self.peer_seen_ns = now_ns
            if (
                self.config.start == "peer"
                and not self.started
                and frame.values["state"] in (NodeState.READY, NodeState.RUNNING)
            ):
                self.start(now_ns)

    def _on_command(self, frame: DecodedFrame, now_ns: int) -> None:
        raise NotImplementedError

    def _accept(self, frame: DecodedFrame, step: int) -> None:
        self._last_alive = frame.values["alive"]
        self._last_echo = step
        self.commands_accepted += 1
        self._accepted[step] = frame.data
        self._accepted.pop(step - _HISTORY, None)
        self._retried.pop(step - _HISTORY, None)

    def _answered_again(self, frame: DecodedFrame, step: int) -> bool:
        """Count a command for a step already answered (``repeated`` when it is the same
        frame again, ``conflict`` when another sender's); False for a new step.

        The same frame again after the plant retried that step is the controller's answer
        to the retry (from its cache): expected, not a fault."""
        data = self._accepted.get(step)
        if data is None:
            return False
        expected = self._retried.get(step, 0)
        if data == frame.data and expected:
            self._retried[step] = expected - 1
            logger.debug("plant: step %d answered again (the answer to a retry)", step)
        elif data == frame.data:
            self._sequence_fault(RepeatedFrameError, f"TORQUE_CMD answers step {step} again")
        else:
            self._sequence_fault(
                ConflictFrameError,
                f"a second, different TORQUE_CMD for step {step}: two controllers on the bus?",
            )
        return True

    def _advance(
        self,
        torque: float,
        periods: int,
        now_ns: int,
        rx_ns: int | None,
        deadline_ns: int | None = None,
    ) -> None:
        """Record step k with ``torque``, hold it over ``periods`` periods, and move k on;
        ``done`` once the configured steps are run."""
        if self.on_step is not None:
            self.on_step(
                StepRecord(
                    self.k,
                    self.k * self.config.period_s,
                    self.output,
                    torque,
                    self.watchdog_tripped,
                    now_ns,
                    rx_ns,
                    deadline_ns,
                )
            )
        self.output = self.plant.step(torque, periods * self.config.period_s)
        self.k += periods
        if self.config.steps is not None and self.k >= self.config.steps:
            self.done = True

    def _send_step(self) -> list[Any]:
        """Send PLANT_TRUTH(k) and PLANT_MEAS(k) together (one wake-up of their readers);
        returns the messages put on the bus."""
        with self.port.together():
            return self._encode_and_send_step()

    def _encode_and_send_step(self) -> list[Any]:
        y = self.output
        k = self.k
        seq = k % SEQ_MODULO
        t_ns = self.k * self.period_ns
        clamped: tuple[str, ...] = ()
        sent = []
        if self.config.send_truth:
            truth, clamped = self.port.codec.clamp(
                "PLANT_TRUTH",
                {
                    "omega_dh": y.omega_dh_rad_s,
                    "disturbance": y.disturbance_nm,
                    "stuck_fraction": y.stuck_fraction,
                    "seq": seq,
                },
            )
            sent.append(self.port.send("PLANT_TRUTH", truth, t_ns=t_ns, step=k))
        meas, clamped_meas = self.port.codec.clamp(
            "PLANT_MEAS",
            {
                "omega_td": y.omega_td_rad_s,
                "tau_td": y.tau_td_nm,
                "tau_motor": y.tau_motor_nm,
                "seq": seq,
                "running": 1,
                "watchdog_tripped": int(self.watchdog_tripped),
                "clamped": 0,
                "cmd_fault": int(self.cmd_fault),
            },
        )
        clamped += clamped_meas
        if clamped:
            meas["clamped"] = 1
            for name in set(clamped) - self._clamp_warned:
                self._clamp_warned.add(name)
                logger.warning(
                    "plant: %s out of its frame range at step %d, clamped (status bit clamped)",
                    name, self.k,
                )  # fmt: skip
        sent.append(self.port.send("PLANT_MEAS", meas, t_ns=t_ns, step=k))
        return [m for m in sent if m is not None]

    def _sequence_fault(self, fault_cls: type[FrameFaultError], message: str) -> None:
        self.port.count_fault(fault_cls(f"plant: {message}", frame="TORQUE_CMD"))


class LockstepPlant(PlantRole):
    """The plant side of the lockstep handshake."""

    def __init__(
        self,
        port: Port,
        plant: PlantModel,
        config: PlantConfig,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> None:
        super().__init__(port, plant, config, on_step)
        self.retries = 0  # over the whole run
        self._tries = 0  # of the current step
        self._messages: list[Any] = []
        self._retry_at = 0
        self._give_up_at = 0

    def _start(self, now_ns: int) -> None:
        self._begin_step(now_ns)

    def _begin_step(self, now_ns: int) -> None:
        self._messages = self._send_step()
        self._retry_at = now_ns + seconds_to_ns(self.config.retry_s)
        self._give_up_at = now_ns + seconds_to_ns(self.config.handshake_timeout_s)
        self._tries = 0

    def _on_command(self, frame: DecodedFrame, now_ns: int) -> None:
        v = frame.values
        k = self.k
        step = unwrap_step(v["seq_echo"], k, self._echo_modulo)
        if not 0 <= step <= k:
            self._sequence_fault(
                StaleFrameError,
                f"TORQUE_CMD seq_echo={v['seq_echo']} answers step {step}, not sent yet "
                f"(waiting for step {k})",
            )
            return
        if not self.port.check_step(frame, step) or self._answered_again(frame, step):
            return
        if step < k:
            self._sequence_fault(
                StaleFrameError,
                f"TORQUE_CMD seq_echo={v['seq_echo']} answers step {step} while waiting for "
                f"step {k}",
            )
            return
        if v["alive"] == self._last_alive:
            self._sequence_fault(RepeatedFrameError, f"TORQUE_CMD alive={v['alive']} repeated")
            return
        self._accept(frame, k)
        held = self.port.admit(frame, k * self.period_ns).values
        torque = float(held["torque"]) if held["mode"] == MODE_TORQUE else 0.0
        self._advance(torque, 1, now_ns, now_ns)
        if not self.done:
            self._begin_step(now_ns)

    def next_wakeup_ns(self) -> int | None:
        if not self.started or self.done:
            return None
        return self._retry_at

    def on_wakeup(self, now_ns: int) -> None:
        if now_ns >= self._give_up_at:
            if self.peer_seen_ns is None:
                peer = "no controller heartbeat ever seen"
            else:
                ago = (now_ns - self.peer_seen_ns) / NS_PER_S
                peer = f"controller heartbeat last seen {ago:.2f} s ago"
            raise HandshakeTimeoutError(
                f"plant: no TORQUE_CMD for step {self.k} (t={self.k * self.config.period_s:.6g} s) "
                f"after {self._tries} retries in {self.config.handshake_timeout_s:g} s ({peer})"
            )
        self._tries += 1
        self.retries += 1
        self._retried[self.k] = self._retried.get(self.k, 0) + 1
        logger.debug("plant: step %d unanswered, retry %d", self.k, self._tries)
        for msg in self._messages:
            self.port.resend(msg)
        self._retry_at = now_ns + seconds_to_ns(self.config.retry_s)


class RealtimePlant(PlantRole):
    """The plant on the wall clock: absolute schedule, zero-order hold, watchdog."""

    def __init__(
        self,
        port: Port,
        plant: PlantModel,
        config: PlantConfig,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> None:
        super().__init__(port, plant, config, on_step)
        self.schedule = Schedule(self.period_ns)
        self.spin_ns = seconds_to_ns(config.spin_s)
        self.watchdog_ns = seconds_to_ns(config.watchdog_s)
        self.held_torque = 0.0
        self.last_valid_ns: int | None = None
        self.watchdog_trips = 0
        self._started_ns = 0
        self._late: tuple[float, int] | None = None

    def _start(self, now_ns: int) -> None:
        self._started_ns = now_ns
        self.schedule.start(now_ns)
        self._send_step()

    def next_wakeup_ns(self) -> int | None:
        if not self.started or self.done:
            return None
        return self.schedule.next_deadline_ns

    def on_wakeup(self, now_ns: int) -> None:
        periods = self.schedule.tick(now_ns)
        deadline = self.schedule.deadline_ns(self.schedule.index)
        self._watchdog(deadline)
        have = self.last_valid_ns is not None and not self.watchdog_tripped
        torque = self.held_torque if have else 0.0
        self._advance(torque, periods, now_ns, self.last_valid_ns, deadline)
        if self._late is not None:  # arrived after the deadline: counts from now on
            self._take(*self._late)
            self._late = None
        if not self.done:
            self._send_step()

    def _watchdog(self, deadline_ns: int) -> None:
        since = self.last_valid_ns if self.last_valid_ns is not None else self._started_ns
        if not self.watchdog_tripped and deadline_ns - since > self.watchdog_ns:
            self.watchdog_tripped = True
            self.watchdog_trips += 1
            # Resynchronise on whatever valid command comes next (a restarted controller).
            self._last_alive = None
            self._last_echo = None
            logger.warning(
                "plant: watchdog tripped at step %d: no valid TORQUE_CMD for %.0f ms, "
                "motor torque 0",
                self.k, (deadline_ns - since) / 1e6,
            )  # fmt: skip

    def _on_command(self, frame: DecodedFrame, now_ns: int) -> None:
        v = frame.values
        k = self.k
        # A command answers a step already sent: the newest one ≡ seq_echo, however late.
        step = k - ((k - v["seq_echo"]) % self._echo_modulo)
        if step < 0:
            self._sequence_fault(
                StaleFrameError, f"TORQUE_CMD seq_echo={v['seq_echo']} answers no step sent yet"
            )
            return
        if not self.port.check_step(frame, step) or self._answered_again(frame, step):
            return
        if self._last_echo is not None and step < self._last_echo:
            self._sequence_fault(
                StaleFrameError,
                f"TORQUE_CMD for step {step} is older than step {self._last_echo}",
            )
            return
        if self._last_alive is not None and v["alive"] == self._last_alive:
            self._sequence_fault(RepeatedFrameError, f"TORQUE_CMD alive={v['alive']} repeated")
            return
        self._accept(frame, step)
        torque = float(v["torque"]) if v["mode"] == MODE_TORQUE else 0.0
        if now_ns >= self.schedule.next_deadline_ns:
            # The loop is late for a deadline this command missed: applying it to the
            # period that deadline closes would make the link faster than configured.
            self._late = (torque, now_ns)
        else:
            self._take(torque, now_ns)

    def _take(self, torque: float, rx_ns: int) -> None:
        self.held_torque = torque
        self.last_valid_ns = rx_ns
        if self.watchdog_tripped:
            self.watchdog_tripped = False
            logger.warning("plant: valid TORQUE_CMD again at step %d: watchdog cleared", self.k)

    def reset(self, now_ns: int) -> None:
        super().reset(now_ns)
        self.watchdog_tripped = False


def plant_role(
    port: Port,
    plant: PlantModel,
    config: PlantConfig,
    on_step: Callable[[StepRecord], None] | None = None,
) -> PlantRole:
    """The plant role for ``config.clock``."""
    cls = LockstepPlant if config.clock == "lockstep" else RealtimePlant
    return cls(port, plant, config, on_step)
