"""Open a python-can bus from one config string.

=============================  ==========================================================
``socketcan:vcan0``            SocketCAN (``vcan0`` by default; ``can0`` for hardware)
``virtual:<name>``             python-can's in-process virtual bus (one process only)
``remote``                     python-can-remote: the bench starts a server on
                               127.0.0.1 and a free port (see :class:`BusSession`)
``remote:127.0.0.1:PORT``      connect to a running python-can-remote server
``udp``                        datagrams between the members on 127.0.0.1, no relay: the
                               bench makes the member folder (:mod:`drivers.udp_bus`)
``udp:FOLDER``                 join the ``udp`` bus of that member folder
``NAME:CHANNEL,key=value,…``   any other python-can interface, keywords passed through
                               (``pcan:PCAN_USBBUS1,bitrate=500000``; untested)
``auto``                       python-can's own configuration (``CAN_INTERFACE``,
                               ``~/.canrc``, …) when it names a bus, else ``vcan0`` or
                               ``can0`` when present and up, else ``remote``
=============================  ==========================================================

The openers are a lazy registry (:data:`OPENERS`): backends are imported only when
used.  Every failure is a :class:`~bench.errors.BusError` saying why and how to fix it.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.errors import BusError, ConfigError, UnknownNameError
from drivers.receive_buffer import large_receive_buffer

logger = logging.getLogger(__name__)

#: The three commands that create vcan0 (need root).
VCAN_SETUP = (
    "sudo modprobe vcan",
    "sudo ip link add dev vcan0 type vcan",
    "sudo ip link set up vcan0",
)

#: SocketCAN interfaces ``auto`` looks for, in order (the virtual one first, so a
#: default run never drives real hardware by surprise).
AUTO_CANDIDATES = ("vcan0", "can0")

DEFAULT_VIRTUAL_CHANNEL = "drillbench"
_ARPHRD_CAN = 280
_IFF_UP = 0x1
_SYS_NET = Path("/sys/class/net")


# --------------------------------------------------------------------------- spec
@dataclass(frozen=True)
class BusSpec:
    """A parsed bus config string.

    Attributes
    ----------
    interface : str
        ``auto``, ``socketcan``, ``virtual``, ``remote`` or any python-can interface.
    channel : str, optional
        Interface channel (``vcan0``, a virtual channel name, ``ws://127.0.0.1:PORT/``);
        ``None`` for ``auto`` and for a ``remote`` whose server the bench starts.
    options : tuple of (str, value)
        Keyword arguments passed through to :class:`can.Bus`.
    """

    interface: str
    channel: str | None = None
    options: tuple[tuple[str, Any], ...] = field(default=())

    @classmethod
    def parse(cls, text: str) -> BusSpec:
        """Parse ``NAME[:CHANNEL][,key=value…]`` (see the module docstring)."""
        if not isinstance(text, str) or not text.strip():
            raise ConfigError(f"bus: expected a config string like 'socketcan:vcan0', got {text!r}")
        text = text.strip()
        name, _, rest = text.partition(":")
        name = name.strip().lower()
        valid = valid_interfaces()
        if name not in valid:
            raise UnknownNameError("bus interface", name, valid)
        if name == "auto":
            if rest:
                raise ConfigError(f"bus {text!r}: 'auto' takes no channel or options")
            return cls("auto")
        if name == "remote":
            return cls("remote", _remote_url(rest) if rest else None)
        parts = [p.strip() for p in rest.split(",")] if rest else []
        channel = None
        if parts and "=" not in parts[0]:
            channel = parts.pop(0) or None
        options = []
        for part in parts:
            key, sep, value = part.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"bus {text!r}: option {part!r} is not key=value")
            options.append((key.strip(), _parse_value(value.strip())))
        if name == "udp" and options:
            raise ConfigError(f"bus {text!r}: 'udp' takes a member folder and no options")
        if name == "socketcan" and channel is None:
            channel = "vcan0"
        if name == "virtual" and channel is None:
            channel = DEFAULT_VIRTUAL_CHANNEL
        return cls(name, channel, tuple(options))

    @property
    def kwargs(self) -> dict[str, Any]:
        """The options as keyword arguments."""
        return dict(self.options)

    @property
    def crosses_processes(self) -> bool:
        """Whether nodes in other processes can join this bus (``virtual`` cannot)."""
        return self.interface != "virtual"

    def __str__(self) -> str:
        if self.interface in ("auto", "remote", "udp") and self.channel is None:
            return self.interface
        if self.interface == "remote":
            return f"remote:{self.channel}"
        parts = [self.channel] if self.channel is not None else []
        parts += [f"{k}={v}" for k, v in self.options]
        return f"{self.interface}:{','.join(parts)}" if parts else self.interface


def _remote_url(rest: str) -> str:
    rest = rest.strip()
    if "://" in rest:
        return rest if rest.endswith("/") else rest + "/"
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(
            f"bus 'remote:{rest}': expected remote:HOST:PORT or remote:ws://HOST:PORT/"
        )
    return f"ws://{host}:{int(port)}/"


def _parse_value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_bus_spec(spec: str | BusSpec) -> BusSpec:
    """A :class:`BusSpec` from a string (or the spec itself)."""
    return spec if isinstance(spec, BusSpec) else BusSpec.parse(spec)


# --------------------------------------------------------------------------- registry
#: name -> "module:function" opening a bus for a (resolved) spec; imported lazily.
OPENERS: dict[str, str] = {
    "socketcan": "drivers.bus:_open_socketcan",
    "virtual": "drivers.bus:_open_virtual",
    "remote": "drivers.bus:_open_remote",
    "udp": "drivers.bus:_open_udp",
}


def valid_interfaces() -> tuple[str, ...]:
    """Every name a config string may start with."""
    import can

    return tuple(sorted({"auto", *OPENERS, *can.VALID_INTERFACES}))


def _opener(name: str) -> Callable[[BusSpec], Any]:
    target = OPENERS.get(name, "drivers.bus:_open_passthrough")
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def open_bus(spec: str | BusSpec) -> Any:
    """Open a python-can bus (the caller closes it with :func:`close_bus`).

    ``auto`` is resolved here; a ``remote`` without an address needs a server: use
    :class:`BusSession`, which starts one.

    Raises
    ------
    BusError
        The bus cannot be opened; the message says why and how to fix it.
    UnknownNameError
        The interface name is not known (the message lists the valid ones).
    """
    spec = parse_bus_spec(spec)
    if spec.interface == "auto":
        spec = choose_auto().spec
    if spec.interface == "remote" and spec.channel is None:
        raise BusError(
            "bus 'remote' needs a server address: a run starts one (BusSession) and hands "
            "its nodes 'remote:127.0.0.1:PORT'"
        )
    if spec.interface == "udp" and spec.channel is None:
        raise BusError(
            "bus 'udp' needs its member folder: a run makes one (BusSession) and hands "
            "its nodes 'udp:FOLDER'"
        )
    return _opener(spec.interface)(spec)


#: How long closing a ``remote`` bus waits for the server's close reply, s.
REMOTE_CLOSE_TIMEOUT_S = 1.0


def close_bus(bus: Any, timeout_s: float = REMOTE_CLOSE_TIMEOUT_S) -> None:
    """Shut a python-can bus down, also when its peer has closed the connection first.

    A ``remote`` client whose relay went away (the node hosting it finished before us)
    raises ENOTCONN from python-can-remote's websocket close, before the bus marks itself
    shut: nothing is left to close on our side, so it is marked shut here, and
    python-can's finaliser does not try (and warn) again.

    A ``remote`` bus is closed here rather than by python-can-remote's ``shutdown()``,
    which waits for the server's close reply without a bound (for ever, when the relay
    is alive but mute) and raises whatever the stream holds (a read interrupted by a
    signal leaves it mid-frame: garbage, ``UnicodeDecodeError``): here it waits at most
    ``timeout_s``, then closes the socket, and never raises.
    """
    if hasattr(bus, "remote_protocol") and hasattr(bus, "socket"):
        _close_remote(bus, timeout_s)
        return
    try:
        bus.shutdown()
    except OSError as err:
        channel = getattr(bus, "channel_info", type(bus).__name__)
        logger.debug("%s: shutdown after the peer closed: %s", channel, err)
        import can

        can.BusABC.shutdown(bus)


def _close_remote(bus: Any, timeout_s: float) -> None:
    import time

    import can
    from can_remote.websocket import WebsocketClosed

    channel = getattr(bus, "channel_info", "remote bus")
    deadline = time.monotonic() + timeout_s
    try:
        # Every blocking call below (sendall of the close frame, a read caught mid-frame)
        # ends by the deadline.
        bus.socket.settimeout(max(timeout_s, 1e-3))
        bus.remote_protocol.close()
        while (left := deadline - time.monotonic()) > 0:
            bus.remote_protocol.recv(left)  # frames still in flight, until the close reply
    except WebsocketClosed:
        pass
    except Exception as err:  # the peer's stream is past caring about
        logger.debug(
            "%s: closed without the server's reply: %s: %s", channel, type(err).__name__, err
        )
    finally:
        with contextlib.suppress(OSError):
            bus.socket.close()
        try:
            can.BusABC.shutdown(bus)
        except Exception as err:  # periodic tasks on a dead socket
            logger.debug("%s: shutdown: %s", channel, err)


def _can_bus(spec: BusSpec, **extra: Any) -> Any:
    import can

    kwargs = {**spec.kwargs, **extra}
    return can.Bus(interface=spec.interface, channel=spec.channel, **kwargs)


def _open_socketcan(spec: BusSpec) -> Any:
    if str(spec.kwargs.get("receive_own_messages", "")).lower() in ("1", "true", "yes"):
        raise ConfigError(
            f"bus {spec}: receive_own_messages is not for the bench: a port takes its own "
            f"frame ids coming in as another sender's (an impostor)"
        )
    try:
        bus = _can_bus(spec)
    except Exception as err:  # python-can raises OSError, CanError, ValueError…
        status = socketcan_status(spec.channel or "vcan0")
        _, kernel = kernel_can_support()
        why = status.reason if status.exists else f"{status.reason} ({kernel})"
        raise BusError(
            f"cannot open socketcan:{spec.channel}: {why if not status.usable else err}. "
            f"Create vcan0 with: {'; '.join(VCAN_SETUP)} (or use --bus remote where the "
            f"kernel has no CAN support)"
        ) from err
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        got = large_receive_buffer(sock)
        logger.debug("socketcan:%s: receive buffer %d bytes", spec.channel, got)
    return bus


def _open_virtual(spec: BusSpec) -> Any:
    try:
        return _can_bus(spec)
    except Exception as err:
        raise BusError(f"cannot open virtual:{spec.channel}: {err}") from err


def _open_remote(spec: BusSpec) -> Any:
    from drivers.remote_client import RemoteClientBus  # python-can-remote's, leaner

    try:
        return RemoteClientBus(spec.channel, **spec.kwargs)
    except Exception as err:
        raise BusError(
            f"cannot connect to the python-can-remote server at {spec.channel}: {err}. "
            f"Is the run that owns it still up? Use --bus remote to start one."
        ) from err


def _open_udp(spec: BusSpec) -> Any:
    from drivers.udp_bus import UdpBus

    return UdpBus(spec.channel)


def _open_passthrough(spec: BusSpec) -> Any:
    try:
        return _can_bus(spec)
    except Exception as err:
        raise BusError(
            f"cannot open {spec}: {type(err).__name__}: {err} (keywords after the channel "
            f"are passed to python-can's {spec.interface!r} interface unchanged)"
        ) from err


# --------------------------------------------------------------------------- auto
@dataclass(frozen=True)
class InterfaceStatus:
    """What the kernel says about one SocketCAN interface."""

    name: str
    exists: bool
    is_can: bool
    up: bool
    reason: str

    @property
    def usable(self) -> bool:
        """Present, a CAN interface, and up."""
        return self.exists and self.is_can and self.up


def kernel_can_support() -> tuple[bool, str]:
    """Whether this kernel opens CAN_RAW sockets, and why not."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False, "this Python has no AF_CAN (not Linux?)"
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as err:
        return False, f"the kernel refuses CAN_RAW sockets ({err.strerror}): no SocketCAN support"
    sock.close()
    return True, "the kernel supports SocketCAN"


