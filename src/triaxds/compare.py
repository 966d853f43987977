"""Side-by-side comparison of tests: data against Model-Cu, Model-Ig or any other source.

:func:`compare` pairs every test of a *reference* dataset (measured or DEM tests) with the test of
each *candidate* source (a simulation) that has the same keys -- ``material, Cu, confinement,
drainage`` exactly (floats to a relative 1e-6) and ``e0`` within ``e0_tol`` -- and computes, on a common
axial-strain axis (both curves linearly interpolated onto ``step``-spaced strains spanning the overlap
of their ``eps_a`` ranges), per test and per candidate:

* ``rmse_<v>``: root-mean-square difference of variable ``v`` (``q``, ``p``, ``e``, ``eps_v``, ``u``)
  over the common axis, sqrt(mean((cand - ref)^2));
* ``nrmse_<v>``: ``rmse_<v>`` divided by the *range* (max - min) of the reference curve over the same
  axis (NaN where that range is zero, e.g. ``u`` of a drained test);
* ``peak_q_error`` = q_peak(cand) - q_peak(ref) [kPa], ``peak_q_rel_error`` = that / q_peak(ref),
  ``eps_peak_error`` = eps_a at the candidate's peak - at the reference's peak [1] (peaks on the axis);
* ``cs_q_error``, ``cs_p_error``, ``cs_e_error``: critical-state errors, candidate minus reference of the
  means over the final ``cs_window`` (0.05 = the paper's last 5 % of axial strain) of the common axis.

Every metric is computed over the *common* strain range only.  A candidate that stops before the
reference ends (a simulation that liquefied, a DEM run cut short) is scored on what it covers, and
``overlap_fraction`` says how much of the reference record that is; a test covered by less than
:data:`COMPLETE_OVERLAP` of its strain range is *incomplete* (``complete = 0``) and counts as a failed
prediction in :func:`ranked_table`, whatever its NRMSE over the part it covers.  So is a candidate test
whose simulation flagged it: its ``status`` (:func:`triaxds.drivers.simulate`: liquefied, failed,
runaway) is copied into ``candidate_status`` and any status but ``ok`` makes it incomplete, whatever range
it covers; candidates without a status (measured, DEM) are judged by their range alone.

Signed errors are candidate minus reference.  Reference tests without a match for a candidate have
``matched = 0`` and NaN metrics; they, and candidate tests matching no reference test, are listed in
the attributes ``unmatched_reference_tests`` / ``unmatched_candidate_tests`` and reported with a
warning -- never dropped silently.  The result has no object dtypes and can be written to the archive
group ``/comparison``; :func:`ranked_table` ranks the candidates.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import xarray as xr

from . import blockwise
from .exceptions import SchemaError
from .schema import (
    MATCH_E0_ATOL,
    MATCH_RTOL,
    STEP_DIM,
    TEST_DIM,
    apply_group_cf,
    cf_attrs,
    index_tests,
    key_matches,
    resample,  # the one resampling of a curve onto a strain axis (defined below compare, in schema)
    test_types,
)

#: variables compared when both datasets hold them
VARIABLES = ("q", "p", "e", "eps_v", "u")
DEFAULT_KEYS = ("material", "Cu", "confinement", "drainage", "e0")
#: default e0 tolerance for matching tests [1] (the one rule: :func:`triaxds.schema.key_matches`)
E0_TOL = MATCH_E0_ATOL
#: relative tolerance for matching the other float keys (Cu, confinement) [1]
KEY_RTOL = MATCH_RTOL
#: a candidate covering less than this fraction of the reference's strain range is incomplete (failed)
COMPLETE_OVERLAP = 0.99


class ComparisonWarning(UserWarning):
    """Tests of the reference or a candidate found no partner."""


# ------------------------------------------------------------------------------------------------
# pure metric functions (one each)
# ------------------------------------------------------------------------------------------------
def common_axis(eps_ref, eps_cand, step: float) -> np.ndarray:
    """Axial strains ``lo, lo + step, ..., hi`` (hi included) over the overlap of two strain ranges [1]."""
    lo = max(np.nanmin(eps_ref), np.nanmin(eps_cand))
    hi = min(np.nanmax(eps_ref), np.nanmax(eps_cand))
    if not hi > lo:
        return np.empty(0)
    n = int(np.floor((hi - lo) / step + 1e-9))
    axis = lo + step * np.arange(n + 1)
    if hi - axis[-1] > 1e-9 * step:
        axis = np.append(axis, hi)
    return axis


def rmse(reference, candidate) -> float:
    r"""Root-mean-square error :math:`\sqrt{\overline{(c - r)^2}}` over points where both are finite."""
    d = np.asarray(candidate, float) - np.asarray(reference, float)
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d**2))) if d.size else np.nan


def normalised_rmse(reference, candidate) -> float:
    """RMSE divided by the range (max - min) of the reference; NaN for a flat reference."""
    r = np.asarray(reference, float)
    ok = np.isfinite(r) & np.isfinite(np.asarray(candidate, float))
    if not ok.any():
        return np.nan
    span = float(np.max(r[ok]) - np.min(r[ok]))
    return rmse(reference, candidate) / span if span > 0 else np.nan


def peak(axis, values) -> tuple[float, float]:
    """(maximum value, strain at the maximum) of a curve on ``axis``; the first maximum if tied."""
    v = np.asarray(values, float)
    if not np.isfinite(v).any():
        return np.nan, np.nan
    j = int(np.nanargmax(v))
    return float(v[j]), float(axis[j])


def final_mean(axis, values, window: float) -> float:
    """Mean of a curve over the final ``window`` of axial strain (``axis >= axis[-1] - window``)."""
    v = np.asarray(values, float)
    if axis.size == 0:
        return np.nan
    sel = (axis >= axis[-1] - window - 1e-12) & np.isfinite(v)
    return float(np.mean(v[sel])) if sel.any() else np.nan


# ------------------------------------------------------------------------------------------------
# matching
# ------------------------------------------------------------------------------------------------
def _key_match(ref: xr.Dataset, i: int, cand: xr.Dataset, keys, e0_tol: float) -> np.ndarray:
    mask = np.ones(cand.sizes[TEST_DIM], dtype=bool)
    for k in keys:
        if k not in ref.variables or k not in cand.variables:
            raise SchemaError(
                f"compare: key '{k}' is missing from the {'reference' if k not in ref.variables else 'candidate'}"
            )
        mask &= key_matches(cand[k].values, ref[k].values[i], k, e0_tol=e0_tol)
    return np.flatnonzero(mask)


def _split_sources(candidates) -> list[tuple[str, xr.Dataset]]:
    out: list[tuple[str, xr.Dataset]] = []
    for c in candidates:
        if not isinstance(c, xr.Dataset):
            raise SchemaError(f"compare: candidates must be tests datasets, got {type(c).__name__}")
        if "source" not in c.variables:
            raise SchemaError("compare: a candidate has no 'source' coordinate")
        srcs = list(dict.fromkeys(str(s) for s in c["source"].values))
        for s in srcs:
            sub = c.isel({TEST_DIM: np.flatnonzero(c["source"].values.astype(str) == s)})
            if any(s == name for name, _ in out):
                raise SchemaError(f"compare: candidate source {s!r} is given twice")
            out.append((s, sub))
    return out


# ------------------------------------------------------------------------------------------------
# the comparison
# ------------------------------------------------------------------------------------------------
def _triaxial_compression(ds: xr.Dataset, role: str) -> tuple[xr.Dataset, str]:
    """The triaxial compression tests of ``ds`` and a note naming the others left out ('' when none)."""
    if not isinstance(ds, xr.Dataset) or TEST_DIM not in ds.dims:
        return ds, ""
    types = test_types(ds)
    other = types != "triaxial_compression"
    if not other.any():
        return ds, ""
    if other.all():
        raise SchemaError(
            f"compare: the {role} holds no triaxial compression test (test types: "
            f"{sorted(set(types.tolist()))}); compare scores triaxial compression curves"
        )
    ids = np.asarray(ds["test_id"].values).astype(str)[other]
    note = f"{role}: {int(other.sum())} test(s) of other types left out ({', '.join(ids[:10])})"
    return ds.isel({TEST_DIM: np.flatnonzero(~other)}), note


def compare(
    reference: xr.Dataset,
    *candidates: xr.Dataset,
    step: float = 0.001,
    keys=DEFAULT_KEYS,
    e0_tol: float = E0_TOL,
    cs_window: float = 0.05,
    variables=VARIABLES,
) -> xr.Dataset:
    """Compare each candidate source with the reference tests, test by test.

    Parameters
    ----------
    reference : tests dataset (schema ``triaxds-1.1``), e.g. measured or DEM tests; its triaxial compression
        tests are compared (tests of other types, in it or in the candidates, are named in ``left_out``)
    *candidates : tests datasets; each distinct ``source`` value in them is one candidate
    step : spacing of the common axial-strain axis [1]
    keys : test coordinates that pair tests (floats: ``e0`` within ``e0_tol``, others to 1e-6 relative)
    e0_tol : tolerance on the initial void ratio [1]
    cs_window : final axial-strain window of the critical-state means [1] (0.05, as the paper)
    variables : sample variables to compare where both tests hold them

    Returns
    -------
    xarray.Dataset on dimensions ``test`` (the reference tests, with their keys as coordinates) and
    ``candidate`` (source names): ``matched``, ``candidate_test_id``, ``candidate_status``, ``n_points``,
    ``eps_overlap``, ``overlap_fraction``, ``complete``,
    ``rmse_<v>``, ``nrmse_<v>`` for each compared variable, ``peak_q_error``, ``peak_q_rel_error``,
    ``eps_peak_error``, ``cs_q_error``, ``cs_p_error``, ``cs_e_error``; every variable with units and
    long_name.  Attributes list unmatched tests and state the normalisation.  Of tests in several dask
    chunks along ``test`` the result is lazy, computed chunk by chunk of the reference
    (:func:`_compare_blockwise`; one chunk: in memory, :func:`triaxds.blockwise.in_chunks`).

    Raises
    ------
    SchemaError
        no candidates, a missing key, a non-positive step.
    """
    _check_compare_inputs(reference, candidates, step)
    reference, cands, left_out = _compared_tests(reference, candidates)
    names = [n for n, _ in cands]
    variables = [v for v in variables if v in reference.data_vars]
    if blockwise.in_chunks(reference) or any(blockwise.in_chunks(c) for _, c in cands):  # chunk by chunk, lazy
        return _compare_blockwise(reference, cands, left_out, variables, keys, e0_tol, step, cs_window)
    table = _PairTable(reference.sizes[TEST_DIM], names, variables)
    ref_ids = [str(x) for x in reference["test_id"].values]
    for c, (name, cand) in enumerate(cands):
        for i in range(len(ref_ids)):
            j = _pair(reference, i, cand, name, keys, e0_tol, table)
            if j is not None:
                table.cand_id[i, c] = str(cand["test_id"].values[j])
                table.cand_status[i, c] = str(cand["status"].values[j]) if "status" in cand.variables else ""
                _compare_pair(reference, i, cand, j, c, name, variables, step, cs_window, table)
    unmatched_cand = _unmatched_candidates(cands, table)
    ds = _assemble(reference, names, table, variables)
    ds.attrs = _comparison_attrs(reference, names, keys, e0_tol, step, cs_window, table, unmatched_cand)
    if left_out:
        ds.attrs["left_out"] = left_out
    _warn_unmatched(ds, table, unmatched_cand)
    return ds


class _PairTable:
    """The (reference test, candidate) arrays of :func:`compare`, filled pair by pair, and what did not pair."""

    ERRORS = (
        "peak_q_error",
        "peak_q_rel_error",
        "eps_peak_error",
        "cs_q_error",
        "cs_p_error",
        "cs_e_error",
        "eps_overlap",
        "overlap_fraction",
    )

    def __init__(self, nt: int, names: list[str], variables: list[str]):
        nc = len(names)
        shape = (nt, nc)
        self.res = {f"{m}_{v}": np.full(shape, np.nan) for m in ("rmse", "nrmse") for v in variables}
        self.res.update({k: np.full(shape, np.nan) for k in self.ERRORS})
        self.matched = np.zeros(shape, np.int8)
        self.npts = np.zeros(shape, np.int64)
        self.cand_id = np.full(shape, "", dtype=object)
        self.cand_status = np.full(shape, "", dtype=object)
        self.unmatched_ref: dict[str, list[str]] = {n: [] for n in names}
        self.used: dict[str, set] = {n: set() for n in names}
        self.ambiguous: list[str] = []


def _check_compare_inputs(reference, candidates, step: float) -> None:
    """Raise :class:`SchemaError` for no candidates, a non-positive strain ``step`` [1] or a reference that is
    not a tests dataset."""
    if not candidates:
        raise SchemaError("compare: give at least one candidate dataset")
    if not step > 0:
        raise SchemaError(f"compare: step must be positive, got {step}")
    if not isinstance(reference, xr.Dataset) or TEST_DIM not in reference.dims:
        raise SchemaError("compare: the reference must be a tests dataset with a 'test' dimension")


def _compared_tests(reference: xr.Dataset, candidates) -> tuple[xr.Dataset, list[tuple[str, xr.Dataset]], str]:
    """(the reference's triaxial compression tests, the candidates' by source, the note of the tests of
    other types left out, '' when none): the metrics are those of triaxial compression curves."""
    reference, left_out = _triaxial_compression(reference, "reference")
    kept = [_triaxial_compression(c, "candidate") for c in candidates]
    note = "; ".join(x for x in [left_out] + [w for _, w in kept] if x)
    return reference, _split_sources(tuple(c for c, _ in kept)), note


def _unmatched_candidates(cands: list[tuple[str, xr.Dataset]], table: _PairTable) -> dict[str, list[str]]:
    """The test ids of each candidate source that no reference test paired with."""
    return {
        n: [str(cand["test_id"].values[j]) for j in range(cand.sizes[TEST_DIM]) if j not in table.used[n]]
        for n, cand in cands
    }


def _pair(reference, i: int, cand, name: str, keys, e0_tol: float, table: _PairTable) -> int | None:
    """The candidate test paired with reference test ``i`` (the nearest e0 among those with its keys;
    a tie is recorded as ambiguous), or None."""
    ref_id = str(reference["test_id"].values[i])
    hits = _key_match(reference, i, cand, keys, e0_tol)
    if hits.size == 0:
        table.unmatched_ref[name].append(ref_id)
        return None
    if hits.size > 1:
        d = (
            np.abs(cand["e0"].values[hits].astype(float) - float(reference["e0"].values[i]))
            if "e0" in keys
            else np.zeros(hits.size)
        )
        order = np.argsort(d, kind="stable")
        if d.size > 1 and d[order[0]] == d[order[1]]:
            table.ambiguous.append(f"{ref_id} -> {name}: {[str(cand['test_id'].values[h]) for h in hits]}")
        hits = hits[order]
    j = int(hits[0])
    table.used[name].add(j)
    return j


def _pair_axis(n_ref: int, n_cand: int, eps_ref, eps_cand, step: float) -> tuple[str, np.ndarray]:
    """('', the common strain axis) of a pair whose records have ``n_ref`` and ``n_cand`` finite strains
    (``eps_*``: the strains, or their least and largest), or (the note of a pair that cannot be compared:
    ``" (no samples)"``, ``" (no strain overlap)"``, an empty axis)."""
    if not (n_ref >= 2 and n_cand >= 2):
        return " (no samples)", np.empty(0)
    axis = common_axis(eps_ref, eps_cand, step)
    return ("" if axis.size >= 2 else " (no strain overlap)"), axis


def _compare_pair(reference, i: int, cand, j: int, c: int, name: str, variables, step, cs_window, table) -> None:
    """The metrics of one pair on their common strain axis: RMSE and NRMSE of each variable, the peak
    of q and the critical-state means over the final ``cs_window`` of strain."""
    ref_id = str(reference["test_id"].values[i])
    eps_r = np.asarray(reference["eps_a"].values[i], float)
    eps_c = np.asarray(cand["eps_a"].values[j], float)
    note, axis = _pair_axis(np.isfinite(eps_r).sum(), np.isfinite(eps_c).sum(), eps_r, eps_c, step)
    if note:
        table.unmatched_ref[name].append(ref_id + note)
        return
    res = table.res
    table.matched[i, c] = 1
    table.npts[i, c] = axis.size
    res["eps_overlap"][i, c] = axis[-1] - axis[0]
    span = float(np.nanmax(eps_r) - np.nanmin(eps_r))
    res["overlap_fraction"][i, c] = min((axis[-1] - axis[0]) / span, 1.0) if span > 0 else np.nan
    curves = {}
    for v in variables:
        if v not in cand.data_vars:
            continue
        r = resample(eps_r, reference[v].values[i], axis)
        cv = resample(eps_c, cand[v].values[j], axis)
        curves[v] = (r, cv)
        res[f"rmse_{v}"][i, c] = rmse(r, cv)
        res[f"nrmse_{v}"][i, c] = normalised_rmse(r, cv)
    if "q" in curves:
        (qr, epr), (qc, epc) = peak(axis, curves["q"][0]), peak(axis, curves["q"][1])
        res["peak_q_error"][i, c] = qc - qr
        res["peak_q_rel_error"][i, c] = (qc - qr) / qr if qr else np.nan
        res["eps_peak_error"][i, c] = epc - epr
    for v in ("q", "p", "e"):
        if v in curves:
            res[f"cs_{v}_error"][i, c] = final_mean(axis, curves[v][1], cs_window) - final_mean(
                axis, curves[v][0], cs_window
            )


def _comparison_attrs(reference, names, keys, e0_tol, step, cs_window, table: _PairTable, unmatched_cand) -> dict:
    """The comparison's attributes: what was compared, how, and what did not pair."""
    return {
        "triaxds_kind": "comparison",
        "title": "comparison of tests with candidate sources",
        "reference_sources": ",".join(dict.fromkeys(str(s) for s in reference["source"].values)),
        "candidates": ",".join(names),
        "keys": ",".join(keys),
        "e0_tolerance": float(e0_tol),
        "strain_step": float(step),
        "cs_window": float(cs_window),
        "normalisation": "nrmse = rmse / (max - min) of the reference curve over the common strain axis",
        "complete_overlap": float(COMPLETE_OVERLAP),
        "scoring": (
            "metrics over the common strain range only; a candidate covering less than complete_overlap of "
            "the reference's strain range, or whose simulation status is not ok, is incomplete (stopped early) "
            "and ranked as failed"
        ),
        "common_axis": "eps_a from max(start) to min(end) of the two tests, spacing strain_step, linear interpolation",
        "sign": "errors are candidate minus reference",
        "unmatched_reference_tests": "; ".join(f"{n}: {', '.join(v)}" for n, v in table.unmatched_ref.items() if v),
        "unmatched_candidate_tests": "; ".join(f"{n}: {', '.join(v)}" for n, v in unmatched_cand.items() if v),
        "ambiguous_matches": "; ".join(table.ambiguous),
    }


