"""One compiled pass over a batch's records: where each leaves the schema's range, and what the value rules
of :func:`triaxds.schema.validate` need to know of the part before that (and the excess pore pressure of
the result layout, :func:`pore_pressure`, in one pass too).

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
    """Whether a sample is out of ``[lo, hi]`` (``lo`` itself out when ``lo_open``); the bounds are finite
    (:func:`_ranges`), so an infinite sample is out, and NaN (every comparison False) is not."""
    return (v < lo) | (v > hi) | (lo_open & (v == lo))


@njit(cache=True, nogil=True, error_model="numpy")
def _scan_rows(start, stop, records, lo, hi, lo_open, eps_k, q_k, cut, eps_ok, has_value, q_low):
    """Rows ``[start, stop)`` of :func:`scan_records` (outputs written in place).  Array by array along the
    row (each row of each array is contiguous), then eps_a and q over the part before the cut."""
    nk = len(records)
    m = records[0].shape[1]
    for i in range(start, stop):
        c = m
        for k in range(nk):
            row = records[k][i]
            l_, h_, o_ = lo[k], hi[k], lo_open[k]
            bad = False
            for j in range(c):  # no branch: a loop the compiler vectorises; rows are rarely bad
                bad |= _outside(row[j], l_, h_, o_)
            if bad:  # only up to the cut of the arrays before: the first bad sample wins
                for j in range(c):
                    if _outside(row[j], l_, h_, o_):
                        c = j
                        break
        for k in range(nk):
            row = records[k][i]
            for j in range(c):
                if row[j] == row[j]:
                    has_value[i, k] = 1
                    break
        eps = records[eps_k][i]
        ok = True
        gap = False  # a NaN eps_a seen: a finite one after it is a hole
        for j in range(c):
            e = eps[j]
            if e != e:
                gap = True
            elif gap or (j > 0 and e < eps[j - 1]):  # False where eps[j - 1] is NaN (caught as a gap)
                ok = False
                break
        low = np.inf
        if q_k >= 0:
            q = records[q_k][i]
            for j in range(c):
                if q[j] < low:  # False for NaN
                    low = q[j]
        cut[i] = c
        eps_ok[i] = ok
        q_low[i] = low


@njit(cache=True, nogil=True, error_model="numpy")
def _pore_pressure_rows(start, stop, undrained, p0, q, p, u):
    """Rows ``[start, stop)`` of :func:`pore_pressure` (written into ``u``)."""
    for i in range(start, stop):
        for j in range(u.shape[1]):
            if undrained:
                u[i, j] = p0[i] + q[i, j] / 3.0 - p[i, j]
            else:
                u[i, j] = 0.0 if p[i, j] == p[i, j] else np.nan


def pore_pressure(undrained: bool, p0, q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The excess pore pressure u (n, m) [kPa] of :func:`triaxds.models.protocol.excess_pore_pressure` in one
    compiled pass (rows on the threads of :func:`triaxds.parallel.run_chunks`): ``p0 + q/3 - p`` undrained
    (p0 (n,) [kPa]), else 0 where p' is a number and NaN where it is NaN."""
    q = np.asarray(q, dtype=float)
    p = np.asarray(p, dtype=float)
    u = np.empty(p.shape)
    start = np.ascontiguousarray(np.broadcast_to(np.asarray(p0, dtype=float), p.shape[:1]))
    run_chunks(_pore_pressure_rows, p.shape[0], bool(undrained), start, q, p, u)
    return u


@njit(cache=True, nogil=True, error_model="numpy")
def _not_finite_rows(start, stop, records, out):
    """Rows ``[start, stop)`` of :func:`not_finite_rows` (written into ``out``)."""
    for i in range(start, stop):
        bad = False
        for k in range(len(records)):
            row = records[k][i]
            for j in range(row.size):
                bad |= not math.isfinite(row[j])  # no branch: a loop the compiler vectorises
        out[i] = bad


def not_finite_rows(arrays) -> np.ndarray:
    """Per row, whether any of the (n, m) ``arrays`` holds a NaN or an infinity there: bool (n,), in one
    compiled pass (numpy took a pass and an (n, m) temporary per array)."""
    records = tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)
    out = np.empty(records[0].shape[0], dtype=np.bool_)
    run_chunks(_not_finite_rows, out.size, records, out)
    return out


def _ranges(names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower bounds, upper bounds, lower bound excluded) of the registry's range of each name, finite."""
    reg = variables()
    big = np.finfo(float).max  # no bound: the largest float, so that +-inf stays out of range
    lo = np.array([reg.get(k, {}).get("valid_min", -big) for k in names], dtype=float)
    hi = np.array([reg.get(k, {}).get("valid_max", big) for k in names], dtype=float)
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
