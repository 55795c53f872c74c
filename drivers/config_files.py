"""Where the project's own configuration files (config/) live, for code that ships them."""

from __future__ import annotations

from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = PROJECT_ROOT / "config"


def config_path(*parts: str) -> Path:
    """Path of a file under config/, with a clear error when it is missing."""
    p = CONFIG_DIR.joinpath(*parts)
    if not p.exists():
        raise FileNotFoundError(f"configuration file not found: {p}")
    return p
