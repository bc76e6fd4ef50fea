"""A law's design remembered on disk: computed once per string on a machine, not per process.

The MID design is a root search of about 0.9 s of CPU; a campaign case ran it before its
first step, and so did every HIL run (a third of a 100 s MID case: docs/performance.md,
"The well-population campaign").  What it returns depends on the string, the method, the
design's code and the numerics under it, and on nothing else, so it is stored in a file
named by a hash of exactly those and read back to the bit (JSON keeps a float's ``repr``).

A file that is missing, unreadable or not this key's is computed anew and rewritten
(atomically: processes writing at once do not clash); a folder that cannot be written
costs the cache, not the run.  ``DRILLBENCH_DESIGN_CACHE`` sets the folder, or ``off``
turns the cache off.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

#: Environment variable: the folder, or ``off`` to compute every design afresh.
ENV = "DRILLBENCH_DESIGN_CACHE"


def cache_folder() -> Path | None:
    """Where designs go: ``DRILLBENCH_DESIGN_CACHE`` if set (``None`` for ``off``), else
    the ``designs`` folder of the bench's cache (where the plant kernel is built)."""
    chosen = os.environ.get(ENV, "")
    if chosen.lower() == "off":
        return None
    if chosen:
        return Path(chosen)
    from plant_emulator.compiled import cache_dir

    return cache_dir() / "designs"


def design_key(kind: str, inputs: str, sources: Iterable[Path]) -> str:
    """The hash a design is stored under: its kind, its inputs' ``repr``, the sources of the
    code that computes it, numpy's and scipy's versions and the interpreter."""
    h = hashlib.sha256()
    h.update(kind.encode())
    h.update(b"\0" + inputs.encode())
    for path in sources:
        h.update(b"\0" + path.read_bytes())
    for package in ("numpy", "scipy"):
        h.update(b"\0" + metadata.version(package).encode())
    h.update(b"\0" + sys.implementation.cache_tag.encode())
    return h.hexdigest()[:32]


def remembered(
    kind: str, inputs: str, sources: Iterable[Path], compute: Callable[[], dict[str, Any]]
) -> dict[str, Any]:
    """``compute()`` (a JSON-able dict), or the stored result of the same key.

    Parameters
    ----------
    kind : str
        What is designed (``"mid"``): the file's prefix.
    inputs : str
        Everything the result depends on besides the code, as an exact text (``repr``).
    sources : iterable of Path
        The files of the code that computes it.
    compute : callable
        The design itself; called when nothing valid is stored.
    """
    folder = cache_folder()
    if folder is None:
        return compute()
    key = design_key(kind, inputs, sources)
    path = folder / f"{kind}-{key}.json"
    try:
        stored = json.loads(path.read_text())
        if stored.get("key") == key and isinstance(stored.get("result"), dict):
            return stored["result"]
    except (OSError, ValueError, AttributeError):
        pass  # none yet, or damaged: computed anew
    result = compute()
    _store(path, {"key": key, "inputs": inputs, "result": result})
    return result


def _store(path: Path, record: dict[str, Any]) -> None:
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
        with os.fdopen(fd, "w") as sink:
            json.dump(record, sink)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:  # a read-only or full cache: the run goes on without it
            with contextlib.suppress(OSError):
                Path(tmp).unlink()
