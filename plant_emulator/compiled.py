"""The plant kernel compiled ahead of time: a run loads machine code without importing numba.

A warm process that calls the just-in-time kernel still pays numba's import and its first
dispatch (the typing and lowering registries, which import ``scipy.linalg``): 0.6–0.8 s of
CPU, more than a 200 s run's whole loop.  So :func:`advance_function` builds
:func:`plant_emulator.kernel.advance` once with ``numba.pycc`` into an extension module,
named by a hash of the kernel's source, numba's version and the interpreter, and later
processes import that module (under a millisecond).  The machine code comes from the same
function and compiler; the results are the just-in-time kernel's to the bit
(tests/plant_emulator/test_kernel.py).  Where the module cannot be built (no C compiler),
the just-in-time kernel runs instead, with one warning.  docs/performance.md has the figures.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

from plant_emulator.kernel_args import SIGNATURE

HERE = Path(__file__).resolve().parent
#: The sources the machine code comes from.
SOURCES = (HERE / "kernel.py", HERE / "kernel_args.py")
log = logging.getLogger(__name__)


def module_name() -> str:
    """The extension module's name: a hash of the sources, numba and the interpreter."""
    h = hashlib.sha256()
    for path in SOURCES:
        h.update(path.read_bytes())
    h.update(metadata.version("numba").encode())
    h.update(sys.implementation.cache_tag.encode())
    h.update(importlib.machinery.EXTENSION_SUFFIXES[0].encode())
    return f"plant_kernel_{h.hexdigest()[:16]}"


def cache_dir() -> Path:
    """Where the module goes: ``NUMBA_CACHE_DIR`` if set, else the package's
    ``__pycache__`` if writable, else the user cache (``~/.cache/drillbench``)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    local = HERE / "__pycache__"
    try:
        local.mkdir(exist_ok=True)
        if os.access(local, os.W_OK):
            return local
    except OSError:
        pass
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "drillbench"


def module_path() -> Path:
    """The extension module's file."""
    return cache_dir() / (module_name() + importlib.machinery.EXTENSION_SUFFIXES[0])


def _load(path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(path.name.split(".")[0], path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build(path: Path) -> None:
    """Compile :func:`plant_emulator.kernel.advance` into the extension module ``path``
    (in a temporary folder first, then renamed: processes building at once do not clash)."""
    from plant_emulator import kernel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
        from numba.pycc import CC

        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
            cc = CC(path.name.split(".")[0])
            cc.output_dir = tmp
            cc.verbose = False
            cc.export("advance", SIGNATURE)(kernel.advance.py_func)
            cc.compile()
            (built,) = Path(tmp).glob(path.name.split(".")[0] + ".*")
            os.replace(built, path)


@functools.cache  # one load per process
def advance_function() -> Callable[..., tuple[float, float, float, bool]]:
    """The compiled ``advance``: the module built ahead of time (built now if missing), or
    the just-in-time kernel if it cannot be built here."""
    path = module_path()
    if not path.exists():
        try:
            build(path)
        except Exception as err:  # no C compiler, read-only cache: the jit kernel still runs
            log.warning("plant kernel: running it just in time (%s: %s)", type(err).__name__, err)
            from plant_emulator import kernel

            return kernel.advance
    return _load(path).advance
