"""Shared test helpers: spec writing and the CLI runner."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

SHARED = Path(__file__).resolve().parents[2] / "shared"


def write_spec(path: Path, body: str, name: str = "test") -> Path:
    """A spec TOML at `path` with a name line and the given [[sources]] body."""
    path.write_text(f'name = "{name}"\nseed = 0\n{body}', encoding="utf-8")
    return path


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED
