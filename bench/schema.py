"""Frozen dataclasses from plain mappings, with errors that name the key.

The one place that turns YAML values into typed parameters, for scenarios, link
impairments and controller parameters alike.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from bench.errors import ConfigError

#: Largest magnitude of a number parameter (each law checks what its numbers mean).
MAX_MAGNITUDE = 1e12
#: Characters of a value quoted in an error.
SHOWN_CHARS = 100


def shown(value: Any, limit: int = SHOWN_CHARS) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters (errors quote values)."""
    text = repr(value).replace("\n", "\\n")
    return text if len(text) <= limit else f"{text[: limit - 1]}…"


def choices(names: Iterable[str], given: str | None = None, limit: int = 100) -> str:
    """Valid names for an error, comma-separated, the closest to ``given`` first, cut to
    about ``limit`` characters (``… (+7 more)``)."""
    names = sorted(set(names))
    close = difflib.get_close_matches(given, names, n=3) if given else []
    ordered = close + [n for n in names if n not in close]
    out: list[str] = []
    for i, full in enumerate(ordered):
        name = full if len(full) <= 40 else f"{full[:39]}…"
        if out and len(", ".join([*out, name])) > limit:
            return f"{', '.join(out)}, … (+{len(ordered) - i} more)"
        out.append(name)
    return ", ".join(out)


@functools.cache  # a class's hints do not change; evaluating them costs ~1 ms a law
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def parse_params(cls: type, values: Mapping[str, Any], where: str = "controller") -> Any:
    """Build the frozen parameter dataclass ``cls`` from a mapping.

    Unknown keys and values of the wrong type raise :class:`ConfigError` naming the key.
    Integers are accepted where floats are expected; booleans are never numbers.
    """
    hints = _hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in set(values) - known)
    if unknown:
        name = unknown[0] if len(unknown[0]) <= 60 else f"{unknown[0][:59]}…"
        raise ConfigError(f"{where}.{name}: unknown parameter; valid: {choices(known, name)}")
    kwargs = {}
    for key, value in values.items():
        kwargs[key] = _coerce(value, hints[key], f"{where}.{key}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from err


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        hint = next(o for o in options if o is not type(None))
        origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {shown(value)}")
    if hint is float or hint is int:
        integer = hint is int
        if isinstance(value, bool) or not isinstance(value, int if integer else int | float):
            raise ConfigError(
                f"{key}: expected {'an integer' if integer else 'a number'}, got {shown(value)}"
            )
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {shown(value)}")
        if abs(value) > MAX_MAGNITUDE:  # an int of any size compares without overflow
            raise ConfigError(f"{key}: must be within ±{MAX_MAGNITUDE:g}, got {shown(value)}")
        return value if integer else float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {shown(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {shown(value)}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    raise ConfigError(f"{key}: unsupported parameter type {hint!r}")
