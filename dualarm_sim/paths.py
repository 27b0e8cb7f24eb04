"""Where the repository's model and scenario files live (the package is installed editable)."""

from pathlib import Path

REPO_ROOT: Path = Path(__file__).resolve().parent.parent
MODELS_DIR: Path = REPO_ROOT / "models"
SCENARIOS_DIR: Path = REPO_ROOT / "scenarios"
GOLDEN_DIR: Path = REPO_ROOT / "tests" / "golden"
LOGS_DIR: Path = REPO_ROOT / "logs"
