"""Compiled window statistics of the critical-state extraction, for all tests at once.

:func:`window_stats` computes, for every test (a row of the (test, step) arrays), exactly what
:func:`triaxds.critical_state.window_critical_state` computes with numpy for one test: the final
window of axial strain, its means and standard deviations (``np.nanmean``, ``np.nanstd(ddof=1)``), and the
Theil-Sen slopes with their robust standard errors (:func:`triaxds.critical_state.theil_sen_slope`:
median of the pairwise slopes, windows of more than :data:`MAX_POINTS` points averaged into that many
consecutive bins).
The arithmetic follows numpy's, operation for operation -- its pairwise summation (8 accumulators,
blocks of 128), the bin sums in index order, the median of an even count as (a + b) / 2 -- so the values
agree with the per-test reference to rounding (tests/test_critical_state_batch.py checks them within a
bound derived from the arithmetic, since numpy's own summation order depends on its version and the
processor) and the flags agree exactly unless a statistic lies within rounding of its threshold.

The estimator (issue 26).  Theil-Sen over k points takes the median of k (k - 1) / 2 pair slopes
(Theil 1950, *Indag. Math.* 12, 85-91; Sen 1968, *J. Am. Stat. Assoc.* 63, 1379-1389, whose form drops
the pairs of equal x); over windows of up to 200 points it was about 90 % of the extraction.  The window is
now averaged into at most :data:`MAX_POINTS` = 64 consecutive bins before the pairs are formed, so a
window costs at most 2,016 pairs.  What that keeps and what it gives up:

* Efficiency: for a straight line with independent noise, the bin means of b points have variance
  sigma^2 / b at b times the spacing, so the slope's variance is unchanged to first order (the
  Theil-Sen slope of bin means is as precise as that of the points); only the curvature within a
  bin of 0.05 / 64 of axial strain is averaged away.
* Robustness: the breakdown point of Theil-Sen is 1 - 1/sqrt(2) = 29.3 % of its points (Rousseeuw &
  Leroy 1987, *Robust Regression and Outlier Detection*, Wiley, ch. 2), here of the bins.  A bin mean
  is not robust, so isolated wild points spoil one bin each: of a window of k > 64 samples at least
  29.3 % x 64 / k of the samples (21 % at k = 90, 9 % at k = 200) must be outliers to carry the slope
  away, against 29.3 % before for k <= 200.  Windows of up to 64 samples (the DEM campaign's 21, the
  GrainLearning and Bio-Bio undrained records) are unchanged.
* Flags: the previous estimator (all pairs of up to 200 points, kept as the reference
  ``theil_sen_slope(x, y)``) gives the same flags (the verdict and each criterion) on the datasets the
  test-suite extracts critical states from: the DEM campaign, GrainLearning, Bio-Bio and simulated
  Model-Cu, Model-Ig and NorSand programmes (tests/test_critical_state_estimator.py).  Where a change
  lies within a fraction of a standard error of its limit the two can disagree: 2 of the 400 verdicts
  of tests/test_critical_state_batch.py's synthetic records (noise up to 5 % of q), 382 of the 10,000
  of benchmarks/bench_theil_sen.py, each within 1 standard error.  Cheaper estimators that are not
  Theil-Sen do worse: the median of the slopes at the fixed lag k / 2 (Theil's abbreviated method, O(k))
  changes 3 of the 18 verdicts of the shipped DEM campaign, whose margins are down to 0.02 standard errors.

The kernel works on a range of tests (``nogil``) and :func:`triaxds.parallel.run_chunks` runs it over
chunks of tests on all cores.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .parallel import run_chunks

#: outcome codes of a test's window (the degenerate cases of window_critical_state, in its order)
OK, NO_SAMPLES, SHORT_RECORD, NO_FINITE_STRESS, TOO_FEW = 0, 1, 2, 3, 4
#: the variables, in the order of the output columns
VARIABLES = ("q", "p", "e", "eta")
#: Theil-Sen works on at most this many bin means per window (O(n^2) pairs; module docstring for why 64)
MAX_POINTS = 64

_PW_BLOCKSIZE = 128


@njit(cache=True, nogil=True)
def _block_sum(a, lo, n):
    """numpy's sum of a block of at most 128 values: 8 accumulators, combined in pairs, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise_sum(a, lo, n):
    """numpy's pairwise summation of a[lo:lo + n] (``np.add.reduce`` of a contiguous float64 array):
    halves (the first a multiple of 8) down to blocks of 128.  numpy recurses; this walks the same tree
    with an explicit stack (numba's on-disk cache cannot hold a recursive function)."""
    if n <= _PW_BLOCKSIZE:
        return _block_sum(a, lo, n)
    t_lo = np.empty(192, np.int64)
    t_n = np.empty(192, np.int64)  # -1: add the two sums on top of the value stack
    vals = np.empty(96)
    nt, nv = 1, 0
    t_lo[0], t_n[0] = lo, n
    while nt > 0:
        nt -= 1
        lo_k, k = t_lo[nt], t_n[nt]
        if k < 0:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
        elif k <= _PW_BLOCKSIZE:
            vals[nv] = _block_sum(a, lo_k, k)
            nv += 1
        else:
            k2 = k // 2
            k2 -= k2 % 8
            t_lo[nt], t_n[nt] = 0, -1  # then add them
            t_lo[nt + 1], t_n[nt + 1] = lo_k + k2, k - k2  # second: the right half
            t_lo[nt + 2], t_n[nt + 2] = lo_k, k2  # first: the left half
            nt += 3
    return vals[0]


