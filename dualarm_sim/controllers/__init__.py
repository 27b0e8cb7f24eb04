"""Controller plugins, discovered through the ``dualarm_sim.controllers`` entry-point group."""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from dualarm_sim.controllers.base import Controller
from dualarm_sim.errors import DualArmError

ENTRY_POINT_GROUP = "dualarm_sim.controllers"


class UnknownControllerError(DualArmError, LookupError):
    """No controller plugin is registered under the requested name (field
    "controller.strategy")."""

    def __init__(self, message: str) -> None:
        super().__init__("controller.strategy", message)


def _registered() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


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
