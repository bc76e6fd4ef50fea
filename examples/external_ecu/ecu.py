"""An external ECU for drillbench: a stiff speed PI that speaks the bench's CAN contract.

Nothing of drillbench is imported: this is what a controller on another machine, written
against ``drivers/drillbench.dbc`` alone with python-can and cantools, does.  Against the
bench's plant (docs/howto/external-ecu.md):

    drillbench run paper-a --node plant --bus remote --controller external:example
    python examples/external_ecu/ecu.py --interface remote --channel ws://127.0.0.1:PORT/

Without ``--interface`` it opens the bus python-can is configured for (``CAN_INTERFACE``,
``CAN_CHANNEL``, ``~/.canrc``).  It says READY in its heartbeat, waits for BENCH_CTRL START,
takes the set-point from BENCH_SETPOINT, answers every PLANT_MEAS with a TORQUE_CMD and
ends on BENCH_CTRL STOP: last heartbeat STOPPED, bus shut down, exit 0.  Exit 1 when the
bus goes away or stays silent for ``--timeout-s``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import can
import cantools

DBC = Path(__file__).resolve().parents[2] / "drivers" / "drillbench.dbc"

# The contract's values (the DBC's value tables and comments).
READY, RUNNING, STOPPED = 1, 2, 3
START, STOP = 1, 2
MODE_TORQUE = 1
HEARTBEAT_S = 0.1


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_crc(frame_id: int, data: bytes, step: int = 0, run_id: int = 0) -> int:
    """The CRC in a frame's last byte: over the data ID (id, run id), the step and the data."""
    head = frame_id.to_bytes(2, "little") + run_id.to_bytes(4, "little")
    return crc8(head + (step % 2**32).to_bytes(4, "little") + bytes(data[:-1]))


class Wire:
    """The DBC over a python-can bus: encode with the CRC, decode only what checks."""

    def __init__(self, bus: can.BusABC, dbc: Path, node_offset: int) -> None:
        self.bus = bus
        self.db = cantools.database.load_file(str(dbc))
        self.offset = node_offset
        self.faults = 0

    def send(self, name: str, values: dict, step: int = 0) -> None:
        msg = self.db.get_message_by_name(name)
        data = bytearray(msg.encode({**values, "crc": 0}))
        frame_id = msg.frame_id + self.offset
        data[-1] = e2e_crc(frame_id, data, step)
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def name(self, frame: can.Message) -> str | None:
        try:
            return self.db.get_message_by_frame_id(frame.arbitration_id - self.offset).name
        except KeyError:
            return None

    def decode(self, frame: can.Message, step: int = 0) -> dict | None:
        """The frame's values if its CRC checks for ``step``; else ``None`` (counted)."""
        if frame.data[-1] != e2e_crc(frame.arbitration_id, frame.data, step):
            self.faults += 1
            return None
        msg = self.db.get_message_by_frame_id(frame.arbitration_id - self.offset)
        return msg.decode(bytes(frame.data), decode_choices=False)


class SpeedPI:
    """u = kp·e + ki·∫e on the top-drive speed, with anti-windup at the torque limit."""

    def __init__(self, kp_nms: float, ki_nm: float, limit_nm: float, period_s: float) -> None:
        self.kp, self.ki, self.limit, self.dt = kp_nms, ki_nm, limit_nm, period_s
        self.integral = 0.0

    def step(self, ref_rad_s: float, omega_rad_s: float) -> float:
        error = ref_rad_s - omega_rad_s
        candidate = self.integral + error * self.dt
        u = self.kp * error + self.ki * candidate
        if abs(u) > self.limit and (u > 0) == (error > 0):
            u = self.kp * error + self.ki * self.integral  # freeze the integrator
        else:
            self.integral = candidate
        return min(max(u, -self.limit), self.limit)


