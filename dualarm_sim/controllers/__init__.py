"""Controller plugins, discovered through the ``dualarm_sim.controllers`` entry-point group."""

from __future__ import annotations

import sys
from importlib.metadata import EntryPoint, entry_points

from dualarm_sim.controllers.base import Controller
from dualarm_sim.errors import DualArmError

ENTRY_POINT_GROUP = "dualarm_sim.controllers"


class UnknownControllerError(DualArmError, LookupError):
    """No controller plugin is registered under the requested name (field
    "controller.strategy")."""

    def __init__(self, message: str) -> None:
        super().__init__("controller.strategy", message)


# The entry-point scan reads every installed distribution's metadata (~3-15 ms), and every
# setup_run asks (a sweep: once per point): kept per (lookup function, sys.path), so a
# distribution added to sys.path (or a patched lookup) is seen at the next call.
_cache: dict[tuple[object, tuple[str, ...]], dict[str, EntryPoint]] = {}


def _registered() -> dict[str, EntryPoint]:
    key = (entry_points, tuple(sys.path))
    if key not in _cache:
        _cache.clear()
        _cache[key] = {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
    return _cache[key]


def _load(ep: EntryPoint) -> type[Controller]:
    cls = ep.load()
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise TypeError(f"entry point {ep.name!r} = {ep.value} is not a Controller subclass")
    return cls


def available_controllers() -> dict[str, type[Controller]]:
    """Registered controller classes by name (PP and PF are registered like any plugin)."""
    return {name: _load(ep) for name, ep in _registered().items()}


def controller_class(name: str) -> type[Controller]:
    """The controller class registered as ``name``; the error lists the registered names.

    Only the requested entry point is loaded, so a broken third-party plugin cannot stop
    another strategy from running.
    """
    registry = _registered()
    if name not in registry:
        names = ", ".join(sorted(registry)) or "(none: is the package installed?)"
        raise UnknownControllerError(
            f"controller.strategy: unknown controller {name!r}; registered: {names}"
        )
    return _load(registry[name])