@njit(cache=True, nogil=True)
def _nan_mean_std(y, n, work, with_std):
    """``np.nanmean(y[:n])`` and, with ``with_std``, ``np.nanstd(y[:n], ddof=1)`` (NaN otherwise):
    NaN replaced by 0 in the pairwise sums, divided by the count of non-NaN values."""
    cnt = 0
    for i in range(n):
        if y[i] == y[i]:
            work[i] = y[i]
            cnt += 1
        else:
            work[i] = 0.0
    mean = _pairwise_sum(work, 0, n) / cnt
    if not with_std:
        return mean, np.nan
    for i in range(n):
        if y[i] == y[i]:
            d = work[i] - mean
            work[i] = d * d
    var = _pairwise_sum(work, 0, n) / (cnt - 1)
    return mean, np.sqrt(var)


@njit(cache=True, nogil=True)
def _partition(a, low, high):
    """Quickselect partition of a[low:high + 1] about the median of three (numba's ``np.partition``
    scheme); returns the pivot's final index."""
    mid = (low + high) >> 1
    if a[mid] < a[low]:
        a[low], a[mid] = a[mid], a[low]
    if a[high] < a[mid]:
        a[high], a[mid] = a[mid], a[high]
    if a[mid] < a[low]:
        a[low], a[mid] = a[mid], a[low]
    pivot = a[mid]
    a[high], a[mid] = a[mid], a[high]
    i = low
    j = high - 1
    while True:
        while i < high and a[i] < pivot:
            i += 1
        while j >= low and pivot < a[j]:
            j -= 1
        if i >= j:
            break
        a[i], a[j] = a[j], a[i]
        i += 1
        j -= 1
    a[i], a[high] = a[high], a[i]
    return i


@njit(cache=True, nogil=True)
def _kth(a, n, k):
    """The k-th smallest of a[:n] (0-based; a[:n] reordered in place, no allocation)."""
    low, high = 0, n - 1
    while low < high:
        i = _partition(a, low, high)
        if i == k:
            break
        if i < k:
            low = i + 1
        else:
            high = i - 1
    return a[k]


@njit(cache=True, nogil=True)
def _median_inplace(a, n):
    """``np.median`` of a[:n] (n >= 1; reordered in place): the middle value, or (a + b) / 2 of the two."""
    r2 = n // 2
    if n % 2:
        return _kth(a, n, r2)
    lo = _kth(a, n, r2 - 1)
    hi = a[r2]  # after the selection a[r2:] >= lo: their minimum
    for i in range(r2 + 1, n):
        if a[i] < hi:
            hi = a[i]
    return (lo + hi) / 2


#: pairwise slopes sampled to bracket their median (see _median_pairwise_slope)
_SAMPLE = 255


