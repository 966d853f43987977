"""The one-test recipe of every model (triaxds.recipes) and the stress-dilatancy analysis it reads NorSand
from (triaxds.dilatancy; Jefferies & Been 2016, Ch. 2-3).

Each model's recipe is run on tests that model simulated with known parameters: what the recipe reads
from the data (M_tc, N, chi_tc; the CSL; M) must come back, and the single calibrated set must predict
the other tests.  The known parameters come from the presets (Cheng & Jefferies 2020, Table 1, for
NorSand; the paper's glass beads for Model-Ig).
"""

from __future__ import annotations

import tomllib
import warnings

import numpy as np
import pytest

import triaxds
from triaxds.calibration import calibrate_paper_recipe, prediction_status, with_params
from triaxds.dilatancy import GRID_STEP, fit_state_dilatancy, fit_stress_dilatancy, peak_state
from triaxds.drivers import simulate, test_programme
from triaxds.exceptions import CalibrationError, ModelError
from triaxds.models.norsand import NorSand, NorSandParameters
from triaxds.models.registry import from_preset


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


# ------------------------------------------------------------------------------ the pure functions
def test_peak_dilatancy_of_a_cubic_volumetric_record():
    # eps_v = 0.5 x - 20 x^2 + 200 x^3 (x = eps_q): D = 0.5 - 40 x + 600 x^2, least at x = 1/30 with
    # D_min = -1/6.  The Savitzky-Golay slope over 2m + 1 points of step h is exact for a quadratic; the
    # cubic term c x^3 adds c h^2 sum(k^4) / sum(k^2) (k = -m..m)
    x = np.linspace(0.0, 0.2, 801)
    ev = 0.5 * x - 20 * x**2 + 200 * x**3
    p = np.full_like(x, 100.0)
    q = 150.0 * x / (0.01 + x)
    e = 0.7 - 1.7 * ev
    got = peak_state(x, ev, p, q, e)
    k = np.arange(-10, 11)  # the window: 0.01 of eps_q on a grid of 5e-4
    bias = 200.0 * GRID_STEP**2 * np.sum(k**4) / np.sum(k**2)
    # ... at the grid point nearest x = 1/30, at most half a step away: D higher by up to 600 (h/2)^2
    assert got["D_min"] == pytest.approx(-1.0 / 6.0 + bias, abs=600.0 * (GRID_STEP / 2) ** 2)
    assert got["eps_q"] == pytest.approx(1.0 / 30.0, abs=5e-4)
    assert got["eta_max"] == pytest.approx(1.5 * 0.2 / 0.21, rel=1e-3)  # the largest q/p' of the record
    assert got["e"] == pytest.approx(float(np.interp(got["eps_q"], x, e)), abs=1e-9)
    # a record too short to differentiate gives no peak, not a number
    assert np.isnan(peak_state(x[:10], ev[:10], p[:10], q[:10], e[:10])["D_min"])


def test_stress_and_state_dilatancy_lines():
    d = np.array([-0.6, -0.4, -0.2, -0.05])
    eta = 1.25 - (1.0 - 0.3) * d
    free = fit_stress_dilatancy(eta, d)
    assert free["M_tc"] == pytest.approx(1.25) and free["N"] == pytest.approx(0.3) and not free["not_determined"]
    held = fit_stress_dilatancy(eta, d, M_tc=1.25)
    assert held["N"] == pytest.approx(0.3) and held["M_tc"] == 1.25
    # no spread of D_min (all loose) or too few tests: not determined, said
    assert "spans" in fit_stress_dilatancy(eta[-1:].repeat(3), d[-1:].repeat(3))["not_determined"]
    assert "needs 3" in fit_stress_dilatancy(eta[:2], d[:2])["not_determined"]
    psi = np.array([-0.15, -0.1, -0.05, 0.02])
    chi = fit_state_dilatancy(3.5 * psi, psi)
    assert chi["chi_tc"] == pytest.approx(3.5) and chi["n_tests"] == 3  # the loose test is left out
    assert "slope needs 2" in fit_state_dilatancy([-0.3], [-0.1])["not_determined"]


# ------------------------------------------------------------------------------ NorSand
@pytest.fixture(scope="module")
def norsand_tests():
    """Twelve drained tests of NorSand with Cheng & Jefferies' (2020) Table 1 parameters: dense to loose
    at 100, 200 and 400 kPa."""
    truth = NorSand.from_preset("cheng_jefferies_2020")
    p0 = np.repeat([100.0, 200.0, 400.0], 4)
    e0 = np.tile([0.62, 0.70, 0.78, 0.86], 3)
    prog = test_programme(material=truth.material, Cu=1.0, confinement=p0, e0=e0, eps_max=0.3)
    return truth, _quiet(simulate, truth, prog, n_increments=3000)


