"""The laws' scenario-dependent choices follow from the string and the friction (each rule
beside its code); nothing is keyed by a scenario's name.  Each rule is checked against
its formula worked by hand from the scenario's numbers, and through a renamed copy of a
built-in scenario (the same physics under another name gives the same choices)."""

from __future__ import annotations

import json
import math

import pytest
import yaml

import controllers
from bench.cli.main import main
from bench.config import build_scenario, load_scenario
from bench.session.build import build_context, build_controller
from controllers.transfer import first_torsional_frequency_rad_s, friction_torque_nm
from controllers.wave_predictor import predicts_release_waves
from controllers.ztorque import default_impedance_gain


def context(name: str, *overrides: str):
    return build_context(load_scenario(name, list(overrides)))


@pytest.mark.parametrize("scenario", ["paper-b", "paper-c"])
def test_the_break_winds_up_at_the_plan_where_the_break_torque_would_race_the_drive(scenario):
    ctx = context(scenario)
    law = controllers.create("stiff_pi", {"disturbance_rejection": True}, ctx)
    t_b = min(1.2 * friction_torque_nm(ctx.string, static=True), ctx.torque_limit_nm)
    zeta = ctx.string.sections[0].impedance_nms
    plan = 120 / 60 * 2 * math.pi
    assert t_b / zeta > plan  # 31-60 rad/s against 12.6: speed
    assert law.break_mode == "speed"
    # a stiff pipe (ζ ×100) makes the same break torque unable to race the drive: torque
    stiff = context(scenario, "string.sections[0].polar_moment_m4=2.28e-3")
    law = controllers.create("stiff_pi", {"disturbance_rejection": True}, stiff)
    assert law.break_mode == "torque"
    given = controllers.create(
        "stiff_pi", {"disturbance_rejection": True, "break_mode": "torque"}, ctx
    )
    assert given.break_mode == "torque"


def test_the_impedance_gain_is_what_the_torque_headroom_can_absorb():
    """k/(1+k) = ζ₁(T_lim − T_k)/(Ω₁·I_TD·(T_s − T_k)), worked from C's and B's numbers."""
    for scenario, expected in (("paper-c", None), ("paper-b", 1.0)):
        sc = load_scenario(scenario)
        s = sc.string
        t_s, t_k = friction_torque_nm(s, static=True), friction_torque_nm(s, static=False)
        share = (
            s.sections[0].impedance_nms
            * (sc.torque_limit_nm - t_k)
            / (first_torsional_frequency_rad_s(s) * s.top_drive_inertia_kgm2 * (t_s - t_k))
        )
        k = default_impedance_gain(s, sc.torque_limit_nm)
        assert k == pytest.approx(expected if expected else share / (1 - share), rel=1e-12)
    assert default_impedance_gain(load_scenario("paper-c").string, 30e3) == pytest.approx(
        0.389, abs=0.005
    )
    # no velocity weakening, no surge: matched
    same = load_scenario("paper-c", ["friction.mu_kinetic=0.45"]).string
    assert default_impedance_gain(same, 30e3) == 1.0
    assert default_impedance_gain(load_scenario("paper-a").string, 30e3) == 1.0
    law = build_controller(load_scenario("paper-c", ["controller={name: ztorque_ff}"]))
    assert law.impedance_gain == pytest.approx(0.389, abs=0.005)


def test_the_wave_prediction_is_on_where_a_release_leaves_waves_and_it_fits():
    c = context("paper-c")
    assert predicts_release_waves(c, switching=True, band_hz=6.0)
    assert not predicts_release_waves(c, switching=False, band_hz=6.0)  # no release to wait for
    assert not predicts_release_waves(context("paper-a"), switching=True, band_hz=6.0)
    # a 40 m collar: its 27 ms round trip cannot hold the 6 Hz band's 74 ms lead
    short = context("paper-c", "string.sections[1].length_m=40")
    assert not predicts_release_waves(short, switching=True, band_hz=6.0)
    on = controllers.create("ztorque_ff", {"disturbance_rejection": True}, c)
    off = controllers.create("ztorque_ff", {"disturbance_rejection": True}, short)
    assert on.predicting and not off.predicting
    with pytest.raises(Exception, match="prediction_band_hz"):
        controllers.create(
            "ztorque_ff", {"disturbance_rejection": True, "wave_prediction": True}, short
        )


def test_mid_absorbs_where_its_feedback_is_low_passed():
    c = context("paper-c")
    plain = controllers.create("mid", {"disturbance_rejection": True}, c)
    filtered = controllers.create(
        "mid", {"disturbance_rejection": True, "feedback_lowpass_hz": 0.5}, c
    )
    assert not plain.absorbing and filtered.absorbing
    # the built-in C runs MID with its file's low-pass: absorbing
    assert build_controller(load_scenario("paper-c")).absorbing