@njit(cache=True, nogil=True)
def _lcg_index(t, k):
    """The next state of the linear congruential generator and the index in [0, k) it draws (by
    multiply-shift, no division)."""
    t = (t * 1103515245 + 12345) & 2147483647
    return t, (t * k) >> 31


@njit(cache=True, nogil=True)
def _sample_bracket(xs, ys, k, samp):
    """[lo, hi] bracketing the median of the pairwise slopes of xs[:k], ys[:k]: the order statistics 3
    standard deviations either side of the middle of a deterministic sample of up to 255 slopes (written
    to ``samp``); (-inf, inf) when fewer than 32 sampled pairs have distinct x."""
    ns = 0
    t = 0
    for _ in range(4 * _SAMPLE):
        if ns == _SAMPLE:
            break
        t, i = _lcg_index(t, k)
        t, j = _lcg_index(t, k)
        if i == j:
            continue
        a, b = (i, j) if i < j else (j, i)
        dx = xs[b] - xs[a]
        if dx != 0.0:
            samp[ns] = (ys[b] - ys[a]) / dx
            ns += 1
    if ns < 32:
        return -np.inf, np.inf
    half = 1.5 * np.sqrt(ns)  # 3 standard deviations of the sample median's rank
    lo = _kth(samp, ns, max(0, int(0.5 * ns - half)))
    hi = _kth(samp, ns, min(ns - 1, int(0.5 * ns + half) + 1))
    return lo, hi


@njit(cache=True, nogil=True)
def _slopes_in_bracket(xs, ys, k, lo, hi, buf):
    """One pass over every pair i < j with distinct x: (number of slopes, number below ``lo``, number kept);
    the slopes in [lo, hi] are kept in buf[:kept], in pair order."""
    below = 0
    m = 0
    nb = 0
    for i in range(k):
        for j in range(i + 1, k):
            dx = xs[j] - xs[i]
            if dx != 0.0:
                sl = (ys[j] - ys[i]) / dx
                m += 1
                # branch-free: the outcome of the comparisons is unpredictable
                below += sl < lo
                buf[nb] = sl
                nb += (sl >= lo) & (sl <= hi)
    return m, below, nb


@njit(cache=True, nogil=True)
def _all_slopes(xs, ys, k, buf):
    """Every slope of a pair i < j with distinct x, in pair order, into buf; returns their number."""
    nb = 0
    for i in range(k):
        for j in range(i + 1, k):
            dx = xs[j] - xs[i]
            if dx != 0.0:
                buf[nb] = (ys[j] - ys[i]) / dx
                nb += 1
    return nb


@njit(cache=True, nogil=True)
def _middle_of_kept(buf, nb, r1, r2):
    """``np.median`` from its ranks r1 <= r2 (equal for an odd count) within buf[:nb] (reordered in
    place): the r1-th smallest, or the mean of it and the r2-th (the minimum of the values after it)."""
    a = _kth(buf, nb, r1)
    if r2 == r1:
        return a
    b = buf[r1 + 1]  # after the selection: the minimum of the rest
    for i in range(r1 + 2, nb):
        if buf[i] < b:
            b = buf[i]
    return (a + b) / 2


@njit(cache=True, nogil=True)
def _median_pairwise_slope(xs, ys, k, buf):
    """Median of the slopes (ys[j] - ys[i]) / (xs[j] - xs[i]), i < j, xs[j] != xs[i] (NaN if none): the
    value of ``np.median`` of all of them, found without selecting among all of them.

    A deterministic sample of pairs brackets the median ([lo, hi]: its order statistics 3 standard
    deviations either side of the middle); one pass over all pairs counts the slopes below lo and keeps
    those in [lo, hi]; the median's ranks then fall inside the kept ones (else, rarely: a selection
    among all slopes), and an exact selection among the kept ones gives the same order statistics as
    among all.  ``buf`` holds k (k - 1) / 2 + 255 values (the sample after the slopes); no allocation.
    """
    npairs = k * (k - 1) // 2
    lo, hi = -np.inf, np.inf
    if npairs > 4 * _SAMPLE:
        lo, hi = _sample_bracket(xs, ys, k, buf[npairs:])  # scratch beyond the kept slopes
    m, below, nb = _slopes_in_bracket(xs, ys, k, lo, hi, buf)
    if m == 0:
        return np.nan
    r2 = m // 2  # np.median: the middle value, or the mean of the two
    r1 = r2 if m % 2 else r2 - 1
    if not (below <= r1 and r2 - below < nb):
        nb = _all_slopes(xs, ys, k, buf)  # the sample missed: all slopes
        below = 0
    return _middle_of_kept(buf, nb, r1 - below, r2 - below)


