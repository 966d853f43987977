"""Optional dependencies: a missing extra is a one-line triaxds error naming the extra to install."""

from __future__ import annotations

import sys

import pytest

import triaxds
from triaxds.cli import main
from triaxds.exceptions import MissingDependencyError


@pytest.fixture
def no_ags4(monkeypatch):
    # None in sys.modules makes `import python_ags4.AGS4` raise ImportError, as on a machine without it
    monkeypatch.setitem(sys.modules, "python_ags4", None)
    monkeypatch.setitem(sys.modules, "python_ags4.AGS4", None)


def test_missing_ags4_names_the_extra(no_ags4, test_data):
    path = next((test_data / "ags4_bgs").glob("*.ags"))
    with pytest.raises(MissingDependencyError, match=r'pip install "triaxds\[ags4\]"'):
        triaxds.read_ags4(path)


def test_missing_extra_is_one_cli_line(no_ags4, test_data, tmp_path, capsys):
    path = next((test_data / "ags4_bgs").glob("*.ags"))
    assert main(["import", "ags4", str(path), "-o", str(tmp_path / "x.nc")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "triaxds[ags4]" in err[0]
    assert not (tmp_path / "x.nc").exists()


def test_missing_distributed_names_the_extra(monkeypatch):
    from triaxds.dem.campaign import campaign
    from triaxds.dem.spec import TestSpec

    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(MissingDependencyError, match=r"triaxds\[dem\]"):
        campaign([TestSpec(Cu=1.0, confinement=100.0)], progress=False)
