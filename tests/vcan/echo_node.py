"""Echo node for the vcan tests, run as its own process: ``python -m tests.vcan.echo_node``.

It answers every request frame (even arbitration ID) with the same payload on the ID + 1,
so the other process can check frames arrive intact and in order.  It prints ``ready``
once its socket is bound (the peer waits on that line instead of sleeping), and on the
stop frame prints ``echoed N`` and exits 0.  With no frame for ``--idle-s`` it exits 3,
so a lost peer never leaves it running.
"""

from __future__ import annotations

import argparse
import sys

import can

STOP_ID = 0x7FE
STOP_DATA = b"STOP"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--idle-s", type=float, default=30.0)
    args = p.parse_args(argv)
    # Even IDs only, standard and extended alike: our own replies (odd) never come back.
    filters = [{"can_id": 0, "can_mask": 1}]
    with can.Bus(interface="socketcan", channel=args.channel, can_filters=filters) as bus:
        print("ready", flush=True)
        echoed = 0
        while True:
            msg = bus.recv(timeout=args.idle_s)
            if msg is None:
                print(f"idle for {args.idle_s} s after {echoed} frames", flush=True)
                return 3
            if msg.arbitration_id == STOP_ID and bytes(msg.data) == STOP_DATA:
                print(f"echoed {echoed}", flush=True)
                return 0
            bus.send(
                can.Message(
                    arbitration_id=msg.arbitration_id + 1,
                    is_extended_id=msg.is_extended_id,
                    data=msg.data,
                )
            )
            echoed += 1


if __name__ == "__main__":
    sys.exit(main())
