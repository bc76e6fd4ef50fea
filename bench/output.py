"""Writing results: the CSV of DESIGN.md §5, the metrics JSON, and terminal tables."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from bench.errors import ConfigError


def _open_for_write(path: Path) -> TextIO:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return path.open("w", newline="")
    except OSError as err:
        raise ConfigError(f"{path}: cannot write: {err.strerror}") from err


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[Sequence[float]]) -> None:
    """Write rows with a header; floats in repr precision (round-trips exactly)."""
    with _open_for_write(Path(path)) as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([repr(float(v)) for v in row])


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write JSON (non-finite floats become null, as JSON has no NaN)."""
    with _open_for_write(Path(path)) as fh:
        json.dump(_finite(data), fh, indent=2, sort_keys=False)
        fh.write("\n")


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def format_metrics_table(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> str:
    """A plain-text table, one row per run, columns ``keys``."""

    def cell(v: Any) -> str:
        if v is None:
            return "never"
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.0f}"
        return str(v)

    table = [list(keys)] + [[cell(r.get(k)) for k in keys] for r in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(keys))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


class ProgressBar:
    """A one-line progress display on a terminal (stderr); silent when not a TTY."""

    def __init__(
        self,
        label: str,
        stream: TextIO | None = None,
        min_interval_s: float = 0.2,
        enabled: bool | None = None,
    ) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.enabled = (
            self.stream.isatty() and os.environ.get("TERM") != "dumb"
            if enabled is None
            else enabled
        )
        self.min_interval_s = min_interval_s
        self._last = 0.0
        self._start = time.monotonic()

    def update(self, fraction: float, detail: str = "") -> None:
        """Redraw if enough time has passed (or at the end)."""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.min_interval_s and fraction < 1.0:
            return
        self._last = now
        width = 24
        filled = round(width * min(max(fraction, 0.0), 1.0))
        bar = "#" * filled + "." * (width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {100 * fraction:5.1f}% {detail}\x1b[K")
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
