"""``scripts/top_reflection.py`` measures |R(f)| against the reflection law it is used to
argue with: a broadband ZTorque of impedance gain k reflects ``−(1−k)/(1+k)`` at low
frequency, and a free top drive (no control torque) is a pure inertia,
``R = (ζ − jωI)/(ζ + jωI)``."""

from __future__ import annotations

import math

import pytest

import controllers
from bench.config import load_scenario
from controllers.base import ControlContext
from controllers.reference import ReferenceSchedule
from tests.controllers.helpers import top_reflection_script


@pytest.fixture(scope="module")
def setup():
    sc = load_scenario("paper-c")
    ctx = ControlContext(sc.string, ReferenceSchedule([]), 1e12, sc.control_period_s)
    zeta = sc.string.sections[0].impedance_nms
    return top_reflection_script(), ctx, zeta, sc.string.top_drive_inertia_kgm2, sc.control_period_s


@pytest.mark.parametrize("k", [0.0, 0.5, 1.0])
def test_broadband_ztorque_at_low_frequency(setup, k):
    script, ctx, zeta, inertia, period = setup
    params = {"impedance_gain": k, "absorption_hz": 0.0, "highpass_hz": 0.0}
    r = script.reflection(lambda: controllers.create("ztorque", params, ctx), 0.5, zeta,
                          inertia, period)  # fmt: skip
    assert r.real == pytest.approx(-(1 - k) / (1 + k), abs=0.01)
    assert abs(r.imag) < 0.05


class _FreeDrive:
    """No control torque at all: the drive is its inertia."""

    def step(self, meas, t_s):
        return 0.0


@pytest.mark.parametrize("f_hz", [0.1, 1.0])
def test_free_inertia_matches_its_impedance(setup, f_hz):
    script, _, zeta, inertia, period = setup
    r = script.reflection(_FreeDrive, f_hz, zeta, inertia, period)
    jw_i = 1j * 2 * math.pi * f_hz * inertia
    expected = (zeta - jw_i) / (zeta + jw_i)
    assert abs(r - expected) < 0.01


def test_cli_prints_the_worst_frequency(capsys):
    assert top_reflection_script().main(["stiff_pi"]) == 0
    out = capsys.readouterr().out
    assert "max |R| = " in out and out.count("|R| = ") == 18


def test_cli_errors_are_one_line_and_exit_2(capsys):
    assert top_reflection_script().main(["nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'nope'" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exited:
        top_reflection_script().main(["ztorque", "--period-s", "0"])
    assert exited.value.code == 2