def _warn_unmatched(ds: xr.Dataset, table: _PairTable, unmatched_cand) -> None:
    """A ComparisonWarning for tests without a partner and for ambiguous pairs."""
    n_ur = sum(len(v) for v in table.unmatched_ref.values())
    n_uc = sum(len(v) for v in unmatched_cand.values())
    if n_ur or n_uc:
        warnings.warn(
            f"compare: {n_ur} reference test/candidate pair(s) without a match "
            f"({ds.attrs['unmatched_reference_tests'] or 'none'}); {n_uc} candidate test(s) matching no "
            f"reference test ({ds.attrs['unmatched_candidate_tests'] or 'none'})",
            ComparisonWarning,
            stacklevel=3,
        )
    if table.ambiguous:
        warnings.warn(
            f"compare: ambiguous matches, the first was used: {ds.attrs['ambiguous_matches']}",
            ComparisonWarning,
            stacklevel=3,
        )


def _assemble(reference, names, table: _PairTable, variables) -> xr.Dataset:
    # units and long names come from the registry (data_schema/triaxds-1.1-groups.json, apply_group_cf)
    dims = (TEST_DIM, "candidate")
    res, matched = table.res, table.matched
    status = np.asarray(table.cand_status, dtype=str)
    # a candidate test its simulation flagged (liquefied, failed, runaway) failed, whatever range it covers
    covered = np.nan_to_num(res["overlap_fraction"]) >= COMPLETE_OVERLAP
    data = {
        "matched": (dims, matched),
        "candidate_test_id": (dims, np.asarray(table.cand_id, dtype=str)),
        "candidate_status": (dims, status),
        "n_points": (dims, table.npts),
        "eps_overlap": (dims, res["eps_overlap"]),
        "overlap_fraction": (dims, res["overlap_fraction"]),
        "complete": (
            dims,
            (covered & np.isin(status, ("ok", ""))).astype(np.int8) * matched,
            {"threshold": float(COMPLETE_OVERLAP)},
        ),
    }
    for v in variables:
        data[f"rmse_{v}"] = (dims, res[f"rmse_{v}"])
        data[f"nrmse_{v}"] = (dims, res[f"nrmse_{v}"])
    for k in ("peak_q_error", "peak_q_rel_error", "eps_peak_error", "cs_q_error", "cs_p_error", "cs_e_error"):
        data[k] = (dims, res[k])
    coords: dict[str, tuple] = {"candidate": ("candidate", np.asarray(names, dtype=str))}
    for k in ("test_id", "material", "source", "Cu", "confinement", "drainage", "e0"):
        if k in reference.variables:
            vals = reference[k].values
            vals = vals.astype(str) if vals.dtype.kind in "OUS" else vals.astype(float)
            coords[k if k != "source" else "reference_source"] = (TEST_DIM, vals, cf_attrs(k))
    out = index_tests(xr.Dataset(data, coords=coords))  # sel(test=<reference test_id>)
    return apply_group_cf(out, "comparison")


