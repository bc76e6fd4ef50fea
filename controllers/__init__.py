"""Controllers, chosen by name from a lazy registry (as python-can's interfaces)."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from bench.errors import UnknownNameError
from bench.schema import parse_params
from controllers.base import (
    SURFACE,
    TRUTH,
    ControlContext,
    Controller,
    ControllerParams,
    Measurement,
)

#: name -> "module:Class"; modules are imported only when a controller is asked for.
CONTROLLERS: Mapping[str, str] = {
    "open_loop": "controllers.open_loop:OpenLoop",
    "stiff_pi": "controllers.stiff_pi:StiffPI",
    "recursive": "controllers.recursive:Recursive",
    "softtorque": "controllers.softtorque:SoftTorque",
    "ztorque": "controllers.ztorque:ZTorque",
    "ztorque_ff": "controllers.ztorque:ZTorqueFF",
    "mid": "controllers.mid:MID",
}

__all__ = [
    "CONTROLLERS",
    "SURFACE",
    "TRUTH",
    "ControlContext",
    "Controller",
    "ControllerParams",
    "Measurement",
    "controller_class",
    "create",
    "names",
]


def names() -> list[str]:
    """Names of every registered controller."""
    return sorted(CONTROLLERS)


def controller_class(name: str) -> type[Controller]:
    """The controller class registered as ``name``."""
    try:
        target = CONTROLLERS[name]
    except KeyError:
        raise UnknownNameError("controller", name, names()) from None
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)


def create(
    name: str, params: Mapping[str, Any], context: ControlContext, where: str = "controller"
) -> Controller:
    """Build controller ``name`` with its parameters validated from ``params``."""
    cls = controller_class(name)
    return cls(parse_params(cls.Params, params, where), context)
