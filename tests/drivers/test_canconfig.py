"""``--bus auto`` honours python-can's own configuration (environment, then config files),
and says where the choice came from; python-can's ``virtual`` interface stands in for an
adapter, so nothing real is needed."""

from __future__ import annotations

import json

import pytest

from bench.errors import ConfigError
from drivers.bus import BusSession, choose_auto
from drivers.canconfig import configured_bus
from tests.bench.session.helpers import run_cli

_VARS = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture
def home(tmp_path, monkeypatch):
    """A HOME of its own (no ~/.canrc unless the test writes one), no CAN_* variables."""
    for var in _VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    return tmp_path


def _canrc(home, **keys) -> None:
    body = "".join(f"{k} = {v}\n" for k, v in keys.items())
    (home / ".canrc").write_text(f"[default]\n{body}")


def test_without_configuration_auto_is_what_it_was(home):
    assert configured_bus() is None
    assert choose_auto().spec.interface in ("remote", "socketcan")


def test_the_environment_names_the_bus_and_is_named_as_its_source(home, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "pcan")
    monkeypatch.setenv("CAN_CHANNEL", "PCAN_USBBUS1")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    choice = choose_auto()
    assert str(choice.spec) == "pcan:PCAN_USBBUS1,bitrate=500000"
    assert (
        choice.reason == "python-can's configuration from CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE"
    )


def test_a_canrc_names_the_bus_and_the_environment_beats_it(home, monkeypatch):
    _canrc(home, interface="virtual", channel="from-file", bitrate=250000)
    choice = choose_auto()
    assert str(choice.spec) == "virtual:from-file,bitrate=250000"
    assert choice.reason == "python-can's configuration from ~/.canrc"
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    found = configured_bus()
    assert (found.interface, found.channel) == ("virtual", "from-env")
    assert found.sources == {"interface": "~/.canrc", "channel": "CAN_CHANNEL",
                             "bitrate": "~/.canrc"}  # fmt: skip
    # What python-can itself would open from the same configuration.
    import can.util

    config = can.util.load_config()
    assert (config["interface"], config["channel"], config["bitrate"]) == (
        found.interface, found.channel, dict(found.options)["bitrate"])  # fmt: skip


def test_can_config_json_and_the_legacy_bustype(home, monkeypatch):
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"bustype": "virtual", "channel": "j"}))
    found = configured_bus()
    assert (found.interface, found.channel, found.reason) == (
        "virtual", "j", "python-can's configuration from CAN_CONFIG")  # fmt: skip


def test_an_unknown_interface_is_an_error_naming_where_it_was_set(home):
    _canrc(home, interface="nosuchcan", channel="x")
    with pytest.raises(ConfigError, match=r"~/\.canrc: python-can interface 'nosuchcan'"):
        choose_auto()


def test_the_configured_virtual_bus_opens_through_auto(home):
    _canrc(home, interface="virtual", channel="canrc-test")
    with BusSession("auto") as session:
        assert str(session.spec) == "virtual:canrc-test"
        assert "from ~/.canrc" in session.reason
        a, b = session.open(), session.open()
        try:
            import can

            a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
            assert bytes(b.recv(2.0).data) == b"\x01"
        finally:
            a.shutdown()
            b.shutdown()


def test_doctor_bus_reports_the_choice_and_its_source_from_the_environment(home):
    env = {"HOME": str(home), "CAN_INTERFACE": "virtual", "CAN_CHANNEL": "doctor-env"}
    cli = run_cli(["doctor", "bus"], env=env)
    assert cli.proc.returncode == 0, cli.err_text + cli.out_text
    out = cli.out_text
    assert "auto picks: virtual:doctor-env" in out
    assert "why: python-can's configuration from CAN_INTERFACE, CAN_CHANNEL" in out
    assert "probe auto -> virtual:doctor-env: frame round trip" in out
    assert "to create vcan0" not in out


def test_doctor_and_run_with_a_canrc_in_home(home):
    _canrc(home, interface="virtual", channel="doctor-file")
    cli = run_cli(["doctor", "bus", "--json"], env={"HOME": str(home)})
    data = json.loads(cli.out_text)["bus"]
    assert data["ok"] and data["auto"] == "virtual:doctor-file"
    assert data["python_can_config"]["sources"] == {"interface": "~/.canrc",
                                                    "channel": "~/.canrc"}  # fmt: skip
    # A run cannot use the in-process virtual bus: exit 2, saying where auto found it.
    run = run_cli(["run", "paper-a", "--duration", "1"], env={"HOME": str(home)})
    assert run.proc.returncode == 2
    assert "--bus auto (python-can's configuration from ~/.canrc: virtual)" in run.err_text
