"""Per-test analyses of dask-chunked tests datasets, block by block, with a lazy (dask-backed) result.

A tests dataset opened lazily (``open_archive(path, chunks={"test": 1000})``, :func:`triaxds.open_tests`)
holds its samples as dask arrays chunked along ``test``.  :func:`map_tests` runs a per-test analysis
(``extract_critical_state``, ``simulate``, ``compare``) on each chunk of whole tests with
:func:`xarray.map_blocks` and returns its result *unevaluated*: computing it, or writing it with
:func:`triaxds.to_archive`, streams chunk by chunk (on the threads of this process, or on the workers of
a dask.distributed cluster when a ``Client`` is active), so neither the samples nor the result are ever
gathered whole in the client.  Each chunk is analysed by the very in-memory function, so the values are
those of the in-memory path (tests/test_blockwise.py holds them identical).

The layout of the result (its variables, dtypes, attributes) is read from the analysis of the first test:
the template of :func:`xarray.map_blocks`.  The per-test coordinates of the input, small, are loaded in the
client (:func:`triaxds.blocks.per_test`), so that selections and test types are read there.
"""

from __future__ import annotations

from collections.abc import Callable

import dask.array as da
import numpy as np
import xarray as xr
from xarray.coding.strings import create_vlen_dtype

from .blocks import per_test
from .schema import STEP_DIM, TEST_DIM, is_lazy

#: the dtype of the text variables of a lazy result: Python strings of any length, declared as such (netCDF
#: writes them as variable-length strings chunk by chunk, without computing them first to find their type)
TEXT = create_vlen_dtype(str)


def is_dask(ds: xr.Dataset) -> bool:
    """Whether any variable of ``ds`` is a dask (chunked) array: the analyses then work block by block."""
    return isinstance(ds, xr.Dataset) and any(is_lazy(v.data) for v in ds.variables.values())


def in_chunks(ds: xr.Dataset) -> bool:
    """Whether ``ds`` is dask-backed in more than one chunk along ``test``: the analyses then work chunk by
    chunk and return a lazy result.  A dataset in one chunk (a small archive opened lazily, e.g. the
    shipped DEM campaign) fits in memory by construction: it is analysed there, the result in memory."""
    return is_dask(ds) and len(chunks_along_test(ds)) > 1


def chunks_along_test(ds: xr.Dataset) -> tuple[int, ...]:
    """The chunks along ``test`` of the dask variables of ``ds`` (the first chunked variable's; one chunk
    when none is chunked)."""
    for v in ds.variables.values():
        if is_lazy(v.data) and TEST_DIM in v.dims and v.chunks is not None:
            return tuple(v.chunks[v.dims.index(TEST_DIM)])
    return (ds.sizes[TEST_DIM],)


def whole_tests(ds: xr.Dataset, chunks: tuple[int, ...] | None = None) -> xr.Dataset:
    """``ds`` with its per-test coordinates loaded and every variable chunked alike along ``test``
    (``chunks``, default :func:`chunks_along_test`) and whole along ``step`` and any other dimension (a
    test is one row)."""
    chunks = chunks or chunks_along_test(ds)
    small = per_test(ds)
    ds = ds.assign_coords({c: small[c] for c in small.variables if c in ds.coords and c not in ds.indexes})
    return ds.chunk({TEST_DIM: chunks} | {d: -1 for d in ds.dims if d != TEST_DIM})


def _conform(out: xr.Dataset, layout: dict) -> xr.Dataset:
    """``out`` with the variables and samples of the whole result (``layout``: name -> (dims, sizes of the
    dimensions other than ``test``, dtype)): a variable it lacks (no compression test in this chunk: no
    ``sigma_a``) is NaN, a shorter ``step`` is padded with NaN, as the in-memory path pads its rows."""
    missing = {}
    for name, (dims, sizes, dtype) in layout.items():
        if name not in out.variables and dtype.kind == "f":
            shape = tuple(out.sizes[TEST_DIM] if d == TEST_DIM else sizes[d] for d in dims)
            missing[name] = (dims, np.full(shape, np.nan, dtype))
    out = out.assign(missing)
    steps = {d: n for _, sizes, _ in layout.values() for d, n in sizes.items() if d == STEP_DIM}
    if steps and out.sizes.get(STEP_DIM, 0) < steps[STEP_DIM]:
        out = out.pad({STEP_DIM: (0, steps[STEP_DIM] - out.sizes[STEP_DIM])}, constant_values=np.nan)
    return out


def _block_result(block: xr.Dataset, func: Callable[..., xr.Dataset], layout: dict | None, **kwargs) -> xr.Dataset:
    """``func(block, **kwargs)`` conformed to ``layout`` (:func:`_conform`; None: as it is), with its text
    variables as :data:`TEXT`: dask joins chunks into an array of its first chunk's dtype, and a
    fixed-width text dtype would cut the longer texts of later chunks."""
    out = func(block, **kwargs)
    if layout is not None:
        out = _conform(out, layout)
    text = [n for n, v in out.variables.items() if v.dtype.kind in "US" and n not in out.indexes]
    as_text = {n: out[n].copy(data=np.asarray(out[n].values, dtype=TEXT)) for n in text}
    return out.assign({n: v for n, v in as_text.items() if n in out.data_vars}).assign_coords(
        {n: v for n, v in as_text.items() if n in out.coords}
    )


