"""Benchmark of the stationarity slopes of ``extract_critical_state`` (issue 26): Theil-Sen on at most 64 bin
means of the window (``_window_stats.MAX_POINTS``) against the estimator before it (all pairs of up to 200
points), both measured in the same run on the same records.

Rows (sizes 1,000 and 10,000; ``--quick``: 100 and 1,000), one thread, CPU time (``time.process_time``),
the minimum of three repeats (one at 10,000) with the two sides measured in turn:

* ``extract_critical_state`` on the noisy Model-Cu records of ``bench_pipeline`` (601 samples a test, 40 to
  150 in the window): old and new estimator, the speed-up, and the share of the slopes in each (the time of
  the window statistics minus that of the same statistics without slopes, over the extraction's).
  Goal: >= 1.5x at 10,000 tests.
* flags: the tests whose verdict (at critical state or not, or any of the four criteria) differs between
  the two estimators on these records, and the largest distance of such a test's old change from its limit
  in standard errors.  (On the test corpus the flags are the same: tests/test_critical_state_estimator.py.
  On 10,000 noisy records a test whose change lies within a fraction of a standard error of its limit can
  flip: the two estimators differ by less than their own uncertainty.)
* ``--points 32,48,96``: the same at 1,000 tests for other bin counts than 64 (the trade-off behind 64:
  the pairs fall as its square, the breakdown point in samples as 29.3 % x bins / k).

    .venv/bin/python benchmarks/bench_theil_sen.py [--quick] [--points 32,48,96,128]
"""

from __future__ import annotations

import argparse
from unittest import mock

import numpy as np
from bench_pipeline import _cs_data, _load, paired

from triaxds import _window_stats as ws
from triaxds.critical_state import DEFAULT_MAX_CHANGE, extract_critical_state
from triaxds.parallel import threads

#: the estimator before issue 26: all pairs of up to 200 (bin-averaged) points
OLD_POINTS = 200
CRITERIA = ("e", "q", "p", "eta")


def _slope_seconds(ds, points: int, repeat: int) -> float:
    """CPU time of the slopes alone: window statistics with them minus without (min_points above any
    window), each the minimum of ``repeat`` runs measured in turn."""
    eps, q, p, e = (np.asarray(ds[v].values, float) for v in ("eps_a", "q", "p", "e"))
    with_slopes, without = paired(
        lambda: ws.window_stats(eps, q, p, e, 0.05, 5, points),
        lambda: ws.window_stats(eps, q, p, e, 0.05, 10**9, points),
        repeat=repeat,
    )
    return with_slopes - without


def _flag_changes(old, new) -> tuple[int, float]:
    """Tests whose verdict differs, and the largest |(|old change| - limit)| / old stderr among them."""
    differ = old["at_critical_state"].values != new["at_critical_state"].values
    margin = np.zeros(differ.size)
    for v in CRITERIA:
        a, b, se = old[f"delta_{v}"].values, new[f"delta_{v}"].values, old[f"delta_{v}_stderr"].values
        lim = DEFAULT_MAX_CHANGE[v]
        flip = (np.isfinite(a) & (np.abs(a) > lim)) != (np.isfinite(b) & (np.abs(b) > lim))
        differ |= flip
        with np.errstate(invalid="ignore", divide="ignore"):
            margin = np.where(flip, np.maximum(margin, np.abs(np.abs(a) - lim) / se), margin)
    return int(differ.sum()), float(margin[differ].max()) if differ.any() else 0.0


def _with_points(points: int, fn):
    """``fn()`` with the extraction's Theil-Sen on at most ``points`` bin means."""
    with mock.patch.object(ws, "MAX_POINTS", points):
        return fn()


def _compare(n: int, points: int) -> str:
    """One row: extract_critical_state on n records, old estimator against ``points`` bin means."""
    ds = _cs_data(n)
    with threads(1):
        _with_points(points, lambda: extract_critical_state(ds.isel(test=[0])))  # compile / load the cache
        _with_points(OLD_POINTS, lambda: extract_critical_state(ds.isel(test=[0])))
        repeat = 3 if n <= 1000 else 1
        t_old, t_new = paired(
            lambda: _with_points(OLD_POINTS, lambda: extract_critical_state(ds)),
            lambda: _with_points(points, lambda: extract_critical_state(ds)),
            repeat=repeat,
        )
        old = _with_points(OLD_POINTS, lambda: extract_critical_state(ds))
        new = _with_points(points, lambda: extract_critical_state(ds))
        s_old, s_new = _slope_seconds(ds, OLD_POINTS, repeat), _slope_seconds(ds, points, repeat)
    nd, margin = _flag_changes(old, new)
    return (
        f"{n:7d} {points:6d} {t_old:8.3f} {t_new:8.3f} {t_old / t_new:8.2f} {s_old / t_old:10.0%} "
        f"{s_new / t_new:10.0%} {nd:12d} {margin:10.2f}"
    )


def row_extract(sizes, points: list[int]):
    print(
        f"\n## extract_critical_state: Theil-Sen on <= {ws.MAX_POINTS} bin means against all pairs of <= "
        f"{OLD_POINTS} points, one thread"
    )
    header = (
        f"{'tests':>7} {'bins':>6} {'old s':>8} {'new s':>8} {'speed-up':>8} {'slopes old':>10} {'slopes new':>10} "
        f"{'flags differ':>12} {'max margin':>10}"
    )
    print(header + "  goal >= 1.5x at 10,000")
    for n in sizes:
        print(_compare(n, ws.MAX_POINTS))
    if points:
        print(f"\n## other bin counts than {ws.MAX_POINTS}, 1,000 tests")
        print(header)
        for k in points:
            print(_compare(1000, k))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes 100 and 1,000 only")
    ap.add_argument("--points", default="", help="other bin counts to compare at 1,000 tests, e.g. 32,48,96")
    args = ap.parse_args(argv)
    points = [int(k) for k in args.points.split(",") if k.strip()]
    print(f"# bench_theil_sen: {_load()}")
    row_extract([100, 1000] if args.quick else [1000, 10000], points)
    print(f"\n# done: {_load()}")


if __name__ == "__main__":
    main()
