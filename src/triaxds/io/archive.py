"""netCDF4 archives of triaxds data: one file holds one :class:`xarray.DataTree`.

Group layout (a convention the whole project relies on)
-------------------------------------------------------
``/tests``
    measured and DEM tests (a schema ``triaxds-1.1`` tests dataset);
``/simulations/<name>``
    simulated tests (same schema), one group per model run;
``/critical_state``, ``/fits/...``, ``/calibration/...``, ``/comparison``
    analyses (free structure, every variable with ``units`` and ``long_name``).

A :class:`xarray.Dataset` given to :func:`to_archive` without ``group`` goes to ``/tests``.  Every
group whose dataset holds ``eps_a`` on ``(test, step)`` (and ``/tests`` always) is a *tests group*
and is validated with :func:`triaxds.schema.validate` on write and on read.

Root attributes: ``title`` (a default unless given), ``schema`` (``triaxds-1.1``; 1.0 archives are read too), ``Conventions`` (``CF-1.10``), ``history`` (one line
appended per write), ``software_version`` (``triaxds <version>``).  Numeric variables are written
with zlib compression (level 1, shuffle) in storage chunks of whole records of blocks of tests
(:func:`storage_chunks`), the way tests are read.

Attribute encoding
------------------
netCDF attributes hold strings, numbers and 1-D numeric arrays only.  Every other attribute value
(dict, bool, None, a list of strings or of mixed types, a one-element list, nested lists ...) is
written as a JSON string prefixed with :data:`JSON_MARKER` and decoded on read, so that
``xr.testing.assert_identical`` holds for every variable, attribute and string coordinate of a
round trip.  A string-valued dimension coordinate (e.g. ``material`` of a gridded view) is not a
CF coordinate variable: it is written as an auxiliary coordinate on dimension ``<dim>_label``
(recorded in :data:`STRDIM_ATTR`) and swapped back on read.  A :class:`pandas.MultiIndex` never reaches the file: it is reset to its level
coordinates and the dataset attribute :data:`MULTIINDEX_ATTR` records the levels, which
:func:`open_archive` sets back as the index.  The ``test`` index of a tests dataset (a copy of
``test_id``, :func:`triaxds.schema.index_tests`) is not stored: :data:`TEST_INDEX_ATTR` says to rebuild it.

Writes are atomic and durable (:mod:`triaxds.io.atomic`): the new archive is made in a temporary file in
the target's folder, fsynced, then moved over the target with :func:`os.replace`; the advisory lock
``.NAME.lock`` is held from the read of the existing archive to the rename, so concurrent writers of one
archive (two shells, dask workers) take turns and no group is lost.  A write with ``mode="a"`` is made
one of two ways:

- *append* (every group written is new): the archive's bytes are copied into the temporary file
  (:func:`triaxds.io.atomic.copy_bytes`: a reflink, O(1), where the file system shares extents -- btrfs,
  XFS; a copy in the kernel elsewhere -- ext4, tmpfs), the new groups and the root's ``history`` line are
  written into that copy with netCDF4, and the copy is fsynced and renamed.  Nothing of the archive is
  decoded or re-encoded: adding ``/critical_state`` beside 10,000 tests costs the group and a byte copy,
  not a rewrite of the tests.  The archive itself is never opened for writing, so a crash or a kill at
  any moment (a half-written HDF5 file can be corrupt) leaves it as it was; the killed writer's
  temporary is removed by the next write.  Why not into the archive itself: HDF5 (1.14) keeps no journal
  of the metadata it rewrites in place (superblock, root group, attributes): a killed write leaves the
  file neither the old nor the new one (the kill test of ``tests/test_reliability.py`` sees that when the
  group is written into the archive itself), possibly unreadable; and readers take no lock, so they would
  see a half-written file;
- *rewrite* (a group of the archive is replaced or dropped, the archive is of an older schema or a flat
  file, or a new group would sit below a group holding data, whose coordinates it must align with): the
  archive is opened lazily and the union is written, the kept groups streamed chunk by chunk (memory does
  not grow with the archive); new groups replace groups of the same path, every other group is kept.

Reading is defensive: JSON attributes are decoded with bounded size, depth and integer length, and a
malformed attribute raises :class:`~triaxds.exceptions.ArchiveError` naming the file, group,
variable and attribute (:func:`read_group` and :func:`open_tests` read only the group they need).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import glob
import json
import numbers
import os
import sys
import threading
import unicodedata
from collections.abc import Hashable, Mapping, Sequence
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import pandas as pd
import xarray as xr
from xarray.coding.strings import check_vlen_dtype

from .. import schema
from .._version import __version__
from ..exceptions import ArchiveError, SchemaError
from ..provenance import stale_groups
from .atomic import atomic_path, clean_stale, copy_bytes, disk_full, locked, stale_temporaries

#: prefix of attribute strings that hold JSON-encoded values
JSON_MARKER = "triaxds-json:"
#: dataset attribute recording MultiIndex levels reset before writing
MULTIINDEX_ATTR = "triaxds_multiindex"
#: the group a Dataset goes to when no group is given
TESTS_GROUP = "tests"
#: dataset attribute recording string-valued dimension coordinates written as auxiliary coordinates
STRDIM_ATTR = "triaxds_string_dims"
#: dataset attribute recording that the ``test`` index (a copy of ``test_id``) was left out of the file
TEST_INDEX_ATTR = "triaxds_test_index"
_LABEL_SUFFIX = "_label"
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_CDF_MAGIC = b"CDF"
#: compression of numeric variables: zlib level 1 with the shuffle filter, chosen by measurement
#: (benchmarks/bench_archive.py, data_schema/README.md): as small as level 4-9 within 2 %, the fastest
#: zlib write, and readable by every netCDF4/HDF5 library without plugins
_COMPRESSION = {"zlib": True, "complevel": 1, "shuffle": True}
#: target size of one storage chunk of a (test, step) variable [bytes]
CHUNK_BYTES = 2**20


# --------------------------------------------------------------------------------------------
# attribute encoding
# --------------------------------------------------------------------------------------------
def _is_plain_number(x) -> bool:
    return isinstance(x, (numbers.Number, np.number)) and not isinstance(
        x, (bool, np.bool_, complex, np.complexfloating)
    )


def _netcdf_native(value) -> bool:
    """True if netCDF holds ``value`` as an attribute and gives back an equivalent value."""
    if isinstance(value, str):
        return not value.startswith(JSON_MARKER)
    if _is_plain_number(value):
        return not (isinstance(value, int) and not -(2**63) <= value < 2**63)
    if isinstance(value, np.ndarray):
        return value.ndim == 1 and value.size >= 2 and value.dtype.kind in "iuf"
    if isinstance(value, (list, tuple)):
        # a one-element list comes back as a scalar; mixed int/float would come back as floats
        return (
            len(value) >= 2
            and all(_is_plain_number(x) for x in value)
            and len({isinstance(x, (numbers.Integral, np.integer)) for x in value}) == 1
        )
    return False


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"attribute value of type {type(obj).__name__} cannot be stored")


def encode_attrs(attrs: Mapping, where: str = "") -> dict:
    """Return ``attrs`` with every value netCDF cannot hold encoded as a marked JSON string."""
    out = {}
    for k, v in attrs.items():
        if _netcdf_native(v):
            out[k] = v
            continue
        try:
            out[k] = JSON_MARKER + json.dumps(v, default=_json_default)
        except (TypeError, ValueError) as exc:
            raise ArchiveError(f"attribute '{k}'{' of ' + where if where else ''} cannot be written: {exc}") from None
    return out


#: bounds of a JSON attribute read back (a hostile or corrupt file must not exhaust the reader), and of
#: all of an archive's JSON attributes together
MAX_JSON_CHARS = 8 * 2**20
MAX_ARCHIVE_JSON_CHARS = 32 * 2**20
MAX_JSON_DEPTH = 100
MAX_INT_DIGITS = 1000


def _parse_int(text: str) -> int:
    if len(text) > MAX_INT_DIGITS + 1:
        raise ValueError(f"an integer of {len(text.lstrip('-'))} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _depth(obj) -> int:
    """Nesting depth of a decoded JSON value (iterative: no recursion on hostile input)."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (list, dict)):
            deepest = max(deepest, d)
            if d > MAX_JSON_DEPTH:
                return d
            stack.extend((x, d + 1) for x in (o.values() if isinstance(o, dict) else o))
    return deepest