def _template(first: xr.Dataset, chunks: tuple[int, ...], index) -> xr.Dataset:
    """The lazy layout of the whole result from the result ``first`` of one test: every variable on
    ``test`` an empty dask array with ``chunks`` along it (the other dimensions whole), ``index`` the
    result's ``test`` index (None: none)."""
    n = int(sum(chunks))
    out = xr.Dataset(attrs=first.attrs)
    for name, var in first.variables.items():
        if name == TEST_DIM:
            continue
        if TEST_DIM not in var.dims:
            out[name] = var
            continue
        shape = tuple(n if d == TEST_DIM else first.sizes[d] for d in var.dims)
        parts = tuple(chunks if d == TEST_DIM else (first.sizes[d],) for d in var.dims)
        # text of any length (:data:`TEXT`): a fixed width read from one test would cut the others' texts
        dtype = TEXT if var.dtype.kind in "US" else var.dtype
        out[name] = xr.Variable(var.dims, da.empty(shape, dtype=dtype, chunks=parts), var.attrs, var.encoding)
    out = out.set_coords([c for c in first.coords if c in out.variables])
    if index is not None:
        out = out.assign_coords({TEST_DIM: (TEST_DIM, index, first[TEST_DIM].attrs)})
    return out


def map_tests(
    func: Callable[..., xr.Dataset],
    ds: xr.Dataset,
    *,
    kwargs: dict | None = None,
    keep_coords: bool = True,
    template_rows=None,
    pad: bool = False,
    chunks: tuple[int, ...] | None = None,
    index=None,
) -> xr.Dataset:
    """``func(block, **kwargs)`` on every chunk of whole tests of the dask-chunked ``ds``; the result lazy.

    Parameters
    ----------
    func : a per-test analysis: a tests dataset in, a dataset on ``test`` out (one row per test of its
        input, in order), the same variables and attributes whatever the tests
    ds : tests dataset, chunked along ``test`` (:func:`whole_tests` aligns its chunks)
    kwargs : keyword arguments of ``func``
    keep_coords : the result's per-test coordinates are the input's (their values loaded, not recomputed
        by every block)
    template_rows : positions of the tests whose result sets the layout (default the first test)
    pad : conform every chunk's result to that layout (:func:`_conform`: missing float variables and
        samples NaN), for analyses whose variables depend on the tests (``simulate``)
    chunks : the chunks along ``test`` (default those of ``ds``: :func:`chunks_along_test`)
    index : the values of the result's ``test`` index when they are not the input's (``keep_coords=False``:
        e.g. the ``test_id`` of simulated tests)

    Returns
    -------
    xarray.Dataset whose per-test variables are dask arrays with the input's chunks along ``test``.
    """
    kwargs = dict(kwargs or {})
    small = per_test(ds)  # loaded once: whole_tests and the result's coordinates share it
    ds = whole_tests(ds.assign_coords({c: small[c] for c in small.coords if c not in ds.indexes}), chunks)
    # the test index (a copy of test_id) does not travel with the chunks: the result gets the input's
    # back (keep_coords) or a new one (``index``); one copy less of every test's name in the task graph
    own_index = ds[TEST_DIM].variable if keep_coords and TEST_DIM in ds.indexes else None
    ds = ds.drop_vars(TEST_DIM) if TEST_DIM in ds.indexes else ds
    rows = [0] if template_rows is None else list(template_rows)
    first = func(ds.isel({TEST_DIM: rows}).compute(), **kwargs)
    template = _template(first, tuple(ds.chunks[TEST_DIM]), index)
    layout = {
        n: (v.dims, {d: first.sizes[d] for d in v.dims if d != TEST_DIM}, v.dtype) for n, v in first.variables.items()
    }
    args = (func, layout if pad else None)
    out = xr.map_blocks(_block_result, ds, args=args, kwargs=kwargs, template=template)
    if own_index is not None:
        out = out.assign_coords({TEST_DIM: own_index})
    return _input_coords(out, small, first) if keep_coords else out


def _input_coords(out: xr.Dataset, small: xr.Dataset, first: xr.Dataset) -> xr.Dataset:
    """``out`` with the per-test coordinates it shares with the input taken from the input's loaded ones
    (``small``; the same values, in memory, not computed by every chunk), with ``first``'s attributes."""
    same = [c for c in first.coords if c in small.coords and c != TEST_DIM and small[c].dims == (TEST_DIM,)]
    out = out.assign_coords({c: small[c].variable.copy(deep=False) for c in same})
    for c in same:
        out[c].attrs = first[c].attrs
    return out


__all__ = ["TEXT", "chunks_along_test", "in_chunks", "is_dask", "map_tests", "whole_tests"]
