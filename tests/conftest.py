"""Shared test helpers: where the TEDS data lives, and what to do when it is missing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

TEDS_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds"


def teds_path(name: str = "experiment_ghx_formatted.csv") -> Path:
    """Path of a TEDS data file; skips the test when it is missing (fails under ``CI=true``)."""
    path = TEDS_DIR / name
    if not path.exists():
        msg = (f"TEDS data not found at {path}: it comes from the public repository aims-umich/TEDS_DT_AL "
               "(see ../shared/data/teds/README.md) and is read in place, never copied into this repository")
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture
def teds_csv() -> Path:
    """The real TEDS GHX experiment CSV."""
    return teds_path()
