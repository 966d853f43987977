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
from xarray.namedarray.pycompat import is_chunked_array

from .blocks import per_test
from .schema import STEP_DIM, TEST_DIM


def is_dask(ds: xr.Dataset) -> bool:
    """Whether any variable of ``ds`` is a dask (chunked) array: the analyses then work block by block."""
    return isinstance(ds, xr.Dataset) and any(is_chunked_array(v._data) for v in ds.variables.values())


def chunks_along_test(ds: xr.Dataset) -> tuple[int, ...]:
    """The chunks along ``test`` of the dask variables of ``ds`` (the first chunked variable's; one chunk
    when none is chunked)."""
    for v in ds.variables.values():
        if is_chunked_array(v._data) and TEST_DIM in v.dims:
            return tuple(v.chunks[v.dims.index(TEST_DIM)])
    return (ds.sizes[TEST_DIM],)


def whole_tests(ds: xr.Dataset, chunks: tuple[int, ...] | None = None) -> xr.Dataset:
    """``ds`` with its per-test coordinates loaded and every per-sample variable chunked alike along
    ``test`` (``chunks``, default :func:`chunks_along_test`) and whole along ``step`` (a test is one row)."""
    chunks = chunks or chunks_along_test(ds)
    small = per_test(ds)
    ds = ds.assign_coords({c: small[c] for c in small.variables if c in ds.coords and c not in ds.indexes})
    big = [v for v in ds.data_vars if TEST_DIM in ds[v].dims]
    spec = {TEST_DIM: chunks} | ({STEP_DIM: -1} if STEP_DIM in ds.dims else {})
    return ds.assign({v: ds[v].chunk({d: spec[d] for d in ds[v].dims if d in spec}) for v in big})


def _text_as_objects(block: xr.Dataset, func: Callable[..., xr.Dataset], **kwargs) -> xr.Dataset:
    """``func(block, **kwargs)`` with its text variables as Python strings: dask joins chunks into an array
    of its first chunk's dtype, and a fixed-width text dtype would cut the longer texts of later chunks."""
    out = func(block, **kwargs)
    text = [n for n, v in out.variables.items() if v.dtype.kind in "US" and n not in out.indexes]
    return out.assign({n: out[n].astype(object) for n in text if n in out.data_vars}).assign_coords(
        {n: out[n].astype(object) for n in text if n in out.coords}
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
        # text as objects: a fixed width read from one test would cut the longer texts of the others
        dtype = object if var.dtype.kind in "US" else var.dtype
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

    Returns
    -------
    xarray.Dataset whose per-test variables are dask arrays with the input's chunks along ``test``.
    """
    kwargs = dict(kwargs or {})
    ds = whole_tests(ds)
    rows = [0] if template_rows is None else list(template_rows)
    first = func(ds.isel({TEST_DIM: rows}).compute(), **kwargs)
    index = ds[TEST_DIM].values if TEST_DIM in first.indexes and TEST_DIM in ds.indexes else None
    template = _template(first, tuple(ds.chunks[TEST_DIM]), index)
    out = xr.map_blocks(_text_as_objects, ds, args=(func,), kwargs=kwargs, template=template)
    if keep_coords:  # the same values as the input's: taken from it, not from the blocks
        same = [c for c in first.coords if c in ds.coords and c != TEST_DIM and ds[c].dims == (TEST_DIM,)]
        out = out.assign_coords({c: (TEST_DIM, np.asarray(ds[c].values), first[c].attrs) for c in same})
    return out


__all__ = ["chunks_along_test", "is_dask", "map_tests", "whole_tests"]
