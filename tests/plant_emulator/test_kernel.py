"""The compiled plant kernel: built ahead of time once, loaded by later processes without
numba, the same results as the just-in-time kernel to the bit, and the just-in-time kernel
cached on disk (docs/performance.md; start-up times are benchmarks, not tests)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from bench.config import builtin_names, load_scenario
from bench.session.build import build_plant
from plant_emulator import compiled, kernel
from plant_emulator.model import DrillStringPlant
from plant_emulator.params import DriveParams
from tests.paths import REPO

AHEAD = """
import sys
from bench.config import load_scenario
from bench.session.build import build_plant
from plant_emulator import compiled
out = build_plant(load_scenario("paper-c")).step(1000.0, 0.01)
assert out.omega_td_rad_s > 0, out
print("numba" in sys.modules, compiled.module_path().exists())
"""

JIT = """
from bench.config import load_scenario
from bench.session.build import build_plant
from plant_emulator import kernel
plant = build_plant(load_scenario("paper-c"))
plant._kernel = kernel.advance
plant.step(1000.0, 0.01)
stats = kernel.advance.stats
print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


def _run(code: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, check=True, capture_output=True, text=True
    )
    return out.stdout.split()


def test_a_second_process_loads_the_kernel_built_ahead_of_time_without_numba():
    _run(AHEAD)  # builds the module if it is not there yet
    assert _run(AHEAD)[-2:] == ["False", "True"]


def test_the_just_in_time_kernel_loads_from_the_disk_cache():
    _run(JIT)  # compiles and writes the cache if it is not there yet
    assert _run(JIT)[-2:] == ["1", "0"]


def test_the_module_name_follows_the_kernels_source(tmp_path, monkeypatch):
    name = compiled.module_name()
    assert name == compiled.module_name()
    copy = tmp_path / "kernel.py"
    copy.write_bytes(compiled.SOURCES[0].read_bytes() + b"\n# changed\n")
    monkeypatch.setattr(compiled, "SOURCES", (copy, compiled.SOURCES[1]))
    assert compiled.module_name() != name


def _outputs(plant: DrillStringPlant, period_s: float, steps: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    rows = []
    for u in rng.uniform(-5_000.0, 40_000.0, steps).tolist():
        y = plant.step(u, period_s)
        rows.append([y.omega_td_rad_s, y.tau_td_nm, y.omega_dh_rad_s, y.tau_motor_nm,
                     y.disturbance_nm, y.stuck_fraction])  # fmt: skip
    st = plant.state
    return np.concatenate([np.ravel(rows), st.alpha, st.beta, st.half_source, st.stuck])


def _plant(name: str) -> tuple[DrillStringPlant, float]:
    """A built-in scenario's plant, or paper-c's string with the drive's dynamics on."""
    if name == "paper-c, drive":
        c = load_scenario("paper-c")
        drive = DriveParams(c.torque_limit_nm, 0.02, 0.0, 0.0)
        return DrillStringPlant(c.string, 0.01, 300, drive=drive), 0.01
    sc = load_scenario(name)
    return build_plant(sc), sc.control_period_s


@pytest.mark.parametrize("name", [*builtin_names(), "paper-c, drive"])
def test_ahead_of_time_and_just_in_time_give_the_same_bits(name):
    ahead, period_s = _plant(name)
    assert ahead._kernel is not kernel.advance  # the module was built here
    jit, _ = _plant(name)
    jit._kernel = kernel.advance
    np.testing.assert_array_equal(_outputs(ahead, period_s, 400), _outputs(jit, period_s, 400))


def test_without_a_c_compiler_the_just_in_time_kernel_runs(tmp_path, monkeypatch, caplog):
    def no_compiler(path):
        raise OSError("gcc: not found")

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiled, "build", no_compiler)
    assert compiled.advance_function.__wrapped__() is kernel.advance
    assert "just in time (OSError: gcc: not found)" in caplog.text
