"""Shared fixtures.  Third-party data lives in ../shared/data (see its README for provenance)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("TRIAXDS_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Folder of the real third-party files (AGS4, Bio-Bio, GrainLearning)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"third-party test data not found at {SHARED_DATA} (set TRIAXDS_SHARED_DATA)")
    return SHARED_DATA
