"""The stationarity slopes of the extraction (issue 26): Theil-Sen on at most 64 bin means of the window
(``_window_stats.MAX_POINTS``) gives the same per-test flags as the estimator before it (all pairs of up to
200 points, kept as the reference ``critical_state.theil_sen_slope(x, y)``) on the critical-state datasets
of the test-suite: the shipped DEM campaign (walls and periodic), the GrainLearning curves, the Bio-Bio
files, and simulated Model-Cu, Model-Ig and NorSand programmes, drained and undrained, smooth and noisy.
(The AGS4 files hold values at failure only: no window to judge.)

The flags compared are every one the slopes decide: at critical state or not, and for each of e, q/p', q
and p' whether its change over the window exceeds its limit; the degenerate windows are compared too.  The
new estimator's values are not the old ones wherever a window holds more than 64 samples (checked, so that
the equivalence is not that of one estimator with itself), and it keeps Theil-Sen's robustness to isolated
outliers below its breakdown point, which a least-squares slope of the same bin means does not."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from triaxds import _window_stats as ws
from triaxds import combine, read_table, schema
from triaxds import critical_state as csm
from triaxds.dem import load_campaign
from triaxds.drivers import simulate, test_programme
from triaxds.models import ModelCu, ModelIg, NorSand
from triaxds.reproduce import grainlearning_tests

#: the estimator before issue 26: all pairs of up to 200 (bin-averaged) points
OLD_POINTS = 200
CRITERIA = ("e", "q", "p", "eta")


def _records(ds):
    """The (test, step) arrays and per-test options the extraction reads (its own helper)."""
    return csm._extraction_records(ds.transpose(schema.TEST_DIM, ...))[0]


def _old_flags(ds) -> dict[str, np.ndarray]:
    """Per-test flags with the old estimator: window_critical_state (numpy) test by test."""
    rec = _records(ds)
    rows = [
        csm.window_critical_state(
            rec["eps"][i],
            rec["q"][i],
            rec["p"][i],
            rec["e"][i],
            drained=bool(rec["drained"][i]),
            p_floor=float(rec["p_floor"][i]),
            theil_sen_points=OLD_POINTS,
        )
        for i in range(rec["eps"].shape[0])
    ]
    out = {k: np.array([r[k] for r in rows]) for k in ("at_critical_state", "degenerate")}
    for v in CRITERIA:
        d = np.array([r[f"delta_{v}"] for r in rows], float)
        out[f"over_{v}"] = np.isfinite(d) & (np.abs(d) > csm.DEFAULT_MAX_CHANGE[v])
        out[f"delta_{v}"] = d
    return out


def _new_flags(ds) -> dict[str, np.ndarray]:
    """The same flags from extract_critical_state (the compiled kernel, the new estimator)."""
    cs = csm.extract_critical_state(ds)
    out = {"at_critical_state": cs["at_critical_state"].values, "n_window": cs["n_window"].values}
    for v in CRITERIA:
        d = cs[f"delta_{v}"].values
        out[f"over_{v}"] = np.isfinite(d) & (np.abs(d) > cs[f"delta_{v}"].attrs["limit"])
        out[f"delta_{v}"] = d
    return out


def _assert_same_flags(name: str, ds) -> dict[str, np.ndarray]:
    old, new = _old_flags(ds), _new_flags(ds)
    ids = np.asarray(ds["test_id"].values).astype(str)
    np.testing.assert_array_equal(old["degenerate"], ~np.isfinite(new["delta_q"]) & ~np.isfinite(new["delta_e"]))
    for k in ("at_critical_state",) + tuple(f"over_{v}" for v in CRITERIA):
        differ = np.flatnonzero(old[k] != new[k])
        assert differ.size == 0, f"{name}: {k} differs for {list(ids[differ])}"
    return {"old": old, "new": new}


def _noisy(ds, seed: int):
    """Load-cell and volume noise on a simulated record (as tests/test_calibration.py's lab records)."""
    rng = np.random.default_rng(seed)
    ds = ds.copy(deep=True)
    for v, rel in (("q", 0.01), ("p", 0.005)):
        ds[v] = ds[v].copy(data=ds[v].values * (1 + rel * rng.standard_normal(ds[v].shape)))
    ds["e"] = ds["e"].copy(data=ds["e"].values + 2e-4 * rng.standard_normal(ds["e"].shape))
    return ds


def _simulated():
    """Model-Cu, Model-Ig and NorSand, drained and undrained, dense to loose at 50-800 kPa, 150 samples in
    the window (1,200 increments to 40 %), each also with noise."""
    specs = [
        # Hostun sand: the DEM preset's stiff elasticity liquefies undrained specimens within 0.3 % strain
        (
            "Model-Cu",
            ModelCu.from_preset("hostun"),
            "hostun",
            {"Cu": [1.2, 2.5, 4.0, 6.0], "e0": [0.62, 0.66, 0.70, 0.74]},
        ),
        ("Model-Ig", ModelIg.from_preset("glass_beads_ig"), "glass_beads", {"Cu": [1.1, 2.0, 3.0, 5.0], "e0": 0.62}),
        ("NorSand", NorSand.from_preset("nerlerk_270_1"), "nerlerk_270_1", {"Cu": 1.0, "e0": [0.80, 0.78, 0.75, 0.73]}),
    ]
    out = {}
    for k, (name, model, material, kw) in enumerate(specs):
        for drainage in ("drained", "undrained"):
            prog = test_programme(
                material=material, confinement=[50.0, 150.0, 400.0, 800.0], drainage=drainage, eps_max=0.4, **kw
            )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # loose undrained specimens liquefy: flagged
                ds = simulate(model, prog, n_increments=1200)
            out[f"{name} {drainage}"] = ds
            out[f"{name} {drainage} noisy"] = _noisy(ds, seed=10 * k + (drainage == "drained"))
    return out


@pytest.fixture(scope="module")
def corpus():
    c = {
        "DEM walls": load_campaign(),
        "DEM periodic": load_campaign("periodic"),
        "GrainLearning": grainlearning_tests(),
    }
    c.update(_simulated())
    return c


def test_same_flags_as_the_old_estimator_on_the_corpus(corpus):
    seen = {"binned": 0, "unbinned": 0, "at_cs": 0, "not_at_cs": 0, "values_differ": 0}
    for name, ds in corpus.items():
        both = _assert_same_flags(name, ds)
        new, old = both["new"], both["old"]
        big = new["n_window"] > ws.MAX_POINTS
        seen["binned"] += int(big.sum())
        judged = np.isfinite(new["delta_q"])  # not a degenerate window
        seen["unbinned"] += int((~big & judged).sum())
        seen["at_cs"] += int(new["at_critical_state"].sum())
        seen["not_at_cs"] += int((~new["at_critical_state"] & judged).sum())
        for v in CRITERIA:
            a, b = old[f"delta_{v}"], new[f"delta_{v}"]
            if not big.any():  # up to 64 samples: the same estimator, to rounding
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12, err_msg=f"{name} delta_{v}")
            seen["values_differ"] += int(np.sum(np.abs(a[big] - b[big]) > 1e-9 * np.abs(a[big]) + 1e-12))
    # the corpus exercised both estimators and both verdicts, and the new one is not the old one
    assert seen["binned"] >= 20 and seen["unbinned"] >= 20, seen
    assert seen["at_cs"] >= 10 and seen["not_at_cs"] >= 10, seen
    assert seen["values_differ"] >= 20, seen


