"""Shared fixtures.  The autouse ``no_leaks`` fixture fails any test that leaves a
python-can bus open, a thread running or a child process alive."""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
import weakref

import pytest

from tests.proctable import children

_OPEN_BUSES: weakref.WeakSet = weakref.WeakSet()


def pytest_configure(config) -> None:
    """Children get Ctrl-C as a user's shell gives it.  A pytest-xdist worker, or a pytest
    started in the background, ignores SIGINT, and an ignored signal stays ignored across
    exec: the Ctrl-C tests would then send SIGINT to a command that cannot hear it.  A
    handler (not SIG_IGN) is reset to the default on exec, so the commands start normal."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(session, config, items) -> None:
    """Test files that set ``SCHEDULE_FIRST`` (to their reason) run first: pytest-xdist
    hands out whole files in collection order, and a file of minutes handed out late
    keeps one worker busy alone while the others have finished."""
    items.sort(key=lambda item: getattr(getattr(item, "module", None), "SCHEDULE_FIRST", "") == "")


def _install_bus_tracker() -> None:
    try:
        import can
    except ImportError:  # pragma: no cover - python-can is a hard dependency
        return
    if getattr(can.BusABC, "_drillbench_tracked", False):
        return
    original_init = can.BusABC.__init__
    original_shutdown = can.BusABC.shutdown

    def tracked_init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        _OPEN_BUSES.add(self)

    def tracked_shutdown(self, *args, **kwargs):
        _OPEN_BUSES.discard(self)
        return original_shutdown(self, *args, **kwargs)

    can.BusABC.__init__ = tracked_init
    can.BusABC.shutdown = tracked_shutdown
    can.BusABC._drillbench_tracked = True


_install_bus_tracker()


def _child_pids() -> set[int]:
    """PIDs of live (non-zombie) children of this process."""
    return children(os.getpid())


def _settle(predicate, timeout_s: float = 2.0) -> bool:
    """Wait (bounded) for objects that are already shutting down to finish."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture(autouse=True)
def no_leaks(request):
    """Fail the test if it leaks a bus, a thread or a child process."""
    threads_before = set(threading.enumerate())
    children_before = _child_pids()
    buses_before = set(_OPEN_BUSES)
    yield
    if request.node.get_closest_marker("allow_leaks"):
        return
    multiprocessing.active_children()  # reaps finished multiprocessing children

    def new_threads():
        return [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]

    def new_children():
        return _child_pids() - children_before

    _settle(lambda: not new_threads() and not new_children())
    leaked_buses = [b for b in _OPEN_BUSES if b not in buses_before]
    problems = []
    if leaked_buses:
        problems.append(f"open buses: {[type(b).__name__ for b in leaked_buses]}")
        for bus in leaked_buses:
            bus.shutdown()
    if new_threads():
        problems.append(f"threads: {[t.name for t in new_threads()]}")
    if new_children():
        problems.append(f"child processes: {sorted(new_children())}")
    if problems:
        pytest.fail("test leaked " + "; ".join(problems), pytrace=False)


# --- vcan gate (issue 6) -----------------------------------------------------------------
# Tests marked ``vcan`` skip without a real SocketCAN vcan0, or fail when
# DRILLBENCH_REQUIRE_VCAN=1 (inside the VM of scripts/vcan_vm.py).  Logic: tests/vcan/gate.py.
pytest_plugins = ["tests.vcan.gate"]