def test_norsand_recipe_reads_m_tc_n_and_chi_tc_as_jefferies_and_been(norsand_tests):
    truth, data = norsand_tests
    start = NorSand.from_preset("nerlerk_270_1")  # another sand's set: M_tc 1.27, N 0.4, chi_tc 4.2
    rr = _quiet(calibrate_paper_recipe, start, data, errors="flag", n_increments=1000)
    got = rr.model.params
    # from the stress-dilatancy plot and the state-dilatancy plot of the twelve tests
    assert got.M_tc == pytest.approx(truth.params.M_tc, rel=0.01)
    assert got.N == pytest.approx(truth.params.N, abs=0.03)
    # D_min = chi_i psi_i at the image state: chi_tc read against psi is a few % high, as J&B note
    assert got.chi_tc == pytest.approx(truth.params.chi_tc, rel=0.06)
    assert any(s.startswith("M_tc = ") and "J&B" in s for s in rr.steps)
    assert rr.dilatancy is not None and rr.dilatancy.sizes["test"] == 12
    # the calibrated set, fitted on one test, predicts the other eleven
    m = rr.metrics
    pred = np.asarray(m["role"].values) == "prediction"
    assert (np.asarray(m["status"].values) == "ok").all()
    assert np.nanmedian(m["nrmse"].values[pred]) < 0.05
    # each step is drawn: CSL, M, stress-dilatancy, state-dilatancy, the one-test fit (q, eps_v)
    fig = rr.plot()
    assert sum(ax.get_visible() for ax in fig.axes) == 6


def test_norsand_recipe_from_the_command_line_with_its_figure(norsand_tests, tmp_path, capsys):
    from triaxds.cli import main
    from triaxds.io import to_archive

    _, data = norsand_tests
    arch = tmp_path / "ns.nc"
    to_archive(data, arch, group="tests")
    out_toml, png = tmp_path / "ns.toml", tmp_path / "steps.png"
    args = [
        "calibrate",
        str(arch),
        "--recipe",
        "--model",
        "norsand",
        "--preset",
        "nerlerk_270_1",
        "--increments",
        "600",
    ]
    # Nerlerk's m_G = 0.4 is not these tests' 1.0: the rigidity runs to its bound, the fit is ill-posed.
    # It fails, naming the remedy, and the fit is written all the same, flagged: a fit is never lost
    assert main([*args, "-o", str(out_toml)]) == 2
    err = capsys.readouterr().err
    assert "ill-posed" in err and "--fixed G_ref=" in err and "written all the same" in err
    assert tomllib.loads(out_toml.read_text())["calibration"]["success"] is False
    assert "success" in triaxds.open_archive(arch)["/calibration/cli"].to_dataset()
    code = main([*args, "--flag-ill-posed", "-o", str(out_toml), "--figure", str(png)])
    got = capsys.readouterr()
    assert code == 0, got.err
    out = got.out
    assert "J&B" in out and "chi_tc = " in out  # every step printed
    assert "median NRMSE" in out and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the prediction of every test is in the archive beside the calibration: compare ranks it
    assert main(["compare", str(arch)]) == 0
    assert "simulations/cli_prediction" in triaxds.open_archive(arch)["/comparison"].attrs["candidate_groups"]
    doc = tomllib.loads(out_toml.read_text())
    assert "lambda" in doc["parameters"] and "lam" not in doc["parameters"]  # the paper's name
    assert doc["units"]["lambda"] == "1"
    # --figure draws the recipe: without --recipe it is refused in one line
    assert main(["calibrate", str(arch), "--vary", "H0", "-o", str(tmp_path / "x.toml"), "--figure", str(png)]) == 2
    assert "--recipe" in capsys.readouterr().err


def test_parameter_files_use_the_paper_names_and_read_both():
    par = NorSand.from_preset("cheng_jefferies_2020").params
    text = par.to_toml()
    assert "lambda = 0.02" in text and "lam =" not in text
    assert NorSandParameters.from_toml(text) == par
    assert NorSandParameters.from_toml(text.replace("lambda =", "lam =")) == par  # files written before
    with pytest.raises(ModelError, match="both"):
        NorSandParameters.from_dict({**par.to_dict(), "lambda": 0.02})


