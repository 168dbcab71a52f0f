"""Where the repository's data folders are: the bundled models and the robots."""

from pathlib import Path

REPO_DIR = Path(__file__).resolve().parents[2]
MODELS_DIR = REPO_DIR / "models"
TOOLS_DIR = MODELS_DIR / "tools"
ANATOMY_DIR = MODELS_DIR / "anatomy"
SCENARIOS_DIR = MODELS_DIR / "scenarios"
HARDWARE_DIR = REPO_DIR / "hardware"