# ------------------------------------------------------------------------------------------------
# dask-chunked tests: chunk by chunk
# ------------------------------------------------------------------------------------------------
#: prefix of the variables of the candidate tests paired with the reference tests, row by row
_PAIRED = "paired_"


def _paired_name(c: int, v: str) -> str:
    return f"{_PAIRED}{c}_{v}"


def _compare_block(block: xr.Dataset, *, names, variables, step, cs_window) -> xr.Dataset:
    """The comparison of one chunk of reference tests with the candidate tests paired with them row by row
    (variables ``paired_<c>_<v>``, ``paired_<c>_test_id`` and ``paired_<c>_status`` '' where unpaired):
    :func:`compare`'s metrics of
    every pair (:func:`_compare_pair`), assembled as :func:`compare` does."""
    ref = block.drop_vars([v for v in block.variables if str(v).startswith(_PAIRED)])
    table = _PairTable(ref.sizes[TEST_DIM], names, variables)
    for c, name in enumerate(names):
        pre, dim = _paired_name(c, ""), _paired_name(c, "step")
        cand = xr.Dataset(
            {
                str(v)[len(pre) :]: block[v].rename({dim: STEP_DIM})
                for v in block.data_vars
                if str(v).startswith(pre) and dim in block[v].dims
            }
        )
        ids = np.asarray(block[_paired_name(c, "test_id")].values).astype(str)
        status = np.asarray(block[_paired_name(c, "status")].values).astype(str)
        for i in np.flatnonzero(ids != "").tolist():
            table.cand_id[i, c] = ids[i]
            table.cand_status[i, c] = status[i]
            _compare_pair(ref, i, cand, i, c, name, variables, step, cs_window, table)
    return _assemble(ref, names, table, variables)


