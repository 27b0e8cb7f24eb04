"""Find and load the compiled law library, once per process, and say why when it cannot be.

MuJoCo registers a plugin library's plugins when it is loaded (``mj_loadPluginLibrary``), and a
model that names a plugin compiles only after that: `load_plugin` must run before any
model.xml of a compiled run is compiled (replay and tests call it; `mjcf.compile_model` does).
The library links ``libmujoco.so.4.0.1`` by its soname, which the ``mujoco`` module has
already loaded, so it needs the exact MuJoCo version it was built against (pinned).

``DUALARM_NATIVE_LIB`` (environment) overrides the library path, e.g. to test the fallback.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco

PLUGIN_NAME = "dualarm.law"
LIBRARY_NAME = "libdualarm_law.so"
ENV_OVERRIDE = "DUALARM_NATIVE_LIB"
BUILT_FOR_MUJOCO = "4.0.1"  # the library name carries the patch version: libmujoco.so.4.0.1


@dataclass(frozen=True)
class PluginStatus:
    """Whether the compiled backend is usable: ``loaded``, and ``reason`` (one line) if not."""

    loaded: bool
    reason: str
    path: Path


_status: PluginStatus | None = None


def library_path() -> Path:
    """Where the built library is expected (next to this module unless overridden)."""
    override = os.environ.get(ENV_OVERRIDE)
    return Path(override) if override else Path(__file__).resolve().parent / LIBRARY_NAME


def _registered() -> bool:
    try:
        mujoco.MjModel.from_xml_string(
            f'<mujoco><extension><plugin plugin="{PLUGIN_NAME}"/></extension></mujoco>'
        )
    except ValueError as err:
        return "unknown plugin" not in str(err).lower()
    return True


def load_plugin() -> PluginStatus:
    """Load the library once per process (later calls return the first answer)."""
    global _status
    if _status is not None:
        return _status
    path = library_path()
    if mujoco.__version__ != BUILT_FOR_MUJOCO:
        _status = PluginStatus(
            False, f"mujoco {mujoco.__version__} is not {BUILT_FOR_MUJOCO}, built against", path
        )
    elif not path.is_file():
        _status = PluginStatus(False, f"compiled law library not built ({path} missing)", path)
    else:
        try:
            mujoco.mj_loadPluginLibrary(str(path))
        except Exception as err:  # the binding raises on a library dlopen cannot load
            _status = PluginStatus(False, f"cannot load {path}: {err}".splitlines()[0], path)
        else:
            ok = _registered()
            why = "" if ok else f"{path} loaded but did not register {PLUGIN_NAME}"
            _status = PluginStatus(ok, why, path)
    return _status


def plugin_status() -> PluginStatus:
    """`load_plugin`'s answer (loads the library if not yet tried)."""
    return load_plugin()


def _forget_for_tests() -> None:
    """Forget the cached answer (tests that point the loader elsewhere). A library already
    loaded stays loaded: MuJoCo cannot unload one."""
    global _status
    _status = None
