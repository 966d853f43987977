"""Shared fixtures and the rule for third-party data.

Openly licensed third-party files ship with the repository (``tests/data/``: BGS AGS4 files, OGL v3;
``src/triaxds/data/grainlearning/``: GrainLearning curves, BSD-3), so a fresh clone runs every test
that uses them.  The Bio-Bio files have no licence to redistribute and stay in ``../shared/data``
(or ``$TRIAXDS_SHARED_DATA``): tests that need them skip with the reason when they are absent, the one
skip the project allows, and fail instead when ``TRIAXDS_REQUIRE_SHARED_DATA=1`` (``.ci/run`` sets
it), so that CI never skips them.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = REPO / "tests" / "data"
SHARED_DATA = Path(os.environ.get("TRIAXDS_SHARED_DATA", REPO.parent / "shared" / "data"))
REQUIRE_SHARED_DATA = os.environ.get("TRIAXDS_REQUIRE_SHARED_DATA", "").strip() not in ("", "0")


def shared_folder(name: str) -> Path:
    """``SHARED_DATA/name``; skip (or fail when TRIAXDS_REQUIRE_SHARED_DATA=1) when it is absent."""
    folder = SHARED_DATA / name
    if not folder.is_dir():
        msg = (
            f"{name} data are not redistributable and were not found at {folder} "
            "(set TRIAXDS_SHARED_DATA to the folder that holds them)"
        )
        if REQUIRE_SHARED_DATA:
            pytest.fail(msg + "; TRIAXDS_REQUIRE_SHARED_DATA is set, so this test may not skip")
        pytest.skip(msg)
    return folder


@pytest.fixture(scope="session")
def biobio_data() -> Path:
    """Folder of the Bio-Bio files (kokerozas/AdvanceHypoplasticModel2026, no licence: not shipped)."""
    return shared_folder("biobio")


@pytest.fixture(scope="session")
def test_data() -> Path:
    """``tests/data``: openly licensed third-party files shipped with the repository."""
    return TEST_DATA


@pytest.fixture(scope="session")
def grainlearning_data() -> Path:
    """The shipped GrainLearning files (BSD-3), ``src/triaxds/data/grainlearning``."""
    from triaxds.reproduce import grainlearning_file

    return grainlearning_file("LICENSE").parent
