"""Small, fast campaigns for the tests: a few seconds of paper-a with an early set-point."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

#: A set-point change at 0.5 s, so a 3 s run has something to judge.
EARLY_REFERENCE = [{"at_s": 0.5, "to_rpm": 30, "ramp_s": 0.5}]


def write_campaign(folder: Path, name: str = "tiny", **sections: Any) -> Path:
    """Write a campaign YAML (``matrix``, ``criteria``… as keyword arguments)."""
    doc: dict[str, Any] = {
        "name": name,
        "matrix": {"scenario": ["paper-a"], "controller": ["stiff_pi", "ztorque"]},
        "defaults": {
            "duration_s": 3,
            "timeout_s": 120,
            "profile_hz": 1,
            "set": {"reference": EARLY_REFERENCE},
        },
        "criteria": {"peak_torque_nm": {"max": 30000}},
    }
    doc.update(sections)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def summary(out: Path) -> dict[str, Any]:
    """The campaign's summary.json."""
    return json.loads((out / "summary.json").read_text())


def by_controller(out: Path) -> dict[str, dict[str, Any]]:
    """The summary's case records keyed by controller (one scenario campaigns)."""
    return {c["params"]["controller"]: c for c in summary(out)["cases"]}


def comparable(metrics: dict[str, Any]) -> dict[str, Any]:
    """Metrics without what depends on the machine (compute times, the bus's name) or
    only a HIL run has (its status and disturbances)."""
    return {
        k: v
        for k, v in metrics.items()
        if not k.startswith("compute_us") and k not in ("bus", "realtime", "status", "disturbances")
    }
