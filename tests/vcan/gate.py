"""Gate for tests marked ``vcan``: they need a real SocketCAN interface vcan0 that is up.

Where vcan0 is missing they are skipped with the reason and the way to run them anyway
(``scripts/vcan_vm.py`` boots a VM that has one).  With ``DRILLBENCH_REQUIRE_VCAN=1`` (the
VM harness sets it) a missing vcan0 is a failure instead: CI must never skip them silently.

Loaded from ``tests/conftest.py`` through ``pytest_plugins`` so that a ``vcan`` test
anywhere under tests/ is gated, not only those in this folder.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import pytest

CHANNEL = "vcan0"
REQUIRE_ENV = "DRILLBENCH_REQUIRE_VCAN"
_IFF_UP = 0x1
_ARPHRD_CAN = 280


@functools.cache
def vcan0_problem() -> str | None:
    """Why vcan0 cannot be used here, or None when it is up and python-can opens it."""
    sysdir = Path("/sys/class/net") / CHANNEL
    if not sysdir.exists():
        return f"no network interface {CHANNEL}"
    try:
        if int((sysdir / "type").read_text()) != _ARPHRD_CAN:
            return f"{CHANNEL} is not a CAN interface"
        if not int((sysdir / "flags").read_text(), 16) & _IFF_UP:
            return f"{CHANNEL} exists but is down (sudo ip link set up {CHANNEL})"
    except (OSError, ValueError) as exc:
        return f"cannot read {sysdir}: {exc}"
    import can

    try:
        bus = can.Bus(interface="socketcan", channel=CHANNEL)
    except (OSError, can.CanError) as exc:
        return f"python-can cannot open socketcan {CHANNEL}: {exc}"
    bus.shutdown()
    return None


@functools.cache
def warm_plant() -> None:
    """Load what a run loads in this process, once: the plant's compiled kernel (numba)
    and what its metrics import (scipy.signal).

    The vcan tests fork their nodes (and runs) from the pytest process, so what is loaded
    here is loaded in every node and run; each would otherwise import numba and scipy for
    itself, a minute or more apiece under the VM's emulation (a second natively).
    """
    from bench.config import load_scenario
    from bench.session.loop import simulate

    simulate(load_scenario("paper-a"), 0.01)


def pytest_collection_finish(session: pytest.Session) -> None:
    # After collection, not in a test's setup: the warm-up is the whole run's cost, not
    # the first test's (whose timeout it would eat under emulation).
    if any(item.get_closest_marker("vcan") for item in session.items) and not vcan0_problem():
        warm_plant()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is None:
        return
    problem = vcan0_problem()
    if problem is None:
        return
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"{REQUIRE_ENV}=1 but {problem}", pytrace=False)
    pytest.skip(
        f"no SocketCAN {CHANNEL} on this machine ({problem}): "
        "run scripts/vcan_vm.py to run it in a VM"
    )