def decode_json(text: str, where: str = ""):
    """Decode one marked JSON attribute string with bounded size, depth and integer length.

    Raises :class:`~triaxds.exceptions.ArchiveError` naming ``where`` (file, group, variable and
    attribute) for malformed JSON, more than :data:`MAX_JSON_CHARS` characters, nesting deeper than
    :data:`MAX_JSON_DEPTH` or an integer of more than :data:`MAX_INT_DIGITS` digits.
    """
    body = text[len(JSON_MARKER) :] if text.startswith(JSON_MARKER) else text
    if len(body) > MAX_JSON_CHARS:
        raise ArchiveError(f"{where}: JSON value of {len(body)} characters (at most {MAX_JSON_CHARS})")
    try:
        value = json.loads(body, parse_int=_parse_int)
    except RecursionError:
        raise ArchiveError(f"{where}: JSON value nested deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as exc:  # JSONDecodeError, the integer bound, int() of a huge literal
        raise ArchiveError(f"{where}: malformed JSON value ({str(exc)[:200]})") from None
    if _depth(value) > MAX_JSON_DEPTH:
        raise ArchiveError(f"{where}: JSON value nested deeper than {MAX_JSON_DEPTH} levels")
    return value


def _check_attribute_budget(tree: xr.DataTree, path) -> None:
    """An :class:`ArchiveError` before anything is decoded when the archive's JSON attributes hold more than
    :data:`MAX_ARCHIVE_JSON_CHARS` characters in all (decoding costs about 50 times their size in memory),
    naming the largest."""
    total, largest = 0, (0, "")
    for node in tree.subtree:
        items = [(f"{node.path} attribute '{k}'", v) for k, v in node.attrs.items()]
        for name, var in node.variables.items():
            items += [(f"{node.path} variable '{name}' attribute '{k}'", v) for k, v in var.attrs.items()]
        for where, v in items:
            if isinstance(v, str) and v.startswith(JSON_MARKER):
                total += len(v)
                largest = max(largest, (len(v), where))
    if total > MAX_ARCHIVE_JSON_CHARS:
        raise ArchiveError(
            f"{path}: its JSON attributes hold {total:,} characters (at most {MAX_ARCHIVE_JSON_CHARS:,} are "
            f"read); the largest is {largest[1]} ({largest[0]:,})"
        )


def decode_attrs(attrs: Mapping, where: str = "") -> dict:
    """Inverse of :func:`encode_attrs`; a malformed value raises :class:`ArchiveError` naming the attribute."""
    out = {}
    for k, v in attrs.items():
        if isinstance(v, str) and v.startswith(JSON_MARKER):
            out[k] = decode_json(v, f"{where + ' ' if where else ''}attribute '{k}'")
        else:
            out[k] = v
    return out


# --------------------------------------------------------------------------------------------
# dataset encoding
# --------------------------------------------------------------------------------------------
def _encode_dataset(ds: xr.Dataset, where: str) -> tuple[xr.Dataset, dict]:
    """Dataset ready for netCDF (attrs encoded, MultiIndex reset) and its per-variable encoding.

    Parameters
    ----------
    ds : xarray.Dataset
        A group as the caller gave it.
    where : str
        File and group, named in the errors.

    Returns
    -------
    (xarray.Dataset, dict)
        The dataset as it is stored, and ``{variable: netCDF encoding}`` of its numeric variables.
    """
    ds = ds.drop_encoding()
    ds = _reset_multiindex(ds, where)
    ds = _drop_test_index(ds, where)
    ds = _label_string_dims(ds, where)
    _check_storable(ds, where)
    ds.attrs = encode_attrs(ds.attrs, where)
    for name in ds.variables:
        ds[name].attrs = encode_attrs(ds[name].attrs, f"{where} variable '{name}'")
    return ds, _compression_encoding(ds)


def _reserve(ds: xr.Dataset, attr: str, where: str) -> None:
    """An :class:`ArchiveError` when the caller's dataset already uses an attribute the archive records in."""
    if attr in ds.attrs:
        raise ArchiveError(f"{where}: attribute '{attr}' is reserved")


def _reset_multiindex(ds: xr.Dataset, where: str) -> xr.Dataset:
    """``ds`` with every :class:`pandas.MultiIndex` reset to its levels, recorded in :data:`MULTIINDEX_ATTR`."""
    multi = {}
    for dim, idx in ds.xindexes.items():
        if isinstance(idx.to_pandas_index(), pd.MultiIndex) and dim in ds.dims:
            multi[dim] = list(idx.to_pandas_index().names)
    if not multi:
        return ds
    _reserve(ds, MULTIINDEX_ATTR, where)
    ds = ds.reset_index(list(multi))
    ds.attrs[MULTIINDEX_ATTR] = multi
    return ds


def _is_test_id_index(ds: xr.Dataset) -> bool:
    """True when the ``test`` index is the copy of ``test_id`` that :func:`triaxds.schema.index_tests` makes."""
    T = schema.TEST_DIM
    if T not in ds.coords or "test_id" not in ds.coords:
        return False
    if ds[T].dims != (T,) or ds["test_id"].dims != (T,) or ds[T].attrs != schema.TEST_INDEX_ATTRS:
        return False
    return bool(np.array_equal(np.asarray(ds[T].values).astype(str), np.asarray(ds["test_id"].values).astype(str)))


def _drop_test_index(ds: xr.Dataset, where: str) -> xr.Dataset:
    """``ds`` without its ``test`` index when it copies ``test_id``: stored once, rebuilt on read."""
    if not _is_test_id_index(ds):
        return ds
    _reserve(ds, TEST_INDEX_ATTR, where)
    ds = ds.drop_vars(schema.TEST_DIM)
    ds.attrs[TEST_INDEX_ATTR] = "test_id"
    return ds


def _label_string_dims(ds: xr.Dataset, where: str) -> xr.Dataset:
    """``ds`` with each string-valued dimension coordinate moved onto a dimension ``<dim>_label``.

    CF: a coordinate variable (same name as its dimension) must be numeric; string labels are auxiliary
    coordinates.  :func:`_restore_string_dims` swaps them back on read.
    """
    str_dims = [d for d in ds.dims if d in ds.variables and ds[d].dtype.kind in "USO"]
    if not str_dims:
        return ds
    _reserve(ds, STRDIM_ATTR, where)
    clash = [f"{d}{_LABEL_SUFFIX}" for d in str_dims if f"{d}{_LABEL_SUFFIX}" in ds.dims]
    if clash:
        raise ArchiveError(f"{where}: dimension name(s) {clash} are reserved")
    ds = ds.drop_indexes(str_dims).rename_dims({d: f"{d}{_LABEL_SUFFIX}" for d in str_dims})
    ds.attrs[STRDIM_ATTR] = str_dims
    return ds


def _check_storable(ds: xr.Dataset, where: str) -> None:
    """An :class:`ArchiveError` naming a variable netCDF cannot hold (Python objects other than strings,
    complex numbers)."""
    for name, var in ds.variables.items():
        # a lazy variable of declared strings (triaxds.blockwise.TEXT) is not computed to be checked
        declared = schema.is_lazy(var.data) and check_vlen_dtype(var.dtype) is str
        if var.dtype.kind == "O" and not declared and not all(isinstance(x, str) for x in var.values.ravel()):
            raise ArchiveError(f"{where}: variable '{name}' holds Python objects that are not strings")
        if var.dtype.kind == "c":
            raise ArchiveError(f"{where}: variable '{name}' is complex; netCDF cannot hold it")


def _compression_encoding(ds: xr.Dataset) -> dict[Hashable, dict[str, Any]]:
    """``{variable: encoding}``: zlib compression and storage chunks (:func:`storage_chunks`) of every
    numeric array."""
    encoding: dict[Hashable, dict[str, Any]] = {}
    for name, var in ds.variables.items():
        if var.dtype.kind not in "iufb" or var.ndim == 0:
            continue
        encoding[name] = dict(_COMPRESSION)
        chunks = storage_chunks(var.dims, var.shape, var.dtype.itemsize)
        if chunks is not None:
            encoding[name]["chunksizes"] = chunks
        if var.dims == (name,):
            # CF 2.5.1: a coordinate variable must not carry _FillValue
            encoding[name]["_FillValue"] = None
    return encoding


def storage_chunks(dims, shape, itemsize: int = 8) -> tuple[int, ...] | None:
    """HDF5 chunk shape of a variable on ``test``: whole records of a block of tests.

    Tests are read whole (a record along ``step``) and in blocks of tests (lazy opening, the report,
    critical states), so a chunk holds every step of :func:`test_block` consecutive tests (about
    :data:`CHUNK_BYTES`); a per-test coordinate is one chunk.  Other variables (``None``) keep the
    netCDF library's default chunking.
    """
    if schema.TEST_DIM not in dims or 0 in shape:
        return None
    if dims == (schema.TEST_DIM,):
        return (int(shape[0]),)
    i = dims.index(schema.TEST_DIM)
    record = int(np.prod([n for d, n in zip(dims, shape) if d != schema.TEST_DIM])) * itemsize
    block = test_block(shape[i], record)
    return tuple(block if d == schema.TEST_DIM else int(n) for d, n in zip(dims, shape))


def test_block(n_tests: int, record_bytes: int) -> int:
    """Number of tests per storage chunk: about :data:`CHUNK_BYTES` of records, at least 1, at most all."""
    return int(max(1, min(n_tests, CHUNK_BYTES // max(1, record_bytes))))


def _bad_structure(where: str, attr: str, problem: str) -> ArchiveError:
    return ArchiveError(f"{where}: attribute '{attr}' is malformed: {problem}")


def _restore_string_dims(ds: xr.Dataset, str_dims, where: str) -> xr.Dataset:
    if not isinstance(str_dims, list) or not all(isinstance(d, str) for d in str_dims):
        raise _bad_structure(where, STRDIM_ATTR, f"expected a list of dimension names, got {str_dims!r:.80}")
    for d in str_dims:
        lab = f"{d}{_LABEL_SUFFIX}"
        if lab not in ds.dims or d not in ds.variables or ds[d].dims != (lab,) or d in ds.dims:
            raise _bad_structure(where, STRDIM_ATTR, f"no coordinate '{d}' on a dimension '{lab}'")
    try:
        return ds.swap_dims({f"{d}{_LABEL_SUFFIX}": d for d in str_dims})
    except (ValueError, KeyError) as exc:
        raise _bad_structure(where, STRDIM_ATTR, str(exc)) from None


def _restore_multiindex(ds: xr.Dataset, multi, where: str) -> xr.Dataset:
    if not isinstance(multi, dict) or not all(
        isinstance(dim, str) and isinstance(lv, list) and lv and all(isinstance(x, str) for x in lv)
        for dim, lv in multi.items()
    ):
        raise _bad_structure(where, MULTIINDEX_ATTR, f"expected {{dimension: [level, ...]}}, got {multi!r:.80}")
    for dim, levels in multi.items():
        if dim not in ds.dims or dim in ds.variables:
            raise _bad_structure(where, MULTIINDEX_ATTR, f"'{dim}' is not a free dimension of the group")
        bad = [lv for lv in levels if lv not in ds.coords or ds[lv].dims != (dim,)]
        if bad or len(set(levels)) < len(levels):
            raise _bad_structure(where, MULTIINDEX_ATTR, f"levels {bad or levels} are not coordinates on '{dim}'")
    try:
        return ds.set_index({dim: levels for dim, levels in multi.items()})
    except (ValueError, KeyError, TypeError) as exc:
        raise _bad_structure(where, MULTIINDEX_ATTR, str(exc)) from None


def _decode_dataset(ds: xr.Dataset, where: str = "") -> xr.Dataset:
    ds = ds.copy()
    ds.attrs = decode_attrs(ds.attrs, where)
    for name in ds.variables:
        ds[name].attrs = decode_attrs(ds[name].attrs, f"{where} variable '{name}'")
        # variable-length strings come back as objects; give back numpy str arrays as written
        if ds[name].dtype.kind == "O":
            vals = np.asarray(ds[name].values)
            if all(isinstance(x, str) for x in vals.ravel()):
                ds[name] = ds[name].copy(data=vals.astype(str))
    str_dims = ds.attrs.pop(STRDIM_ATTR, None)
    if str_dims is not None:
        ds = _restore_string_dims(ds, str_dims, where)
    multi = ds.attrs.pop(MULTIINDEX_ATTR, None)
    if multi is not None:
        ds = _restore_multiindex(ds, multi, where)
    index = ds.attrs.pop(TEST_INDEX_ATTR, None)
    if index is not None:
        T = schema.TEST_DIM
        if index != "test_id" or "test_id" not in ds.coords or ds["test_id"].dims != (T,) or T in ds.variables:
            raise _bad_structure(where, TEST_INDEX_ATTR, f"expected 'test_id' and a coordinate test_id on '{T}'")
        ds = schema.index_tests(ds)
    return ds


def _validate_derived(gpath: str, ds: xr.Dataset, source: str) -> None:
    """Validate a derived group (critical states, fits, calibration, comparison) against the registry of
    ``data_schema/triaxds-1.1-groups.json``; a group of no registered kind is stored as it is."""
    kind = schema.kind_of(gpath, ds)
    if kind is not None:
        schema.validate_group(ds, kind, source=source)


def is_tests_group(path: str, ds: xr.Dataset) -> bool:
    """True for ``/tests`` and for any group holding ``eps_a`` on ``(test, step)``."""
    return path.strip("/") == TESTS_GROUP or _has_samples(ds)


def _has_samples(ds: xr.Dataset) -> bool:
    """True when ``ds`` holds samples of tests: ``eps_a`` on ``(test, step)``."""
    return "eps_a" in ds.variables and ds["eps_a"].dims == (schema.TEST_DIM, schema.STEP_DIM)


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------
def _norm_group(group: str) -> str:
    g = "/" + "/".join(p for p in str(group).split("/") if p)
    return g


def check_group_name(group, *, what: str = "group") -> str:
    """``group`` as an archive path (``"fits/csl"`` -> ``"/fits/csl"``), or an :class:`ArchiveError`
    for a name that is no group: empty or the root (``""``, ``"/"``), one with ``.`` or ``..`` parts
    (``"../x"``, ``"comparison/../tests"``), or one with control characters."""
    text = str(group)
    parts = [p for p in text.split("/") if p]
    if not parts:
        raise ArchiveError(f"{what} {text!r}: name a group (e.g. tests, fits/csl); '/' is the archive's root")
    bad = [p for p in parts if p in (".", "..") or any(ord(c) < 32 or ord(c) == 127 for c in p)]
    if bad:
        raise ArchiveError(
            f"{what} {text!r}: a group name is a path of plain names ('.', '..' and control characters are "
            f"not allowed: {bad[0]!r})"
        )
    return "/" + "/".join(parts)


def _as_groups(obj, group: str | None) -> dict[str, xr.Dataset]:
    """Normalise what :func:`to_archive` accepts into ``{"/path": Dataset}`` (root as ``"/"``)."""
    if isinstance(obj, xr.DataArray):
        if obj.name is None:
            raise ArchiveError("a DataArray needs a name to be archived")
        obj = obj.to_dataset()
    if isinstance(obj, xr.Dataset):
        return {check_group_name(group or TESTS_GROUP): obj}
    if isinstance(obj, xr.DataTree):
        base = _norm_group(group or "/")
        out = {}
        for node in obj.subtree:
            # inherited coordinates are the parent's: store each node's own variables only
            ds = node.to_dataset(inherit=False)
            rel = node.relative_to(obj)
            path = _norm_group(base + "/" + rel) if rel != "." else base
            if path == "/" or ds.variables or ds.attrs or not node.children:
                out[path] = ds
        return out
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if isinstance(v, xr.DataArray):
                v = v.to_dataset()
            if not isinstance(v, xr.Dataset):
                raise ArchiveError(f"group '{k}': expected an xarray.Dataset, got {type(v).__name__}")
            out[check_group_name(f"{group}/{k}" if group else str(k))] = v
        return out
    raise ArchiveError(f"cannot archive an object of type {type(obj).__name__}")


def append_tests(ds: xr.Dataset, path, group: str = TESTS_GROUP) -> xr.Dataset:
    """Add the tests of ``ds`` to the tests group ``group`` of the archive ``path`` (created when absent),
    keeping the tests already there (:func:`triaxds.schema.combine`: a test_id already present is an error);
    returns the group as written.

    The read of the existing group, the merge and the write happen under the archive's write lock
    (:func:`triaxds.io.atomic.locked`), so concurrent appends to one group each keep the others' tests:
    the command line's importers and a Python caller both append through this function.
    """
    path = check_file_name(path)
    gpath = "/" + str(group).strip("/")
    with locked(path):
        if path.exists():
            tree = open_archive(path, validate=False)
            if gpath in tree.groups:
                ds = schema.combine([tree[gpath].to_dataset(), ds])
        to_archive(ds, path, group=gpath)
    return ds


def content_kind(path: str, ds: xr.Dataset) -> str | None:
    """What an archive group holds: ``"tests"`` (samples on (test, step): measured or simulated tests),
    else its registered kind (:func:`triaxds.schema.kind_of`), else None."""
    if _has_samples(ds):
        return "tests"
    return schema.kind_of(path, ds)


def _refuse_other_kind(path: Path, old: dict, new: dict) -> None:
    """An append never replaces a group by one of another kind (tests by a calibration, critical states
    by a comparison ...) unless asked (``force=True``)."""
    for gpath, ds in new.items():
        if gpath == "/" or gpath not in old:
            continue
        was, now = content_kind(gpath, old[gpath]), content_kind(gpath, ds)
        if was is not None and now is not None and was != now:
            raise ArchiveError(
                f"{path}:{gpath} holds a {was} group; writing a {now} group there would replace it: choose "
                "another group (command line: --group), or replace it on purpose (force=True; --force)"
            )


def _kept_groups(old: xr.DataTree, path: Path, new: dict, force: bool) -> dict[str, xr.Dataset]:
    """The groups of the existing archive ``old`` (opened without the dropped ones) that a write of ``new``
    keeps.  An :class:`ArchiveError` when the write would lose a group that cannot be read (only a new
    group at its path may replace it) or, unless ``force``, replace a group by one of another kind."""
    lost = {g: why for g, why in unreadable_groups(old).items() if g not in new}
    if lost:
        g, why = next(iter(lost.items()))
        raise ArchiveError(
            f"{path}:{g} cannot be read ({why}); this write would lose it: remove it first "
            f"(triaxds remove-group {path} {g}; to_archive(..., drop=[{g!r}])) or write over it"
        )
    groups = {p: node.to_dataset(inherit=False) for p, node in _node_items(old)}
    groups["/"].attrs.pop(UNREADABLE_ATTR, None)
    if not force:
        _refuse_other_kind(path, groups, new)
    return groups


def to_archive(
    obj,
    path,
    group: str | None = None,
    mode: str = "a",
    *,
    note: str | None = None,
    force: bool = False,
    drop: Sequence[str] = (),
) -> Path:
    """Write ``obj`` into the netCDF4 archive ``path`` (atomically).

    Parameters
    ----------
    obj : xarray.Dataset, xarray.DataArray, xarray.DataTree or mapping of group -> Dataset
        A Dataset goes to ``group`` (default ``/tests``); a DataTree is mounted at ``group``
        (default the root, its root attributes join the archive's root attributes).
    path : str or Path
        The archive file.
    group : str, optional
        Group path such as ``"tests"``, ``"simulations/model-cu"`` or ``"fits/csl"``.
    mode : {"a", "w"}
        ``"a"`` (default) keeps every group already in an existing archive (groups written now
        replace groups of the same path); ``"w"`` starts a new archive.
    note : str, optional
        Appended to this write's line of the root ``history`` attribute (e.g. what an importer left out).
    force : bool
        Replace a group by one of another kind (:func:`content_kind`: tests, critical states, a fit, a
        calibration, a comparison); by default that is refused.
    drop : sequence of str
        Groups of the existing archive to leave out of the new one, in the same atomic write (e.g. the
        fits of an earlier run that this one does not give).

    Returns
    -------
    Path
        The archive path.

    Raises
    ------
    SchemaError
        A tests group does not follow the schema.
    ArchiveError
        The existing archive is unreadable, an attribute or variable cannot be stored, or a group would
        replace one of another kind.
    """
    path = check_file_name(path)
    if mode not in ("a", "w"):
        raise ArchiveError(f"{path}: mode must be 'a' or 'w', got {mode!r}")
    new = _as_groups(obj, group)
    for gpath, ds in list(new.items()):
        if gpath != "/" and is_tests_group(gpath, ds):
            # test_id is what identifies a test: the test index follows it (after assign_coords(test_id=...))
            new[gpath] = ds = schema.index_tests(ds)
            schema.validate(ds, source=f"{path}:{gpath}")
        elif gpath != "/":
            _validate_derived(gpath, ds, f"{path}:{gpath}")
    # held from the read of the old archive to the rename of the new one: a concurrent append
    # waits instead of writing a union that misses this one's group (a lost update)
    with locked(path):
        root_old = _appendable_root(path, new, drop) if mode == "a" and path.exists() else None
        if root_old is not None:  # the new groups are added to a copy of the archive's bytes
            groups, old = {"/": xr.Dataset(attrs=root_old)}, None
        else:
            groups, old = _rewritten_groups(path, new, mode, drop, force)
        root_new = new.pop("/", None)
        if root_new is not None and root_new.variables:
            raise ArchiveError(f"{path}: the archive root holds attributes only; put data in a group")
        root_attrs = _written_root_attrs(
            groups.get("/", xr.Dataset()).attrs, root_new.attrs if root_new is not None else {}, sorted(new), note
        )
        groups.update(new)
        groups["/"] = xr.Dataset(attrs=root_attrs)
        tree, encoding = _encoded_tree(groups, path)
        try:
            # no chunk cache on the new file either: HDF5 would keep up to 64 MiB of written chunks per
            # variable until the file is closed (+400 MB for an append beside 20,000 tests)
            with atomic_path(path) as tmp, _no_chunk_cache(), _without_distributed():
                if root_old is not None:
                    copy_bytes(path, tmp)
                tree.to_netcdf(
                    tmp, mode="w" if root_old is None else "a", engine="netcdf4", format="NETCDF4", encoding=encoding
                )
        except (ArchiveError, SchemaError):
            raise
        except Exception as exc:  # any failure of the netCDF writer is one ArchiveError; the old file is kept
            raise ArchiveError(f"{path}: writing failed: {_write_problem(path, exc)}") from exc
        finally:
            if old is not None:
                old.close()
    return path


def _rewritten_groups(
    path: Path, new: dict, mode: str, drop: Sequence[str], force: bool
) -> tuple[dict[str, xr.Dataset], xr.DataTree | None]:
    """``(the groups of the existing archive a rewrite keeps, the lazily opened archive to close after the
    write)``; ``({}, None)`` for ``mode="w"`` or a new file.

    Opened lazily: the kept groups stream from the old file into the new one chunk by chunk, so that a
    rewrite beside 100,000 tests does not hold the archive in memory.
    """
    if mode != "a" or not path.exists():
        return {}, None
    old = open_archive(path, chunks={}, validate=False, leave_out=drop, unreadable="leave_out")
    try:
        return _kept_groups(old, path, new, force), old
    except ArchiveError:
        old.close()  # a file left open here would be reopened stale by the next read
        raise


def _appendable_root(path: Path, new: Mapping[str, xr.Dataset], drop: Sequence[str]) -> dict | None:
    """The decoded root attributes of the archive ``path`` when a write of ``new`` can add its groups to a
    copy of the file's bytes, else None (the write rewrites the archive).

    It can when the file is a netCDF4 archive of this schema (:data:`triaxds.schema.SCHEMA_VERSION`) whose
    root holds no variables or dimensions, none of the groups of ``new`` and ``drop`` is in it (replacing
    or removing a group rewrites), and no group of the file above a new group holds variables or
    dimensions (so that the new group aligns with the tree as it does in a rewrite).  Nothing is
    decoded but the root's attributes.
    """
    _check_file(path)
    try:
        with netCDF4.Dataset(path, "r") as nc:
            if nc.data_model != "NETCDF4" or nc.variables or nc.dimensions:
                return None
            if nc.getncattr("schema") != schema.SCHEMA_VERSION:
                return None
            for gpath in [*(g for g in new if g != "/"), *(check_group_name(g) for g in drop)]:
                node = nc
                for part in gpath.strip("/").split("/"):
                    if part not in node.groups:
                        break
                    node = node.groups[part]
                    if node.variables or node.dimensions:
                        return None
                else:  # the group is in the file: it is replaced or dropped
                    return None
            attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
    except OSError as exc:
        raise ArchiveError(f"{path}: cannot be opened as netCDF (truncated or corrupt): {exc}") from None
    return decode_attrs(attrs, f"{path}:/")


def _written_root_attrs(old: Mapping, given: Mapping, written: list[str], note: str | None) -> dict:
    """The archive root's attributes after a write: the old ones updated with those given, a default
    ``title``, the schema, Conventions and software, and one ``history`` line naming the groups written
    (and ``note``)."""
    attrs = {**old, **given}
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    line = f"{stamp} triaxds {__version__} to_archive: wrote {', '.join(written) or '/'}"
    if note:
        line += "; " + " ".join(str(note).split())  # one line per write
    history = attrs.get("history")
    attrs.setdefault("title", "triaxds archive of triaxial tests of granular materials")
    attrs.update(
        schema=schema.SCHEMA_VERSION,
        Conventions=schema.CONVENTIONS,
        history=f"{history}\n{line}" if history else line,
        software_version=f"triaxds {__version__}",
    )
    return attrs


def _encoded_tree(groups: Mapping[str, xr.Dataset], path: Path) -> tuple[xr.DataTree, dict]:
    """The tree netCDF is given (every group encoded by :func:`_encode_dataset`) and its encoding by group."""
    encoded, encoding = {}, {}
    for gpath, ds in groups.items():
        enc_ds, enc = _encode_dataset(ds, f"{path}:{gpath}")
        encoded[gpath] = enc_ds
        if enc:
            encoding[gpath] = enc
    try:
        return xr.DataTree.from_dict(encoded), encoding
    except ValueError as exc:  # alignment of parent/child coordinates (xarray's AlignmentError is one)
        raise ArchiveError(f"{path}: groups cannot form one tree: {exc}") from None


def write_netcdf(ds: xr.Dataset, path, attrs: Mapping | None = None) -> Path:
    """Write one dataset as a flat (group-less) netCDF4 file with the archive's encoding, atomically.

    For tools that do not read groups.  ``attrs`` are added to the file's global attributes (the
    schema, Conventions and software attributes of an archive root are set as for an archive).
    :func:`open_archive` reads such a file back as a tree whose root holds the dataset.
    """
    path = check_file_name(path)
    if is_tests_group("/", ds):
        ds = schema.index_tests(ds)
        schema.validate(ds, source=str(path))
    out = ds.copy()
    out.attrs = {**ds.attrs, **dict(attrs or {})}
    out.attrs.setdefault("title", "triaxds dataset")
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    line = f"{stamp} triaxds {__version__} write_netcdf"
    out.attrs["history"] = f"{out.attrs['history']}\n{line}" if out.attrs.get("history") else line
    out.attrs.update(
        schema=schema.SCHEMA_VERSION, Conventions=schema.CONVENTIONS, software_version=f"triaxds {__version__}"
    )
    enc_ds, enc = _encode_dataset(out, str(path))
    try:
        with locked(path), atomic_path(path) as tmp, _no_chunk_cache(), _without_distributed():
            enc_ds.to_netcdf(tmp, mode="w", engine="netcdf4", format="NETCDF4", encoding=enc)
    except ArchiveError:
        raise
    except Exception as exc:  # as in to_archive: one ArchiveError, the old file kept
        raise ArchiveError(f"{path}: writing failed: {_write_problem(path, exc)}") from exc
    return path


def _write_problem(path: Path, exc: Exception) -> str:
    # HDF5 reports a full disk as "NetCDF: HDF error": say what it is
    return f"no space left on the device ({exc})" if disk_full(path.parent) else str(exc)


def _node_items(tree: xr.DataTree):
    for node in tree.subtree:
        yield node.path, node


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------
def _check_file(path: Path, require_schema: bool = True, group: str | None = None) -> None:
    """Raise :class:`ArchiveError` for a missing, empty, foreign or other-version file (or group)."""
    if not path.exists():
        raise ArchiveError(f"{path}: no such file")
    if path.is_dir():
        raise ArchiveError(f"{path}: is a folder, not a netCDF file")
    size = path.stat().st_size
    if size == 0:
        raise ArchiveError(f"{path}: empty file")
    with open(path, "rb") as fh:
        head = fh.read(8)
    if not (head.startswith(_HDF5_MAGIC) or head.startswith(_CDF_MAGIC)):
        raise ArchiveError(f"{path}: not a netCDF file (foreign format)")
    try:
        with netCDF4.Dataset(path, "r") as nc:
            ver = nc.getncattr("schema") if "schema" in nc.ncattrs() else None
            if group is not None:
                node = nc
                for part in [p for p in group.split("/") if p]:
                    if part not in node.groups:
                        raise ArchiveError(f"{path}: no group '{group}' (groups: {sorted(nc.groups)})")
                    node = node.groups[part]
    except OSError as exc:
        raise ArchiveError(f"{path}: cannot be opened as netCDF (truncated or corrupt): {exc}") from None
    if ver is None:
        if require_schema:
            raise ArchiveError(f"{path}: netCDF file without a 'schema' attribute: not a triaxds archive")
        return
    if not isinstance(ver, str):
        raise ArchiveError(f"{path}: its 'schema' attribute is {type(ver).__name__} {str(ver)[:40]}, not a schema name")
    if ver not in schema.READABLE_VERSIONS:
        raise ArchiveError(
            f"{path}: archive of schema {ver!r}; this triaxds reads "
            f"{', '.join(repr(v) for v in schema.READABLE_VERSIONS)}"
        )


def check_file_name(path) -> Path:
    """``path``, or an :class:`ArchiveError` when its name is not valid UTF-8 (bytes of another encoding):
    netCDF cannot open such a file, and the error would otherwise be a UnicodeEncodeError."""
    path = Path(path)
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        raise ArchiveError(
            f"{printable(path)}: the file name is not valid UTF-8, which netCDF cannot open; rename the file"
        ) from None
    return path


#: root attribute of an opened tree: the groups left out because they could not be decoded, with why
UNREADABLE_ATTR = "triaxds_unreadable_groups"


def unreadable_groups(tree: xr.DataTree) -> dict[str, str]:
    """The groups :func:`open_archive` (``unreadable="leave_out"``) left out of ``tree``: ``{path: why}``."""
    raw = tree.attrs.get(UNREADABLE_ATTR)
    return dict(raw) if isinstance(raw, dict) else {}


def open_archive(
    path,
    chunks=None,
    *,
    validate: bool = True,
    require_schema: bool = True,
    unreadable: str = "raise",
    leave_out: Sequence[str] = (),
) -> xr.DataTree:
    """Open a triaxds archive as an :class:`xarray.DataTree`.

    Parameters
    ----------
    path : str or Path
    chunks : optional
        ``None`` (default) reads the whole archive into memory and closes the file; anything
        else (``{}``, ``"auto"``, a mapping of dims) opens it lazily with dask.
    validate : bool
        Validate every tests group with :func:`triaxds.schema.validate` (default True).
    require_schema : bool
        Refuse netCDF files without a root ``schema`` attribute (default True).
    unreadable : {"raise", "leave_out"}
        A group that cannot be decoded (a malformed attribute) raises (default), or is left out of the
        tree with its children and named in :func:`unreadable_groups`, so that the rest can be read.
    leave_out : sequence of str
        Groups not to read at all (with their children), e.g. the one a repair removes.

    Raises
    ------
    ArchiveError
        Missing, empty, truncated, foreign or other-schema-version file (the message names it).
    SchemaError
        A tests group violates the schema.
    """
    path = check_file_name(path)
    _check_file(path, require_schema)
    if unreadable not in ("raise", "leave_out"):
        raise ArchiveError(f"unreadable must be 'raise' or 'leave_out', got {unreadable!r}")
    tree = _read_tree(path, chunks)
    decoded, bad = _decode_groups(
        tree, path, lazy=chunks is not None, validate=validate, leave_out=leave_out, unreadable=unreadable
    )
    try:
        out = xr.DataTree.from_dict(decoded)
    except ValueError as exc:  # a group whose coordinates conflict with its parent's (AlignmentError)
        raise ArchiveError(f"{path}: groups cannot form one tree: {exc}") from None
    if bad:
        out.attrs[UNREADABLE_ATTR] = bad
    if chunks is not None:
        out.set_close(tree.close)
    return out


def _read_tree(path: Path, chunks) -> xr.DataTree:
    """The file's tree as netCDF gives it (read into memory and closed when ``chunks`` is None), its
    attributes not decoded yet but their size checked (:func:`_check_attribute_budget`)."""
    try:
        with _no_chunk_cache() if chunks is not None else contextlib.nullcontext():
            tree = xr.open_datatree(path, engine="netcdf4", chunks=chunks)
        if chunks is None:
            tree = tree.load()
            tree.close()
    except Exception as exc:  # noqa: BLE001 - netCDF4/HDF5 and xarray's decoders raise many types on a damaged file (OSError, RuntimeError, KeyError, IndexError ...)
        raise ArchiveError(f"{path}: cannot be read (truncated or corrupt?): {exc}") from None
    try:
        _check_attribute_budget(tree, path)
    except ArchiveError:
        tree.close()
        raise
    return tree


def _decode_groups(
    tree: xr.DataTree, path: Path, *, lazy: bool, validate: bool, leave_out: Sequence[str], unreadable: str
) -> tuple[dict[str, xr.Dataset], dict[str, str]]:
    """``({group path: decoded (and, when ``validate``, validated) dataset}, {group path: why it cannot be
    read})`` of a tree.

    A group in ``leave_out``, or below a group that cannot be decoded, is not read; a group that cannot
    be decoded raises unless ``unreadable="leave_out"`` (the root always raises).
    """
    skipped = [_norm_group(g) for g in leave_out]
    bad: dict[str, str] = {}
    decoded: dict[str, xr.Dataset] = {}
    for p, node in _node_items(tree):
        if any(p == s or p.startswith(s.rstrip("/") + "/") for s in [*skipped, *bad]):
            continue
        ds = node.to_dataset(inherit=False)
        if lazy:
            ds = _load_test_coordinates(ds)
        try:
            decoded[p] = _decode_dataset(ds, f"{path}:{p}")
        except ArchiveError as exc:
            if unreadable == "raise" or p == "/":
                raise
            bad[p] = str(exc)
            continue
        if validate:
            decoded[p] = _validated(p, decoded[p], f"{path}:{p}")
    return decoded, bad


def _load_test_coordinates(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with its lazy coordinates of at most one dimension read: per-test coordinates are small and
    needed at once (validation, selection)."""
    return ds.assign_coords({c: ds[c].load() for c in ds.coords if ds[c].ndim <= 1 and schema.is_lazy(ds[c].data)})


def _validated(gpath: str, ds: xr.Dataset, source: str) -> xr.Dataset:
    """A group read back, validated: a tests group with :func:`triaxds.schema.validate` (lazily opened data
    block by block when computed), a derived group against the group registry; the root as it is."""
    if gpath == "/":
        return ds
    if is_tests_group(gpath, ds):
        return schema.validate(ds, source=source)
    _validate_derived(gpath, ds, source)
    return ds


@contextlib.contextmanager
def _no_chunk_cache():
    """Open or create files without HDF5's per-variable chunk cache (64 MiB by default in netCDF-C).

    Lazily opened files stay open, and each variable's cache keeps the chunks it decompressed: the
    memory of a compute then grows with every file and variable read.  dask reads whole storage
    chunks (blocks of tests), once each, so the cache saves nothing; a new file is written in whole
    storage chunks (numpy arrays at once, dask chunks that are storage chunks), so it saves nothing
    there either.  The setting is the library's default at the time a file is opened; it is restored
    at once.
    """
    old = netCDF4.get_chunk_cache()
    netCDF4.set_chunk_cache(0, old[1], old[2])
    try:
        yield
    finally:
        netCDF4.set_chunk_cache(*old)


#: writes under way that keep dask.distributed from being imported (:func:`_without_distributed`)
_DISTRIBUTED_GUARDS = [0]
_DISTRIBUTED_LOCK = threading.Lock()


@contextlib.contextmanager
def _without_distributed():
    """Write without importing dask.distributed, in a process that has not imported it (issue 26: 0.2-1 s of
    a fresh process's ``to_archive``).

    Every netCDF write of xarray asks dask which scheduler runs (for its write lock and ``autoclose``), and
    dask imports ``distributed`` to look for a running Client.  A process that has never imported
    ``distributed`` runs no Client, so the answer is known without it: during the write the import fails at
    once (``None`` in :data:`sys.modules` stops an import, by the import system's rules) and xarray and dask
    take their answer for no Client, the threaded scheduler.  Nothing changes in a process that imported it
    (a DEM campaign) or where a dask scheduler is configured (dask would remember the failed import there).
    While a write runs, another thread of this process cannot import ``distributed`` for the first time.
    """
    dask = sys.modules.get("dask")
    configured = dask is not None and dask.config.get("scheduler", None) is not None
    if configured or sys.modules.get("distributed", None) is not None:
        yield
        return
    with _DISTRIBUTED_LOCK:
        _DISTRIBUTED_GUARDS[0] += 1
        sys.modules["distributed"] = None  # type: ignore[assignment]  # stops the import (see above)
    try:
        yield
    finally:
        with _DISTRIBUTED_LOCK:
            _DISTRIBUTED_GUARDS[0] -= 1
            if not _DISTRIBUTED_GUARDS[0] and "distributed" in sys.modules and sys.modules["distributed"] is None:
                del sys.modules["distributed"]


def read_group(archive, group: str, *, name=None, hint: str = "") -> xr.Dataset:
    """One group of an archive (a path, or an opened DataTree with its file ``name``) as a Dataset.

    Inherited coordinates are not included.  Raises :class:`ArchiveError` naming the archive, the
    group, the groups the archive has and ``hint``.
    """
    try:
        key = check_group_name(group)
    except ArchiveError as exc:
        raise ArchiveError(f"{name or archive}: {exc}") from None
    if not isinstance(archive, xr.DataTree):
        return _read_one_group(Path(archive), key, hint)
    try:
        return archive[key].to_dataset(inherit=False)  # type: ignore[call-arg]  # a DataTree node, not a DataArray
    except KeyError:
        have = ", ".join(g for g in archive.groups if g != "/")
        raise ArchiveError(f"{name or 'archive'}: no group '{key}'{hint} (groups: {have or 'none'})") from None


def file_groups(path) -> list[str]:
    """Paths of every group of a netCDF file, read without decoding anything."""
    out = []
    with netCDF4.Dataset(check_file_name(path), "r") as nc:
        stack = [nc]
        while stack:
            node = stack.pop()
            out.append(node.path)
            stack.extend(node.groups.values())
    return sorted(out)


def _read_one_group(path: Path, key: str, hint: str = "") -> xr.Dataset:
    """Read and decode one group only (a malformed attribute elsewhere in the file does not matter)."""
    _check_file(check_file_name(path))
    try:
        have = file_groups(path)
    except OSError as exc:
        raise ArchiveError(f"{path}: cannot be opened as netCDF (truncated or corrupt): {exc}") from None
    if key not in have:
        listed = ", ".join(g for g in have if g != "/")
        raise ArchiveError(f"{path}: no group '{key}'{hint} (groups: {listed or 'none'})")
    try:
        with xr.open_dataset(path, group=key, engine="netcdf4") as raw:
            ds = raw.load()
    except Exception as exc:  # noqa: BLE001 - a damaged file: any type from netCDF4/HDF5 (see open_archive)
        raise ArchiveError(f"{path}: group '{key}' cannot be read (truncated or corrupt?): {exc}") from None
    return _validated(key, _decode_dataset(ds, f"{path}:{key}"), f"{path}:{key}")


@dataclasses.dataclass
class ValidationReport:
    """What :func:`validate_archive` found: violations per group (tests and derived), stale temporaries
    removed, tests per tests group."""

    path: Path
    groups: dict[str, list[str]]
    removed: list[Path]
    n_tests: dict[str, int] = dataclasses.field(default_factory=dict)
    #: derived groups whose source changed or went since they were made (:func:`triaxds.provenance.stale_groups`)
    stale: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when every group follows the schema (and there is at least one tests group)."""
        return bool(self.n_tests) and not any(self.groups.values())


def validate_archive(path) -> ValidationReport:
    """Validate every group of an archive (or plain netCDF file) and clean up after killed writers.

    Stale temporaries of dead writers of ``path`` (``.NAME.<host>-<pid>.<token>.tmp``, see
    :func:`triaxds.io.atomic.clean_stale`) are removed first.  Each tests group is checked with
    :func:`triaxds.schema.validate`, each derived group of a registered kind (critical states, fits,
    calibrations, comparisons) with :func:`triaxds.schema.validate_group`; the report lists the violations
    of each (empty when valid).

    Raises
    ------
    ArchiveError
        The file is missing, not netCDF, truncated or holds a malformed attribute.
    """
    path = check_file_name(path)
    removed = []
    if stale_temporaries(path):  # a reader writes nothing (no lock file) unless there is a mess to clean
        with locked(path):
            removed = clean_stale(path)
    tree = open_archive(path, validate=False, require_schema=False, unreadable="leave_out")
    groups, sizes = {}, {}
    for p, why in unreadable_groups(tree).items():  # the rest is still checked
        groups[p] = [f"cannot be read: {why}"]
    for p, ds in tests_groups(tree).items():
        sizes[p] = int(ds.sizes.get(schema.TEST_DIM, 0))
        at = schema.path_kind(p)
        misplaced = [f"holds tests at the path of a {at} group"] if at is not None else []
        try:
            schema.validate(ds)
        except SchemaError as exc:
            groups[p] = misplaced + list(exc.violations)
        else:
            groups[p] = misplaced
    for p, node in _node_items(tree):
        ds = node.to_dataset(inherit=False)
        if p == "/" or p in groups or is_tests_group(p, ds):
            continue
        kind = schema.kind_of(p, ds)
        if kind is None:
            continue
        at = schema.path_kind(p)
        misplaced = [f"holds a {kind} group at the path of a {at} group"] if at is not None and at != kind else []
        try:
            schema.validate_group(ds, kind)
        except SchemaError as exc:
            groups[p] = misplaced + list(exc.violations)
        else:
            groups[p] = misplaced
    return ValidationReport(path, groups, removed, sizes, stale_groups(tree))


def _expand(paths) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        s = str(paths)
        if any(c in s for c in "*?["):
            found = sorted(glob.glob(s))
            if not found:
                raise ArchiveError(f"{s}: no file matches")
            return [Path(f) for f in found]
        return [Path(s)]
    out = []
    for p in paths:
        out.extend(_expand(p))
    if not out:
        raise ArchiveError("no archive given")
    return out


def open_tests(paths, group: str = TESTS_GROUP, chunks=None) -> xr.Dataset:
    """Open the tests group of many archives lazily (dask) as one dataset along ``test``.

    Like :func:`xarray.open_mfdataset`: each file's ``group`` is opened with dask chunks
    (``chunks`` default ``{}``: one chunk per variable and file), padded with NaN to the longest
    ``step`` and concatenated along ``test``.  Data stay on disk until computed; per-test
    coordinates (small) are loaded to check that the test keys are unique across files
    (:class:`SchemaError` otherwise); a ``test_id`` repeated across files is prefixed with the
    file's stem (``"<stem>:<test_id>"``).

    Parameters
    ----------
    paths : str, Path, glob pattern or iterable of those
    group : str
        The group to open in every file (default ``tests``).
    chunks : optional
        dask chunks for :func:`xarray.open_dataset` (default ``{}``).
    """
    files = _expand(paths)
    parts, opened = _open_parts(files, group, {} if chunks is None else chunks)

    def close_all() -> None:  # out.close() closes every file, as open_mfdataset
        for o in opened:
            o.close()

    try:
        padded = _padded_to_longest(parts)
        out = _concat_tests(padded)
        _refuse_repeated_tests(out, files)
        if "test_id" in out.coords:
            out = schema.index_tests(_unique_test_ids(out, files, [p.sizes[schema.TEST_DIM] for p in padded]))
        # structure now, sample values block by block when computed
        out = schema.validate(
            out, source=", ".join(map(str, files)) if len(files) < 4 else f"{files[0]} and {len(files) - 1} more"
        )
    except (ArchiveError, SchemaError):
        # closed now, not when the collector finds them: HDF5 may crash on a file closed while it opens it
        close_all()
        raise
    out.set_close(close_all)
    return out


def _open_parts(files: list[Path], group: str, chunks) -> tuple[list[xr.Dataset], list[xr.Dataset]]:
    """(decoded ``group`` of each file, opened lazily with its coordinates read; the opened datasets to
    close).  A file that cannot be read closes the ones opened before it and raises :class:`ArchiveError`."""
    parts: list[xr.Dataset] = []
    opened: list[xr.Dataset] = []
    try:
        for f in files:
            # checked with netCDF4 first: asking xarray's cached opener for a missing group can crash HDF5
            _check_file(f, group=group)
            try:
                with _no_chunk_cache():
                    ds = xr.open_dataset(f, group=group, engine="netcdf4", chunks=chunks)
            except Exception as exc:  # noqa: BLE001 - a damaged file: any type from netCDF4/HDF5 (see open_archive)
                raise ArchiveError(f"{f}: group '{group}' cannot be read: {exc}") from None
            opened.append(ds)
            for c in ds.coords:
                ds[c] = ds[c].load()
            parts.append(_decode_dataset(ds, f"{f}:/{group.strip('/')}"))
    except ArchiveError:
        for o in opened:
            o.close()
        raise
    return parts, opened


def _padded_to_longest(parts: list[xr.Dataset]) -> list[xr.Dataset]:
    """Each dataset padded with NaN along ``step`` to the longest of them."""
    nstep = max(p.sizes.get(schema.STEP_DIM, 0) for p in parts)
    return [
        p.pad({schema.STEP_DIM: (0, nstep - p.sizes.get(schema.STEP_DIM, 0))})
        if p.sizes.get(schema.STEP_DIM, 0) < nstep
        else p
        for p in parts
    ]


def _concat_tests(padded: list[xr.Dataset]) -> xr.Dataset:
    """The datasets one after the other along ``test`` (attributes that differ dropped), test keys as str."""
    out = xr.concat(
        padded,
        dim=schema.TEST_DIM,
        data_vars="all",
        coords="different",
        compat="equals",
        join="outer",
        combine_attrs="drop_conflicts",
    )
    for c in schema.TEST_COORDS:
        if c in out.coords and out[c].dtype.kind == "O":
            out[c] = out[c].astype(str)
    return out


def _refuse_repeated_tests(out: xr.Dataset, files: list[Path]) -> None:
    """A :class:`SchemaError` when the same test (same id and keys) is in more than one file; replicates
    (other ids) are not."""
    if not all(k in out.coords for k in schema.TEST_COORDS):
        return
    keys = pd.DataFrame({k: out[k].values for k in schema.TEST_COORDS}).round(
        {k: 9 for k in ("Cu", "confinement", "e0")}
    )
    if keys.duplicated().any():
        raise SchemaError(
            "the same tests (same test_id and keys material, source, Cu, confinement, drainage, "
            "e0) appear in more than one archive",
            ", ".join(map(str, files)),
        )


def _unique_test_ids(out: xr.Dataset, files: list[Path], n_tests: list[int]) -> xr.Dataset:
    """``out`` with its test ids prefixed by the file's stem (``"<stem>:<test_id>"``) when an id repeats
    across files (default ids, built from the keys and a running index, do); ``n_tests`` per file."""
    ids = np.asarray(out["test_id"].values).astype(str)
    if not pd.Index(ids).has_duplicates:
        return out
    # the file's position is added when two files share a name
    stems = [f.stem if [g.stem for g in files].count(f.stem) == 1 else f"{f.stem}[{k}]" for k, f in enumerate(files)]
    prefix = np.concatenate([[s] * n for s, n in zip(stems, n_tests)])
    new_ids = np.array([f"{s}:{i}" for s, i in zip(prefix, ids)], dtype=str)
    return out.assign_coords(test_id=(schema.TEST_DIM, new_ids, out["test_id"].attrs))


def tests_groups(tree: xr.DataTree) -> dict[str, xr.Dataset]:
    """``{group path: dataset}`` of every tests group of an archive tree."""
    return {
        p: node.to_dataset(inherit=False)
        for p, node in _node_items(tree)
        if is_tests_group(p, node.to_dataset(inherit=False)) and (p != "/" or node.to_dataset().variables)
    }


def printable(text) -> str:
    """``text`` with control and format characters escaped (``\\x1b``, ``\\u202e`` ...).

    Names read from a file are echoed to a terminal: an escape sequence in a material name must be
    shown, not obeyed.  Other characters (accents, Greek letters) are kept.
    """
    text = str(text)
    if text.isprintable():  # no control, format or separator character (C speed; the loop below is 1 us a character)
        return text
    out = []
    for ch in text:
        if unicodedata.category(ch)[0] == "C":
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}")
        else:
            out.append(ch)
    return "".join(out)


def _fmt_values(vals) -> str:
    vals = np.asarray(vals)
    if vals.dtype.kind in "fiu":
        u = np.unique(vals[np.isfinite(vals)])
        return ", ".join(f"{x:g}" for x in u)
    return ", ".join(printable(x) for x in sorted({str(x) for x in vals}))


def info_lines(tree: xr.DataTree, name: str = "") -> list[str]:
    """Human-readable summary of an archive (groups, tests, materials, Cu, confinements, sources).

    Every name read from the file is passed through :func:`printable`.
    """
    root = tree.attrs
    lines = [
        f"{printable(name)}: schema {printable(root.get('schema', '?'))}, "
        f"{printable(root.get('software_version', ''))}".rstrip(", ")
    ]
    lines.append("groups: " + ", ".join(printable(p) for p, _ in _node_items(tree) if p != "/"))
    for p, ds in tests_groups(tree).items():
        n = ds.sizes.get(schema.TEST_DIM, 0)
        lines.append(f"{printable(p)}: {n} tests, {ds.sizes.get(schema.STEP_DIM, 0)} steps")
        for key, label in (
            ("material", "materials"),
            ("Cu", "Cu"),
            ("confinement", "confinements [kPa]"),
            ("drainage", "drainage"),
            ("source", "sources"),
            ("e0", "e0"),
            ("test_type", "test types"),
            ("stage", "stages"),
        ):
            if key in ds.variables:
                lines.append(f"  {label}: {_fmt_values(ds[key].values)}")
    return lines


__all__ = [
    "JSON_MARKER",
    "TESTS_GROUP",
    "ValidationReport",
    "append_tests",
    "decode_attrs",
    "decode_json",
    "encode_attrs",
    "info_lines",
    "is_tests_group",
    "open_archive",
    "open_tests",
    "printable",
    "read_group",
    "tests_groups",
    "to_archive",
    "validate_archive",
    "write_netcdf",
]