def socketcan_status(name: str, sys_net: Path = _SYS_NET) -> InterfaceStatus:
    """Look ``name`` up in ``/sys/class/net``."""
    base = sys_net / name
    if not base.exists():
        return InterfaceStatus(name, False, False, False, f"{name} does not exist")
    try:
        kind = int((base / "type").read_text().strip())
        flags = int((base / "flags").read_text().strip(), 16)
    except (OSError, ValueError) as err:
        return InterfaceStatus(name, True, False, False, f"{name}: cannot read its state: {err}")
    if kind != _ARPHRD_CAN:
        return InterfaceStatus(name, True, False, False, f"{name} is not a CAN interface")
    if not flags & _IFF_UP:
        return InterfaceStatus(
            name, True, True, False, f"{name} is down (sudo ip link set up {name})"
        )
    return InterfaceStatus(name, True, True, True, f"{name} is up")


@dataclass(frozen=True)
class AutoChoice:
    """What ``auto`` picks, and why."""

    spec: BusSpec
    reason: str
    candidates: tuple[InterfaceStatus, ...]


def choose_auto(candidates: tuple[str, ...] = AUTO_CANDIDATES) -> AutoChoice:
    """The bus python-can's own configuration names (:mod:`drivers.canconfig`), else
    ``socketcan`` on the first usable candidate, else ``remote``."""
    from drivers.canconfig import configured_bus

    statuses = tuple(socketcan_status(name) for name in candidates)
    configured = configured_bus()
    if configured is not None:
        spec = BusSpec(configured.interface, configured.channel, configured.options)
        return AutoChoice(BusSpec.parse(str(spec)), configured.reason, statuses)
    for status in statuses:
        if status.usable:
            return AutoChoice(
                BusSpec("socketcan", status.name), f"{status.name} is present and up", statuses
            )
    reasons = [s.reason for s in statuses]
    ok, kernel = kernel_can_support()
    if not ok:
        reasons.append(kernel)
    why = "; ".join(reasons)
    return AutoChoice(
        BusSpec("remote"),
        f"no SocketCAN interface is usable ({why}): using python-can-remote on 127.0.0.1",
        statuses,
    )


