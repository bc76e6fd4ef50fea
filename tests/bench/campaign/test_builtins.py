"""The built-in campaigns hold their own expectations where the measured limits lie.

Their expected failures are the map as measured; a plant or law change that moves a limit
must fail the campaign, not wait for someone to re-run it (the cell coupling moved two
of the latency map's limits and nothing noticed).  The cases at the edges, through the
command line a user runs.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.bench.campaign.helpers import summary
from tests.timing import scaled

EDGES = [
    # the latency map's edges: mid at its quantisation limit, ztorque_ff either side of
    # its delay limit
    ("latency", "controller=mid latency_ms=0,10 torque_lsb_nm=300,1000"),
    ("latency", "controller=ztorque_ff latency_ms=10,20 torque_lsb_nm=0"),
    # the paper's hardest scenario, every law with the rejection
    ("paper", "scenario=paper-c controller=mid,recursive,ztorque_ff"),
]


@pytest.mark.parametrize(("campaign", "where"), EDGES, ids=[f"{c}:{w}" for c, w in EDGES])
def test_a_built_in_campaign_meets_its_expectations_at_its_edges(tmp_path, campaign, where):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "campaign", campaign, "--filter", where,
         "--workers", "2", "--quiet", "--out", str(out)],
        cwd=tmp_path, capture_output=True, text=True, timeout=scaled(600), check=False,
    )  # fmt: skip
    cases = summary(out)["cases"]
    missed = [f"{c['name']}: {c['verdict']} ({c['message']})" for c in cases
              if not c["met_expectation"]]  # fmt: skip
    assert proc.returncode == 0 and not missed, "\n".join(missed) or proc.stderr[-2000:]
    assert len(cases) >= 2  # the filter selected the edge
