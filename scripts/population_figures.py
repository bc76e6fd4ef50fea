"""The success rate per law and where each fails, from a `wells` campaign's results.

    python scripts/population_figures.py logs/campaigns/<time>_wells \\
        --wells logs/populations/population-v2-seed1-n60 --out docs/figures/population

Reads the campaign's ``summary.json`` (every case's metrics and verdict) and the
population's ``wells.csv`` (what each well is), and writes ``success.md`` (the rate per
law, with and without the rejection, with and without the torque-effort criteria, the
failures by cause, and the passes per well shape and in bins of transport time,
break-away/limit and first plateau speed) and ``where.png`` (pass and fail over
the break-away/limit ratio and the transport time, one panel per law that ran, with the
rejection).  docs/background/population.md shows both.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import Counter, defaultdict
from itertools import pairwise
from pathlib import Path

LAWS = ("stiff_pi", "softtorque", "ztorque", "ztorque_ff", "mid", "recursive")
EFFORT = ("torque_limit_fraction", "torque_hf_pp_nm", "torque_rate_rms_nm_s")


def cause(case: dict) -> str:
    """Why a case failed: the first of error, stick-slip, offset (the bit off the plan:
    stuck, or at the wrong speed), residual, effort ("" if it passed)."""
    if case["status"] != "completed":
        return "error"
    bad = {c["metric"] for c in case["checks"] if not c["ok"]}
    if "stick_slip_events" in bad:
        return "stick-slip"
    if "plateau_offset_rpm" in bad:
        return "offset"
    if "residual_osc_rpm" in bad:
        return "residual"
    if bad & set(EFFORT):
        return "effort"
    return "other" if bad else ""


def tables(cases: list[dict]) -> str:
    rows = defaultdict(lambda: {"n": 0, "pass": 0, "plain": 0, "causes": Counter()})
    for case in cases:
        key = (case["controller"], case["disturbance_rejection"])
        row = rows[key]
        row["n"] += 1
        why = cause(case)
        row["pass"] += why == ""
        row["plain"] += why in ("", "effort")  # the issue's pass without the effort criteria
        row["causes"][why or "pass"] += 1
    header = (
        "| law | rejection | wells | pass (with effort) | pass (without effort) | "
        "stick-slip | off the plan | residual | effort only | error |"
    )
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|"]
    for law in LAWS:
        for dr in (False, True):
            row = rows.get((law, dr))
            if row is None:
                continue
            n, c = row["n"], row["causes"]
            lines.append(
                f"| {law} | {'on' if dr else 'off'} | {n} | {row['pass'] / n:.0%} | "
                f"{row['plain'] / n:.0%} | {c['stick-slip']} | {c['offset']} | {c['residual']} | "
                f"{c['effort']} | {c['error']} |"
            )
    return "\n".join(lines)


def by_shape(cases: list[dict], wells: dict[str, dict]) -> str:
    """Passes per well shape and per law, with the rejection (where each law fails)."""
    shapes = sorted({w["shape"] for w in wells.values()})
    laws = [law for law in LAWS if any(c["controller"] == law for c in cases)]
    count: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for case in cases:
        if case["disturbance_rejection"]:
            cell = count[(case["controller"], wells[case["scenario"]]["shape"])]
            cell[0] += cause(case) == ""
            cell[1] += 1
    lines = ["| law + DR | " + " | ".join(shapes) + " |", "|---" * (len(shapes) + 1) + "|"]
    for law in laws:
        cells = [count[(law, shape)] for shape in shapes]
        lines.append(f"| {law} | " + " | ".join(f"{p}/{n}" if n else "-" for p, n in cells) + " |")
    return "\n".join(lines)


#: Bins of the wells.csv columns the failures follow (docs/background/population.md).
BINS = {
    "t_tot_s": (1.0, 1.5),
    "breakaway_ratio": (0.25, 0.5),
    "first_rpm": (80.0, 120.0),
    "release_surge_ratio": (1.0, 2.5),
}


def surge_ratio(well: dict) -> float:
    """The release's speed swing against the first plateau: ``(T_s − T_k)/(ζ₁·Ω₁)``.

    At the release the string's torque drops from the static to the kinetic friction, a
    wave of speed ``(T_s − T_k)/ζ`` that swings the bit about the plan's speed; above 1
    the first back-swing reaches zero unless something damps it before the top drive
    can hear of it (docs/background/population.md, "A class the laws cannot hold").
    """
    swing = (float(well["static_nm"]) - float(well["kinetic_nm"])) / float(well["zeta_top_nms"])
    return swing / (float(well["first_rpm"]) * math.pi / 30.0)


def column_value(well: dict, column: str) -> float:
    """A ``wells.csv`` column, or the derived ``release_surge_ratio``."""
    return surge_ratio(well) if column == "release_surge_ratio" else float(well[column])


def by_bins(cases: list[dict], wells: dict[str, dict], column: str) -> str:
    """Passes per law (with the rejection) in bins of one ``wells.csv`` column."""
    edges = BINS[column]
    labels = [f"< {edges[0]:g}"]
    labels += [f"{a:g}-{b:g}" for a, b in pairwise(edges)]
    labels += [f"≥ {edges[-1]:g}"]
    laws = [law for law in LAWS if any(c["controller"] == law for c in cases)]
    count: dict[tuple[str, int], list[int]] = defaultdict(lambda: [0, 0])
    for case in cases:
        if case["disturbance_rejection"]:
            value = column_value(wells[case["scenario"]], column)
            cell = count[(case["controller"], sum(value >= e for e in edges))]
            cell[0] += cause(case) == ""
            cell[1] += 1
    lines = [f"| law + DR, {column} | " + " | ".join(labels) + " |"]
    lines.append("|---" * (len(labels) + 1) + "|")
    for law in laws:
        cells = [count[(law, i)] for i in range(len(labels))]
        lines.append(f"| {law} | " + " | ".join(f"{p}/{n}" if n else "-" for p, n in cells) + " |")
    return "\n".join(lines)


def stiff_pi_physics(cases: list[dict], wells: dict[str, dict]) -> str:
    """Where the stiff PI (no rejection) sticks: velocity weakening or not, by plan speed."""
    groups: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for case in cases:
        if case["controller"] != "stiff_pi" or case["disturbance_rejection"]:
            continue
        well = wells[case["scenario"]]
        weak = float(well["mu_kinetic"]) < float(well["mu_static"])
        speed = "first plateau < 120 rpm" if float(well["first_rpm"]) < 120 else "≥ 120 rpm"
        cell = groups[("μk < μs" if weak else "μk = μs", speed)]
        cell[0] += case["status"] == "completed" and case["metrics"]["stick_slip_events"] > 0
        cell[1] += 1
    if not groups:
        return ""
    lines = ["| stiff_pi, no rejection | first plateau < 120 rpm | ≥ 120 rpm |", "|---|---|---|"]
    for weak in ("μk < μs", "μk = μs"):
        cells = [groups.get((weak, sp), [0, 0]) for sp in ("first plateau < 120 rpm", "≥ 120 rpm")]
        lines.append(
            f"| {weak}: wells with stick-slip | "
            + " | ".join(f"{k}/{n}" if n else "-" for k, n in cells)
            + " |"
        )
    return "\n".join(lines)


#: The figures: file, x column and label, y column and label (log x where the column spans decades).
FIGURES = (
    ("where.png", "breakaway_ratio", "static break-away / torque limit", "t_tot_s",
     "transport time t_tot (s)", False),
    ("surge.png", "release_surge_ratio", "release surge (T_s − T_k)/(ζ₁·Ω₁)", "first_rpm",
     "first plateau (rpm)", True),
)  # fmt: skip


def figure(cases: list[dict], wells: dict[str, dict], out: Path, spec: tuple = FIGURES[0]) -> Path:
    name, xcol, xlabel, ycol, ylabel, logx = spec
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    style = {
        "": ("o", "tab:green", "pass"),
        "stick-slip": ("x", "tab:red", "stick-slip"),
        "offset": ("v", "tab:brown", "off the plan (stuck)"),
        "residual": ("^", "tab:orange", "residual ≥ 5 rpm"),
        "effort": ("s", "tab:purple", "torque effort only"),
        "error": ("*", "black", "error"),
        "other": ("d", "grey", "other"),
    }
    laws = [law for law in LAWS if any(c["controller"] == law for c in cases)]
    rows = (len(laws) + 2) // 3
    fig, axes = plt.subplots(
        rows, 3, figsize=(13, 3.9 * rows + 0.6), sharex=True, sharey=True, squeeze=False
    )
    for ax in axes.flat[len(laws) :]:
        ax.set_visible(False)
    for ax, law in zip(axes.flat, laws, strict=False):
        shown = [c for c in cases if c["controller"] == law and c["disturbance_rejection"]]
        passed = 0
        for why, (marker, color, label) in style.items():
            pts = [wells[c["scenario"]] for c in shown if cause(c) == why]
            passed += len(pts) if why == "" else 0
            if pts:
                ax.scatter(
                    [
                        max(column_value(w, xcol), 1e-2) if logx else column_value(w, xcol)
                        for w in pts
                    ],
                    [column_value(w, ycol) for w in pts],
                    marker=marker,
                    c=color,
                    s=28,
                    label=label,
                )
        ax.set_title(f"{law} + DR: {passed}/{len(shown)} pass", fontsize=10)
        ax.grid(alpha=0.3)
        if logx:
            ax.set_xscale("log")
            ax.axvline(1.0, color="grey", lw=0.8, ls="--")
    for ax in axes.flat[max(0, len(laws) - 3) : len(laws)]:
        ax.set_xlabel(xlabel)
        ax.xaxis.set_tick_params(labelbottom=True)
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel)
    handles = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=len(handles))
    fig.tight_layout(rect=(0, 0.6 / (3.9 * rows + 0.6), 1, 1))
    path = out / name
    fig.savefig(path, dpi=90)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaign", type=Path, help="the campaign's output folder")
    parser.add_argument("--wells", type=Path, required=True, help="the population folder")
    parser.add_argument("--out", type=Path, default=Path("docs/figures/population"))
    args = parser.parse_args(argv)
    for path in (args.campaign / "summary.json", args.wells / "wells.csv"):
        if not path.is_file():
            print(
                f"population_figures: {path}: no such file (the campaign's output folder "
                "and the population folder)",
                file=sys.stderr,
            )
            return 2
    summary = json.loads((args.campaign / "summary.json").read_text())
    cases = [c for c in summary["cases"] if c.get("status") not in (None, "not_run")]
    with (args.wells / "wells.csv").open() as fh:
        wells = {row["name"]: row for row in csv.DictReader(fh)}
    args.out.mkdir(parents=True, exist_ok=True)
    parts = [tables(cases), by_shape(cases, wells)]
    parts += [by_bins(cases, wells, column) for column in BINS]
    parts.append(stiff_pi_physics(cases, wells))
    text = "\n\n".join(part for part in parts if part)
    (args.out / "success.md").write_text(text + "\n")
    print(text)
    for spec in FIGURES:
        print(figure(cases, wells, args.out, spec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
