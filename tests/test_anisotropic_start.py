"""Shearing from an anisotropic start (p'0, q0): every model starts with its yield surface through
eta0 = q0/p'0 (K0 or anisotropic consolidation, a seating load), and a run started there is the
continuation of a run loaded to eta0 first.

The continuation is exact in the state the yield surface is put through (the hardening variable of
Model-Cu and Model-Ig, NorSand's image stress), and in the curves up to the reference configuration of
the strains: a run started at eta0 measures its strains from there (engineering axial strain on the
height at the start of shearing, e = e0 - (1 + e0) eps_v on its own e0), so the two differ by a
relative amount of the order of the strain at which the second one starts (0.5 % here)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from triaxds.models import ModelCu, ModelIg, NorSand

K = 100  # the continuation starts at increment 100 of 4,000 over 20 % strain: eps_a = 0.005


def _models():
    ns = NorSand.from_preset("nerlerk_270_1")
    return [
        (ModelCu.from_preset("hostun"), dict(Cu=2.0, e0=0.60), "eps_dp"),
        (ModelCu.from_preset("hostun", hardening="printed"), dict(Cu=2.0, e0=0.66), "eps_dp"),
        (ModelIg.from_preset(), dict(Cu=2.0, e0=0.62), None),
        (ns, dict(Cu=1.0, e0=float(ns.critical_void_ratio(200.0)) - 0.05), "p_i"),
    ]


@pytest.mark.parametrize("loading", ["drained", "undrained"])
@pytest.mark.parametrize("case", [0, 2, 3], ids=["Model-Cu", "Model-Ig", "NorSand"])
def test_a_run_started_at_eta0_continues_a_run_loaded_to_eta0(case, loading):
    model, kw, state = _models()[case]
    a = model.integrate_batch(loading, confinement=200.0, eps_max=0.2, n_increments=4000, **kw)
    p0, q0, e0 = a["p"][0, K], a["q"][0, K], a["e"][0, K]
    assert 0.3 < q0 / p0 < 1.2  # an anisotropic start, of the order of K0 consolidation's
    b = model.integrate_batch(
        loading, Cu=kw["Cu"], confinement=p0, e0=e0, eps_max=0.2 - a["eps_a"][0, K], n_increments=4000 - K, q0=q0
    )
    assert b["q"][0, 0] == q0 and b["p"][0, 0] == p0 and b["status"][0] == "ok"
    if state is not None:  # the yield surface through (p'0, q0) is the one the first run reached there
        assert b[state][0, 0] == pytest.approx(a[state][0, K], rel=1e-8)
    qa, qb = a["q"][0, K:], b["q"][0]
    scale = np.max(np.abs(qa))
    assert np.max(np.abs(qb - qa)) < a["eps_a"][0, K] * scale, (model.source, np.max(np.abs(qb - qa)) / scale)
    if loading == "undrained":  # u from the start of the second run: zero there, the first run's increase after
        assert b["u"][0, 0] == pytest.approx(0.0, abs=1e-9)
        du = a["u"][0, K:] - a["u"][0, K]
        assert np.max(np.abs(b["u"][0] - du)) < a["eps_a"][0, K] * np.max(np.abs(a["u"][0]))


def test_model_cu_printed_hardening_starts_on_its_own_yield_surface():
    # Eq. 9 as printed (k_p = M_p p'/(G_p K)) hardens so slowly that its stress ratio at 0.5 % strain is tiny:
    # the state reached at 5 % strain is put back exactly by the start at that eta0
    model = ModelCu.from_preset("hostun", hardening="printed")
    a = model.integrate_batch("drained", Cu=2.0, confinement=200.0, e0=0.66, eps_max=0.2, n_increments=4000)
    k = 1000
    p0, q0, e0 = a["p"][0, k], a["q"][0, k], a["e"][0, k]
    b = model.integrate_batch("drained", Cu=2.0, confinement=p0, e0=e0, eps_max=0.15, n_increments=3000, q0=q0)
    assert b["eps_dp"][0, 0] == pytest.approx(a["eps_dp"][0, k], rel=1e-8)


@pytest.mark.parametrize("case", range(4), ids=["Model-Cu", "Model-Cu printed", "Model-Ig", "NorSand"])
def test_an_isotropic_start_is_unchanged_and_a_start_above_the_peak_is_refused(case):
    model, kw, _ = _models()[case]
    iso = model.integrate_batch("drained", confinement=200.0, eps_max=0.1, n_increments=500, **kw)
    zero = model.integrate_batch("drained", confinement=200.0, eps_max=0.1, n_increments=500, q0=0.0, **kw)
    np.testing.assert_array_equal(iso["q"], zero["q"])
    from triaxds.exceptions import ModelError

    with pytest.raises(ModelError, match="q0 must be finite and >= 0"):
        model.integrate_batch("drained", confinement=200.0, eps_max=0.1, n_increments=50, q0=-10.0, **kw)
    if case < 3:  # Model-Cu and Model-Ig: eta0 at or above the peak stress ratio of the state
        with pytest.raises(ModelError, match="at or above its peak stress ratio"):
            model.integrate_batch("drained", confinement=200.0, eps_max=0.1, n_increments=50, q0=600.0, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        both = model.integrate_batch(
            "drained", confinement=[200.0, 200.0], eps_max=0.1, n_increments=100, q0=[0.0, 60.0], **kw
        )
    assert both["q"][0, 0] == 0.0 and both["q"][1, 0] == 60.0


def test_the_recipe_predicts_tests_that_start_at_a_deviator():
    """The paper's recipe on a programme where half the tests were consolidated anisotropically (q0 of
    20-80 kPa): it used to fit, then stop at the prediction; every prediction now starts at the test's q0."""
    import triaxds
    from triaxds.calibration import CalibrationWarning
    from triaxds.drivers import simulate, test_programme

    true = ModelCu.from_preset("hostun")
    prog = test_programme(
        material="hostun",
        Cu=2.5,
        confinement=[100, 200, 400, 100, 200, 400],
        e0=[0.72] * 3 + [0.80] * 3,
        eps_max=0.3,
        drainage="drained",
        test_id=[f"T{i}" for i in range(6)],
    ).assign_coords(q0=("test", [0.0, 0.0, 0.0, 20.0, 40.0, 80.0]))
    data = simulate(true, prog, n_increments=300)
    np.testing.assert_allclose(data.q.values[:, 0], [0, 0, 0, 20, 40, 80])
    np.testing.assert_allclose(data.p.values[:, 0] - data.q.values[:, 0] / 3, [100, 200, 400] * 2)
    data = data.assign_coords(source=("test", ["experiment"] * 6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)  # one parameter may end on a bound: flagged, not raised
        rec = triaxds.calibrate_paper_recipe(
            ModelCu.from_preset("hostun"), data, errors="flag", include_all=True, n_increments=300
        )
    pred = rec.prediction
    np.testing.assert_allclose(pred.q.values[:, 0], [0, 0, 0, 20, 40, 80], atol=1e-9)
    assert (pred.q.values[3:, -1] > 100).all()