# ------------------------------------------------------------------------------ Model-Ig
@pytest.fixture(scope="module")
def model_ig_tests():
    """Eighteen drained tests of Model-Ig with the paper's glass-bead set: three gradings, three pressures,
    a dense and a loose specimen each (e0 0.06 below and 0.03 above the CSL)."""
    truth = from_preset("glass_beads_ig")
    par = truth.params
    cu = np.repeat([1.5, 3.0, 6.0], 6)
    p0 = np.tile(np.repeat([100.0, 200.0, 400.0], 2), 3)
    v_ref = par.v0 - par.v_g * truth.grading_index(cu) + par.dv
    e_c = v_ref - 1.0 - par.dv + par.dv * np.exp(-((p0 / par.p_ref) ** par.beta))
    prog = test_programme(material="glass_beads", Cu=cu, confinement=p0, e0=e_c + np.tile([-0.06, 0.03], 9))
    return truth, _quiet(simulate, truth, prog, n_increments=1500)


def test_model_ig_recipe_reads_its_csl_and_m_and_predicts(model_ig_tests):
    truth, data = model_ig_tests
    start = with_params(truth, {"a": 0.004, "A": 0.5, "k_R": 1.0, "M": 0.9})
    rr = _quiet(calibrate_paper_recipe, start, data, errors="flag", n_increments=600)
    got = rr.model.params
    # Eq. 14 through the three gradings' v_ref (Eq. 13's shape held where 18 points do not fix it, and said)
    assert got.v0 == pytest.approx(truth.params.v0, abs=0.02) and got.v_g == pytest.approx(truth.params.v_g, abs=0.02)
    assert rr.steps[0].startswith("CSL: Eq. 13")
    # M agrees with the measured critical stress ratio (the dense tests end a little above M at 30 %)
    assert got.M == pytest.approx(truth.params.M, rel=0.03)
    m = rr.metrics
    assert np.nanmedian(m["nrmse"].values[np.asarray(m["role"].values) == "prediction"]) < 0.05
    # Model-Ig's CSL needs each test's grading: unknown Cu is refused, naming the remedy of each interface
    blind = data.assign_coords(Cu=("test", np.full(data.sizes["test"], np.nan), data["Cu"].attrs))
    with pytest.raises(CalibrationError, match=r"no Cu.*--cu"):
        _quiet(calibrate_paper_recipe, start, blind, errors="flag", n_increments=300)


def test_a_failed_prediction_is_flagged_and_left_out_of_the_metrics():
    from triaxds.calibration import _recipe_prediction

    # Model-Cu's record of two undrained glass-bead tests is the data; Model-Ig cannot start the looser one
    # (its peak stress ratio M - k_R psi is negative there): that prediction fails, the other one stands
    prog = test_programme(
        material="glass_beads", Cu=1.5, confinement=[100.0, 400.0], e0=[0.6, 1.1], drainage="undrained"
    )
    data = _quiet(simulate, from_preset("glass_beads"), prog, n_increments=500)
    ig = from_preset("glass_beads_ig")
    ctest = str(data["test_id"].values[0])
    pred, _, metrics, _ = _quiet(_recipe_prediction, ig, ig, data, None, 500, ctest)
    status = prediction_status(pred)
    assert [s.split(":")[0] for s in status.values()] == ["ok", "failed"]
    failed = np.asarray(metrics["status"].values) != "ok"
    assert failed.tolist() == [False, False, True, True]  # the second test, q and u
    assert np.isnan(metrics["nrmse"].values[failed]).all() and np.isfinite(metrics["nrmse"].values[~failed]).all()
    assert all("not positive" in s for s in metrics["status"].values[failed])


def test_a_test_the_starting_set_cannot_run_is_no_warning_and_no_start_metric():
    from triaxds.calibration import _recipe_prediction

    # the data are Model-Cu's own records, so the calibrated set (Model-Cu) predicts both; the starting set
    # (Model-Ig, as above) cannot run the looser test: that is the "before" of the figure, not a failed
    # prediction, so no warning reaches the user (warnings are errors in this suite) and its NRMSE is NaN
    prog = test_programme(
        material="glass_beads", Cu=1.5, confinement=[100.0, 400.0], e0=[0.6, 1.1], drainage="undrained"
    )
    cu = from_preset("glass_beads")
    data = _quiet(simulate, cu, prog, n_increments=500)
    ctest = str(data["test_id"].values[0])
    _, start_pred, metrics, _ = _recipe_prediction(cu, from_preset("glass_beads_ig"), data, None, 500, ctest)
    assert [s.split(":")[0] for s in prediction_status(start_pred).values()] == ["ok", "failed"]
    second = np.asarray(metrics["test_id"].values) == str(data["test_id"].values[1])
    assert np.isnan(metrics["nrmse_start"].values[second]).all()
    assert np.isfinite(metrics["nrmse_start"].values[~second]).all() and np.isfinite(metrics["nrmse"].values).all()
    assert (np.asarray(metrics["status"].values) == "ok").all()
