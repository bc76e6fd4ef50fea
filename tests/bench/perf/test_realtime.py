"""``drillbench perf realtime``: it runs the 1 kHz and 100 Hz cases and reports their
schedule (figures are benchmarks, not asserted: only that they are there and consistent)."""

from __future__ import annotations

import json

from bench.cli.main import main
from bench.perf.realtime import CASES


def test_perf_realtime_reports_every_case_through_the_command_line(tmp_path, capsys):
    out = tmp_path / "perf.json"
    assert main(["perf", "realtime", "--quick", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["realtime"]
    assert [r["case"] for r in rows] == [c[0] for c in CASES]
    finished = [r for r in rows if not r["status"].startswith("failed: ")]
    assert finished, rows  # at 100 Hz at least, a run ends
    for row in rows:
        if row not in finished:  # a node gave up: the row says why, and has no figures
            # no figure: NaN in the table, null in the JSON (which has no NaN)
            assert row["ticks"] == 0 and row["lateness_p99_us"] is None, row
    for row, (_, period_ms, _, _) in zip(rows, CASES, strict=True):
        if row not in finished:
            continue
        expected = row["sim_s"] * 1000.0 / period_ms  # deadlines in the run
        # every deadline is either woken up for or counted as skipped (the last wake-up,
        # if late, may skip past the run's end: no upper bound on the sum)
        assert 0.9 * expected <= row["ticks"] + row["overruns"], row
        assert row["ticks"] <= expected + 2, row
        assert 0.0 <= row["lateness_p50_us"] <= row["lateness_p99_us"] <= row["lateness_max_us"]
        # an overrun at 1 kHz is a wake-up at least 1 ms late
        late = row["lateness_max_us"] > 1000.0 or (row["overruns"] > 0 and period_ms <= 1.0)
        assert row["late_over_1ms"] == late
        assert row["overruns_per_min"] >= 0.0
        assert (row["overruns_per_min"] > 0) == (row["overruns"] > 0)
        assert row["plant_cpu_us_per_tick"] > 0.0
        assert row["status"] in ("completed", "disturbed")
    assert "1 kHz, recording off" in capsys.readouterr().out
