"""CAN-layer benchmarks: lockstep round trips per second, and the bench's bus load.

``drillbench perf can-lockstep``: steps per second of the lockstep handshake (one
PLANT_TRUTH + PLANT_MEAS out, one TORQUE_CMD back per step) with trivial nodes, so the
figure is the transport's and the codec's cost: over ``virtual`` in one thread, over
``remote`` between two processes, and over ``socketcan:vcan0`` where it exists; plus
the real paper-a plant and stiff PI over ``virtual`` for scale.

``drillbench perf remote-client``: CPU per frame sent and received by the ``remote`` bus's
client (:mod:`drivers.remote_client`) beside python-can-remote's own, over one relay.

``drillbench perf codec``: CPU per frame encoded and decoded by the bench's codec
(:mod:`drivers.codec`, checks and CRC included) beside cantools' own ``Message.encode`` and
``decode`` of the same physical values, the generic packer a cantools user would call.

``drillbench perf can-load``: frames and bits per second the bench puts on a classical
CAN bus at 1 Mbit/s and 500 kbit/s for 100 Hz and 1 kHz control, against capacity, with
worst-case stuffing and with the stuffing measured on real paper-a traffic.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import select
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from bench.units import NS_PER_S
from drivers.busload import bus_load, frame_bits
from drivers.codec import Codec
from drivers.controller_role import ControllerConfig, ControllerRole
from drivers.handshake import PlantConfig, plant_role
from drivers.port import Port
from drivers.runtime import NodeLoop, run_in_process
from plant_emulator.model import PlantOutput

PERIOD = 0.01


class _NullPlant:
    """A plant that costs nothing: what is left is the bus and the codec."""

    sample = PlantOutput(
        t_s=0.0,
        omega_td_rad_s=1.0,
        tau_td_nm=100.0,
        omega_dh_rad_s=1.0,
        tau_motor_nm=0.0,
        disturbance_nm=0.0,
        stuck_fraction=0.0,
    )

    def output(self) -> PlantOutput:
        return self.sample

    def step(self, tau_motor_nm: float, dt_s: float) -> PlantOutput:
        return self.sample


def _null_law(meas: Any) -> float:
    return 0.0


# --------------------------------------------------------------------------- lockstep
def _in_process(steps: int, real: bool) -> float:
    import can

    channel = f"perf-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    codec = Codec()
    times: list[int] = []
    try:
        plant_port = Port(buses[0], codec, node="plant")
        ctrl_port = Port(buses[1], codec, node="controller")
        cfg = PlantConfig(period_s=PERIOD, steps=steps, start="now")
        if real:
            from bench.config import load_scenario
            from bench.session.build import build_controller, build_plant
            from bench.session.controller_node import control_law

            scenario = load_scenario("paper-a")
            plant: Any = build_plant(scenario)
            law = control_law(build_controller(scenario))
        else:
            plant, law = _NullPlant(), _null_law
        loops = [
            NodeLoop(plant_role(plant_port, plant, cfg, lambda r: times.append(r.decided_ns))),
            NodeLoop(ControllerRole(ctrl_port, law, ControllerConfig(period_s=PERIOD))),
        ]
        run_in_process(loops)
    finally:
        for bus in buses:
            bus.shutdown()
    return (len(times) - 1) / ((times[-1] - times[0]) / NS_PER_S)


def _two_processes(bus: str, steps: int) -> float:
    from drivers.bus import BusSession
    from drivers.supervisor import Supervisor

    root = Path(__file__).resolve().parents[1]
    with BusSession(bus) as session:
        spec = str(session.spec)
        cmd = [sys.executable, "-m", "bench.perf.can", "--bus", spec, "--steps", str(steps)]
        procs = [
            subprocess.Popen([*cmd, "--node", n], cwd=root, stdout=subprocess.PIPE)
            for n in ("plant", "controller")
        ]
        port = Port(session.open(), Codec(), node="bench", own_bus=True)
        try:
            sup = Supervisor(port)
            sup.wait_ready(timeout_s=60)
            sup.start()
            # Keep reading the bus meanwhile, as a recording orchestrator does.
            sup.wait_stopped("plant", timeout_s=300)
            out = _read_line(procs[0], 60)
        finally:
            port.close()
            for proc in procs:
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                if proc.stdout is not None:
                    proc.stdout.close()
    return json.loads(out)["steps_per_s"]


def _read_line(proc: subprocess.Popen, timeout_s: float) -> bytes:
    assert proc.stdout is not None
    fd, buf = proc.stdout.fileno(), b""
    deadline = time.monotonic() + timeout_s
    while not buf.endswith(b"\n"):
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        chunk = os.read(fd, 4096) if ready else b""
        if not chunk:
            raise RuntimeError(f"benchmark node ended without a result (exit {proc.poll()})")
        buf += chunk
    return buf


def _node_main(args: argparse.Namespace) -> int:
    """One trivial node for :func:`_two_processes`; the plant prints its steps/s."""
    from drivers.bus import open_bus

    codec = Codec()
    port = Port(open_bus(args.bus), codec, node=args.node, own_bus=True)
    times: list[int] = []
    with port:
        if args.node == "plant":
            cfg = PlantConfig(period_s=PERIOD, steps=args.steps, handshake_timeout_s=10.0)
            role: Any = plant_role(port, _NullPlant(), cfg, lambda r: times.append(r.decided_ns))
        else:
            role = ControllerRole(port, _null_law, ControllerConfig(period_s=PERIOD))
        NodeLoop(role).run()
    if args.node == "plant":
        rate = (len(times) - 1) / ((times[-1] - times[0]) / NS_PER_S)
        sys.stdout.write(json.dumps({"steps_per_s": rate}) + "\n")
    return 0


def lockstep_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Lockstep steps per second per transport."""
    from drivers.bus import socketcan_status

    quick = getattr(args, "quick", False)
    steps = 2000 if quick else 10000
    cases: list[tuple[str, str, Any]] = [
        ("virtual", "one thread, null plant and law", lambda: _in_process(steps, False)),
        ("virtual", "one thread, paper-a plant + stiff_pi", lambda: _in_process(steps // 2, True)),
        ("remote", "two processes + server, null nodes", lambda: _two_processes("remote", steps)),
    ]
    if socketcan_status("vcan0").usable:
        cases.append(
            ("socketcan:vcan0", "two processes, null nodes",
             lambda: _two_processes("socketcan:vcan0", steps))
        )  # fmt: skip
    rows = []
    for bus, what, measure in cases:
        rate = measure()
        rows.append(
            {"bus": bus, "nodes": what, "steps_per_s": round(rate), "round_trip_us": 1e6 / rate}
        )
    return rows


# --------------------------------------------------------------------------- client
def _client_cpu_us(make: Any, relay: Any, frames: int) -> tuple[float, float]:
    """CPU of this thread per frame sent and per frame received (two clients of ``make``;
    the frames are read once the relay has passed them all on)."""
    import can

    from drivers.bus import close_bus

    a, b = make(), make()
    msg = can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False)
    try:
        relayed = relay.stats()["frames"]
        t0 = time.thread_time()
        for _ in range(frames):
            a.send(msg)
        send = time.thread_time() - t0
        deadline = time.monotonic() + 30.0
        while relay.stats()["frames"] < relayed + frames and time.monotonic() < deadline:
            time.sleep(0.01)
        t0 = time.thread_time()
        got = 0
        while got < frames:
            got += b.recv(5.0) is not None
        recv = time.thread_time() - t0
    finally:
        close_bus(a)
        close_bus(b)
    return 1e6 * send / frames, 1e6 * recv / frames


def client_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The ``remote`` bus's client beside python-can-remote's own, over one relay.

    CPU of this thread per frame sent and received (the relay runs in a thread of its own,
    not counted; the frames are read once they have all arrived: the client's own work),
    the two clients in turn, ``rounds`` times, the lowest of each counting.
    """
    from can_remote.client import RemoteBus

    from drivers.remote_client import RemoteClientBus
    from drivers.remote_relay import RelayServerThread

    quick = getattr(args, "quick", False)
    frames, rounds = (2000, 3) if quick else (10000, 5)
    clients = {
        "the bench's (drivers.remote_client)": RemoteClientBus,
        "python-can-remote's RemoteBus": RemoteBus,
    }
    best: dict[str, tuple[float, float]] = {}
    with RelayServerThread() as relay:
        for i in range(rounds):
            order = list(clients) if i % 2 == 0 else list(clients)[::-1]
            for name in order:
                send, recv = _client_cpu_us(lambda c=clients[name]: c(relay.url), relay, frames)
                old = best.get(name, (math.inf, math.inf))
                best[name] = (min(old[0], send), min(old[1], recv))
    peer = best["python-can-remote's RemoteBus"]
    return [
        {
            "client": name,
            "send_cpu_us": send,
            "recv_cpu_us": recv,
            "send_vs_peer": peer[0] / send,
            "recv_vs_peer": peer[1] / recv,
        }
        for name, (send, recv) in best.items()
    ]


# --------------------------------------------------------------------------- codec
#: Physical values of the frames of a step (the hot path of every node).
_STEP_FRAMES = {
    "PLANT_MEAS": {"omega_td": 1.234, "tau_td": 12345.6, "tau_motor": -1000.0, "seq": 3,
                   "running": 1, "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0},
    "PLANT_TRUTH": {"omega_dh": 2.5, "disturbance": -310.4, "stuck_fraction": 0.25, "seq": 3},
    "TORQUE_CMD": {"torque": 7123.4, "seq_echo": 19, "mode": 1, "alive": 5},
}  # fmt: skip


def _cpu_us(call: Any, n: int) -> float:
    t0 = time.thread_time()
    for _ in range(n):
        call()
    return 1e6 * (time.thread_time() - t0) / n


def codec_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The codec beside cantools' generic ``encode``/``decode``, per frame of a step.

    CPU of this thread per call, the two in turn, ``rounds`` times, the lowest counting.
    cantools gets the CRC's value as one more signal (it does not compute it).
    """
    quick = getattr(args, "quick", False)
    n, rounds = (2000, 3) if quick else (20000, 5)
    codec = Codec()
    rows = []
    for name, values in _STEP_FRAMES.items():
        spec = codec.spec(name)
        msg = codec.database.get_message_by_name(name)
        step = values[spec.step_signal] + 3 * spec.step_modulo if spec.step_signal else None
        data = codec.encode(name, values, step=step)
        peer_values = dict(values, crc=data[-1]) if spec.protected else values
        calls = {
            "encode": (
                functools.partial(codec.encode, name, values, step=step),
                functools.partial(msg.encode, peer_values, strict=True),
            ),
            "decode": (
                functools.partial(codec.decode, spec.frame_id, data),
                functools.partial(msg.decode, data, decode_choices=False),
            ),
        }
        for what, (ours, peer) in calls.items():
            best = [math.inf, math.inf]
            for i in range(rounds):
                order = (0, 1) if i % 2 == 0 else (1, 0)
                for j in order:
                    best[j] = min(best[j], _cpu_us((ours, peer)[j], n))
            rows.append({"frame": name, "call": what, "codec_us": best[0],
                         "cantools_us": best[1], "vs_peer": best[1] / best[0]})  # fmt: skip
    return rows


# --------------------------------------------------------------------------- bus load
def _typical_bits() -> dict[str, float]:
    """Mean bits per frame (exact stuffing) of 10 s of real paper-a lockstep traffic."""
    import can

    from bench.config import load_scenario
    from bench.session.build import build_controller, build_plant
    from bench.session.controller_node import controller_node
    from bench.session.plant_node import config_from_scenario, plant_node

    scenario = load_scenario("paper-a", ["reference=[{at_s: 0, to_rpm: 60, ramp_s: 2}]"])
    channel = f"load-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    bits: dict[str, list[int]] = {}

    def tap(event: Any) -> None:
        if event.direction == "tx" and event.frame is not None:
            msg = event.message
            bits.setdefault(event.frame.name, []).append(
                frame_bits(msg.arbitration_id, bytes(msg.data))
            )

    try:
        codec = Codec()
        pport = Port(buses[0], codec, node="plant", tap=tap)
        cport = Port(buses[1], codec, node="controller", tap=tap)
        cfg = config_from_scenario(scenario, steps=1000, start="now")
        run_in_process(
            [
                plant_node(pport, build_plant(scenario), cfg),
                controller_node(cport, build_controller(scenario)),
            ]
        )
    finally:
        for bus in buses:
            bus.shutdown()
    return {name: sum(v) / len(v) for name, v in bits.items()}


def bus_load_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Frames and bits per second against the capacity of a classical CAN bus."""
    codec = Codec()
    lengths = {name: spec.length for name, spec in codec.frames.items()}
    typical = _typical_bits()
    rows = []
    for bitrate in (1_000_000, 500_000):
        for hz in (100.0, 1000.0):
            for truth in (True, False):
                load = bus_load(lengths, hz, bitrate, truth=truth, typical_bits=typical)
                rows.append(
                    {
                        "bitrate_kbps": bitrate // 1000,
                        "control_hz": int(hz),
                        "truth_frame": "yes" if truth else "no",
                        "frames_per_s": round(load.frames_per_s),
                        "kbit_s_worst": load.bits_per_s_worst / 1e3,
                        "load_worst_pct": 100 * load.load_worst,
                        "kbit_s_typical": (load.bits_per_s_typical or 0.0) / 1e3,
                        "load_typical_pct": 100 * (load.bits_per_s_typical or 0.0) / bitrate,
                    }
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    """Child-process entry of the two-process benchmark (``--node plant|controller``)."""
    parser = argparse.ArgumentParser(prog="python -m bench.perf.can")
    parser.add_argument("--node", choices=("plant", "controller"), required=True)
    parser.add_argument("--bus", required=True)
    parser.add_argument("--steps", type=int, default=10000)
    return _node_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
