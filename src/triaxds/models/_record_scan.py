"""One compiled pass over a batch's records: where each leaves the schema's range, and what the value rules
of :func:`triaxds.schema.validate` need to know of the part before that.

:func:`scan_records` reads every sample of every (n, m) array of a result once, row by row (numba,
``nogil``, rows on :func:`triaxds.parallel.run_chunks`'s threads), and returns per row

* ``cut`` -- the first sample at which any array is infinite or outside ``[valid_min, valid_max]`` of the
  schema registry (``valid_min`` excluded where the registry says ``exclusive_min``); ``m`` when none.
  NaN is padding, never out of range;

and, over the samples before ``cut`` (the record once it is cut there):

* ``eps_ok`` -- eps_a never decreases between two adjacent samples and is NaN only as trailing padding
  (the monotonic rule of a test that is not triaxial extension);
* ``has_value`` (n, k) -- each array holds at least one finite value;
* ``q_low`` -- the lowest finite q (+inf when none).

:func:`scan_reference` computes the same with numpy, array by array: the tests compare the two.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..parallel import run_chunks
from ..schema import variables

__all__: list[str] = []  # private module: used by triaxds.models.protocol


@njit(cache=True, nogil=True, error_model="numpy")
def _outside(v, lo, hi, lo_open) -> bool:
    """Whether a sample is infinite or out of ``[lo, hi]`` (``lo`` itself out when ``lo_open``); NaN is not."""
    if v != v:
        return False
    return math.isinf(v) or v > hi or v < lo or (lo_open and v <= lo)


@njit(cache=True, nogil=True, error_model="numpy")
def _scan_rows(start, stop, records, lo, hi, lo_open, eps_k, q_k, cut, eps_ok, has_value, q_low):
    """Rows ``[start, stop)`` of :func:`scan_records` (outputs written in place)."""
    nk = len(records)
    m = records[0].shape[1]
    for i in range(start, stop):
        c = m
        ok = True
        gap = False  # a NaN eps_a seen: a finite one after it is a hole
        prev = np.nan
        low = np.inf
        for j in range(m):
            bad = False
            for k in range(nk):
                if _outside(records[k][i, j], lo[k], hi[k], lo_open[k]):
                    bad = True
                    break
            if bad:
                c = j
                break
            for k in range(nk):
                if records[k][i, j] == records[k][i, j]:
                    has_value[i, k] = 1
            e = records[eps_k][i, j]
            if e != e:
                gap = True
            elif gap or e < prev:  # prev is NaN (never smaller) after a NaN or at the start
                ok = False
            prev = e
            if q_k >= 0:
                q = records[q_k][i, j]
                if q < low:  # False for NaN
                    low = q
        cut[i] = c
        eps_ok[i] = ok
        q_low[i] = low


def _ranges(names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower bounds, upper bounds, lower bound excluded) of the registry's range of each name (+-inf: none)."""
    reg = variables()
    lo = np.array([reg.get(k, {}).get("valid_min", -np.inf) for k in names], dtype=float)
    hi = np.array([reg.get(k, {}).get("valid_max", np.inf) for k in names], dtype=float)
    lo_open = np.array([bool(reg.get(k, {}).get("exclusive_min")) for k in names])
    return lo, hi, lo_open


def scan_records(arrays: dict[str, np.ndarray]) -> dict:
    """The module docstring's per-row results of the (n, m) ``arrays`` (names of the schema registry, with
    ``eps_a``; ``q`` where the result has it), in one compiled pass.

    Returns
    -------
    dict with ``names`` (the order of ``has_value``'s columns), ``cut`` (n,) int, ``eps_ok`` (n,) bool,
    ``has_value`` (n, k) bool, ``q_low`` (n,) [kPa]
    """
    names = list(arrays)
    records = tuple(np.ascontiguousarray(arrays[k], dtype=float) for k in names)
    n = records[0].shape[0]
    lo, hi, lo_open = _ranges(names)
    cut = np.empty(n, dtype=np.int64)
    eps_ok = np.empty(n, dtype=np.bool_)
    has_value = np.zeros((n, len(names)), dtype=np.uint8)
    q_low = np.empty(n)
    q_k = names.index("q") if "q" in names else -1
    run_chunks(_scan_rows, n, records, lo, hi, lo_open, names.index("eps_a"), q_k, cut, eps_ok, has_value, q_low)
    return {"names": names, "cut": cut, "eps_ok": eps_ok, "has_value": has_value.astype(bool), "q_low": q_low}


def scan_reference(arrays: dict[str, np.ndarray]) -> dict:
    """:func:`scan_records` with numpy, array by array (several passes; for the tests)."""
    names = list(arrays)
    lo, hi, lo_open = _ranges(names)
    a = {k: np.asarray(v, dtype=float) for k, v in arrays.items()}
    n, m = a["eps_a"].shape
    with np.errstate(invalid="ignore"):
        bad = np.zeros((n, m), dtype=bool)
        for k, l_, h, o in zip(names, lo, hi, lo_open):
            bad |= np.isinf(a[k]) | (a[k] > h) | (a[k] < l_) | ((a[k] <= l_) if o else False)
    cut = np.where(bad.any(axis=1), np.argmax(bad, axis=1), m)
    before = np.arange(m)[None, :] < cut[:, None]
    eps = np.where(before, a["eps_a"], np.nan)
    have = np.isfinite(eps)
    last = np.where(have.any(axis=1), m - 1 - np.argmax(have[:, ::-1], axis=1), -1)
    hole = (~have & (np.arange(m)[None, :] < last[:, None])).any(axis=1)
    with np.errstate(invalid="ignore"):
        down = (np.diff(eps, axis=1) < 0).any(axis=1)
    has_value = np.stack([(np.isfinite(a[k]) & before).any(axis=1) for k in names], axis=1)
    q = np.where(before & np.isfinite(a["q"]), a["q"], np.inf) if "q" in a else np.full((n, m), np.inf)
    return {"names": names, "cut": cut, "eps_ok": ~hole & ~down, "has_value": has_value, "q_low": q.min(axis=1)}
