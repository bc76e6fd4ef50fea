"""Write the reference pages of the docs site from the code (docs/reference/*.md).

    python scripts/gen_reference.py           # (re)write the pages
    python scripts/gen_reference.py --check   # exit 1 naming the pages that are out of date

Each page is rendered from what the code itself uses, so it stays true when the code
changes: the CLI from ``bench.cli.main.build_parser()``; the scenario keys by running
``bench.config.build_scenario`` on the built-in scenarios (and variants that take the other
branches) while recording every key its ``DocumentReader`` reads, with the kind, default
and bounds it reads it with; the controllers' parameters from each law's ``Params``
dataclass (``controllers.CONTROLLERS``) and its numpydoc; the campaign keys the same way
through ``bench.campaign.spec.build_campaign``; the CAN frames from ``drivers/drillbench.dbc``
(cantools); the MCAP topics from ``bench.recording.records.TOPICS`` and the schemas of
``bench.recording.mcap_schema``.  Only the prose of a key (what it means) is written by
hand, in ``scripts/reference/prose.py``: a key the code reads that has no line there, or a
line for a key the code no longer reads, stops the script, naming the key.  The pages are
rendered by ``scripts/reference/config_pages.py`` (scenario, controllers, campaign) and
``interface_pages.py`` (CLI, CAN, recording).
``tests/test_docs.py`` fails when a committed page differs from what this renders.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(_ROOT))

from scripts.reference.common import OUT, REPO, ProseError  # noqa: E402
from scripts.reference.config_pages import (  # noqa: E402
    render_campaign,
    render_controllers,
    render_scenario,
)
from scripts.reference.interface_pages import render_can, render_cli, render_recording  # noqa: E402

# --------------------------------------------------------------------------- main
PAGES: dict[str, Callable[[], str]] = {
    "cli.md": render_cli,
    "scenario.md": render_scenario,
    "controllers.md": render_controllers,
    "campaign.md": render_campaign,
    "can.md": render_can,
    "recording.md": render_recording,
}


def render_all() -> dict[Path, str]:
    """Every generated page: path -> text."""
    return {OUT / name: render() for name, render in PAGES.items()}


def stale_pages() -> list[Path]:
    """The committed pages that differ from what the code renders now."""
    return [p for p, text in render_all().items() if not p.is_file() or p.read_text() != text]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a page is out of date")
    args = parser.parse_args(argv)
    try:
        pages = render_all()
    except ProseError as err:
        print(err, file=sys.stderr)
        return 2
    if args.check:
        stale = [p for p, text in pages.items() if not p.is_file() or p.read_text() != text]
        for p in stale:
            print(f"out of date: {p.relative_to(REPO)} (run python scripts/gen_reference.py)")
        return 1 if stale else 0
    OUT.mkdir(parents=True, exist_ok=True)
    for path, text in pages.items():
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            print(f"wrote {path.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
