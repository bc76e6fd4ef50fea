"""Fake plant and controller for the CAN-layer tests, and child-process entry points.

The fakes are stricter than the real things: the plant checks every torque is finite
and every dt a whole positive number of periods; its outputs are simple functions of
the step, so a test can tell from any frame which step produced it.  The control laws
likewise encode the step they answer in the torque (``ramp``: 10 N·m per step).
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any

from bench.units import seconds_to_ns
from drivers.bus import BusSession, open_bus
from drivers.codec import Codec
from drivers.controller_role import ControllerConfig, ControllerRole, MeasurementFrame
from drivers.handshake import PlantConfig, StepRecord, plant_role
from drivers.impairments import LinkImpairments, PathImpairment
from drivers.link import Link
from drivers.port import Port
from drivers.runtime import NodeLoop
from drivers.supervisor import Supervisor
from tests.paths import REPO
from tests.timing import scaled

#: Speed of the fake plant at step k: OMEGA_PER_STEP · k (wrapped), rad/s.
OMEGA_PER_STEP = 0.001234
START_TIMEOUT_S = scaled(120.0)  # python start-up under TCG in the CI VM takes seconds


@dataclass(frozen=True)
class FakeOutput:
    t_s: float
    omega_td_rad_s: float
    tau_td_nm: float
    omega_dh_rad_s: float
    tau_motor_nm: float
    disturbance_nm: float
    stuck_fraction: float


def fake_omega(step: int) -> float:
    """The fake plant's top-drive speed at step k (stays within the frame's range)."""
    return OMEGA_PER_STEP * (step % 20000) - 12.0


class FakePlant:
    """A plant whose outputs at step k are known functions of k."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.step_count = 0
        self.last_torque = 0.0

    def output(self) -> FakeOutput:
        k = self.step_count
        return FakeOutput(
            t_s=k * self.period_s,
            omega_td_rad_s=fake_omega(k),
            tau_td_nm=1.5 * (k % 1000),
            omega_dh_rad_s=-fake_omega(k),
            tau_motor_nm=self.last_torque,
            disturbance_nm=0.25 * (k % 100),
            stuck_fraction=(k % 11) / 10,
        )

    def step(self, tau_motor_nm: float, dt_s: float) -> FakeOutput:
        if not math.isfinite(tau_motor_nm):
            raise AssertionError(f"fake plant: torque {tau_motor_nm!r} is not finite")
        n = dt_s / self.period_s
        if not (n >= 1 and abs(n - round(n)) < 1e-9):
            raise AssertionError(f"fake plant: dt={dt_s!r} is not a whole number of periods")
        self.step_count += round(n)
        self.last_torque = tau_motor_nm
        return self.output()


#: Control laws by name: torque as a function of the measurement frame.
LAWS: dict[str, Callable[[MeasurementFrame], float]] = {
    "ramp": lambda m: 10.0 * m.step,
    "ramp_offset": lambda m: 10.0 * m.step + 3.3,
    "constant": lambda m: 1000.0,
}


# --------------------------------------------------------------------------- children
def _link(doc: dict[str, Any] | None) -> LinkImpairments | None:
    if doc is None:
        return None
    return LinkImpairments(
        command=PathImpairment(**doc.get("command", {})),
        measurement=PathImpairment(**doc.get("measurement", {})),
        seed=doc.get("seed", 0),
    )


def link_doc(link: LinkImpairments | None) -> dict[str, Any] | None:
    """A :class:`LinkImpairments` as JSON-able data (for the child's argument)."""
    if link is None:
        return None
    return {"command": asdict(link.command), "measurement": asdict(link.measurement),
            "seed": link.seed}  # fmt: skip


def _port(node: str, bus: str, link: LinkImpairments | None, paths: Sequence[str], clock: str):
    codec = Codec()
    impaired = None if link is None else Link(link, codec, paths=paths, clock=clock)
    return Port(open_bus(bus), codec, node=node, link=impaired, own_bus=True)


def run_plant(job: dict[str, Any]) -> dict[str, Any]:
    """Run the fake plant node; its step records and counters."""
    records: list[tuple] = []

    def keep(r: StepRecord) -> None:
        records.append(
            (r.step, r.torque_nm, r.watchdog_tripped, r.decided_ns, r.command_rx_ns, r.deadline_ns)
        )

    cfg = PlantConfig(**job["config"])
    if job.get("scenario"):  # the real plant of a built-in scenario
        from bench.config import load_scenario
        from bench.session.build import build_plant

        plant: Any = build_plant(load_scenario(job["scenario"], job.get("overrides", ())))
    else:
        plant = FakePlant(cfg.period_s)
    port = _port("plant", job["bus"], _link(job.get("link")), job.get("paths", ()), cfg.clock)
    result: dict[str, Any] = {"records": records}
    with port:
        try:
            role = NodeLoop(plant_role(port, plant, cfg, keep)).run()
        finally:
            result["faults"] = port.faults.as_dict()
    result["link"] = port.link.stats() if port.link else {}
    result["trips"] = getattr(role, "watchdog_trips", 0)
    result["overruns"] = getattr(getattr(role, "schedule", None), "overruns", 0)
    return result


