"""Fuzz tests (hypothesis): hostile bytes give a valid dataset or a triaxds error, never another exception.

Targets: the table importer (``parse_table``, ``read_table``), archive files (random bytes, with or
without a netCDF signature, and truncations of a real archive) and the archive's attribute decoding
(any text after the JSON marker, any JSON value in the structure attributes), written into a real
netCDF file and read back.  Derandomised and bounded so that the suite stays fast and reproducible.
"""

import json

import netCDF4
import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import triaxds
from triaxds.exceptions import TriaxdsError
from triaxds.io import archive
from triaxds.io.tables import parse_table, read_table

FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# text that looks like a lab table more often than random bytes would
_CELLS = st.one_of(
    st.sampled_from(
        [
            "eps",
            "q",
            "p",
            "0",
            "1.5",
            "-2",
            "1e3",
            "nan",
            "inf",
            "",
            " ",
            "%",
            "kPa",
            "#",
            ",",
            ";",
            "\t",
            "1,5",
            "--",
            "1e999",
            "9" * 400,
        ]
    ),
    st.text(max_size=6),
)
_LINES = st.lists(st.lists(_CELLS, max_size=6).map(lambda c: ",".join(c)), max_size=12).map("\n".join)
_TABLE_BYTES = st.one_of(
    st.binary(max_size=300),
    _LINES.map(lambda s: s.encode("utf-8", "surrogatepass")),
    _LINES.map(lambda s: ("eps,q\n" + s).encode("utf-8", "surrogatepass")),
)


def _tests():
    eps = np.linspace(0, 0.2, 5)
    return triaxds.build_tests(
        [
            dict(
                test_id="T1",
                material="m",
                source="experiment",
                Cu=1.5,
                confinement=100.0,
                drainage="drained",
                e0=0.7,
                eps_a=eps,
                q=100 * eps,
                p=100 + 30 * eps,
            )
        ]
    )


@pytest.fixture(scope="module")
def archive_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "a.nc"
    triaxds.to_archive({"tests": _tests(), "fits/grid": _tests().triax.to_grid(step=0.05)}, path)
    return path.read_bytes()


def _ok_or_triaxds_error(fn, *args, **kw):
    try:
        out = fn(*args, **kw)
    except TriaxdsError:
        return None
    return out


@FUZZ
@given(data=_TABLE_BYTES)
def test_table_importer_never_raises_anything_else(tmp_path, data):
    f = tmp_path / "t.txt"
    f.write_bytes(data)
    parsed = _ok_or_triaxds_error(parse_table, f)
    if parsed is not None:
        assert parsed.data.ndim == 2 and len(parsed.lines) == parsed.data.shape[0]
    ds = _ok_or_triaxds_error(
        read_table,
        f,
        columns={"eps": "eps_a", "q": "q"},
        units={"eps_a": "%", "q": "kPa"},
        material="m",
        Cu=1.5,
        confinement=100,
        drainage="drained",
        e0=0.7,
    )
    if ds is not None:
        triaxds.validate(ds)  # what the importer gives is a valid tests dataset


@FUZZ
@given(
    data=st.one_of(
        st.binary(max_size=200),
        st.binary(max_size=200).map(lambda b: b"\x89HDF\r\n\x1a\n" + b),
        st.binary(max_size=200).map(lambda b: b"CDF\x01" + b),
        st.floats(0, 1, exclude_max=True),
    )
)
def test_archive_files_never_raise_anything_else(tmp_path, archive_bytes, data):
    f = tmp_path / "a.nc"
    if isinstance(data, float):  # a truncation of a real archive
        data = archive_bytes[: int(data * len(archive_bytes))]
    f.write_bytes(data)
    for reader in (
        triaxds.open_archive,
        triaxds.open_tests,
        lambda p: archive.read_group(p, "tests"),
        archive.validate_archive,
    ):
        _ok_or_triaxds_error(reader, f)


_JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
    max_leaves=12,
)


@FUZZ
@given(
    name=st.sampled_from(["params", archive.STRDIM_ATTR, archive.MULTIINDEX_ATTR, archive.TEST_INDEX_ATTR]),
    text=st.one_of(st.text(max_size=60), _JSONISH.map(json.dumps)),
    on_variable=st.booleans(),
)
def test_attribute_decoding_never_raises_anything_else(tmp_path, archive_bytes, name, text, on_variable):
    f = tmp_path / "a.nc"
    f.write_bytes(archive_bytes)
    group = "fits/grid" if name == archive.STRDIM_ATTR else "tests"
    with netCDF4.Dataset(f, "a") as nc:
        obj = nc[group]["q"] if on_variable else nc[group]
        if name in obj.ncattrs():
            obj.delncattr(name)
        obj.setncattr_string(name, archive.JSON_MARKER + text)
    tree = _ok_or_triaxds_error(triaxds.open_archive, f)
    if tree is not None:
        for node in tree.subtree:
            if node.path != "/" and archive.is_tests_group(node.path, node.to_dataset(inherit=False)):
                triaxds.validate(node.to_dataset(inherit=False))
        # what was read writes back and reads the same
        g = tmp_path / "b.nc"
        triaxds.to_archive(tree, g, mode="w")
        back = triaxds.open_archive(g)
        xr.testing.assert_identical(back["tests"].to_dataset(), tree["tests"].to_dataset())
