"""Controllers, chosen by name from a lazy registry (as python-can's interfaces).

A name is one of three things, looked up in this order:

* a built-in law (:data:`CONTROLLERS`);
* an installed plugin: an entry point of the group :data:`ENTRY_POINT_GROUP`
  (``drillbench.controllers``) whose value is ``module:Class``, declared by a distribution's
  ``pyproject.toml`` (``[project.entry-points."drillbench.controllers"]``);
* ``package.module:Class``: any importable class, e.g. a module on ``PYTHONPATH``.

Nothing is imported until a law is asked for; the entry points are read when a name is
not a built-in, or when :func:`names` lists them.  A class from a plugin must keep the
contract of :class:`controllers.base.Controller` (docs/background/controllers.md);
:func:`origin` says where a name's law comes from, so a log can record it and a replay
find the same law again (docs/howto/controller.md).
"""

from __future__ import annotations

import importlib
import inspect
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from importlib import metadata
from typing import Any

from bench.errors import ConfigError, UnknownNameError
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

#: The entry-point group an installed distribution declares its laws in.
ENTRY_POINT_GROUP = "drillbench.controllers"

#: How a plugin is named when it is not registered: ``package.module:Class``.
PLUGIN_SPELLING = "package.module:Class"

_TARGET = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")

__all__ = [
    "CONTROLLERS",
    "ENTRY_POINT_GROUP",
    "SURFACE",
    "TRUTH",
    "ControlContext",
    "Controller",
    "ControllerParams",
    "Measurement",
    "Origin",
    "UnknownControllerError",
    "controller_class",
    "create",
    "names",
    "origin",
    "plugins",
]


class UnknownControllerError(UnknownNameError):
    """A controller name that is neither registered nor ``module:Class``."""

    def __init__(self, name: str, valid: list[str]) -> None:
        super().__init__("controller", name, valid)
        self.args = (f"{self.args[0]}; or a plugin as {PLUGIN_SPELLING}",)


@dataclass(frozen=True)
class Origin:
    """Where the law of a controller name comes from (recorded in a run's log).

    Attributes
    ----------
    name : str
        The name as the scenario gives it.
    kind : {"builtin", "entry_point", "module"}
        A built-in law, an installed entry point, or a ``module:Class`` name.
    target : str
        ``module:Class`` of the law.
    distribution, version : str or None
        The installed distribution that provides it and its version (``None`` for a
        module that no distribution installed, e.g. one on ``PYTHONPATH``).
    """

    name: str
    kind: str
    target: str
    distribution: str | None = None
    version: str | None = None

    def describe(self) -> str:
        """One line: ``my_pd:MyPD (entry point my_pd of drillbench-my-pd 0.1.0)``."""
        where = {"builtin": "built-in", "entry_point": f"entry point {self.name}"}.get(
            self.kind, "module:Class"
        )
        dist = f" of {self.distribution} {self.version}" if self.distribution else ""
        return f"{self.target} ({where}{dist})"

    def as_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready mapping."""
        return asdict(self)


def plugins() -> dict[str, metadata.EntryPoint]:
    """The installed entry points of :data:`ENTRY_POINT_GROUP` (a built-in's name is skipped:
    the built-in wins; name that plugin by its ``module:Class``)."""
    found = metadata.entry_points(group=ENTRY_POINT_GROUP)
    return {ep.name: ep for ep in found if ep.name not in CONTROLLERS}


def names() -> list[str]:
    """Names of every registered controller: the built-ins and the installed plugins."""
    return sorted({*CONTROLLERS, *plugins()})


def _distribution_of(module: str) -> tuple[str | None, str | None]:
    top = module.split(".", maxsplit=1)[0]
    dists = metadata.packages_distributions().get(top, [])
    if not dists:
        return None, None
    try:
        return dists[0], metadata.version(dists[0])
    except metadata.PackageNotFoundError:
        return dists[0], None


def origin(name: str) -> Origin:
    """Where the law called ``name`` comes from (no import for a registered name).

    Raises
    ------
    UnknownControllerError
        Neither registered nor ``module:Class``.
    """
    if name in CONTROLLERS:
        return Origin(name, "builtin", CONTROLLERS[name])
    found = plugins().get(name)
    if found is not None:
        dist = found.dist
        return Origin(
            name,
            "entry_point",
            found.value.replace(" ", ""),
            dist.name if dist is not None else None,
            dist.version if dist is not None else None,
        )
    if _TARGET.match(name):
        module = name.split(":", maxsplit=1)[0]
        if module.split(".")[0] == __name__:
            return Origin(name, "builtin", name)
        return Origin(name, "module", name, *_distribution_of(module))
    raise UnknownControllerError(name, names())


def _load(target: str, name: str) -> Any:
    module_name, _, attr = target.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as err:  # a plugin's module may fail in any way when imported
        raise ConfigError(
            f"controller {name!r}: cannot import module {module_name}: {type(err).__name__}: {err}"
        ) from err
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(
                f"controller {name!r}: module {module_name} has no {attr!r}"
            ) from None
    return obj


def controller_class(name: str) -> type[Controller]:
    """The controller class of ``name`` (a built-in, a plugin or ``module:Class``).

    Raises
    ------
    UnknownControllerError
        The name is none of the three (lists the valid ones).
    ConfigError
        A plugin that does not import, or is not a concrete :class:`Controller` subclass.
    """
    where = origin(name)
    cls = _load(where.target, name)
    if not (inspect.isclass(cls) and issubclass(cls, Controller)):
        raise ConfigError(
            f"controller {name!r}: {where.target} is not a subclass of controllers.base.Controller"
        )
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise ConfigError(f"controller {name!r}: {where.target} is abstract (missing {missing})")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, ControllerParams)):
        raise ConfigError(
            f"controller {name!r}: {where.target}.Params must extend "
            "controllers.base.ControllerParams"
        )
    return cls


def create(
    name: str, params: Mapping[str, Any], context: ControlContext, where: str = "controller"
) -> Controller:
    """Build controller ``name`` with its parameters validated from ``params``."""
    cls = controller_class(name)
    return cls(parse_params(cls.Params, params, where), context)
