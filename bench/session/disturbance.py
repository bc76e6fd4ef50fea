"""Whether a run was disturbed: frames on its bus that no undisturbed run ever sees.

A run is ``disturbed`` when its nodes or the bench counted one of
:data:`drivers.faults.DISTURBANCE_KINDS` (a frame that claims to be of this run but fails
its checks, our own id from someone else, two different frames for one step), or when
the relay it started refused anything (``rejected``: another client was on the run's
private bus).  What the bench can and cannot detect: docs/bus/integrity.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drivers.faults import disturbances

#: A disturbed run's status (in the log's ``drillbench.result``, the metrics, the outcome).
DISTURBED = "disturbed"

#: ``drillbench run``'s exit status for a disturbed run (unless tolerated).
EXIT_DISTURBED = 3

#: Where the relay's refusals go in the assessment.
RELAY = "relay"


def assess(
    faults: Mapping[str, Mapping[str, int]],
    relay: Mapping[str, Any] | None = None,
    *,
    peer_bench: bool = False,
) -> dict[str, dict[str, int]]:
    """The disturbances of a run, by who saw them; empty for an undisturbed run.

    Parameters
    ----------
    faults : mapping
        Frame faults by node (``plant``, ``controller``, ``bench``) and kind.
    relay : mapping, optional
        The counters of the relay the run started (``drivers.bus.BusSession.relay_stats``):
        its ``rejected`` counts by reason go under :data:`RELAY`.
    peer_bench : bool
        The run has one node and its peer may have a bench of its own (two orchestrators
        on one bus, ``--node plant`` and ``--node controller``): that bench sends the
        bench's ids too, so the bench's ``impostor`` frames and the relay's ``not_owner``
        refusals (the second bench's heartbeats) are expected, not disturbances.

    Examples
    --------
    >>> assess({"plant": {"conflict": 2, "stale": 1}, "bench": {}}, {"rejected": {"not_owner": 3}})
    {'plant': {'conflict': 2}, 'relay': {'not_owner': 3}}
    """
    expected = {"bench": {"impostor"}, RELAY: {"not_owner"}} if peer_bench else {}
    out = {
        node: {k: n for k, n in d.items() if k not in expected.get(node, ())}
        for node, kinds in faults.items()
        if (d := disturbances(kinds))
    }
    out = {node: d for node, d in out.items() if d}
    rejected = {
        k: int(n)
        for k, n in ((relay or {}).get("rejected") or {}).items()
        if n and k not in expected.get(RELAY, ())
    }
    if rejected:
        out[RELAY] = dict(sorted(rejected.items()))
    return out


def describe(found: Mapping[str, Mapping[str, int]]) -> str:
    """One line saying what was seen (``""`` for nothing).

    Examples
    --------
    >>> describe({"plant": {"conflict": 2}, "bench": {"impostor": 1, "crc": 4}})
    'plant saw 2 conflict; bench saw 1 impostor, 4 crc'
    """
    parts = []
    for who, kinds in found.items():
        if who == RELAY:
            n = sum(kinds.values())
            what = ", ".join(f"{k} {v}" for k, v in kinds.items())
            frames = "frame" if n == 1 else "frames"
            parts.append(
                f"the relay refused {n} {frames} of another client ({what}; none reached the nodes)"
            )
        else:
            parts.append(f"{who} saw " + ", ".join(f"{v} {k}" for k, v in kinds.items()))
    return "; ".join(parts)