def run_controller(job: dict[str, Any]) -> dict[str, Any]:
    """Run a controller node with a fake law; what it saw and sent."""
    seen: list[tuple] = []

    def keep(m: MeasurementFrame, torque: float) -> None:
        seen.append((m.step, m.omega_td_rad_s, m.tau_td_nm, torque))

    cfg = ControllerConfig(**job["config"])
    if job.get("scenario"):  # the scenario's real controller
        from bench.config import load_scenario
        from bench.session.build import build_controller
        from bench.session.controller_node import control_law

        scenario = load_scenario(job["scenario"], job.get("overrides", ()))
        law = control_law(build_controller(scenario))
    else:
        law = LAWS[job["law"]]
    port = _port("controller", job["bus"], _link(job.get("link")), job.get("paths", ()), cfg.clock)
    result: dict[str, Any] = {"seen": seen}
    with port:
        try:
            NodeLoop(ControllerRole(port, law, cfg, keep)).run()
        finally:
            result["faults"] = port.faults.as_dict()
    return result


def main(argv: Sequence[str]) -> int:
    """``python -m tests.drivers.fake_nodes JOB_JSON``: one node; one JSON line on stdout."""
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    job = json.loads(argv[0])
    try:
        result = {"ok": True, **(run_plant if job["role"] == "plant" else run_controller)(job)}
    except BaseException as err:  # reported to the test, which fails with it
        result = {"ok": False, "error": f"{type(err).__name__}: {err}",
                  "trace": traceback.format_exc()}  # fmt: skip
    sys.stdout.write(json.dumps(result) + "\n")
    sys.stdout.flush()
    return 0


# --------------------------------------------------------------------------- harness


class Child:
    """A node in a child process (``python -m tests.drivers.fake_nodes``)."""

    def __init__(self, job: dict[str, Any]) -> None:
        self.name = job["role"]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.drivers.fake_nodes", json.dumps(job)],
            cwd=REPO,
            stdout=subprocess.PIPE,
        )
        self._out = b""

    def result(self, timeout_s: float) -> dict[str, Any]:
        """The child's result line (raises if none comes in time)."""
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while not self._out.endswith(b"\n"):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no result from the {self.name} node within {timeout_s} s")
            ready, _, _ = select.select([fd], [], [], remaining)
            if ready:
                chunk = os.read(fd, 65536)
                if not chunk:
                    raise AssertionError(
                        f"the {self.name} node ended without a result (exit {self.proc.wait()})"
                    )
                self._out += chunk
        return json.loads(self._out)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(10)

    def close(self, timeout_s: float = 20.0) -> None:
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


@dataclass
class Bench:
    """A running two-process bench as a test sees it."""

    session: BusSession
    supervisor: Supervisor
    children: dict[str, Child]

    def spawn(self, name: str, **job: Any) -> Child:
        """Start a node (``role="plant"`` or ``"controller"``) on this bench's bus."""
        if "link" in job and isinstance(job["link"], LinkImpairments):
            job["link"] = link_doc(job["link"])
        child = Child({"bus": str(self.session.spec), **job})
        self.children[name] = child
        return child

    def wait_frames(
        self, predicate: Callable[[Any], bool], count: int = 1, timeout_s: float = 30.0
    ) -> int:
        """Poll the bus until ``count`` frames satisfy ``predicate``; monotonic ns then."""
        seen = 0
        deadline = time.monotonic_ns() + seconds_to_ns(timeout_s)
        while seen < count:
            if time.monotonic_ns() >= deadline:
                raise AssertionError(f"only {seen} of {count} expected frames in {timeout_s} s")
            frame = self.supervisor.poll(deadline)
            if frame is not None and predicate(frame):
                seen += 1
        return time.monotonic_ns()


@contextmanager
def bench(bus: str, *, clock: str = "lockstep") -> Iterator[Bench]:
    """A bus session, a supervisor on it, and cleanup of every child spawned."""
    with BusSession(bus) as session:
        port = Port(session.open(), Codec(), node="bench", own_bus=True)
        b = Bench(session, Supervisor(port, clock=clock), {})
        try:
            yield b
        finally:
            for child in b.children.values():
                child.close()
            port.close()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