def test_same_flags_on_the_bio_bio_files(biobio_data):
    """Bio-Bio sand (kokerozas/AdvanceHypoplasticModel2026, Cuitino's thesis): 4 drained lab records of up to
    708 rows (binned windows) and 2 undrained of 34 rows, read as tests/test_lab_chain.py reads them."""
    meta = [
        tuple(float(x) for x in ln.split(";"))
        for ln in (biobio_data / "TMD_tmd_biobio_cuitino.txt").read_text().split()
    ]
    drained = combine(
        [
            read_table(
                biobio_data / f"TMD_DR{i + 1}.dat",
                columns={"eps1": "eps_a", "q": "q", "epsv": "eps_v"},
                units={"eps_a": "%", "q": "kPa", "eps_v": "%"},
                material="biobio",
                confinement=p0,
                drainage="drained",
                e0=e0,
            )
            for i, (_, p0, e0) in enumerate(meta)
        ]
    )
    undrained = combine(
        [
            read_table(
                biobio_data / f"TMU_TMU{i}.dat",
                columns={"eps1": "eps_a", "q": "q", "p": "sigma_a", "u": "u"},
                units={"eps_a": "%", "q": "kPa", "sigma_a": "kPa", "u": "kPa"},
                material="biobio",
                confinement=100.0,
                drainage="undrained",
                e0=e0,
            )
            for i, e0 in ((1, 0.598), (3, 0.74))
        ]
    )
    new = _assert_same_flags("Bio-Bio drained", drained)["new"]
    assert (new["n_window"] > ws.MAX_POINTS).all()  # the lab records are binned: the estimator changed there
    assert new["at_critical_state"].any() and not new["at_critical_state"].all()  # loose at cs, dense not
    _assert_same_flags("Bio-Bio undrained", undrained)


def test_binned_theil_sen_resists_isolated_outliers_below_its_breakdown_point():
    # 150 samples -> 64 bins of 2-3; spikes on 12 % of the samples spoil at most 18 bins (28 % < 29.3 %)
    rng = np.random.default_rng(4)
    k, slope = 150, 40.0
    x = np.linspace(0.25, 0.30, k)
    y = 100.0 + slope * x + 0.01 * rng.standard_normal(k)
    spikes = rng.choice(k, 18, replace=False)
    y[spikes] += 30.0
    s, _ = csm.theil_sen_slope(x, y, ws.MAX_POINTS)
    assert s == pytest.approx(slope, rel=0.25)
    st = ws.window_stats(x[None], y[None], np.full((1, k), 100.0), np.full((1, k), 0.7), 0.05, 5)
    assert st["slope"][0, 0] == pytest.approx(s, rel=1e-12)  # the kernel computes the same estimator
    # a least-squares slope of the same bin means is carried away by the spikes
    g = np.arange(k) * ws.MAX_POINTS // k
    xb, yb = np.bincount(g, x) / np.bincount(g), np.bincount(g, y) / np.bincount(g)
    assert abs(np.polyfit(xb, yb, 1)[0] - slope) > 2 * abs(s - slope)
