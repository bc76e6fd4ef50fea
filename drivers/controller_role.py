"""The controller role: answer every new measurement with one command.

The other side of the protocol of :mod:`drivers.handshake` (which has the plant role and
what both share): the role calls any function of a :class:`MeasurementFrame` returning a
torque; ``bench/session/controller_node.py`` binds a control law.  Lockstep: the
expected step, or the one just answered (the plant's retry, answered from the cache).
Realtime: the step is placed by the wall clock and the CRC over it (see
:meth:`ControllerRole._resolve_realtime`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bench.errors import ConfigError, HandshakeTimeoutError
from bench.units import seconds_to_ns
from drivers.codec import DecodedFrame
from drivers.faults import (
    ConflictFrameError,
    FrameFaultError,
    RepeatedFrameError,
    StaleFrameError,
)
from drivers.handshake import MODE_TORQUE, SEQ_MODULO, check_clock, unwrap_step
from drivers.port import Port
from drivers.runtime import NodeState, Role

logger = logging.getLogger(__name__)

#: A controller's first realtime measurement: how many wraps of seq behind the plant's
#: heartbeat it may be (a measurement path slower than 8 periods).
_FIRST_SEARCH_WRAPS = 8


@dataclass(frozen=True, slots=True)
class MeasurementFrame:
    """What the controller node hands its control law at step k (SI units).

    The truth fields are NaN unless the plant sends PLANT_TRUTH and the controller
    node was configured to wait for it.
    """

    step: int
    t_s: float
    omega_td_rad_s: float
    tau_td_nm: float
    tau_motor_nm: float
    omega_dh_rad_s: float
    disturbance_nm: float
    stuck_fraction: float
    running: bool
    watchdog_tripped: bool
    clamped: bool
    cmd_fault: bool
    received_ns: int


ControlLaw = Callable[[MeasurementFrame], float]


@dataclass(frozen=True)
class ControllerConfig:
    """How the controller node runs.

    Parameters
    ----------
    period_s : float
        Control period, s (t_k = k · period).
    clock : {"lockstep", "realtime"}
        Which clock.
    needs_truth : bool
        Answer only measurements whose PLANT_TRUTH arrived (simulation-only laws).
    handshake_timeout_s : float, optional
        Stop with :class:`~bench.errors.HandshakeTimeoutError` when no measurement
        comes for this long after the first one, s; ``None``: wait for ever.
    """

    period_s: float
    clock: str = "lockstep"
    needs_truth: bool = False
    handshake_timeout_s: float | None = 2.0

    def __post_init__(self) -> None:
        check_clock(self.clock)
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ConfigError(f"controller node: period_s must be > 0, got {self.period_s!r}")
        t = self.handshake_timeout_s
        if t is not None and not (math.isfinite(t) and t > 0):
            raise ConfigError(f"controller node: handshake_timeout_s must be > 0, got {t!r}")


class ControllerRole(Role):
    """The controller side: answer every new measurement with one command.

    Parameters
    ----------
    port : Port
        The controller's port.
    law : callable
        ``law(MeasurementFrame) -> torque`` (N·m).
    config : ControllerConfig
        Clock, period, truth requirement, timeout.
    on_step : callable, optional
        Called with ``(MeasurementFrame, torque_nm)`` after each command is sent.
    """

    node = "controller"
    heartbeat_frame = "HEARTBEAT_CONTROLLER"

    def __init__(
        self,
        port: Port,
        law: ControlLaw,
        config: ControllerConfig,
        on_step: Callable[[MeasurementFrame, float], None] | None = None,
    ) -> None:
        super().__init__(port, config.clock)
        if config.clock == "realtime":
            # Behind the plant, only its newest measurement is worth a command.
            self.latest_only = frozenset({"PLANT_MEAS"})
        self.law = law
        self.config = config
        self.on_step = on_step
        self.period_ns = seconds_to_ns(config.period_s)
        self.k: int | None = None
        self.commands_sent = 0
        self.retries_answered = 0
        self.missing_truth = 0
        self._alive = 0
        self._truth: DecodedFrame | None = None
        self._cached: Any = None
        self._answered: bytes = b""  # the PLANT_MEAS answered last (step self.k)
        self._echo_modulo = port.codec.spec("TORQUE_CMD").step_modulo or SEQ_MODULO
        self._last_rx_ns: int | None = None
        self._plant_hb: tuple[int, int] | None = None  # (step, rx time)
        self._plant_alive: int | None = None
        self._clamp_warned = False
        spec = port.codec.spec("TORQUE_CMD").signals["torque"]
        self._torque_range = (spec.minimum, spec.maximum)

    @property
    def step_index(self) -> int:
        return self.k if self.k is not None else 0

    def reset(self, now_ns: int) -> None:
        self.k = None
        self._truth = None
        self._cached = None
        self._answered = b""

    def handle(self, frame: DecodedFrame, now_ns: int) -> None:
        name = frame.name
        if name == "PLANT_MEAS":
            self._on_measurement(frame, now_ns)
        elif name == "PLANT_TRUTH":
            held = self._truth
            if held is not None and held.values["seq"] == frame.values["seq"]:
                if held.data != frame.data:  # a retry is the same bytes again
                    self._fault(ConflictFrameError, "a second, different PLANT_TRUTH", frame.name)
                return
            self._truth = frame
        elif name == "HEARTBEAT_PLANT":
            state, alive = frame.values["state"], frame.values["alive"]
            last, self._plant_alive = self._plant_alive, alive
            # The plant's end is honoured only from a heartbeat that follows the previous
            # one (alive counter +1..+3): a stray frame that happens to pass the CRC
            # does not stop the controller.
            follows = last is not None and 1 <= (alive - last) % SEQ_MODULO <= 3
            # A controller that joined after the plant's last heartbeat before a run shorter
            # than a heartbeat period has no previous one: the end counts when it names the
            # step after the last one answered (a stray frame does not know it).
            if last is None and self.k is not None:
                follows = frame.values["step"] == (self.k + 1) & 0xFFFFFF
            if state in (NodeState.STOPPED, NodeState.FAULT) and follows:
                logger.info("controller: plant %s, stopping", NodeState(state).name)
                self.done = True
            elif state == NodeState.RUNNING:
                self._plant_hb = (frame.values["step"], now_ns)

    def _estimate(self, now_ns: int) -> float | None:
        """Where the plant is now, in steps: the further of what the last measurement
        answered and the plant's last heartbeat say.

        Both lag the plant by the time their frame queued; the heartbeat carries the full
        step, so after a plant skip longer than the counter's wrap, seen late, it is the
        one that catches the estimate up (from the measurement alone the gap stays).
        """
        estimates = []
        if self.k is not None and self._last_rx_ns is not None:
            estimates.append(self.k + (now_ns - self._last_rx_ns) / self.period_ns)
        if self._plant_hb is not None:
            step, rx = self._plant_hb
            estimates.append(step + (now_ns - rx) / self.period_ns)
        return max(estimates) if estimates else None

    def _resolve(self, frame: DecodedFrame, now_ns: int) -> int | None:
        """Step of a measurement, its CRC checked; ``None`` after counting why not."""
        seq = frame.values["seq"]
        k = self.k
        if self.clock == "lockstep":
            if k is None:
                if self._plant_hb is None:
                    if seq == 0:
                        return 0 if self.port.check_step(frame, 0) else None
                    self._fault(
                        StaleFrameError,
                        f"PLANT_MEAS seq={seq} before step 0 and before any plant heartbeat",
                    )
                    return None
                step = max(0, unwrap_step(seq, self._plant_hb[0]))
            elif seq == (k + 1) % SEQ_MODULO:
                step = k + 1
            elif seq == k % SEQ_MODULO:
                step = k  # the plant's retry: answered from the cache
            else:
                self._fault(StaleFrameError, f"PLANT_MEAS seq={seq} after step {k}")
                return None
            return step if self.port.check_step(frame, step) else None
        return self._resolve_realtime(frame, now_ns)

    def _resolve_realtime(self, frame: DecodedFrame, now_ns: int) -> int | None:
        """Realtime: the step of a measurement, the plausible one its CRC was sent for.

        Frames come in the order the plant sent them, but the wall clock places them only
        roughly: a controller descheduled reads frames that queued behind it (its estimate
        runs ahead of them), a plant descheduled skips steps (its next frame comes more than
        half a wrap after the last: by the estimate, in the past).  So the step of a frame
        after step k is the first after k with its seq whose CRC matches, up to a wrap past
        the estimate; only when none matches is it an old one (stale, or a conflict for k)
        or a CRC fault.
        """
        seq = frame.values["seq"]
        k = self.k
        codec = self.port.codec
        estimate = self._estimate(now_ns)
        if estimate is None:
            # A fresh start: the plant began less than a heartbeat ago, the step is seq.
            # Otherwise this controller joined a running plant (a restarted one): nothing
            # places the frame before the plant's heartbeat says where it is; not a fault.
            if codec.step_matches(frame, seq):
                return seq
            logger.debug("controller: PLANT_MEAS seq=%d before any plant heartbeat", seq)
            return None
        resolved = unwrap_step(seq, estimate)
        if k is None:
            return self._first_measurement(frame, resolved)
        if frame.data == self._answered:
            self._fault(RepeatedFrameError, f"PLANT_MEAS seq={seq} (step {k}) again")
            return None
        first = k + 1 + (seq - (k + 1)) % SEQ_MODULO
        for step in range(first, max(first, resolved) + SEQ_MODULO + 1, SEQ_MODULO):
            if codec.step_matches(frame, step):  # the oldest first: frames come in order
                return step
        old = first - SEQ_MODULO
        if codec.step_matches(frame, old):
            if old == k:
                self._fault(ConflictFrameError, f"a second, different PLANT_MEAS for step {k}")
            else:
                self._fault(StaleFrameError, f"PLANT_MEAS seq={seq} (step {old}) after step {k}")
            return None
        self.port.check_step(frame, max(first, resolved))  # counts the crc fault
        return None

    def _first_measurement(self, frame: DecodedFrame, resolved: int) -> int | None:
        """The step of the first realtime measurement after a plant heartbeat: the one step
        its CRC matches from several wraps behind the heartbeat (a slow measurement path)
        to a wrap past the estimate ``resolved``; ``None`` when none does (a CRC fault) or
        several do."""
        seq = frame.values["seq"]
        assert self._plant_hb is not None  # what the estimate came from
        low = max(0, self._plant_hb[0] - _FIRST_SEARCH_WRAPS * SEQ_MODULO)
        first = low + (seq - low) % SEQ_MODULO
        steps = range(first, max(first, resolved) + SEQ_MODULO + 1, SEQ_MODULO)
        matches = [step for step in steps if self.port.codec.step_matches(frame, step)]
        if len(matches) == 1:
            return matches[0]
        if matches:
            # CRC-8 is affine in the step: some steps a wrap apart (16368 and 16384, …) match
            # for every payload.  A wrong first step would put every frame after it out of
            # reach; a frame left unanswered costs nothing, the next one decides.
            logger.debug("controller: PLANT_MEAS seq=%d is any of steps %s", seq, matches)
            return None
        self.port.check_step(frame, max(first, resolved))  # counts the crc fault
        return None

    def _fault(self, cls: type[FrameFaultError], message: str, name: str = "PLANT_MEAS") -> None:
        self.port.count_fault(cls(f"controller: {message}", frame=name))

    def supersede(self, frame: DecodedFrame, now_ns: int) -> None:
        """A measurement with a newer one waiting (realtime, behind the plant): checked and
        fed to the law as any (its state stays one step per period), no command sent."""
        if frame.name != "PLANT_MEAS":
            super().supersede(frame, now_ns)
        elif self._on_measurement(frame, now_ns, answer=False):
            self.superseded += 1

    def _on_measurement(self, frame: DecodedFrame, now_ns: int, *, answer: bool = True) -> bool:
        """Resolve, check and answer a PLANT_MEAS (``answer=False``: the law takes it, no
        command goes out); whether the law took it."""
        seq = frame.values["seq"]
        k = self._resolve(frame, now_ns)
        if k is None:
            return False
        if k == self.k:  # lockstep retry of the step just answered
            if frame.data != self._answered:
                self._fault(ConflictFrameError, f"a second, different PLANT_MEAS for step {k}")
            elif self._cached is not None:
                self.retries_answered += 1
                self.port.resend(self._cached)
            return False
        truth = self._truth
        if truth is not None and truth.values["seq"] != seq:
            truth = None
        if truth is not None:
            self._truth = None
            if not self.port.check_step(truth, k):
                truth = None
        if self.config.needs_truth and truth is None:
            self.missing_truth += 1
            logger.debug("controller: step %d without its PLANT_TRUTH, not answered", k)
            return False
        t_ns = k * self.period_ns
        meas = self.port.admit(frame, t_ns).values
        tv = self.port.admit(truth, t_ns).values if truth is not None else None
        nan = math.nan
        mf = MeasurementFrame(
            step=k,
            t_s=k * self.config.period_s,
            omega_td_rad_s=meas["omega_td"],
            tau_td_nm=meas["tau_td"],
            tau_motor_nm=meas["tau_motor"],
            omega_dh_rad_s=tv["omega_dh"] if tv else nan,
            disturbance_nm=tv["disturbance"] if tv else nan,
            stuck_fraction=tv["stuck_fraction"] if tv else nan,
            running=bool(meas["running"]),
            watchdog_tripped=bool(meas["watchdog_tripped"]),
            clamped=bool(meas["clamped"]),
            cmd_fault=bool(meas["cmd_fault"]),
            received_ns=now_ns,
        )
        self.state = NodeState.RUNNING
        torque = float(self.law(mf))
        lo, hi = self._torque_range
        if math.isfinite(torque) and not lo <= torque <= hi:
            if not self._clamp_warned:
                self._clamp_warned = True
                logger.warning(
                    "controller: torque %.1f N·m beyond the frame range [%g, %g], clamped",
                    torque, lo, hi,
                )  # fmt: skip
            torque = min(max(torque, lo), hi)
        if not answer:
            self.k, self._answered, self._last_rx_ns = k, frame.data, now_ns
            self._cached = None
            return True
        echo = k % self._echo_modulo
        self._cached = self.port.send(
            "TORQUE_CMD",
            {"torque": torque, "seq_echo": echo, "mode": MODE_TORQUE, "alive": self._alive},
            t_ns=t_ns,
            step=k,
        )
        self._alive = (self._alive + 1) % SEQ_MODULO
        self.k = k
        self._answered = frame.data
        self._last_rx_ns = now_ns
        self.commands_sent += 1
        if self.on_step is not None:
            self.on_step(mf, torque)
        return True

    def next_wakeup_ns(self) -> int | None:
        if self.config.handshake_timeout_s is None or self._last_rx_ns is None or self.done:
            return None
        return self._last_rx_ns + seconds_to_ns(self.config.handshake_timeout_s)

    def on_wakeup(self, now_ns: int) -> None:
        assert self.k is not None
        raise HandshakeTimeoutError(
            f"controller: no PLANT_MEAS for step {self.k + 1} "
            f"(t={(self.k + 1) * self.config.period_s:.6g} s) within "
            f"{self.config.handshake_timeout_s:g} s"
        )
