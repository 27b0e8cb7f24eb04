"""Where the package's data lives and where outputs go.

Package data (the arm and scene MJCF, the shipped scenarios, their golden records) is inside
the package and found through `importlib.resources`, so an installed wheel works from any
directory. Outputs (run and sweep directories) go under the user's current directory,
``./logs/``, or under ``$DUALARM_LOGS_DIR`` when that environment variable is set; never into
the installed package.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

from dualarm_sim.errors import DualArmError

# A regular (non-namespace, non-zipped) package: its resources are plain files on disk.
PACKAGE_DIR: Path = Path(str(files("dualarm_sim")))
MODELS_DIR: Path = PACKAGE_DIR / "models"
SCENARIOS_DIR: Path = PACKAGE_DIR / "scenarios"
GOLDEN_DIR: Path = PACKAGE_DIR / "golden"
LOGS_ENV = "DUALARM_LOGS_DIR"


def refuse_file_in_path(directory: Path, option: str = "--out") -> None:
    """Refuse (DualArmError naming ``option``) an output directory that is a file or lies
    under one; nothing is created."""
    for parent in (directory, *directory.parents):
        if parent.exists() and not parent.is_dir():
            where = "is a file" if parent == directory else f"lies under a file ({parent})"
            raise DualArmError(option, f"{option} {directory}: {where}; give a directory")


def refuse_bad_output_file(path: Path, option: str) -> None:
    """Refuse (DualArmError naming ``option``) an output file that is a directory or lies
    under a file: checked before the work whose result it would hold, so nothing is lost."""
    if path.is_dir():
        raise DualArmError(option, f"{option} {path}: is a directory; give a file name")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise DualArmError(
                option, f"{option} {path}: lies under a file ({parent}); give a file name"
            )


def logs_dir() -> Path:
    """Root of run and sweep outputs: ``$DUALARM_LOGS_DIR`` if set, else ``./logs`` (the
    current directory at the time of the call)."""
    env = os.environ.get(LOGS_ENV)
    return Path(env) if env else Path.cwd() / "logs"