def test_the_same_physics_under_another_name_makes_the_same_choices():
    doc = dict(load_scenario("paper-c").document)
    renamed = build_scenario({**doc, "name": "my-s-well"}, "my-s-well.yaml")
    original = load_scenario("paper-c")
    for name in ("ztorque_ff", "mid", "recursive", "stiff_pi"):
        block = {"disturbance_rejection": True}
        a = controllers.create(name, block, build_context(original))
        b = controllers.create(name, block, build_context(renamed))
        assert a.break_mode == b.break_mode
        for attr in ("impedance_gain", "predicting", "absorbing", "release_hold_s", "cutoff_hz"):
            if hasattr(a, attr):
                assert getattr(a, attr) == getattr(b, attr), (name, attr)


# A heavy collar on a light BHA (a generated J-well's string: 1131 m of 6 5/8 in pipe,
# 108 m of heavy-weight, 114 m of 9 1/2 in collars, a 101.5 kg·m² BHA): a = ζ_N/I_BHA is
# 77 1/s, a corner of 12.2 Hz against the paper's 3.5 Hz.
HEAVY_COLLAR = {
    "name": "heavy-collar",
    "string": {
        "sections": [
            {"length_m": 1131.0, "area_m2": 0.00459524, "polar_moment_m4": 2.91695e-05,
             "shear_modulus_pa": 7.068e10, "density_kg_m3": 7905.0, "outer_radius_m": 0.084137},
            {"length_m": 108.0, "area_m2": 0.00955619, "polar_moment_m4": 3.20907e-05,
             "shear_modulus_pa": 7.068e10, "density_kg_m3": 7905.0, "outer_radius_m": 0.06985},
            {"length_m": 114.0, "area_m2": 0.04117, "polar_moment_m4": 0.000329525,
             "shear_modulus_pa": 7.068e10, "density_kg_m3": 7905.0, "outer_radius_m": 0.12065},
        ],
        "top_drive_inertia_kgm2": 1930.7,
        "bha_inertia_kgm2": 101.5,
        "damping_per_s": 0.0603,
    },
    "friction": {"mu_static": 0.4227, "mu_kinetic": 0.3677, "omega_c_rad_s": 1.62,
                 "survey": "heavy.csv", "mud_density_kg_m3": 1756.0},
    "grid": {"cells": 500},
    "reference": [{"at_s": 20, "to_rpm": 60, "ramp_s": 10}],
    "duration_s": 40,
    "control_period_s": 0.01,
    "actuator": {"torque_limit_nm": 33300},
    "controller": {"name": "recursive", "disturbance_rejection": True},
}  # fmt: skip


def _heavy_collar_file(tmp_path) -> str:
    (tmp_path / "heavy.csv").write_text(
        "md_m,inc_deg,azi_deg\n0,0,0\n400,0,0\n750,25,0\n1353,25,0\n"
    )
    path = tmp_path / "heavy.yaml"
    path.write_text(yaml.safe_dump(HEAVY_COLLAR, sort_keys=False))
    return str(path)


def test_the_recursive_smoothing_keeps_the_band_where_the_bha_reflects(tmp_path):
    """cutoff_hz: the larger of 5 Hz and ζ_N/(2π·I_BHA), worked by hand from the file."""
    collar = HEAVY_COLLAR["string"]["sections"][-1]
    zeta_n = collar["polar_moment_m4"] * math.sqrt(
        collar["shear_modulus_pa"] * collar["density_kg_m3"]
    )
    corner_hz = zeta_n / (2 * math.pi * HEAVY_COLLAR["string"]["bha_inertia_kgm2"])
    assert corner_hz == pytest.approx(12.2, abs=0.05)
    law = build_controller(load_scenario(_heavy_collar_file(tmp_path)))
    assert law.cutoff_hz == pytest.approx(corner_hz, rel=1e-9)
    for name in ("paper-a", "paper-b", "paper-c"):  # a = 22 1/s: the pipe's 5 Hz
        assert controllers.create("recursive", {}, context(name)).cutoff_hz == 5.0
    given = controllers.create("recursive", {"cutoff_hz": 7.5}, context("paper-c"))
    assert given.cutoff_hz == 7.5


def test_smoothed_below_the_bha_corner_the_recursive_law_chatters_limit_to_limit(tmp_path):
    """Through the command line: the heavy collar's release with the rule's cut-off, and
    with the pipe's 5 Hz (what the default was): 5 Hz sticks the bit again and slews the
    torque limit to limit; the corner's does neither."""
    path = _heavy_collar_file(tmp_path)
    runs = {}
    for label, extra in (("rule", []), ("5 Hz", ["--set", "controller.cutoff_hz=5"])):
        out = tmp_path / f"{label}.json"
        assert main(["simulate", path, "--metrics", str(out), "--quiet", *extra]) == 0
        runs[label] = json.loads(out.read_text())
    rule, old = runs["rule"], runs["5 Hz"]
    assert rule["stick_slip_events"] == 0 and rule["torque_rate_rms_nm_s"] < 300e3
    assert rule["torque_limit_fraction"] < 0.05
    assert old["stick_slip_events"] >= 1 and old["torque_rate_rms_nm_s"] > 500e3
    assert old["torque_hf_pp_nm"] > 3 * rule["torque_hf_pp_nm"]