def _strain_spans(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(finite strains, least, largest strain) of every test's record: one pass over ``eps_a``."""
    eps = ds["eps_a"].transpose(TEST_DIM, ...)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a test without samples: NaN span, 0 strains
        spans = xr.Dataset({"n": eps.notnull().sum(STEP_DIM), "lo": eps.min(STEP_DIM), "hi": eps.max(STEP_DIM)})
        spans = spans.compute()
    return spans["n"].values, spans["lo"].values, spans["hi"].values


def _paired_candidates(ref: xr.Dataset, cands, keys, e0_tol: float, table: _PairTable, variables, step) -> xr.Dataset:
    """The candidate tests paired with the reference tests (``_pair`` on the per-test coordinates and
    :func:`_pair_axis` on the strain spans, in the client, noting what :func:`compare` notes), row by row
    with the reference (lazy: gathered chunk by chunk): ``paired_<c>_<v>`` on (``test``,
    ``paired_<c>_step``) and ``paired_<c>_test_id`` ('' where unpaired)."""
    out = {}
    n_r, lo_r, hi_r = _strain_spans(ref)
    small_ref = blockwise.per_test(ref)
    for c, (name, cand) in enumerate(cands):
        small = blockwise.per_test(cand)
        n_c, lo_c, hi_c = _strain_spans(cand)
        rows = np.full(ref.sizes[TEST_DIM], -1)
        for i in range(rows.size):
            j = _pair(small_ref, i, small, name, keys, e0_tol, table)
            rows[i] = -1 if j is None else j
            if j is not None:
                note, _ = _pair_axis(n_r[i], n_c[j], [lo_r[i], hi_r[i]], [lo_c[j], hi_c[j]], step)
                if note:
                    table.unmatched_ref[name].append(str(small_ref["test_id"].values[i]) + note)
        have = [v for v in ("eps_a", *variables) if v in cand.data_vars]
        taken = cand[have].isel({TEST_DIM: np.maximum(rows, 0)}).drop_vars(list(cand.coords), errors="ignore")
        dim = _paired_name(c, "step")
        for v in have:
            out[_paired_name(c, v)] = taken[v].transpose(TEST_DIM, ...).rename({STEP_DIM: dim}).variable
        ids = np.asarray(small["test_id"].values).astype(str)
        out[_paired_name(c, "test_id")] = xr.Variable(TEST_DIM, np.where(rows >= 0, ids[np.maximum(rows, 0)], ""))
        status = (
            np.asarray(small["status"].values).astype(str) if "status" in small.variables else np.full(ids.size, "")
        )
        out[_paired_name(c, "status")] = xr.Variable(TEST_DIM, np.where(rows >= 0, status[np.maximum(rows, 0)], ""))
    return xr.Dataset(out)


def _compare_blockwise(reference, cands, left_out: str, variables, keys, e0_tol, step, cs_window) -> xr.Dataset:
    """:func:`compare` of dask-chunked tests, lazy: the tests are paired in the client from their per-test
    coordinates and strain spans (one pass over ``eps_a``), each reference chunk is compared with its
    partners by :func:`_compare_block`; the attributes and warnings are those of the in-memory path."""
    ref_small = blockwise.per_test(reference)
    names = [n for n, _ in cands]
    table = _PairTable(reference.sizes[TEST_DIM], names, variables)
    paired = _paired_candidates(reference, cands, keys, e0_tol, table, variables, step)
    both = reference.drop_indexes(TEST_DIM, errors="ignore").assign(paired.variables)
    both = both.chunk({TEST_DIM: blockwise.chunks_along_test(reference)})
    kwargs = {"names": names, "variables": variables, "step": step, "cs_window": cs_window}
    ids = np.asarray(ref_small["test_id"].values).astype(str)
    ds = blockwise.map_tests(_compare_block, both, kwargs=kwargs, keep_coords=False, index=ids)
    unmatched_cand = _unmatched_candidates([(n, blockwise.per_test(c)) for n, c in cands], table)
    ds.attrs = _comparison_attrs(ref_small, names, keys, e0_tol, step, cs_window, table, unmatched_cand)
    if left_out:
        ds.attrs["left_out"] = left_out
    _warn_unmatched(ds, table, unmatched_cand)
    return ds


# ------------------------------------------------------------------------------------------------
# ranking
# ------------------------------------------------------------------------------------------------
#: the score of a reference test that a candidate failed (stopped early) or did not predict: an NRMSE of 1,
#: an error as large as the data's range, so that a failure never ranks as a good score
FAILED_SCORE = 1.0


def ranked_table(comparison: xr.Dataset) -> pd.DataFrame:
    """Rank the candidates of a :func:`compare` result (best first).

    Columns: ``n_matched``, ``n_unmatched`` (reference tests the candidate has no test for); ``n_failed``,
    the matched tests the candidate did not complete (it covers less
    than :data:`COMPLETE_OVERLAP` of the reference's strain range: stopped early, e.g. liquefied);
    ``min_overlap`` (smallest overlap fraction); ``nrmse_q`` and ``nrmse_vol`` (mean over the *complete*
    tests of the normalised RMSE of q and of the volumetric variable -- e where both hold it, else eps_v,
    and u for undrained tests), ``abs_peak_q_rel_error``, ``abs_eps_peak_error``, ``abs_cs_q_error`` [kPa],
    ``abs_cs_e_error`` (complete tests); ``score_complete`` = mean of ``nrmse_q`` and ``nrmse_vol`` (the
    complete tests only); ``score``, the mean over *every* reference test of its score (the mean of its
    two NRMSEs), where a test the candidate failed or did not predict scores :data:`FAILED_SCORE` (an
    error the size of the data's range); and ``status``.  Candidates are ranked by ``score``: ``rank`` 1
    is the best score.  An early stop is a failure, not a good score over a short range, and a candidate
    is not ranked above another for predicting fewer tests.
    """
    if "candidate" not in comparison.dims:
        raise SchemaError("ranked_table: not a comparison dataset (no 'candidate' dimension)")
    rows = []
    undrained = (
        (comparison["drainage"].values.astype(str) == "undrained")
        if "drainage" in comparison.coords
        else np.zeros(comparison.sizes[TEST_DIM], bool)
    )
    for c, name in enumerate(comparison["candidate"].values.astype(str)):
        matched = comparison["matched"].values[:, c] == 1
        complete = (comparison["complete"].values[:, c] == 1) if "complete" in comparison else matched
        m = matched & complete

        def col(var, c=c, m=m):
            return comparison[var].values[:, c] if var in comparison else np.full(m.size, np.nan)

        vol = col("nrmse_e").copy()
        vol = np.where(np.isfinite(vol), vol, col("nrmse_eps_v"))
        vol = np.where(undrained, col("nrmse_u"), vol)

        def mean(a, m=m):
            a = np.asarray(a, float)[m]
            a = a[np.isfinite(a)]
            return float(np.mean(a)) if a.size else np.nan

        nq, nv = mean(col("nrmse_q")), mean(vol)
        parts = [x for x in (nq, nv) if np.isfinite(x)]
        both = np.vstack([np.asarray(col("nrmse_q"), float), np.asarray(vol, float)])
        n_fin = np.isfinite(both).sum(axis=0)
        per_test = np.where(m & (n_fin > 0), np.nansum(both, axis=0) / np.maximum(n_fin, 1), FAILED_SCORE)
        n_failed = int((matched & ~complete).sum())
        ov = np.asarray(col("overlap_fraction"), float)[matched]
        rows.append(
            {
                "candidate": name,
                "n_matched": int(matched.sum()),
                "n_unmatched": int((~matched).sum()),
                "n_failed": n_failed,
                "min_overlap": float(np.nanmin(ov)) if np.isfinite(ov).any() else np.nan,
                "nrmse_q": nq,
                "nrmse_vol": nv,
                "abs_peak_q_rel_error": mean(np.abs(col("peak_q_rel_error"))),
                "abs_eps_peak_error": mean(np.abs(col("eps_peak_error"))),
                "abs_cs_q_error": mean(np.abs(col("cs_q_error"))),
                "abs_cs_e_error": mean(np.abs(col("cs_e_error"))),
                "score_complete": float(np.mean(parts)) if parts else np.nan,
                "score": float(np.mean(per_test)) if per_test.size else np.nan,
                "status": _ranked_status(n_failed, comparison, c, matched & ~complete),
            }
        )
    table = pd.DataFrame(rows)
    table = table.sort_values("score", na_position="last", kind="stable").reset_index(drop=True)
    table.insert(0, "rank", np.arange(1, len(table) + 1))
    return table


def _ranked_status(n_failed: int, comparison: xr.Dataset, c: int, failed: np.ndarray) -> str:
    """The ``status`` of a candidate in :func:`ranked_table`: ``"ok"``, or how many tests it failed, with the
    count of each simulation status among them (``candidate_status``) where it has one."""
    if not n_failed:
        return "ok"
    words = comparison["candidate_status"].values[:, c][failed].astype(str) if "candidate_status" in comparison else []
    counts = {w: int((np.asarray(words) == w).sum()) for w in dict.fromkeys(words) if w not in ("", "ok")}
    kinds = f" ({', '.join(f'{k} {w}' for w, k in counts.items())})" if counts else ""
    return f"FAILED: {n_failed} test(s) stopped early{kinds}"


__all__ = [
    "COMPLETE_OVERLAP",
    "DEFAULT_KEYS",
    "E0_TOL",
    "FAILED_SCORE",
    "KEY_RTOL",
    "VARIABLES",
    "ComparisonWarning",
    "common_axis",
    "compare",
    "final_mean",
    "normalised_rmse",
    "peak",
    "ranked_table",
    "resample",
    "rmse",
]