class Setpoints:
    """BENCH_SETPOINT samples: the newest one at or before step k, extrapolated to k."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.samples: list[tuple[int, float, float]] = []  # (step, rad/s, rad/s²), in order

    def add(self, near_step: int, values: dict) -> None:
        low = values["step"]
        step = near_step + ((low - near_step + 32768) % 65536 - 32768)  # nearest to near_step
        self.samples = [s for s in self.samples if s[0] < step][-8:]
        self.samples.append((step, values["omega_ref"], values["domega_ref"]))

    def at(self, k: int) -> float | None:
        for step, omega, slope in reversed(self.samples):
            if step <= k:
                return omega + slope * (k - step) * self.period_s
        return None

    def holds(self, k: int) -> bool:
        """Whether the sample that holds at step k has come: a later one has, or the
        newest one at or before k is less than one sample spacing before it."""
        steps = [step for step, _, _ in self.samples]
        if any(step > k for step in steps):
            return True
        if len(steps) < 2 or steps[-1] > k:
            return False
        return k - steps[-1] < steps[-1] - steps[-2]


class Ecu:
    """The ECU's loop: heartbeats, the bench's commands, one torque per measurement."""

    def __init__(self, wire: Wire, law: SpeedPI, period_s: float) -> None:
        self.wire = wire
        self.law = law
        self.setpoints = Setpoints(period_s)
        self.state = READY
        self.started = False
        self.k: int | None = None  # the last step answered
        self.plant_step = 0  # from the plant's heartbeat
        self.alive_hb = 0
        self.alive_cmd = 0
        self.bench_counter: int | None = None
        self.cached: dict | None = None
        self.commands = 0
        self.next_hb = 0.0
        # Lockstep (the plant's heartbeat says clock 0): a measurement waits for the
        # set-point sample that holds at its step, so the run does not depend on when the
        # bench's samples arrive; realtime answers at once, extrapolating.
        self.lockstep = True
        self.waiting: can.Message | None = None

    def heartbeat(self) -> None:
        values = {
            "state": self.state,
            "alive": self.alive_hb,
            "clock": 0,
            "faults": min(self.wire.faults, 0xFFFF),
            "step": (self.k or 0) % 2**24,
        }
        self.wire.send("HEARTBEAT_CONTROLLER", values)
        self.alive_hb = (self.alive_hb + 1) % 16
        self.next_hb = time.monotonic() + HEARTBEAT_S

    def run(self, timeout_s: float) -> int:
        last_rx = time.monotonic()
        while True:
            if time.monotonic() >= self.next_hb:
                self.heartbeat()
            frame = self.wire.bus.recv(timeout=max(0.0, self.next_hb - time.monotonic()))
            if frame is None:
                if time.monotonic() - last_rx > timeout_s:
                    print(f"ecu: no frame for {timeout_s:g} s, giving up", file=sys.stderr)
                    return 1
                continue
            last_rx = time.monotonic()
            if self.on_frame(frame):
                return 0

    def on_frame(self, frame: can.Message) -> bool:
        """Handle one frame; True on BENCH_CTRL STOP."""
        name = self.wire.name(frame)
        if name == "BENCH_CTRL":
            return self.on_command(frame)
        if name == "BENCH_SETPOINT":
            values = self.wire.decode(frame)
            if values is not None:
                self.setpoints.add(self.k if self.k is not None else self.plant_step, values)
                if self.waiting is not None:
                    waiting, self.waiting = self.waiting, None
                    self.on_measurement(waiting)
        elif name == "HEARTBEAT_PLANT":
            values = self.wire.decode(frame)
            if values is not None:
                self.plant_step = values["step"]
                self.lockstep = values["clock"] == 0
        elif name == "PLANT_MEAS" and self.started:
            self.on_measurement(frame)
        return False

    def on_command(self, frame: can.Message) -> bool:
        values = self.wire.decode(frame)
        if values is None:
            return False
        counter, last = values["counter"], self.bench_counter
        if last is not None and not 0 < (counter - last) % 65536 < 32768:
            self.wire.faults += 1  # a repeated or replayed command
            return False
        self.bench_counter = counter
        if values["command"] == START:
            self.started = True
            print("ecu: BENCH_CTRL START", file=sys.stderr)
        elif values["command"] == STOP:
            self.state = STOPPED
            self.heartbeat()
            print(
                f"ecu: BENCH_CTRL STOP after step {self.k}: {self.commands} commands, "
                f"{self.wire.faults} faults; stopping",
                file=sys.stderr,
            )
            return True
        return False

    def on_measurement(self, frame: can.Message) -> None:
        seq = frame.data[6] & 0x0F  # PLANT_MEAS.seq: bits 48..51
        base = self.k if self.k is not None else self.plant_step - 1
        k = base + ((seq - base) % 16 or (0 if self.k is not None else 16))
        if self.k is not None and k == self.k:  # the plant's retry of the step answered
            if self.cached is not None:
                self.wire.send("TORQUE_CMD", self.cached, step=k)
            return
        values = self.wire.decode(frame, step=k)
        if values is None:
            return
        if self.lockstep and not self.setpoints.holds(k):
            self.waiting = frame  # answered when its set-point comes
            return
        ref = self.setpoints.at(k)
        if ref is None:
            ref = values["omega_td"]  # no set-point yet: hold the speed it has
        torque = round(self.law.step(ref, values["omega_td"]), 1)
        self.cached = {"torque": torque, "seq_echo": k % 65536, "mode": MODE_TORQUE,
                       "alive": self.alive_cmd}  # fmt: skip
        self.wire.send("TORQUE_CMD", self.cached, step=k)
        self.alive_cmd = (self.alive_cmd + 1) % 16
        self.k = k
        self.commands += 1
        self.state = RUNNING


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interface", help="python-can interface (default: python-can's config)")
    parser.add_argument("--channel", help="its channel, e.g. ws://127.0.0.1:PORT/ or can0")
    parser.add_argument("--dbc", type=Path, default=DBC, help="the bench's DBC")
    parser.add_argument("--node-offset", type=int, default=0, help="bench number 0..15")
    parser.add_argument("--period-s", type=float, default=0.01, help="control period, s")
    parser.add_argument("--kp-nms", type=float, default=10000.0, help="proportional gain")
    parser.add_argument("--ki-nm", type=float, default=3000.0, help="integral gain")
    parser.add_argument("--torque-limit-nm", type=float, default=30000.0)
    parser.add_argument("--timeout-s", type=float, default=30.0, help="silence that ends it")
    args = parser.parse_args(argv)
    config = {k: v for k, v in (("interface", args.interface), ("channel", args.channel)) if v}
    bus = can.Bus(**config)
    print(f"ecu: on {bus.channel_info}", file=sys.stderr)
    try:
        wire = Wire(bus, args.dbc, args.node_offset)
        law = SpeedPI(args.kp_nms, args.ki_nm, args.torque_limit_nm, args.period_s)
        return Ecu(wire, law, args.period_s).run(args.timeout_s)
    except Exception as err:  # the bus went away (remote: WebsocketClosed) or failed
        print(f"ecu: the bus failed: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()  # remote: a WebSocket close the relay answers


if __name__ == "__main__":
    sys.exit(main())
