"""``drillbench doctor``: the bus auto picks and why, the vcan commands, versions."""

from __future__ import annotations

import json

import can
import cantools

from bench.cli.main import main
from drivers.bus import VCAN_SETUP, choose_auto


def test_doctor_reports_the_auto_bus_the_fix_and_versions(capsys):
    assert main(["doctor", "--no-probe"]) == 0
    out = capsys.readouterr().out
    choice = choose_auto()
    assert f"auto picks: {choice.spec}" in out
    assert choice.reason in out
    if choice.spec.interface == "remote":
        for command in VCAN_SETUP:
            assert command in out
        assert "or --bus udp: no relay" in out
    assert f"python-can {can.__version__}" in out
    assert f"cantools {cantools.__version__}" in out
    assert "python-can-remote 0." in out


def test_doctor_probes_the_bus_with_a_round_trip(capsys):
    assert main(["doctor", "bus", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["bus"]["ok"] and data["bus"]["probe"]["round_trip_ms"] > 0
    assert data["bus"]["auto"] in ("remote", "socketcan:vcan0", "socketcan:can0")


def test_doctor_probes_the_udp_bus(capsys):
    assert main(["doctor", "bus", "--bus", "udp", "--json"]) == 0
    probe = json.loads(capsys.readouterr().out)["bus"]["probe"]
    assert probe["bus"].startswith("udp:") and probe["round_trip_ms"] > 0


def test_doctor_flags_a_bus_that_does_not_open(capsys):
    assert main(["doctor", "bus", "--bus", "socketcan:vcan9"]) == 1
    out = capsys.readouterr().out
    assert "probe socketcan:vcan9: FAILED" in out and "sudo ip link add dev vcan0" in out


def test_doctor_rejects_unknown_checks(capsys):
    assert main(["doctor", "nonsense"]) == 2
    assert (
        "unknown doctor check 'nonsense'; valid: bus, realtime, versions" in capsys.readouterr().err
    )
