"""Link impairments on their own: delays in sim time, seeded draws, quantisation."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ConfigError, UnknownNameError
from drivers.codec import Codec
from drivers.impairments import LinkImpairments, PathImpairment
from drivers.link import Link, quantise

CODEC = Codec()
MS = 1_000_000
PERIOD_NS = 10 * MS


def _cmd(torque, k=0):
    return {"torque": torque, "seq_echo": k % 16, "mode": 1, "alive": k % 16}


def _run_commands(link, steps, torque=lambda k: 10.0 * k):
    return [link.hold("TORQUE_CMD", _cmd(torque(k), k), k * PERIOD_NS) for k in range(steps)]


def test_latency_counts_in_whole_steps_of_simulated_time():
    link = Link(LinkImpairments(command=PathImpairment(latency_s=0.05)), CODEC)
    out = _run_commands(link, 50)
    for k, values in enumerate(out):
        assert values["torque"] == (10.0 * (k - 5) if k >= 5 else 0.0), k
        assert values["mode"] == (1 if k >= 5 else 0)  # DISABLED until a command is released
        assert values["seq_echo"] == k % 16  # protocol fields are never delayed


def test_latency_that_is_not_a_whole_number_of_steps_rounds_up_to_the_next_step():
    link = Link(LinkImpairments(command=PathImpairment(latency_s=0.025)), CODEC)
    out = _run_commands(link, 20)
    assert [v["torque"] for v in out[3:6]] == [0.0, 10.0, 20.0]


def test_jitter_is_seeded_bounded_and_never_reorders_the_hold():
    imp = LinkImpairments(command=PathImpairment(latency_s=0.02, jitter_s=0.03), seed=5)
    out = [v["torque"] / 10.0 for v in _run_commands(Link(imp, CODEC), 2000)]
    again = [v["torque"] / 10.0 for v in _run_commands(Link(imp, CODEC), 2000)]
    assert out == again  # same seed, same draws
    other = LinkImpairments(command=imp.command, seed=6)
    assert out != [v["torque"] / 10.0 for v in _run_commands(Link(other, CODEC), 2000)]
    lags = [k - origin for k, origin in enumerate(out) if k >= 5]
    # 20 ms + U[0, 30] ms, released at the first step at or after it: 3, 4 or 5 steps.
    assert set(lags) == {3, 4, 5}
    assert all(b >= a for a, b in itertools.pairwise(out))  # the newest sample is held


@settings(max_examples=20, deadline=None)
@given(p=st.floats(0.05, 0.6), seed=st.integers(0, 2**31))
def test_drop_rate_matches_the_probability(p, seed):
    steps = 3000
    link = Link(LinkImpairments(command=PathImpairment(drop_probability=p), seed=seed), CODEC)
    out = _run_commands(link, steps, torque=lambda k: 10.0 * k + 10.0)
    held = sum(v["torque"] != 10.0 * k + 10.0 for k, v in enumerate(out))
    sigma = math.sqrt(steps * p * (1 - p))
    assert abs(held - steps * p) < 5 * sigma
    assert link.stats()["TORQUE_CMD"] == {"frames": steps, "dropped": held}


@settings(max_examples=200, deadline=None)
@given(
    torque=st.floats(-40000, 40000),
    lsb=st.sampled_from([0.1, 0.5, 1.0, 5.0, 12.5, 100.0]),
)
def test_quantised_torques_are_exact_multiples_of_the_lsb(torque, lsb):
    link = Link(LinkImpairments(command=PathImpairment(torque_lsb_nm=lsb)), CODEC)
    got = link.hold("TORQUE_CMD", _cmd(torque), 0)["torque"]
    n = got / lsb
    assert abs(n - round(n)) < 1e-9
    assert abs(got - torque) <= lsb / 2 + 1e-9


def test_quantisation_never_leaves_the_signal_range():
    link = Link(LinkImpairments(command=PathImpairment(torque_lsb_nm=7.0)), CODEC)
    got = link.hold("TORQUE_CMD", _cmd(49999.9), 0)["torque"]
    assert got <= 50000 and got / 7.0 == round(got / 7.0)
    CODEC.encode("TORQUE_CMD", _cmd(got))  # still encodable


def test_measurement_path_quantises_speeds_and_torques_and_holds_the_first_sample():
    imp = LinkImpairments(
        measurement=PathImpairment(latency_s=0.02, speed_lsb_rad_s=0.01, torque_lsb_nm=10.0)
    )
    link = Link(imp, CODEC)
    base = {"seq": 0, "running": 1, "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0}
    outs = []
    for k in range(6):
        sample = {**base, "omega_td": 1.2345 + k, "tau_td": 104.0 + k, "tau_motor": -3.0}
        outs.append(link.hold("PLANT_MEAS", sample, k * PERIOD_NS))
    assert outs[0]["omega_td"] == pytest.approx(1.23) and outs[1]["omega_td"] == pytest.approx(1.23)
    assert outs[2]["omega_td"] == pytest.approx(1.23) and outs[3]["omega_td"] == pytest.approx(2.23)
    assert outs[5]["tau_td"] == 110.0 and outs[5]["tau_motor"] == 0.0


def test_truth_and_measurement_frames_share_their_draws():
    imp = LinkImpairments(measurement=PathImpairment(drop_probability=0.5), seed=9)
    link = Link(imp, CODEC)
    base = {"running": 1, "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0, "tau_motor": 0.0}
    same = []
    for k in range(200):
        m = link.hold("PLANT_MEAS", {**base, "omega_td": 0.001 * k, "tau_td": 0.0, "seq": 0}, k)
        t = link.hold(
            "PLANT_TRUTH",
            {"omega_dh": 0.001 * k, "disturbance": 0.0, "stuck_fraction": 0.0, "seq": 0},
            k,
        )
        same.append(m["omega_td"] == t["omega_dh"])
    assert all(same)


def test_realtime_admission_draws_the_same_delays():
    imp = LinkImpairments(
        command=PathImpairment(latency_s=0.05, jitter_s=0.01, drop_probability=0.1)
    )
    link = Link(imp, CODEC, clock="realtime")
    releases = [link.admit("TORQUE_CMD", 1_000 * MS) for _ in range(500)]
    kept = [r - 1_000 * MS for r in releases if r is not None]
    assert all(50 * MS <= d <= 60 * MS for d in kept)
    assert 20 < releases.count(None) < 90
    assert link.quantise("TORQUE_CMD", _cmd(12.34))["torque"] == 12.34  # no LSB set


def test_an_ideal_path_changes_nothing_and_uncovered_frames_pass():
    link = Link(LinkImpairments(), CODEC)
    assert not link.applies_to("TORQUE_CMD")
    values = _cmd(123.4)
    assert link.hold("TORQUE_CMD", values, 0) == values
    only_meas = Link(
        LinkImpairments(command=PathImpairment(latency_s=1)), CODEC, paths=["measurement"]
    )
    assert not only_meas.applies_to("TORQUE_CMD")


def test_bad_settings_are_config_errors():
    with pytest.raises(ConfigError, match=r"torque_lsb_nm=0\.01 is finer than the wire resolution"):
        Link(LinkImpairments(command=PathImpairment(torque_lsb_nm=0.01)), CODEC)
    with pytest.raises(UnknownNameError):
        Link(LinkImpairments(), CODEC, clock="wallclock")
    with pytest.raises(UnknownNameError):
        Link(LinkImpairments(), CODEC, paths=["sideways"])


def test_quantise_helper():
    assert quantise(12.4, 5.0) == 10.0
    assert quantise(12.6, 5.0) == 15.0
    assert quantise(3.3, 0.0) == 3.3
    assert math.isnan(quantise(math.nan, 1.0))
