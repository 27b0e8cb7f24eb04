"""Build the compiled law (dualarm_sim/native/src) at install time; everything else is in
pyproject.toml.

The library is a MuJoCo engine-plugin shared library, not a Python extension module: it is
compiled against the headers of the ``mujoco`` wheel in the build environment and linked to
its ``libmujoco.so.4.0.1`` by soname (the ``mujoco`` module loads that library at run time;
the pins in pyproject.toml keep the two versions equal). A missing compiler or a failed build
is a warning, not an error: the install succeeds and ``controller.backend = "auto"`` runs the
Python reference (dualarm_sim/native/loader.py says why).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

LIBRARY = "dualarm_sim.native.libdualarm_law"
SOURCES = [
    "dualarm_sim/native/src/law_core.c",
    "dualarm_sim/native/src/law_path.c",
    "dualarm_sim/native/src/law_plugin.c",
    "dualarm_sim/native/src/lyapunov.c",
    "dualarm_sim/native/src/monitor_plugin.c",
    "dualarm_sim/native/src/step_block.c",
]


def _warn(message: str) -> None:
    print(
        f"WARNING: dualarm-sim: compiled law not built ({message}); the python backend "
        "will be used",
        file=sys.stderr,
    )


class OptionalPluginBuild(build_ext):
    """build_ext for the plugin library: plain ``.so`` name, MuJoCo headers/library from the
    build environment, and failure -> warning."""

    def get_ext_filename(self, fullname: str) -> str:
        if fullname.endswith("libdualarm_law"):
            return os.path.join(*fullname.split(".")) + ".so"
        return super().get_ext_filename(fullname)

    def get_export_symbols(self, ext: Extension) -> list[str]:
        return []  # not a Python module: no PyInit_ symbol

    def build_extension(self, ext: Extension) -> None:
        try:
            import mujoco

            root = Path(mujoco.__file__).resolve().parent
            library = root / f"libmujoco.so.{mujoco.__version__}"
            if not library.is_file():
                raise FileNotFoundError(f"{library} missing")
            ext.include_dirs.append(str(root / "include"))
            ext.extra_link_args += [str(library), "-Wl,-rpath,$ORIGIN/../../mujoco"]
            super().build_extension(ext)
        except Exception as err:  # no compiler, no mujoco, a compile or link error
            _warn(" ".join(str(err).split())[:300] or type(err).__name__)

    def run(self) -> None:
        try:
            super().run()
        except Exception as err:
            _warn(" ".join(str(err).split())[:300] or type(err).__name__)


setup(
    ext_modules=[
        Extension(
            LIBRARY,
            sources=SOURCES,
            depends=[
                "dualarm_sim/native/src/law_config.h",
                "dualarm_sim/native/src/law_core.h",
                "dualarm_sim/native/src/law_path.h",
                "dualarm_sim/native/src/lyapunov.h",
                "dualarm_sim/native/src/noise.h",
            ],
            extra_compile_args=["-O2", "-std=c11", "-Wall", "-Wno-unused-parameter"],
        )
    ],
    cmdclass={"build_ext": OptionalPluginBuild},
)