@njit(cache=True, nogil=True)
def _theil_sen(x, y, n, xs, ys, slopes, work, max_points):
    """:func:`triaxds.critical_state.theil_sen_slope` of y[:n](x[:n]) (x finite) on at most ``max_points``
    bin means: (slope, stderr)."""
    k = 0
    for i in range(n):
        if y[i] == y[i] and abs(y[i]) < np.inf and abs(x[i]) < np.inf:
            xs[k] = x[i]
            ys[k] = y[i]
            k += 1
    if k > max_points:
        # consecutive bins of np.arange(k) * max_points // k, averaged (np.bincount sums in index order)
        for b in range(max_points):
            work[b] = 0.0
            work[max_points + b] = 0.0
            work[2 * max_points + b] = 0.0
        for i in range(k):
            b = i * max_points // k
            work[b] += 1.0
            work[max_points + b] += xs[i]
            work[2 * max_points + b] += ys[i]
        for b in range(max_points):
            xs[b] = work[max_points + b] / work[b]
            ys[b] = work[2 * max_points + b] / work[b]
        k = max_points
    if k < 2:
        return np.nan, np.nan
    slope = _median_pairwise_slope(xs, ys, k, slopes)
    if slope != slope:
        return np.nan, np.nan
    for i in range(k):
        work[i] = ys[i] - slope * xs[i]
    for i in range(k):
        work[k + i] = work[i]  # the median reorders its copy
    med = _median_inplace(work[k:], k)
    for i in range(k):
        work[i] = abs(work[i] - med)
    sig = 1.4826 * _median_inplace(work, k)
    xm = _pairwise_sum(xs, 0, k) / k
    for i in range(k):
        d = xs[i] - xm
        work[i] = d * d
    sxx = _pairwise_sum(work, 0, k)
    se = sig / np.sqrt(sxx) if sxx > 0.0 else np.nan
    return slope, se


@njit(cache=True, nogil=True)
def _reset_row(i, eps_end, eps_start, n_window, mean, std, slope, stderr, n_finite):
    """Row i of the outputs before its window is known: NaN statistics, no samples counted."""
    for v in range(4):
        mean[i, v] = np.nan
        std[i, v] = np.nan
        slope[i, v] = np.nan
        stderr[i, v] = np.nan
        n_finite[i, v] = 0
    n_window[i] = 0
    eps_end[i] = np.nan
    eps_start[i] = np.nan


@njit(cache=True, nogil=True)
def _strain_range(eps, i):
    """(any finite strain, smallest, largest) of the finite axial strains of row i."""
    hi = -np.inf
    lo = np.inf
    any_fin = False
    for j in range(eps.shape[1]):
        a = eps[i, j]
        if abs(a) < np.inf:
            any_fin = True
            if a > hi:
                hi = a
            if a < lo:
                lo = a
    return any_fin, lo, hi


@njit(cache=True, nogil=True)
def _gather_window(eps, q, p, e, i, edge, xw, yw):
    """The samples of row i at axial strain >= ``edge`` with finite q and p' into xw and yw (rows q, p',
    e, q/p' (NaN where p' <= 0)); returns their number."""
    n = 0
    for j in range(eps.shape[1]):
        a = eps[i, j]
        qq = q[i, j]
        pp = p[i, j]
        if abs(a) < np.inf and a >= edge and abs(qq) < np.inf and abs(pp) < np.inf:
            xw[n] = a
            yw[0, n] = qq
            yw[1, n] = pp
            yw[2, n] = e[i, j]
            yw[3, n] = qq / pp if pp > 0 else np.nan
            n += 1
    return n


@njit(cache=True, nogil=True)
def _count_finite(y, n):
    """Number of finite values in y[:n]."""
    nf = 0
    for j in range(n):
        if abs(y[j]) < np.inf:
            nf += 1
    return nf