# --------------------------------------------------------------------------- session
class BusSession:
    """The bus of one run: resolves ``auto``, owns the remote server or the ``udp`` member
    folder it makes.

    Parameters
    ----------
    spec : str or BusSpec
        The run's bus config string.
    server : {"process", "thread"}
        Where a ``remote`` server runs: a child process (its own GIL; the default)
        or a thread of this process.

    Attributes
    ----------
    spec : BusSpec
        The resolved spec; ``str(session.spec)`` is what child processes open.
    reason : str
        Why this bus (for ``auto``).

    Examples
    --------
    >>> with BusSession("remote") as session:          # doctest: +SKIP
    ...     plant_bus = session.open()                  # or open_bus(str(session.spec))
    """

    def __init__(self, spec: str | BusSpec = "auto", *, server: str = "process") -> None:
        parsed = parse_bus_spec(spec)
        self.requested = parsed
        self.reason = f"requested {parsed}"
        if parsed.interface == "auto":
            choice = choose_auto()
            parsed, self.reason = choice.spec, choice.reason
        self._server: Any = None
        self._last_stats: dict[str, Any] | None = None
        if parsed.interface == "remote" and parsed.channel is None:
            from drivers import remote_server

            if server == "process":
                self._server = remote_server.RemoteServerProcess()
            elif server == "thread":
                self._server = remote_server.RemoteServerThread()
            else:
                raise UnknownNameError("remote server mode", server, ("process", "thread"))
            parsed = BusSpec("remote", self._server.url, parsed.options)
        self._folder: str | None = None
        if parsed.interface == "udp" and parsed.channel is None:
            import tempfile

            self._folder = tempfile.mkdtemp(prefix="drillbench-udp-")
            parsed = BusSpec("udp", self._folder)
        self.spec = parsed

    @property
    def server(self) -> Any:
        """The remote server this session started, if any."""
        return self._server

    def open(self) -> Any:
        """Open one more bus on this session's spec."""
        return open_bus(self.spec)

    def relay_stats(self) -> dict[str, Any] | None:
        """The counters of the relay this session started (live; after :meth:`close`, the
        last ones): ``frames``, ``dropped``, ``rejected_total`` and ``rejected`` by reason,
        ``clients``, ``refused``, ``internal_errors`` (see
        :meth:`drivers.remote_relay.RelayServer.stats`).  ``None`` when the session started
        no relay (socketcan, a server of someone else's, python-can-remote's own).

        A run whose relay rejected or dropped anything had another client on its bus
        (``rejected_total`` > 0: it sent what no member of a run sends) or lost frames
        (``dropped`` > 0: a member did not keep up).
        """
        if self._server is not None:
            self._last_stats = self._server.stats() or self._last_stats
        return self._last_stats

    def close(self) -> None:
        """Stop the server this session started (shut its clients down first)."""
        if self._server is not None:
            self._server.close()
            self._last_stats = self._server.stats() or self._last_stats
            self._server = None
        if self._folder is not None:
            import shutil

            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None

    def __enter__(self) -> BusSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
