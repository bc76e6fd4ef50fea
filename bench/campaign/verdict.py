"""A case's verdict: its metrics against its criteria, and against its expectation."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bench.campaign.case import metric_value
from bench.campaign.expand import Case
from bench.campaign.spec import ERROR, FAIL, MET, PASS, XFAIL, XPASS, Check, Criterion


@dataclass(frozen=True)
class Verdict:
    """A case's verdict: ``pass``, ``fail``, ``xfail``, ``xpass`` or ``error``."""

    verdict: str
    checks: tuple[Check, ...] = ()
    message: str = ""

    @property
    def met(self) -> bool:
        """Whether the case met its expectation."""
        return self.verdict in MET

    @property
    def violated(self) -> tuple[Check, ...]:
        """The criteria the run missed."""
        return tuple(c for c in self.checks if not c.ok)


# --------------------------------------------------------------------------- verdicts
def check(criteria: Sequence[Criterion], metrics: Mapping[str, Any]) -> tuple[Check, ...]:
    """Each bound of each criterion against the metrics.

    A value of ``None`` ("never", e.g. a speed that never settles) counts as +infinity;
    a missing or non-finite value violates every bound.
    """
    out = []
    for c in criteria:
        value = metric_value(metrics, c.metric)
        for bound, limit in (("max", c.max), ("min", c.min)):
            if limit is None:
                continue
            if value is None:
                ok = bound == "min"
            elif not math.isfinite(value):
                ok = False
            else:
                ok = value <= limit if bound == "max" else value >= limit
            out.append(Check(c.metric, bound, float(limit), value, ok))
    return tuple(out)


def evaluate(
    case: Case, status: str, metrics: Mapping[str, Any] | None, error: str | None = None
) -> Verdict:
    """The verdict of a case from its outcome.

    ``error`` for a run that did not complete (crash, timeout) or was disturbed (frames of
    someone else on its bus: its metrics are not the law's); else ``pass``/``fail``
    against the criteria, turned into ``xfail``/``xpass`` for an expected failure.
    """
    if status != "completed" or metrics is None:
        return Verdict(ERROR, (), error or status)
    checks = check(case.criteria, metrics)
    failed = [c for c in checks if not c.ok]
    expected = case.expected_failure
    if expected is None:
        if failed:
            return Verdict(FAIL, checks, "; ".join(c.describe() for c in failed))
        return Verdict(PASS, checks, "")
    why = f"expected to fail{': ' + expected if expected else ''}"
    if failed:
        return Verdict(XFAIL, checks, f"{why} (" + "; ".join(c.describe() for c in failed) + ")")
    return Verdict(XPASS, checks, f"{why}, but met every criterion")
