"""``drillbench campaign``: a pass/fail test matrix from a YAML file, with a verdict per case.

Exit status: 0 when every case met its expectation (passed, or failed as expected),
1 otherwise (a case failed, passed unexpectedly, crashed or timed out), 2 for a bad
campaign file or bad usage (one line naming the file and key), 130 on Ctrl-C (the
workers are stopped and what finished is written).
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from bench.campaign.case import CaseOutcome
from bench.campaign.executors import EXECUTORS, Job, make_executor
from bench.campaign.expand import Case, expand, select
from bench.campaign.results import (
    RESULT_NAME,
    CaseResult,
    case_dir,
    counts,
    exit_code,
    final_table,
    junit_xml,
    load_previous,
    write_case,
    write_junit,
    write_summary,
)
from bench.campaign.spec import ERROR, FAIL, XPASS, builtin_names, reseeded
from bench.campaign.spec import load_campaign as load
from bench.campaign.verdict import evaluate
from bench.cli.console import progress_lines_s
from bench.errors import ConfigError

DEFAULT_ROOT = Path("logs/campaigns")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``drillbench campaign``."""
    parser.add_argument(
        "campaign",
        metavar="FILE.yaml",
        help=f"a campaign file, or a built-in name ({', '.join(builtin_names())})",
    )
    parser.add_argument(
        "--workers", type=int, default=None, metavar="N", help="cases at once (default: CPUs)"
    )
    parser.add_argument(
        "--executor", choices=EXECUTORS, default="local", help="local processes (default) or dask"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="dask scheduler to submit to (tcp://host:8786); default a LocalCluster on 127.0.0.1",
    )
    parser.add_argument("--junit", type=Path, metavar="PATH", help="also write JUnit XML here")
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help=f"output folder (default {DEFAULT_ROOT}/<UTC time>_<name>/; with --resume the "
        f"newest one of this campaign)",
    )
    parser.add_argument(
        "--filter",
        metavar="EXPR",
        help="run only the matching cases: KEY=GLOB[,GLOB…] or KEY!=GLOB terms (all must "
        "hold) on matrix keys, name= or a bare glob on the case name, "
        "e.g. 'scenario=paper-b controller=z*'",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip the cases whose results are in the output folder (same config hash)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="a campaign over generated wells: draw them with this seed (the same number)",
    )
    parser.add_argument("--list", action="store_true", help="list the cases and exit")
    parser.add_argument("--quiet", action="store_true", help="only the final table")


def _default_out(name: str, resume: bool) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "-" for c in name)
    if resume:
        previous = sorted(DEFAULT_ROOT.glob(f"*_{safe}"))
        if previous:
            return previous[-1]
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return DEFAULT_ROOT / f"{stamp}_{safe}"