@njit(cache=True, nogil=True)
def _window_variable_stats(
    i, v, xw, y, n, min_points, max_points, mean, std, slope, stderr, n_finite, xs, ys, slopes, work
):
    """Variable v of row i's window (y[:n] at strains xw[:n]): finite count, mean, spread and, with
    ``min_points`` finite values, the Theil-Sen slope and its standard error."""
    nf = _count_finite(y, n)
    n_finite[i, v] = nf
    if nf == 0:
        return
    mu, sd = _nan_mean_std(y, n, work, nf > 1)
    mean[i, v] = mu
    std[i, v] = sd
    if nf >= min_points:
        s, se = _theil_sen(xw, y, n, xs, ys, slopes, work, max_points)
        slope[i, v] = s
        stderr[i, v] = se


@njit(cache=True, nogil=True)
def _window_range(
    start,
    stop,
    eps,
    q,
    p,
    e,
    window,
    min_points,
    max_points,
    code,
    eps_end,
    eps_start,
    n_window,
    mean,
    std,
    slope,
    stderr,
    n_finite,
):
    """Tests ``start <= i < stop``: window, means, spreads and raw Theil-Sen slopes (rows i only)."""
    m = eps.shape[1]
    xw = np.empty(m)
    yw = np.empty((4, m))
    xs = np.empty(m)
    ys = np.empty(m)
    work = np.empty(max(2 * m, 3 * max_points))
    k_max = min(m, max_points)  # points of a window after binning
    slopes = np.empty(k_max * (k_max - 1) // 2 + _SAMPLE)
    for i in range(start, stop):
        _reset_row(i, eps_end, eps_start, n_window, mean, std, slope, stderr, n_finite)
        any_fin, lo, hi = _strain_range(eps, i)
        if not any_fin:
            code[i] = NO_SAMPLES
            continue
        eps_end[i] = hi
        eps_start[i] = lo
        if hi - lo < window * (1 - 1e-9):
            code[i] = SHORT_RECORD
            continue
        n = _gather_window(eps, q, p, e, i, hi - window * (1 + 1e-9), xw, yw)
        n_window[i] = n
        if n == 0:
            code[i] = NO_FINITE_STRESS
            continue
        if n < min_points:
            code[i] = TOO_FEW
            continue
        code[i] = OK
        for v in range(4):
            _window_variable_stats(
                i, v, xw, yw[v], n, min_points, max_points, mean, std, slope, stderr, n_finite, xs, ys, slopes, work
            )


def window_stats(eps, q, p, e, window: float, min_points: int, max_points: int | None = None) -> dict:
    """Window statistics of every test (rows of the (test, step) arrays ``eps``, ``q``, ``p``, ``e``).

    ``max_points``: the Theil-Sen slopes work on at most this many bin means of a window (default
    :data:`MAX_POINTS`, read at the call; 200 gives the estimator before issue 26).

    Returns a dict of arrays: ``code`` (n,) (:data:`OK` or the degenerate case), ``eps_end``,
    ``eps_start``, ``n_window`` (n,); ``mean``, ``std``, ``slope`` (raw Theil-Sen slope per unit axial
    strain), ``stderr``, ``n_finite`` (n, 4) in the order of :data:`VARIABLES`.
    """
    eps, q, p, e = (np.ascontiguousarray(a, dtype=float) for a in (eps, q, p, e))
    n = eps.shape[0]
    out = {
        "code": np.zeros(n, np.int64),
        "eps_end": np.empty(n),
        "eps_start": np.empty(n),
        "n_window": np.zeros(n, np.int64),
        "mean": np.empty((n, 4)),
        "std": np.empty((n, 4)),
        "slope": np.empty((n, 4)),
        "stderr": np.empty((n, 4)),
        "n_finite": np.zeros((n, 4), np.int64),
    }
    run_chunks(
        _window_range,
        n,
        eps,
        q,
        p,
        e,
        float(window),
        int(min_points),
        int(MAX_POINTS if max_points is None else max_points),
        out["code"],
        out["eps_end"],
        out["eps_start"],
        out["n_window"],
        out["mean"],
        out["std"],
        out["slope"],
        out["stderr"],
        out["n_finite"],
    )
    return out
