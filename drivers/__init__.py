"""The CAN layer: the DBC contract, bus opening, link impairments, the lockstep handshake.

No physics and no control live here.  The modules, bottom up:

* :mod:`drivers.codec` — ``Codec(node_offset)``: physical values ↔ frame bytes through
  ``drillbench.dbc`` (cantools), strict checks, CRC-8; :mod:`drivers.faults` — the fault
  kinds (all :class:`~bench.errors.FrameError`) and their counter.
* :mod:`drivers.bus` — ``open_bus("socketcan:vcan0" | "virtual:x" | "remote:…" | "auto" | …)``
  and ``BusSession`` (resolves ``auto``, owns the loopback python-can-remote server of
  :mod:`drivers.remote_server`: the relay of :mod:`drivers.remote_relay`, which checks
  every message with :mod:`drivers.relay_messages`).  What the bench detects on a shared
  bus: ``docs/bus/integrity.md``.
* :mod:`drivers.link` — ``Link(LinkImpairments, codec, paths=…, clock=…)``: latency,
  jitter, drops, quantisation, in simulated or monotonic time.
* :mod:`drivers.port` — ``Port(bus, codec, node=…, link=…, tap=…)``: what a node talks to.
* :mod:`drivers.runtime` — ``NodeLoop(role)`` (receive, dispatch, heartbeat, bench control)
  and ``run_in_process(loops)``; :mod:`drivers.clocks` — the realtime schedule.
* :mod:`drivers.handshake` — the plant role (lockstep handshake, realtime watchdog);
  :mod:`drivers.controller_role` — the controller role; :mod:`drivers.supervisor` — the
  orchestrator's side.
* :mod:`drivers.busload` — bits per frame with stuffing, bus load.
"""
