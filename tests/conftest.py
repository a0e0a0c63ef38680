"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def thrust_stand_dir() -> Path:
    """The shared real thrust-stand recordings; skips when the folder is absent."""
    folder = SHARED / "data" / "thrust_stand"
    if not folder.is_dir():
        pytest.skip("../shared/data/thrust_stand is absent")
    return folder