class _Live:
    """The live progress table: one line per finished case (stdout), and what runs now on
    stderr: a status line on a TTY, a plain line every ``DRILLBENCH_PROGRESS_S`` elsewhere."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total = total
        self.quiet = quiet
        self.done = 0
        self.tty = sys.stderr.isatty()
        self.width = 0
        self._status = ""
        self._lines_s = 0.0 if quiet or self.tty else progress_lines_s()
        self._start = time.monotonic()
        self._last_line = self._start

    def header(self, text: str) -> None:
        if not self.quiet:
            print(text, flush=True)
            print(f"{'done':>9}  {'verdict':7}  {'wall s':>6}  case", flush=True)

    def result(self, r: CaseResult) -> None:
        self.done += 1
        if self.quiet:
            return
        self._clear()
        v = r.verdict
        detail = ""
        if v.verdict in (FAIL, "xfail"):
            detail = "; ".join(c.describe() for c in v.violated)
        elif v.verdict in (ERROR, XPASS):
            detail = v.message
        tag = " (resumed)" if r.resumed else ""
        n = len(str(self.total))
        line = f"[{self.done:>{n}}/{self.total}]".rjust(9)
        print(
            f"{line}  {v.verdict:7}  {r.outcome.wall_s:6.1f}  {r.case.name}{tag}"
            + (f"  — {detail}" if detail else ""),
            flush=True,
        )
        self._draw()

    def tick(self, running: list[tuple[Case, float]]) -> None:
        if self.quiet:
            return
        shown = ", ".join(f"{c.name} {t:.0f}s" for c, t in running[:4])
        more = f" +{len(running) - 4}" if len(running) > 4 else ""
        status = f"running {len(running)}: {shown}{more}" if running else ""
        if not self.tty:
            now = time.monotonic()
            if self._lines_s > 0 and running and now - self._last_line >= self._lines_s:
                self._last_line = now
                elapsed = now - self._start
                print(
                    f"campaign: {self.done}/{self.total} done after {elapsed:.0f} s; {status}",
                    file=sys.stderr,
                    flush=True,
                )
            return
        self._status = status
        self._clear()
        self._draw()

    def _draw(self) -> None:
        if self.tty and self._status:
            sys.stderr.write(self._status[:160])
            sys.stderr.flush()
            self.width = min(len(self._status), 160)

    def _clear(self) -> None:
        if self.tty and self.width:
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()
            self.width = 0

    def close(self) -> None:
        self._clear()


def run(args: argparse.Namespace) -> int:
    """Load, expand and run the campaign; write the results; the exit status."""
    campaign = load(args.campaign)
    if args.seed is not None:
        campaign = reseeded(campaign, args.seed)
    cases = expand(campaign)
    chosen = select(cases, args.filter, campaign.axes)
    if args.list:
        for case in chosen:
            tag = "  (expected to fail)" if case.expected_failure is not None else ""
            print(f"{case.case_id}  {case.name}{tag}")
        print(f"{len(chosen)} of {len(cases)} cases")
        return 0
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    executor = make_executor(args.executor, workers, args.scheduler, campaign.defaults.bus)
    out: Path = args.out or _default_out(campaign.name, args.resume)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if Path(campaign.source).resolve() != (out / "campaign.yaml").resolve():
            shutil.copyfile(campaign.source, out / "campaign.yaml")
    except OSError as err:
        raise ConfigError(f"{out}: cannot write the campaign folder: {err}") from err
    logging.getLogger("distributed").setLevel(logging.WARNING)

    results: list[CaseResult] = []
    previous = load_previous(out, chosen) if args.resume else {}
    live = _Live(len(chosen), args.quiet)
    started = time.time()
    t0 = time.monotonic()
    live.header(
        f"campaign {campaign.name}: {len(chosen)} cases"
        + (f" of {len(cases)}" if len(chosen) != len(cases) else "")
        + f" ({len(previous)} resumed), {args.executor} executor, "
        + (f"scheduler {args.scheduler}" if args.scheduler else f"{workers} worker(s)")
        + f", bus {campaign.defaults.bus} → {out}"
    )
    for case in chosen:
        outcome = previous.get(case.config_hash)
        if outcome is not None:
            r = CaseResult(
                case, outcome, evaluate(case, outcome.status, outcome.metrics), resumed=True
            )
            write_case(out, r)
            results.append(r)
            live.result(r)

    def on_done(case: Case, outcome: CaseOutcome) -> None:
        r = CaseResult(
            case, outcome, evaluate(case, outcome.status, outcome.metrics, outcome.error)
        )
        write_case(out, r)
        results.append(r)
        live.result(r)

    jobs = []
    for case in chosen:
        if case.config_hash in previous:
            continue
        folder = case_dir(out, case)
        (folder / RESULT_NAME).unlink(missing_ok=True)  # a stale result must not outlive a rerun
        jobs.append(Job(case, folder))
    interrupted = False
    try:
        executor.run(jobs, on_done, on_tick=live.tick)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        live.close()
    wall = time.monotonic() - t0
    code = exit_code(results, len(chosen), interrupted)
    order = {c.case_id: i for i, c in enumerate(chosen)}
    results.sort(key=lambda r: order[r.case.case_id])
    info = {
        **executor.describe(),
        "filter": args.filter,
        "resume": bool(args.resume),
        "resumed": len(previous),
        "started_utc": dt.datetime.fromtimestamp(started, dt.UTC).isoformat(timespec="seconds"),
        "wall_s": wall,
        "interrupted": interrupted,
        "command": sys.argv,
    }
    summary_json, summary_csv = write_summary(out, campaign, chosen, results, info, code)
    tree = junit_xml(campaign, chosen, results, wall)
    write_junit(tree, out / "junit.xml")
    if args.junit is not None:
        write_junit(tree, args.junit)
    print()
    print(final_table(campaign, chosen, results))
    print(_tally(results, len(chosen), wall, interrupted))
    written = [summary_json, summary_csv, out / "junit.xml"]
    if args.junit is not None:
        written.append(args.junit)
    print("wrote " + ", ".join(str(p) for p in written))
    if interrupted:
        print("drillbench campaign: interrupted", file=sys.stderr)
    return code


def _tally(results: Sequence[CaseResult], total: int, wall: float, interrupted: bool) -> str:
    c = counts(results, total)
    parts = [f"{c[k]} {k}" for k in ("pass", "xfail", "fail", "xpass", "error") if c[k]]
    if c["not_run"]:
        parts.append(f"{c['not_run']} not run")
    ok = c["met_expectation"]
    head = "interrupted" if interrupted else ("OK" if ok == total else "FAILED")
    return (
        f"{head}: {ok}/{total} cases met their expectation ({', '.join(parts) or 'none'}) "
        f"in {wall:.1f} s"
    )
