"""compare(): matching, hand-computed metrics, self-comparison, unmatched tests, archive, CLI, figure."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import xarray as xr

from triaxds.compare import FAILED_SCORE, ComparisonWarning, common_axis, compare, ranked_table
from triaxds.exceptions import SchemaError
from triaxds.schema import build_tests

EPS5 = np.array([0.0, 0.001, 0.002, 0.003, 0.004])


def _test(source, q, e=None, *, eps=EPS5, cu=1.1, pc=100.0, e0=0.7, drainage="drained", tid=None):
    t = {
        "material": "glass_beads",
        "source": source,
        "Cu": cu,
        "confinement": pc,
        "drainage": drainage,
        "e0": e0,
        "eps_a": np.asarray(eps, float),
        "q": np.asarray(q, float),
        "p": pc + np.asarray(q, float) / 3,
    }
    if e is not None:
        t["e"] = np.asarray(e, float)
    if tid:
        t["test_id"] = tid
    return t


def test_metrics_by_hand_on_five_points():
    ref = build_tests([_test("experiment", [0, 1, 2, 3, 4], [0.70, 0.69, 0.68, 0.67, 0.66])])
    cand = build_tests([_test("Model-X", [0, 1, 2, 3, 6], [0.70, 0.69, 0.68, 0.67, 0.64])])
    c = compare(ref, cand, step=0.001, cs_window=0.0015)
    g = c.isel(test=0, candidate=0)
    # differences in q: 0 0 0 0 2 -> RMSE = sqrt(4/5); reference range 4
    assert float(g["rmse_q"]) == pytest.approx(math.sqrt(4 / 5), rel=1e-12)
    assert float(g["nrmse_q"]) == pytest.approx(math.sqrt(4 / 5) / 4, rel=1e-12)
    # differences in e: 0 0 0 0 -0.02 -> RMSE = sqrt(0.0004/5); range 0.04
    assert float(g["rmse_e"]) == pytest.approx(math.sqrt(0.0004 / 5), rel=1e-9)
    assert float(g["nrmse_e"]) == pytest.approx(math.sqrt(0.0004 / 5) / 0.04, rel=1e-9)
    # p = p0 + q/3: differences 0 0 0 0 2/3
    assert float(g["rmse_p"]) == pytest.approx(math.sqrt((2 / 3) ** 2 / 5), rel=1e-12)
    # peaks: 6 vs 4 at the same strain
    assert float(g["peak_q_error"]) == pytest.approx(2.0)
    assert float(g["peak_q_rel_error"]) == pytest.approx(0.5)
    assert float(g["eps_peak_error"]) == 0.0
    # critical state: final 0.0015 of strain = the last two points; q means 4.5 vs 3.5, e 0.655 vs 0.665
    assert float(g["cs_q_error"]) == pytest.approx(1.0)
    assert float(g["cs_e_error"]) == pytest.approx(-0.01)
    assert int(g["n_points"]) == 5 and int(g["matched"]) == 1
    assert str(g["candidate_test_id"].values) == str(cand["test_id"].values[0])


def test_peak_strain_error_and_interpolation_by_hand():
    ref = build_tests([_test("experiment", [0, 1, 2, 3, 4])])
    # peak 5 at eps = 0.002, reference peak 4 at 0.004
    cand = build_tests([_test("Model-X", [0, 1, 5, 3, 4])])
    g = compare(ref, cand).isel(test=0, candidate=0)
    assert float(g["peak_q_error"]) == pytest.approx(1.0)
    assert float(g["eps_peak_error"]) == pytest.approx(-0.002)
    assert float(g["rmse_q"]) == pytest.approx(math.sqrt(9 / 5))
    # a candidate on another strain grid, sampled from the same straight line: zero error after interpolation;
    # the common axis is the overlap [0.001, 0.003] of the two ranges
    line = build_tests([_test("Model-Y", [1, 1.5, 2, 2.5, 3], eps=[0.001, 0.0015, 0.002, 0.0025, 0.003])])
    h = compare(ref, line, step=0.0005).isel(test=0, candidate=0)
    assert float(h["rmse_q"]) == pytest.approx(0.0, abs=1e-12)
    assert int(h["n_points"]) == 5 and float(h["eps_overlap"]) == pytest.approx(0.002)
    np.testing.assert_allclose(common_axis(EPS5, [0.001, 0.0032], 0.001), [0.001, 0.002, 0.003, 0.0032])


def test_unmatched_tests_are_listed_and_warned():
    ref = build_tests(
        [_test("experiment", [0, 1, 2, 3, 4], tid="A"), _test("experiment", [0, 1, 2, 3, 4], cu=5.0, tid="B")]
    )
    cand = build_tests(
        [_test("Model-X", [0, 1, 2, 3, 4], tid="A-sim"), _test("Model-X", [0, 1, 2, 3, 4], pc=400.0, tid="C-sim")]
    )
    with pytest.warns(ComparisonWarning, match="without a match"):
        c = compare(ref, cand)
    assert c.sizes["test"] == 2  # nothing dropped
    assert list(c["matched"].values[:, 0]) == [1, 0]
    assert np.isnan(c["rmse_q"].values[1, 0])
    assert "B" in c.attrs["unmatched_reference_tests"]
    assert "C-sim" in c.attrs["unmatched_candidate_tests"]
    assert float(c["rmse_q"].values[0, 0]) == 0.0


def test_e0_tolerance_decides_matching():
    ref = build_tests([_test("experiment", [0, 1, 2, 3, 4], e0=0.700)])
    cand = build_tests([_test("Model-X", [0, 1, 2, 3, 4], e0=0.703)])
    assert int(compare(ref, cand, e0_tol=0.005)["matched"].values[0, 0]) == 1
    with pytest.warns(ComparisonWarning):
        assert int(compare(ref, cand, e0_tol=0.001)["matched"].values[0, 0]) == 0


@pytest.fixture(scope="module")
def simulated():
    from triaxds.drivers import simulate
    from triaxds.models import ModelCu, ModelIg

    tests = []
    for cu, e0s in ((5.0, (0.45, 0.42)), (20.0, (0.37, 0.34))):
        for pc, e0 in zip((100.0, 400.0), e0s):
            tests.append(
                {
                    "material": "glass_beads",
                    "source": "programme",
                    "Cu": cu,
                    "confinement": pc,
                    "drainage": "drained",
                    "e0": e0,
                    "eps_a": np.array([0.0, 0.25]),
                    "q": np.array([0.0, 1.0]),
                    "p": np.array([pc, pc]),
                }
            )
    like = build_tests(tests)
    ig = simulate(ModelIg.from_preset("glass_beads_ig"), like, n_increments=500)
    cu = simulate(ModelCu.from_preset("glass_beads"), like, n_increments=500)
    return ig, cu


def test_self_comparison_is_zero_other_model_positive(simulated):
    ig, cu = simulated
    c = compare(ig, ig, cu)
    assert list(c["candidate"].values) == ["Model-Ig", "Model-Cu"]
    assert c["matched"].values.all()
    for v in ("rmse_q", "nrmse_q", "rmse_e", "rmse_p", "peak_q_error", "eps_peak_error", "cs_q_error", "cs_e_error"):
        assert np.all(c[v].sel(candidate="Model-Ig").values == 0.0), v
    assert np.all(c["rmse_q"].sel(candidate="Model-Cu").values > 1.0)
    assert np.all(c["rmse_e"].sel(candidate="Model-Cu").values > 1e-4)
    table = ranked_table(c)
    assert list(table["candidate"]) == ["Model-Ig", "Model-Cu"]
    assert table["score"].iloc[0] == 0.0 < table["score"].iloc[1]
    assert list(table["rank"]) == [1, 2] and list(table["n_matched"]) == [4, 4]
    for name in c.variables:
        assert c[name].dtype.kind != "O", name
        if name in c.data_vars and name not in ("candidate_test_id", "candidate_status"):  # strings: no units
            assert "units" in c[name].attrs and "long_name" in c[name].attrs, name


def test_archive_group_and_cli(simulated, tmp_path, capsys):
    from triaxds.cli import main
    from triaxds.io.archive import open_archive, to_archive

    ig, cu = simulated
    # the "data" are the Model-Ig simulations relabelled as experiments
    data = ig.assign_coords(
        source=("test", np.full(ig.sizes["test"], "experiment")),
        test_id=("test", [f"exp-{i}" for i in range(ig.sizes["test"])]),
    )
    path = tmp_path / "a.nc"
    to_archive(data, path, group="tests", mode="w")
    to_archive(ig, path, group="simulations/model_ig")
    to_archive(cu, path, group="simulations/model_cu")
    rc = main(
        ["compare", str(path), "--reference", "tests", "--candidates", "simulations/model_cu,simulations/model_ig"]
    )
    out = capsys.readouterr().out
    assert rc == 0
    lines = [ln for ln in out.splitlines() if "Model-" in ln]
    assert lines[0].split()[:2] == ["1", "Model-Ig"] and lines[1].split()[:2] == ["2", "Model-Cu"]
    tree = open_archive(path)
    stored = tree["/comparison"].to_dataset()
    assert set(stored["candidate"].values) == {"Model-Cu", "Model-Ig"}
    np.testing.assert_array_equal(stored["rmse_q"].sel(candidate="Model-Ig").values, 0.0)
    assert stored["rmse_q"].attrs["units"] == "kPa"


def test_bad_input():
    ref = build_tests([_test("experiment", [0, 1, 2, 3, 4])])
    with pytest.raises(SchemaError, match="candidate"):
        compare(ref)
    with pytest.raises(SchemaError, match="step"):
        compare(ref, ref, step=0.0)
    with pytest.raises(SchemaError, match="key 'nonsense'"):
        compare(ref, ref, keys=("material", "nonsense"))


def test_side_by_side_figure(simulated, tmp_path):
    from triaxds.figures.compare import combine_sources, plot_comparison

    ig, cu = simulated
    comb = combine_sources(cu, ig)
    assert comb.sizes["test"] == 8
    out = tmp_path / "fig21.png"
    fig = plot_comparison(comb, path=out, title="glass beads")
    assert out.stat().st_size > 10_000
    axes = fig.axes
    assert len(axes) == 8  # 2 gradings x 2 confinements, q-eps_a and e-p' each
    # every panel shows one curve per source
    assert all(len(ax.get_lines()) == 2 for ax in axes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(SchemaError):
            plot_comparison(comb, Cu=2.5)


def test_prediction_that_stops_early_is_scored_on_the_overlap_and_ranked_failed():
    """A loose Hostun specimen (Table 3) sheared undrained at 400 kPa liquefies statically in Model-Cu
    (p' -> 0 before 30 % strain).  Against the same test run to the end, it is scored only where it
    exists, its overlap fraction says how little that is, and it ranks below a complete prediction that
    is worse over the common range."""
    from triaxds.drivers import simulate, test_programme
    from triaxds.models import ModelCu

    prog = test_programme(material="hostun", Cu=2.5, confinement=400.0, e0=0.90, drainage="undrained", eps_max=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        liq = simulate(ModelCu.from_preset("hostun"), prog, n_increments=600)
    eps = liq.eps_a.values[0]
    stop = float(np.nanmax(eps[np.isfinite(liq.q.values[0])]))
    assert stop < 0.1  # liquefied early
    # the reference: the same record up to the stop, then held at its last state to 30 % strain
    ok = np.isfinite(liq.q.values[0])
    t_ref = {
        "material": "hostun",
        "source": "experiment",
        "Cu": 2.5,
        "confinement": 400.0,
        "drainage": "undrained",
        "e0": 0.90,
        "eps_a": np.r_[eps[ok], np.linspace(stop + 0.001, 0.3, 50)],
    }
    for v in ("q", "p", "u"):
        y = liq[v].values[0][ok]
        t_ref[v] = np.r_[y, np.full(50, y[-1])]
    ref = build_tests([t_ref])
    truncated = liq.assign_coords(source=("test", ["Model-Cu-liquefied"]))
    worse = build_tests([{**t_ref, "source": "Model-X", "q": 1.2 * t_ref["q"], "p": t_ref["p"], "u": t_ref["u"]}])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ComparisonWarning)
        c = compare(ref, truncated, worse)
    g = c.sel(candidate="Model-Cu-liquefied").isel(test=0)
    assert float(g["overlap_fraction"]) == pytest.approx(stop / 0.3, rel=0.02) and int(g["complete"]) == 0
    assert float(g["nrmse_q"]) < 1e-3  # perfect over the part it covers ...
    tab = ranked_table(c)
    assert list(tab["candidate"]) == ["Model-X", "Model-Cu-liquefied"]  # ... and still ranked last
    row = tab.set_index("candidate").loc["Model-Cu-liquefied"]
    assert row["n_failed"] == 1 and row["status"].startswith("FAILED") and np.isnan(row["score_complete"])
    assert row["score"] == FAILED_SCORE  # its one test failed: scored as an error the size of the data's range
    assert tab.set_index("candidate").loc["Model-X", "status"] == "ok"
    assert int(c.sel(candidate="Model-X")["complete"].item()) == 1


def test_sel_tests_and_compare_pair_tests_by_one_rule():
    """One rule of "same conditions" (schema.key_matches): e0 within 0.005, Cu and p'0 to 1e-6, strings ignoring
    case; sel_tests selects exactly the candidates compare pairs with a reference test."""
    from triaxds.schema import MATCH_E0_ATOL, key_matches, sel_tests

    assert MATCH_E0_ATOL == 0.005
    ref = build_tests([_test("experiment", [0, 1, 2, 3, 4], e0=0.700, tid="R")])
    cand = build_tests(
        [_test("Model-X", [0, 1, 2, 3, 4], e0=e0, tid=f"C{j}") for j, e0 in enumerate([0.7049, 0.6952, 0.7051, 0.6949])]
    )
    with pytest.warns(ComparisonWarning):  # two candidate tests have no partner
        c = compare(ref, cand)
    paired = str(c["candidate_test_id"].isel(test=0, candidate=0).values)
    chosen = sel_tests(cand, e0=0.700, Cu=1.1 * (1 + 1e-7), material="GLASS_BEADS ")
    assert list(chosen["test_id"].values) == ["C0", "C1"] and paired in {"C0", "C1"}
    np.testing.assert_array_equal(key_matches([np.nan, 1.0], np.nan, "Cu"), [True, False])


def _comparison(scores: dict, n: int = 10) -> xr.Dataset:
    """A comparison of ``n`` drained reference tests: per candidate, the NRMSE of q and eps_v of each test
    (NaN with complete = 0: a test the candidate stopped early)."""
    names = list(scores)
    nq = np.array([scores[c] for c in names], float).T  # (test, candidate)
    complete = np.isfinite(nq).astype(np.int8)
    return xr.Dataset(
        {
            "matched": (("test", "candidate"), np.ones_like(complete)),
            "complete": (("test", "candidate"), complete),
            "overlap_fraction": (("test", "candidate"), np.where(complete == 1, 1.0, 0.4)),
            "nrmse_q": (("test", "candidate"), nq),
            "nrmse_eps_v": (("test", "candidate"), nq),
        },
        coords={"candidate": names, "drainage": ("test", ["drained"] * n)},
    )


def test_rank_one_is_the_best_score():
    # A completes every test at NRMSE 0.3; B fails one of ten and scores 0.02 on the others: B's score over
    # every test, the failure counted as FAILED_SCORE, is (9 x 0.02 + 1) / 10 = 0.118, the better one
    c = _comparison({"A": [0.3] * 10, "B": [0.02] * 9 + [np.nan], "C": [0.01] * 5 + [np.nan] * 5})
    tab = ranked_table(c)
    assert list(tab["candidate"]) == ["B", "A", "C"]
    assert tab["score"].is_monotonic_increasing and list(tab["rank"]) == [1, 2, 3]
    row = tab.set_index("candidate")
    assert row.loc["B", "score"] == pytest.approx((9 * 0.02 + FAILED_SCORE) / 10)
    assert row.loc["C", "score"] == pytest.approx((5 * 0.01 + 5 * FAILED_SCORE) / 10)  # fewer tests: no bonus
    assert row.loc["B", "score_complete"] == pytest.approx(0.02) and row.loc["B", "n_failed"] == 1


def test_a_candidate_flagged_by_its_simulation_fails_whatever_range_it_covers():
    """compare reads the candidates' status (issue 26): a liquefied simulation is a failed prediction even
    where the reference record stops where it stops (a full overlap); ranked_table counts it by status."""
    from triaxds.drivers import simulate, test_programme
    from triaxds.models import ModelCu

    prog = test_programme(
        material="dem", Cu=[1.0, 3.6], confinement=[500.0, 200.0], e0=[0.687, 0.6], drainage="undrained", eps_max=0.2
    )
    with pytest.warns(RuntimeWarning, match="liquefied"):
        sim = simulate(ModelCu.from_preset("dem"), prog, n_increments=200)
    assert sim["status"].values.tolist() == ["ok", "liquefied"]
    # the reference: the same records as lab tests (so the liquefied one covers all of its reference)
    lab = sim.drop_vars(["status", "status_message"]).assign_coords(source=("test", ["lab", "lab"]))
    c = compare(lab, sim)
    assert c["overlap_fraction"].values[:, 0].tolist() == [1.0, 1.0]
    assert c["candidate_status"].values[:, 0].tolist() == ["ok", "liquefied"]
    assert c["complete"].values[:, 0].tolist() == [1, 0]
    row = ranked_table(c).iloc[0]
    assert row["n_failed"] == 1 and row["status"] == "FAILED: 1 test(s) stopped early (1 liquefied)"
    assert row["score"] == pytest.approx((0.0 + FAILED_SCORE) / 2)
