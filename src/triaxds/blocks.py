"""Reading a tests dataset in blocks of whole tests, so that analyses and figures walk through archives
larger than memory (one block in memory at a time, each dask chunk read once), and the per-test states
read that way: the peak stress ratio of every test.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import xarray as xr

from .exceptions import SchemaError
from .schema import STEP_DIM, TEST_DIM

#: bytes of per-sample data read at once when an analysis or a figure walks through a large (lazy) dataset
BLOCK_BYTES = 32 * 2**20


def per_test(ds: xr.Dataset) -> xr.Dataset:
    """The per-test coordinates of a tests dataset, loaded (small), without the per-sample data."""
    keep = [v for v in ds.variables if ds[v].dims == (TEST_DIM,)]
    if not keep:
        return xr.Dataset(coords={TEST_DIM: np.arange(ds.sizes[TEST_DIM])})
    return ds[keep].load()


def iter_test_blocks(ds: xr.Dataset, variables: Sequence[str], *, max_bytes: int | None = None) -> Iterator[xr.Dataset]:
    """Blocks of consecutive tests of ``ds`` with ``variables`` loaded, each about ``max_bytes`` of samples
    (default :data:`BLOCK_BYTES`).

    On a lazy (dask-backed) dataset, e.g. from ``open_archive(path, chunks={})``, only one block is in
    memory at a time, so that an archive larger than memory can be analysed or drawn; a block is made of
    whole dask chunks (the archive's storage chunks of whole records), each read once.
    """
    have = [v for v in variables if v in ds.variables]
    for start, stop in block_bounds(ds, have, max_bytes or BLOCK_BYTES):
        yield ds[have].isel({TEST_DIM: slice(start, stop)}).compute()


def block_bounds(ds: xr.Dataset, variables: Sequence[str], max_bytes: int) -> list[tuple[int, int]]:
    """(start, stop) of the blocks of tests: about ``max_bytes`` of samples each, and, on a dask-backed
    dataset, made of whole chunks along ``test`` (a chunk split between two blocks would be read twice)."""
    n = ds.sizes[TEST_DIM]
    nstep = max(ds.sizes.get(STEP_DIM, 0), 1)
    size = max(1, int(max_bytes // (8 * nstep * max(len(variables), 1))))
    chunks = next(
        (dict(zip(ds[v].dims, ds[v].variable.chunks or ())).get(TEST_DIM) for v in variables if ds[v].variable.chunks),
        None,
    )
    if not chunks:
        return [(a, min(a + size, n)) for a in range(0, n, size)]
    bounds, start, stop = [], 0, 0
    for c in chunks:
        if stop > start and stop - start + c > size:
            bounds.append((start, stop))
            start = stop
        stop += c
    if stop > start:
        bounds.append((start, stop))
    return bounds


#: the variables of :func:`peak_states`: units and long names
PEAK_VARIABLES = {
    "p_peak": ("kPa", "mean effective stress at the peak stress ratio"),
    "q_peak": ("kPa", "deviator stress at the peak stress ratio"),
    "eta_peak": ("1", "peak stress ratio q/p'"),
    "eps_a_peak": ("1", "axial strain at the peak stress ratio"),
}


def peak_states(ds: xr.Dataset) -> xr.Dataset:
    """The state of every test at its largest stress ratio q/p' (samples with p' > 0), read block by block.

    Parameters
    ----------
    ds : tests dataset (``eps_a``, ``q``, ``p``)

    Returns
    -------
    xarray.Dataset on ``test`` with the test coordinates and ``p_peak`` [kPa], ``q_peak`` [kPa],
    ``eta_peak`` [1], ``eps_a_peak`` [1] (NaN for a test without a positive p').
    """
    if TEST_DIM not in ds.dims or not all(v in ds.variables for v in ("eps_a", "q", "p")):
        raise SchemaError("peak_states: expected a tests dataset with eps_a, q and p")
    out: dict[str, list[np.ndarray]] = {k: [] for k in PEAK_VARIABLES}
    for block in iter_test_blocks(ds, ("eps_a", "q", "p")):
        q = np.asarray(block["q"].values, float)
        p = np.asarray(block["p"].values, float)
        eps = np.asarray(block["eps_a"].values, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = np.where((p > 0) & np.isfinite(q), q / p, -np.inf)
        i = np.argmax(eta, axis=1)
        rows = np.arange(eta.shape[0])
        ok = np.isfinite(eta[rows, i])
        for k, arr in (
            ("p_peak", p),
            ("q_peak", q),
            ("eta_peak", np.where(np.isfinite(eta), eta, np.nan)),
            ("eps_a_peak", eps),
        ):
            out[k].append(np.where(ok, arr[rows, i], np.nan))
    coords = per_test(ds)
    data = {
        k: (TEST_DIM, np.concatenate(v) if v else np.empty(0), {"units": u, "long_name": ln})
        for (k, v), (u, ln) in zip(out.items(), PEAK_VARIABLES.values())
    }
    return xr.Dataset(data, coords={c: coords[c] for c in coords.variables if c != TEST_DIM})


__all__ = ["BLOCK_BYTES", "PEAK_VARIABLES", "block_bounds", "iter_test_blocks", "peak_states", "per_test"]
