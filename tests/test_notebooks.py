"""The notebooks run top to bottom on packaged data, and are stored without outputs.

Notebook 06 reads the Bio-Bio files, which may not be redistributed: it runs where ../shared/data (or
$TRIAXDS_SHARED_DATA) holds them, skips with the reason elsewhere, and fails instead of skipping when
TRIAXDS_REQUIRE_SHARED_DATA=1 (CI).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


#: notebooks that need third-party files without a licence to redistribute, and which
NEEDS_SHARED = {"06_biobio_real_tests": "biobio"}


def test_there_are_six_notebooks():
    assert [p.name[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04", "05", "06"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{path.name}: stored with outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    if path.stem in NEEDS_SHARED:
        from conftest import shared_folder

        monkeypatch.setenv("TRIAXDS_SHARED_DATA", str(shared_folder(NEEDS_SHARED[path.stem]).parent))
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
