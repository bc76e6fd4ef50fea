"""python-can's own configuration, as ``--bus auto`` honours it: which bus, and from where.

python-can reads its default bus (:func:`can.util.load_config`) from ``can.rc``, then the
environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` as JSON),
then its config files (``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc`` on Linux;
``can.ini`` on Windows; a later file overrides an earlier one), each key from the first
source that has it.  An engineer who configured an adapter that way gets it from ``auto``
too, and is told where the choice came from (docs/howto/real-adapter.md).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from bench.errors import ConfigError

_ENV = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}
_SCALARS = (str, int, float, bool)


@dataclass(frozen=True)
class ConfiguredBus:
    """The bus python-can's configuration names.

    Attributes
    ----------
    interface : str
        A python-can interface name.
    channel : str, optional
        Its channel (``None``: the interface's default).
    options : tuple of (str, value)
        The other keys (``bitrate`` and the like), passed to :class:`can.Bus`.
    sources : mapping
        Where each key came from: an environment variable, ``can.rc`` or a file's path.
    """

    interface: str
    channel: str | None
    options: tuple[tuple[str, Any], ...]
    sources: Mapping[str, str]

    @property
    def reason(self) -> str:
        """``python-can's configuration from CAN_INTERFACE, CAN_CHANNEL`` and the like."""
        where = list(dict.fromkeys(self.sources.values()))
        return f"python-can's configuration from {', '.join(where)}"


def _shown(path: str) -> str:
    home = os.path.expanduser("~")
    full = os.path.abspath(os.path.expanduser(path))
    return "~" + full[len(home) :] if full.startswith(home + os.sep) else full


def _sources() -> list[tuple[str, dict[str, Any]]]:
    """python-can's sources in its order of precedence, each with what it sets."""
    import can
    from can.util import CONFIG_FILES, load_file_config

    found: list[tuple[str, dict[str, Any]]] = [("can.rc", dict(can.rc))]
    env_json = os.environ.get("CAN_CONFIG")
    if env_json:
        try:
            given = json.loads(env_json)
        except json.JSONDecodeError as err:
            raise ConfigError(f"CAN_CONFIG: not JSON ({err})") from err
        if not isinstance(given, dict):
            raise ConfigError(f"CAN_CONFIG: expected a JSON object, got {env_json!r}")
        found.append(("CAN_CONFIG", given))
    for key, var in _ENV.items():
        if os.environ.get(var):
            found.insert(1, (var, {key: os.environ[var]}))  # the variables beat CAN_CONFIG
    # A later file overrides an earlier one (as configparser reads them).
    for path in reversed(CONFIG_FILES):
        if path and os.path.isfile(os.path.expanduser(path)):
            found.append((_shown(path), load_file_config(os.path.expanduser(path))))
    return found


def configured_bus() -> ConfiguredBus | None:
    """The bus python-can's configuration names, or ``None`` when it names no interface.

    Raises
    ------
    ConfigError
        It names an interface python-can does not know (naming where it said so), or
        ``CAN_CONFIG`` is not a JSON object.
    """
    import can
    from can.util import cast_from_string

    config: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for where, given in _sources():
        values = dict(given)
        if "bustype" in values:  # python-can's legacy spelling
            values.setdefault("interface", values.pop("bustype"))
        for key, value in values.items():
            if key not in config and value not in (None, ""):
                config[key] = cast_from_string(value) if isinstance(value, str) else value
                sources[key] = where
    interface = config.pop("interface", None)
    if interface is None:
        return None
    if interface not in can.VALID_INTERFACES:
        valid = ", ".join(sorted(can.VALID_INTERFACES))
        raise ConfigError(
            f"{sources['interface']}: python-can interface {interface!r} is not one python-can "
            f"knows (valid: {valid})"
        )
    channel = config.pop("channel", None)
    options = tuple(sorted((k, v) for k, v in config.items() if isinstance(v, _SCALARS)))
    used = {k: sources[k] for k in ("interface", "channel", *dict(options)) if k in sources}
    return ConfiguredBus(str(interface), None if channel is None else str(channel), options, used)
