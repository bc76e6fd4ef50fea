"""What every server the bench starts shares: it binds loopback only, and closes with ``with``.

The loopback servers behind ``--bus remote`` (:mod:`drivers.remote_server`, the relay of
:mod:`drivers.remote_relay`) and the Rerun viewer's ports all bind :data:`LOOPBACK`;
:func:`check_loopback` refuses any other address, so nothing the bench starts listens
beyond this machine.
"""

from __future__ import annotations

import ipaddress
import threading
from typing import Any, Self

from bench.errors import ConfigError

#: Host every server of the bench binds to.
LOOPBACK = "127.0.0.1"


def check_loopback(host: str) -> str:
    """Return ``host`` if it is a loopback address, else raise :class:`ConfigError`."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ConfigError(
            f"remote CAN server host must be a loopback IP address (127.0.0.1), got {host!r}"
        ) from None
    if not address.is_loopback:
        raise ConfigError(
            f"remote CAN server host {host} is not loopback: the bench never listens "
            f"beyond this machine (use 127.0.0.1)"
        )
    return host


class LoopbackServer:
    """What clients need of a server of the bench: its address, and ``with`` to close it."""

    host: str
    port: int

    @property
    def url(self) -> str:
        """What clients pass as ``channel`` with ``interface='remote'``."""
        return f"ws://{self.host}:{self.port}/"

    def close(self) -> None:
        raise NotImplementedError

    def stats(self) -> dict[str, Any] | None:
        """The server's counters (frames relayed, messages rejected…), when it keeps any."""
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ServedInThread(LoopbackServer):
    """A socketserver-style server (``serve_forever``/``shutdown``) in a daemon thread of
    this process; subclasses build ``self._server`` and call :meth:`_serve`."""

    _server: Any

    def _serve(self, name: str) -> None:
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(
            target=self._server.serve_forever,
            kwargs={"poll_interval": 0.05},
            name=f"{name}:{self.port}",
            daemon=True,
        )
        self._thread.start()

    def _close_server(self) -> None:
        self._server.server_close()

    def close(self) -> None:
        """Stop serving and close the server's sockets."""
        if self._thread.is_alive():
            self._server.shutdown()
            self._thread.join(5)
        self._close_server()
