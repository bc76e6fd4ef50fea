"""The keys a loader reads, traced while it reads the built-in documents, and their rows."""

from __future__ import annotations

import dataclasses
import inspect
import re
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from bench.bounds import longest, lookup
from bench.config import (
    DocumentReader,
)
from scripts.reference.common import ProseError, code, unit_of, yaml_value
from scripts.reference.prose import RAW_KINDS


# --------------------------------------------------------------------------- key trace
@dataclasses.dataclass
class Key:
    """One key a document reader read, with how it read it."""

    path: str
    kind: str
    required: bool
    default: Any = None
    bounds: str = ""


#: The DocumentReader methods that read a key: method -> kind shown.
_KINDS = {
    "number": "number",
    "optional_number": "number",
    "integer": "integer",
    "text": "string",
    "child": "mapping",
    "items": "list",
    "raw": "any",
}


@contextmanager
def trace_keys() -> Iterator[dict[str, Key]]:
    """Record every key :class:`DocumentReader` reads while the block runs.

    The readers are the validation itself, so what is recorded is what the code accepts.
    Only the outermost call counts (``number`` reads through ``raw``).
    """
    keys: dict[str, Key] = {}
    depth = [0]
    originals = {name: getattr(DocumentReader, name) for name in (*_KINDS, "has")}
    checked: dict[int, set[str]] = {}  # reader -> the names whose presence it asked about
    readers: list[DocumentReader] = []  # keeps the ids in `checked` unique

    def has(self: DocumentReader, name: str) -> bool:
        readers.append(self)
        checked.setdefault(id(self), set()).add(name)
        return originals["has"](self, name)

    def wrap(method: str) -> Callable[..., Any]:
        original = originals[method]
        signature = inspect.signature(original)

        def traced(self: DocumentReader, *args: Any, **kwargs: Any) -> Any:
            if depth[0] == 0:
                bound = signature.bind(self, *args, **kwargs)
                bound.apply_defaults()
                asked = bound.arguments["name"] in checked.get(id(self), ())
                record(keys, self, method, bound.arguments, optional=asked)
            depth[0] += 1
            try:
                return original(self, *args, **kwargs)
            finally:
                depth[0] -= 1

        return traced

    for name in _KINDS:
        setattr(DocumentReader, name, wrap(name))
    DocumentReader.has = has
    try:
        yield keys
    finally:
        for name, original in originals.items():
            setattr(DocumentReader, name, original)


def record(
    keys: dict[str, Key], reader: DocumentReader, method: str, args: Mapping, optional: bool
) -> None:
    """Note one key read; ``optional``: the code asked whether it is there before reading it."""
    path = re.sub(r"\[\d+\]", "[]", reader.path(args["name"]))
    default = args.get("default", ...)
    required = method != "optional_number" and default is ... and not optional
    # the bounds are the loader's own table (bench/bounds.py), as it checks them
    bounds = ""
    if method in ("number", "optional_number", "integer"):
        bound = lookup(reader.table, path)
        bounds = bound.text() if bound is not None else ""
    elif method == "items" and longest(path) is not None:
        bounds = f"≤ {longest(path)} entries"
    new = Key(path, _KINDS[method], required, None if default is ... else default, bounds)
    old = keys.get(path)
    if old is None:
        keys[path] = new
        return
    # the same key read on several documents: the most specific reading, optional if ever
    if old.kind == "any":
        old.kind, old.bounds = new.kind, new.bounds or old.bounds
    if not new.required and old.required:
        old.required, old.default = False, new.default


def check_prose(keys: Mapping[str, Key], prose: Mapping[str, str], where: str) -> None:
    """Refuse a key without prose, prose without a key, a stale :data:`RAW_KINDS` entry."""
    missing = [k for k in keys if k not in prose]
    stale = [k for k in prose if k not in keys]
    stale += [k for k in RAW_KINDS if k in prose and k in keys and keys[k].kind != "any"]
    missing += [k for k, key in keys.items() if key.kind == "any" and k not in RAW_KINDS]
    if missing or stale:
        raise ProseError(
            f"scripts/gen_reference.py: {where}: "
            + (
                f"no line (SCENARIO_DOC, CAMPAIGN_DOC, RAW_KINDS) for {', '.join(missing)}; "
                if missing
                else ""
            )
            + (f"a line for key(s) the code no longer reads: {', '.join(stale)}" if stale else "")
        )


def key_rows(keys: Mapping[str, Key], prose: Mapping[str, str], notes: Mapping[str, str]):
    rows = []
    for path, key in keys.items():
        if key.required:
            default = "required"
        elif path in notes:
            default = notes[path]
        elif key.default is None or key.default == {}:
            default = "optional"
        else:
            default = code(yaml_value(key.default))
        kind = RAW_KINDS.get(path, key.kind) if key.kind == "any" else key.kind
        rows.append((code(path), kind, unit_of(path), default, key.bounds, prose[path]))
    return rows
