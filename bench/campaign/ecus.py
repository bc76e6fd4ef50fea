"""A campaign's ``ecus``: the external ECUs the bench starts for its ``external:NAME`` cases.

``ecus: {NAME: {command: [...], exit_timeout_s: …}}`` says how to start the ECU of the
matrix's ``controller: external:NAME``; each such case runs the plant node alone on its HIL
bus and the bench starts, watches and ends the ECU (:mod:`bench.session.ecu`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from bench.campaign.case import IN_PROCESS_BUS, NO_BUS
from bench.config import external_controller
from bench.document import DocumentReader, shown_key
from bench.errors import ConfigError
from bench.schema import choices
from bench.session.ecu import EcuCommand, check_command


def read_ecus(r: DocumentReader, base: Path) -> dict[str, EcuCommand]:
    """``ecus: {NAME: {command: [...], exit_timeout_s: …}}``: the ECUs the bench starts,
    each in the campaign file's folder."""
    out = {}
    for name in list(r.data):
        where = shown_key(r.path(str(name)))
        try:
            external_controller(f"external:{name}")
        except ConfigError:
            raise r.error("an ECU's name is up to 40 letters, digits, _, . or -", where) from None
        item = r.child(name)
        argv = check_command(item.raw("command"), f"{r.label}: {item.path('command')}")
        timeout = item.number("exit_timeout_s", 10.0)
        item.finish()
        out[name] = EcuCommand(argv, str(base.resolve()), timeout)
    r.finish()
    return out


def check_externals(
    controllers: Sequence[str], ecus: Mapping[str, EcuCommand], bus: str, label: str
) -> None:
    """The ``external:NAME`` values of ``matrix.controller``: each has its ECU in
    ``ecus``, and the cases run on a bus the ECU's process can join."""
    for i, value in enumerate(controllers):
        where = f"{label}: matrix.controller[{i}]"
        try:
            name = external_controller(value)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from None
        if name is None:
            continue
        if name == "external":
            raise ConfigError(
                f"{where}: external needs a NAME in a campaign (external:NAME), the key of "
                "its ecus entry"
            )
        ecu = name.partition(":")[2]
        if ecu not in ecus:
            raise ConfigError(
                f"{where}: {name}: no ecus.{ecu} says how to start it "
                f"(ecus: {{{ecu}: {{command: [...]}}}}; have: {choices(ecus, ecu) or 'none'})"
            )
        if bus in (IN_PROCESS_BUS, NO_BUS):
            raise ConfigError(
                f"{label}: defaults.bus: {bus}: {name} (matrix.controller[{i}]) is a "
                "process of its own, on a bus it can join: use bus: remote (a loopback "
                "relay per case) or socketcan:IFACE"
            )
