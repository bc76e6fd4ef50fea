"""Every law builds for any string the schema accepts, or refuses it with exit 2 naming the
law and the reason — in bounded time and memory (a property over random valid strings).

The strings are drawn as a user writes them (a scenario document: 1-6 sections of any
length and tube, equal and commensurate transport times on purpose, friction on or off)
and built through the scenario loader, so a law meets what a YAML file gives it.  The
issue's three crashes (a J-well with two sections of equal transport time, a random
three-section string that hung, a four-section one that ate 24 GB) go through
``drillbench simulate`` itself.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

import controllers
from bench.cli.main import main
from bench.config import build_scenario, load_scenario
from bench.errors import ConfigError
from bench.session.build import build_controller
from controllers.base import Measurement

LAWS = [n for n in controllers.names() if n != "open_loop"]
BASE = load_scenario("paper-b").document  # the reference, period, limit, link


def _tube(rng: np.random.Generator) -> dict:
    od = float(rng.uniform(0.07, 0.25))
    wall = float(rng.uniform(0.006, 0.45 * od))
    ro, ri = od / 2, max(od / 2 - wall, 0.0)
    return {
        "area_m2": math.pi * (ro**2 - ri**2),
        "polar_moment_m4": math.pi / 2 * (ro**4 - ri**4),
        "shear_modulus_pa": float(rng.uniform(6e10, 8.2e10)),
        "density_kg_m3": float(rng.uniform(7800, 8700)),
    }


def random_document(seed: int) -> dict:
    """A valid scenario document with a random string (see the module docstring)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    sections = []
    for i in range(n):
        if i and rng.random() < 0.3:  # the previous tube again: equal wave speed ...
            tube = {k: v for k, v in sections[-1].items() if k != "length_m"}
            # ... and the same, or twice the, length: equal or commensurate times
            length = sections[-1]["length_m"] * float(rng.choice([1.0, 2.0, 0.5]))
        else:
            tube = _tube(rng)
            length = float(rng.uniform(5.0, 4000.0 if i == 0 else 400.0))
        sections.append({"length_m": length, **tube})
    doc = copy.deepcopy(dict(BASE))
    doc["name"] = f"random-{seed}"
    doc["string"] = {
        "sections": sections,
        "top_drive_inertia_kgm2": float(rng.uniform(300, 8000)),
        "bha_inertia_kgm2": float(rng.uniform(5, 600)),
        "damping_per_s": float(rng.uniform(0.0, 0.3)),
    }
    length = sum(s["length_m"] for s in sections)
    if rng.random() < 0.7:
        mu_s = float(rng.uniform(0.05, 0.6))
        depths = np.sort(rng.uniform(0, length, 4))
        doc["friction"] = {
            "mu_static": mu_s,
            "mu_kinetic": mu_s * float(rng.uniform(0.4, 1.0)),
            "omega_c_rad_s": float(rng.uniform(0.1, 3.0)),
            "normal_force_n_per_m": [[float(d), float(rng.uniform(0, 800))] for d in depths],
        }
    else:
        doc["friction"] = None
    doc["actuator"] = {"torque_limit_nm": float(rng.uniform(5e3, 1e5))}
    return doc


@pytest.mark.parametrize("seed", range(24))
def test_every_law_builds_or_refuses_with_its_name_and_reason(seed):
    doc = random_document(seed)
    for law in LAWS:
        for dr in (False, True):
            block = {"name": law, "disturbance_rejection": dr}
            scenario = build_scenario({**doc, "controller": block}, f"random-{seed}.yaml")
            try:
                ctrl = build_controller(scenario)
            except ConfigError as err:
                message = str(err)
                assert f"controller ({law})" in message, message
                assert len(message.splitlines()) == 1, message
                continue
            assert ctrl.name == law
            # and steps: a few periods of a turning string give finite commands in range
            limit = scenario.torque_limit_nm
            for k in range(5):
                meas = Measurement(0.5 + 0.1 * k, 800.0, 900.0, 0.4, 300.0)
                command = ctrl.step(meas, k * scenario.control_period_s)
                assert math.isfinite(command) and abs(command) <= limit


def test_the_draw_holds_equal_and_commensurate_times_and_many_sections():
    """What the property ranges over (so the test cannot silently go easy)."""
    times, counts, friction = [], [], 0
    for seed in range(24):
        doc = random_document(seed)
        string = build_scenario({**doc, "controller": {"name": "stiff_pi"}}, "x.yaml").string
        t = string.transport_times_s
        counts.append(len(t))
        friction += string.friction is not None
        times.append(
            any(
                abs(a / b - round(a / b)) < 1e-9 or abs(b / a - round(b / a)) < 1e-9
                for i, a in enumerate(t)
                for b in t[i + 1 :]
            )
        )
    assert sum(times) >= 4  # equal or commensurate pairs
    assert max(counts) == 6 and min(counts) == 1
    assert 8 <= friction <= 22


WELLS = {
    # the issue's J-well: 2800 m, pipe then heavy-weight and collar of equal transport time
    "j-well": [
        {"length_m": 2500, "area_m2": 0.005, "polar_moment_m4": 2.28e-5},
        {"length_m": 150, "area_m2": 0.0093, "polar_moment_m4": 4.1e-5},
        {"length_m": 150, "area_m2": 0.0229, "polar_moment_m4": 1.49e-4},
    ],
    # 1575 m pipe, 120 m and 134 m of heavier pipe and collar (hung for >300 s)
    "three": [
        {"length_m": 1575, "area_m2": 0.005, "polar_moment_m4": 2.28e-5},
        {"length_m": 120, "area_m2": 0.0093, "polar_moment_m4": 5.6e-5},
        {"length_m": 134, "area_m2": 0.0229, "polar_moment_m4": 1.49e-4},
    ],
    # four sections (its design grew to 24 GB)
    "four": [
        {"length_m": 1900, "area_m2": 0.0058, "polar_moment_m4": 3.0e-5},
        {"length_m": 600, "area_m2": 0.005, "polar_moment_m4": 2.28e-5},
        {"length_m": 140, "area_m2": 0.0093, "polar_moment_m4": 4.1e-5},
        {"length_m": 110, "area_m2": 0.0229, "polar_moment_m4": 1.49e-4},
    ],
}


@pytest.mark.parametrize("well", sorted(WELLS))
def test_mid_on_the_issues_strings_through_the_command_line(tmp_path, well, capsys):
    doc = copy.deepcopy(dict(BASE))
    doc["name"] = well
    steel = {"shear_modulus_pa": 7.9e10, "density_kg_m3": 7850}
    doc["string"] = {
        "sections": [{**s, **steel} for s in WELLS[well]],
        "top_drive_inertia_kgm2": 2900,
        "bha_inertia_kgm2": 150,
        "damping_per_s": 0.05,
    }
    doc["grid"] = {"cells": 400}
    path = tmp_path / f"{well}.yaml"
    path.write_text(yaml.safe_dump(doc))
    args = ["simulate", str(path), "--controller", "mid", "--duration", "2", "--quiet"]
    code = main([*args, "--set", "controller.disturbance_rejection=true"])
    err = capsys.readouterr().err
    assert code in (0, 2), err
    assert "Traceback" not in err
    if code == 2:  # a refusal names the law and says why, on one line
        assert "controller (mid): mid:" in err and len(err.strip().splitlines()) == 1
