"""The compiled plant kernel is cached on disk: a second process loads it, compiling nothing
(docs/performance.md; its start-up time is a benchmark, not a test)."""

from __future__ import annotations

import subprocess
import sys

from tests.paths import REPO

PROBE = """
from bench.config import load_scenario
from bench.session.build import build_plant
from plant_emulator import kernel
build_plant(load_scenario("paper-c")).step(1000.0, 0.01)
stats = kernel.advance.stats
print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


def _probe() -> tuple[int, int]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=REPO, check=True, capture_output=True, text=True
    ).stdout.split()
    return int(out[-2]), int(out[-1])


def test_a_second_process_loads_the_kernel_from_the_disk_cache():
    _probe()  # compiles and writes the cache if it is not there yet
    hits, misses = _probe()
    assert (hits, misses) == (1, 0)
