"""Model-Ig (Muir Wood et al. 2010; paper Eqs. 13-14): critical state, grading index, numerics."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from triaxds.equations import reference_volume_ig, specific_volume_csl_ig
from triaxds.exceptions import FitError, ModelError
from triaxds.models.model_ig import (
    F_TOL,
    IgParameters,
    ModelIg,
    dilatancy_ig,
    grading_index,
    peak_stress_ratio,
)

PAPER = {
    "p_ref": 506.5,
    "beta": 0.145,
    "dv": 0.3,
    "v0": 1.57,
    "v_g": 0.57,
    "a": 0.0016,
    "M": 0.81,
    "A": 0.9,
    "k_R": 2.0,
    "k_D": 0.1,
}


@pytest.fixture(scope="module")
def model():
    return ModelIg.from_preset("glass_beads_ig")


def _end_errors(model, out):
    eta = out["q"][:, -1] / out["p"][:, -1]
    v_cs = model.csl_specific_volume(out["p"][:, -1], I_g=out["info"]["I_g"])
    return eta / model.params.M - 1.0, 1.0 + out["e"][:, -1] - v_cs


def test_preset_holds_the_paper_values(model):
    par = model.params.to_dict()
    for k, v in PAPER.items():
        assert par[k] == v, k
    # elasticity borrowed from Model-Cu's glass-bead set (Table 3)
    assert (par["G0"], par["K0"], par["n"]) == (60.0, 80.0, 0.5)
    assert model.source == "Model-Ig" and model.material == "glass_beads"
    d = model.to_dict()
    assert d["state_terms"] == "additive" and d["parameters"]["k_R"] == 2.0


def test_grading_index_talbot_closed_form():
    # alpha = ln 6 / ln Cu; I_g = alpha_lim / alpha with alpha_lim = 0.4 (fractal dimension 2.6)
    cu = np.array([1.0, 1.1, 5.0, 20.0, 6.0**2.5])
    alpha = np.log(6.0) / np.log(cu[1:])
    ig = grading_index(cu)
    assert ig[0] == 0.0  # single size
    np.testing.assert_allclose(ig[1:], 0.4 / alpha, rtol=1e-6)
    assert ig[-1] == pytest.approx(1.0, rel=1e-6)  # the limiting fractal grading itself


@pytest.mark.parametrize("loading,e0", [("drained", [0.60, 0.62, 0.40]), ("undrained", [0.65, 0.64, 0.30])])
def test_ends_at_M_on_its_own_csl(model, loading, e0):
    # dense (psi0 < 0) and loose (psi0 > 0) specimens of two gradings; large strain (the hyperbolic
    # hardening approaches eta_p only as a/eps_q^p -> 0, so "large" means several 100 %)
    out = model.integrate_batch(
        loading, Cu=[1.1, 1.1, 20.0], confinement=[400.0, 100.0, 400.0], e0=e0, eps_max=3.0, n_increments=6000
    )
    psi0 = out["info"]["psi0"]
    assert psi0.min() < -0.003 and psi0.max() > -0.01
    d_eta, d_v = _end_errors(model, out)
    assert np.all(np.abs(d_eta) < 3e-3), d_eta
    assert np.all(np.abs(d_v) < 2e-3), d_v
    # and it converges: the errors at 3.0 are smaller than at 1.0
    short = model.integrate_batch(
        loading, Cu=[1.1, 1.1, 20.0], confinement=[400.0, 100.0, 400.0], e0=e0, eps_max=1.0, n_increments=2000
    )
    _d_eta1, d_v1 = _end_errors(model, short)
    assert np.all(np.abs(d_v) < np.abs(d_v1))
    assert out["info"]["max_abs_f"] <= F_TOL
    if loading == "undrained":
        np.testing.assert_array_equal(out["eps_v"], 0.0)
        # u = total mean stress (cell pressure constant) - p'
        np.testing.assert_allclose(out["u"], np.array([[400.0], [100.0], [400.0]]) + out["q"] / 3 - out["p"])
    else:
        np.testing.assert_array_equal(out["u"], 0.0)
        # drained: constant radial stress
        np.testing.assert_allclose(
            out["p"] - out["q"] / 3, np.broadcast_to([[400.0], [100.0], [400.0]], out["p"].shape), rtol=1e-10
        )


def test_dense_dilates_and_peaks_loose_contracts(model):
    out = model.integrate_batch("drained", Cu=1.1, confinement=400.0, e0=[0.60, 0.70], eps_max=0.3, n_increments=1500)
    dense, loose = out["q"][0], out["q"][1]
    assert out["info"]["psi0"][0] < 0 < out["info"]["psi0"][1]
    assert dense.max() > dense[-1] * 1.01  # peak then softening
    assert np.all(np.diff(loose[1:]) > 0)  # monotonic hardening
    assert out["eps_v"][0, -1] < 0 < out["eps_v"][1, -1]


def test_grading_index_moves_the_csl_as_eq14(model):
    p = np.geomspace(10.0, 5000.0, 25)
    h = 1e-6
    for ig in (0.05, 0.2, 0.6):
        dvdig = (model.csl_specific_volume(p, I_g=ig + h) - model.csl_specific_volume(p, I_g=ig - h)) / (2 * h)
        np.testing.assert_allclose(dvdig, -PAPER["v_g"], rtol=1e-6)
    # and the simulated critical states follow: same psi0, two gradings -> end volumes differ by -v_g dI_g
    ig = np.array([0.1, 0.5])
    v_cs0 = model.csl_specific_volume(400.0, I_g=ig)
    e0 = v_cs0 - 1.0 - 0.03
    out = model.integrate_batch(
        "drained", Cu=[1.0, 1.0], I_g=ig, confinement=400.0, e0=e0, eps_max=3.0, n_increments=6000
    )
    _, d_v = _end_errors(model, out)
    assert np.all(np.abs(d_v) < 2e-3)
    v_end = 1.0 + out["e"][:, -1]
    # referred to the same p' (end pressures differ slightly), the shift is -v_g * 0.4
    shift = v_end[1] - model.csl_specific_volume(out["p"][1, -1], I_g=0.1)
    assert shift == pytest.approx(-PAPER["v_g"] * 0.4, abs=2e-3)


def test_state_terms_differ_only_through_psi(model):
    m = PAPER["M"]
    for psi in (-0.05, 0.0, 0.04):
        add = peak_stress_ratio(psi, m, 2.0, False), dilatancy_ig(0.5, psi, m, 0.9, 0.1, False)
        mul = peak_stress_ratio(psi, m, 2.0, True), dilatancy_ig(0.5, psi, m, 0.9, 0.1, True)
        if psi == 0.0:
            assert add == mul
        else:
            # multiplicative: the psi terms are scaled by M
            assert mul[0] - m == pytest.approx((add[0] - m) * m)
            assert mul[1] - 0.9 * (m - 0.5) == pytest.approx((add[1] - 0.9 * (m - 0.5)) * m)
    kw = dict(Cu=[1.1, 5.0], confinement=400.0, e0=[0.60, 0.55], eps_max=0.2, n_increments=800)
    mul_model = ModelIg.from_preset("glass_beads_ig", state_terms="multiplicative")
    a, b = model.integrate_batch("drained", **kw), mul_model.integrate_batch("drained", **kw)
    assert np.abs(a["q"] - b["q"]).max() > 5.0  # the readings differ when psi != 0
    # ... and coincide exactly when the psi terms are switched off
    a0 = ModelIg.from_preset("glass_beads_ig", k_R=0.0, k_D=0.0).integrate_batch("drained", **kw)
    b0 = ModelIg.from_preset("glass_beads_ig", k_R=0.0, k_D=0.0, state_terms="multiplicative").integrate_batch(
        "drained", **kw
    )
    np.testing.assert_array_equal(a0["q"], b0["q"])
    np.testing.assert_array_equal(a0["e"], b0["e"])
    # both end at the same critical state (psi = 0, eta = M)
    for mm in (model, mul_model):
        out = mm.integrate_batch("drained", Cu=1.1, confinement=400.0, e0=0.6, eps_max=3.0, n_increments=6000)
        d_eta, d_v = _end_errors(mm, out)
        assert abs(d_eta[0]) < 3e-3 and abs(d_v[0]) < 2e-3


@pytest.mark.parametrize("loading", ["drained", "undrained", "constant_p"])
def test_step_halving(loading):
    model = ModelIg.from_preset("glass_beads_ig", rtol=None)  # fixed increments: second order
    kw = dict(Cu=[1.1, 5.0, 20.0], confinement=[400.0, 100.0, 400.0], e0=[0.60, 0.45, 0.30], eps_max=0.3)
    coarse = model.integrate_batch(loading, n_increments=500, **kw)
    fine = model.integrate_batch(loading, n_increments=1000, **kw)
    dq = np.abs(coarse["q"] - fine["q"][:, ::2]).max(axis=1) / np.abs(fine["q"]).max(axis=1)
    de = np.abs(coarse["e"] - fine["e"][:, ::2]).max(axis=1)
    assert np.all(dq < 0.005), dq
    assert np.all(de < 0.002), de
    # second-order scheme: halving again shrinks the difference about fourfold
    finer = model.integrate_batch(loading, n_increments=2000, **kw)
    dq2 = np.abs(fine["q"] - finer["q"][:, ::2]).max(axis=1) / np.abs(finer["q"]).max(axis=1)
    assert np.all(dq / dq2 > 3.0)


@pytest.mark.parametrize("loading", ["drained", "undrained", "isotropic"])
def test_batch_kernel_matches_reference(loading):
    model = ModelIg.from_preset("glass_beads_ig", rtol=None)  # the reference integrates fixed increments
    kw = dict(Cu=[1.1, 20.0], confinement=[400.0, 100.0], e0=[0.60, 0.32], eps_max=0.1, n_increments=300)
    fast = model.integrate_batch(loading, **kw)
    ref = model.integrate_batch(loading, reference=True, **kw)
    # 1e-6 of each test's range, with a floor at round-off level (1e-9 kPa or 1e-12 strain)
    for k, floor in (("q", 1e-9), ("p", 1e-9), ("u", 1e-9), ("e", 1e-12), ("eps_v", 1e-12)):
        scale = np.maximum(np.abs(ref[k]).max(axis=1, keepdims=True), floor / 1e-6)
        assert np.all(np.abs(fast[k] - ref[k]) <= 1e-6 * scale), k
    assert ref["info"]["max_abs_f"] <= F_TOL


def test_isotropic_compression_is_elastic(model):
    out = model.integrate_batch("isotropic", Cu=1.1, confinement=100.0, e0=0.6, eps_max=0.002, n_increments=200)
    assert out["info"]["n_plastic_steps"][0] == 0
    np.testing.assert_array_equal(out["q"], 0.0)
    np.testing.assert_allclose(out["eps_v"], 3 * out["eps_a"])
    assert out["p"][0, -1] > 100.0


def test_elastic_unloading_and_reloading(model):
    up = np.linspace(0.0, 0.05, 501)
    down = np.linspace(0.05, 0.045, 51)[1:]
    back = np.linspace(0.045, 0.06, 151)[1:]
    path = np.concatenate([up, down, back])
    out = model.integrate_batch("drained", Cu=1.1, confinement=400.0, e0=0.62, eps_max=0.06, path=path / 0.06)
    q, p, e = out["q"][0], out["p"][0], out["e"][0]
    assert out["info"]["n_plastic_steps"][0] < 500 + 150  # no plastic strain while unloading
    j = 500
    # unloading slope = Young's modulus 9GK/(3K+G) of the hypoelastic law at that state
    from triaxds.equations import elastic_modulus

    g = elastic_modulus(60.0, e[j], p[j], 0.5)
    k = elastic_modulus(80.0, e[j], p[j], 0.5)
    slope = (q[j + 1] - q[j]) / (path[j + 1] - path[j])
    assert slope == pytest.approx(9 * g * k / (3 * k + g), rel=0.01)
    assert q[550] < q[500]
    # reloading is elastic until q is back on the yield surface, then continues near the monotonic curve
    mono = model.integrate_batch(
        "drained", Cu=1.1, confinement=400.0, e0=0.62, eps_max=0.06, path=np.linspace(0, 1, 601)
    )
    assert q[-1] == pytest.approx(mono["q"][0, -1], rel=0.02)


def test_simulate_through_drivers(model):
    from triaxds.drivers import simulate
    from triaxds.schema import build_tests

    # a "like" dataset with samples (its strain range sets eps_max)
    like = build_tests(
        [
            {
                "material": "glass_beads",
                "source": "experiment",
                "Cu": 1.1,
                "confinement": 400.0,
                "drainage": "drained",
                "e0": 0.6,
                "eps_a": np.array([0.0, 0.2]),
                "q": np.array([0.0, 500.0]),
                "p": np.array([400.0, 566.0]),
            },
            {
                "material": "glass_beads",
                "source": "experiment",
                "Cu": 5.0,
                "confinement": 100.0,
                "drainage": "undrained",
                "e0": 0.45,
                "eps_a": np.array([0.0, 0.1]),
                "q": np.array([0.0, 50.0]),
                "p": np.array([100.0, 90.0]),
            },
        ]
    )
    ds = simulate(model, like=like, n_increments=400)
    assert set(ds["source"].values) == {"Model-Ig"}
    assert ds.sizes["test"] == 2 and np.isfinite(ds["q"].values[0]).all()
    assert np.nanmax(ds["eps_a"].values[1]) == pytest.approx(0.1)
    assert '"state_terms": "additive"' in ds.attrs["model"]


def test_bad_input_raises_model_error(model):
    with pytest.raises(ModelError, match="k_R"):
        ModelIg({**PAPER, "G0": 60.0, "K0": 80.0, "n": 0.5, "k_R": -1.0})
    with pytest.raises(ModelError, match="missing"):
        ModelIg({"M": 0.81})
    with pytest.raises(ModelError, match="state_terms"):
        ModelIg.from_preset("glass_beads_ig", state_terms="sideways")
    with pytest.raises(ModelError, match="preset"):
        ModelIg.from_preset("nonexistent_material")
    with pytest.raises(ModelError, match="loading"):
        model.integrate_batch("sheared", Cu=1.1, confinement=100.0, e0=0.6, eps_max=0.1)
    with pytest.raises(ModelError, match="confinement"):
        model.integrate_batch("drained", Cu=1.1, confinement=-5.0, e0=0.6, eps_max=0.1)
    with pytest.raises(ModelError, match="Cu"):
        model.integrate_batch("drained", Cu=0.5, confinement=100.0, e0=0.6, eps_max=0.1)
    # a very loose undrained specimen liquefies: flagged (NaN after the failing increment, a warning naming
    # the test) while the others go on, or an error naming the test with errors="raise"
    kw = dict(Cu=[1.1, 20.0], confinement=400.0, e0=[0.6, 0.55], eps_max=0.3, n_increments=500)
    with pytest.warns(RuntimeWarning, match="specimen 1.*liquefaction"):
        out = model.integrate_batch("undrained", **kw)
    assert out["status"].tolist() == ["ok", "liquefied"]
    assert np.isfinite(out["q"][0]).all() and np.isnan(out["q"][1, -1]) and np.isfinite(out["q"][1, 0])
    with pytest.raises(ModelError, match="liquefaction"):
        model.integrate_batch("undrained", errors="raise", **kw)
    assert isinstance(IgParameters.from_dict({**PAPER, "G0": 60.0, "K0": 80.0, "n": 0.5}), IgParameters)


# ------------------------------------------------------------------------------------------------
# Eq. 13 / Eq. 14 fits (Fig. 19)
# ------------------------------------------------------------------------------------------------
def _synthetic_critical_states(noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    cus = np.array([1.1, 2.5, 5.0, 10.0, 20.0])
    ig = grading_index(cus)
    v_ref = reference_volume_ig(ig, 1.57, 0.57, 0.3)
    p = np.geomspace(50.0, 3000.0, 8)
    rows = [
        (c, pp, specific_volume_csl_ig(pp, vr, 0.3, 506.5, 0.145) - 1.0 + noise * rng.standard_normal())
        for c, vr in zip(cus, v_ref)
        for pp in p
    ]
    import xarray as xr

    c, pp, e = map(np.array, zip(*rows))
    return (
        xr.Dataset(
            {"p": ("test", pp, {"units": "kPa"}), "e": ("test", e, {"units": "1"})},
            coords={"Cu": ("test", c, {"units": "1"})},
        ),
        cus,
        v_ref,
    )


def test_fit_csl_ig_recovers_known_parameters():
    from triaxds.models.ig_fits import fit_csl_ig, fit_vref_ig

    cs, _cus, v_ref = _synthetic_critical_states()
    fit = fit_csl_ig(cs).dataset
    assert float(fit["p_ref"]) == pytest.approx(506.5, rel=1e-4)
    assert float(fit["beta"]) == pytest.approx(0.145, rel=1e-4)
    assert float(fit["dv"]) == pytest.approx(0.3, rel=1e-4)
    np.testing.assert_allclose(fit["v_ref"].values, v_ref, rtol=1e-5)
    for name in ("p_ref", "beta", "dv", "v_ref"):
        assert "units" in fit[name].attrs and "long_name" in fit[name].attrs
        assert f"{name}_stderr" in fit
    lin = fit_vref_ig(fit).dataset
    assert float(lin["v0"]) == pytest.approx(1.57, rel=1e-4)
    assert float(lin["v_g"]) == pytest.approx(0.57, rel=1e-3)
    # with scatter: estimates within a few standard errors, standard errors positive
    cs_n, _, _ = _synthetic_critical_states(noise=0.003, seed=3)
    fn = fit_csl_ig(cs_n, dv=0.3).dataset  # dv held at the paper's value, as the paper does (Muir Wood et al.)
    assert float(fn["dv"]) == 0.3 and np.isnan(float(fn["dv_stderr"]))
    assert abs(float(fn["beta"]) - 0.145) < 4 * float(fn["beta_stderr"]) + 1e-3
    ln = fit_vref_ig(fn).dataset
    assert abs(float(ln["v_g"]) - 0.57) < 4 * float(ln["v_g_stderr"]) + 1e-3
    for v in list(fn.variables) + list(ln.variables):
        assert fn.get(v, ln.get(v)).dtype.kind != "O"


def test_fit_csl_ig_reads_extracted_critical_states():
    from triaxds.models.ig_fits import fit_csl_ig

    cs, _, _v_ref = _synthetic_critical_states()
    cs = cs.rename(p="p_cs", e="e_cs")
    # two spoiled points flagged as not at critical state: left out unless include_all
    e = cs["e_cs"].values.copy()
    e[[0, 9]] += 0.2
    flag = np.ones(e.size, bool)
    flag[[0, 9]] = False
    cs = cs.assign(e_cs=("test", e), at_critical_state=("test", flag))
    fit = fit_csl_ig(cs).dataset
    assert float(fit["beta"]) == pytest.approx(0.145, rel=1e-4)
    assert fit.attrs["n_points"] == e.size - 2
    assert abs(float(fit_csl_ig(cs, include_all=True).dataset["beta"]) - 0.145) > 1e-3


def test_fits_reject_ill_posed_input():
    from triaxds.models.ig_fits import fit_csl_ig, fit_vref_ig

    cs, _, _ = _synthetic_critical_states()
    with pytest.raises(FitError, match="points"):
        fit_csl_ig(cs.isel(test=slice(0, 3)))
    with pytest.raises(FitError, match="grading"):
        fit_vref_ig(v_ref=[1.8], I_g=[0.1], dv=0.3)
    with pytest.raises(FitError, match="'p'"):
        fit_csl_ig(cs.drop_vars("p"))


def test_p_ref_is_the_reference_stress_and_the_old_p_cs_is_read():
    """p_cs means p' at critical state in triaxds; Model-Ig's Eq. 13 reference stress is p_ref.  Parameter
    mappings and files written before the rename (with p_cs) are read as p_ref; both names at once are refused."""
    from triaxds.models.model_ig import IgParameters

    full = {**PAPER, "G0": 60.0, "K0": 80.0, "n": 0.5}
    new = IgParameters.from_dict(full)
    old = IgParameters.from_dict({("p_cs" if k == "p_ref" else k): v for k, v in full.items()})
    assert old == new and new.p_ref == 506.5 and not hasattr(new, "p_cs")
    text = new.to_toml().replace("p_ref", "p_cs")
    assert IgParameters.from_toml(text) == new
    assert new.replace(p_cs=400.0).p_ref == 400.0
    with pytest.raises(ModelError, match="both 'p_cs'"):
        IgParameters.from_dict({**full, "p_cs": 1.0})
    assert ModelIg.from_preset("glass_beads_ig").params.p_ref == 506.5


def test_an_unknown_cu_is_refused_by_name_and_i_g_can_be_given_directly(model):
    """Model-Ig places its CSL by I_g (Eq. 14): a test of unknown Cu is refused with an error naming Cu and the
    tests; I_g given directly replaces Cu, and I_g = alpha_lim ln Cu / ln 6 reproduces the Cu = 3 tests."""
    from triaxds.drivers import simulate, test_programme

    kw = dict(material=model.material, confinement=[100.0, 300.0], e0=0.7, drainage="drained", eps_max=0.1)
    unknown = test_programme(Cu=np.nan, **kw)
    with pytest.raises(ModelError, match=r"tests \[.*Cunan.*\]: Model-Ig needs a known grading: Cu .*nan"):
        simulate(model, unknown, n_increments=100)
    known = test_programme(Cu=3.0, **kw)
    ig = 0.4 * np.log(3.0) / np.log(6.0)
    by_cu = simulate(model, known, n_increments=100)
    by_ig = simulate(model, unknown, n_increments=100, I_g=ig)
    np.testing.assert_allclose(by_ig["q"].values, by_cu["q"].values, rtol=1e-12)
    np.testing.assert_allclose(by_ig["e"].values, by_cu["e"].values, rtol=1e-12)


def _ig_critical_states(params, cus, noise=0.001, seed=0, line=None):
    from triaxds.equations import reference_volume_ig, specific_volume_csl_ig
    from triaxds.models.model_ig import grading_index

    rng = np.random.default_rng(seed)
    p = np.tile(np.geomspace(50.0, 3000.0, 8), len(cus))
    cu = np.repeat(np.asarray(cus, float), 8)
    if line is None:
        vr = reference_volume_ig(grading_index(cu), params.v0, params.v_g, params.dv)
        v = specific_volume_csl_ig(p, vr, params.dv, params.p_ref, params.beta)
    else:  # a straight semi-log CSL, which Eq. 13's curve cannot pin down
        v = line[0] - line[1] * np.log(p / 100.0)
    e = v - 1.0 + noise * rng.standard_normal(p.size)
    return xr.Dataset(
        {"p_cs": ("test", p), "e_cs": ("test", e), "at_critical_state": ("test", np.ones(p.size, bool))},
        coords={"Cu": ("test", cu)},
    )


def test_with_csl_gives_model_ig_the_whole_fitted_csl():
    """with_csl(fit_csl_ig(...)) puts the fitted v_ref in the model (v0 of Eq. 14, and v_g from several
    gradings): e_c of the model is the fitted CSL's, not the preset's (which sits 0.2 lower here)."""
    from triaxds.equations import reference_volume_ig, specific_volume_csl_ig
    from triaxds.models.ig_fits import fit_csl_ig
    from triaxds.models.model_ig import grading_index

    preset = ModelIg.from_preset()
    true = preset.params.replace(v0=preset.params.v0 + 0.2)
    for cus in ([2.0], [1.5, 3.0, 6.0]):
        fit = fit_csl_ig(_ig_critical_states(true, cus))
        assert str(fit.dataset.not_determined.values) == ""
        m = preset.with_csl(fit)
        ig = grading_index(np.asarray(cus, float))
        ec = (
            specific_volume_csl_ig(
                100.0,
                reference_volume_ig(ig, m.params.v0, m.params.v_g, m.params.dv),
                m.params.dv,
                m.params.p_ref,
                m.params.beta,
            )
            - 1.0
        )
        want = (
            specific_volume_csl_ig(
                100.0, reference_volume_ig(ig, true.v0, true.v_g, true.dv), true.dv, true.p_ref, true.beta
            )
            - 1.0
        )
        np.testing.assert_allclose(ec, want, atol=0.003)


def test_an_eq13_fit_whose_shape_the_data_do_not_fix_is_not_determined_and_not_used():
    from triaxds.models.ig_fits import fit_csl_ig

    fit = fit_csl_ig(_ig_critical_states(None, [2.0], line=(1.75, 0.02)))
    why = str(fit.dataset.not_determined.values)
    assert why and int(fit.dataset.p_ref_determined) == 0 and int(fit.dataset.dv_determined) == 0
    with pytest.raises(ModelError, match="not determined"):
        ModelIg.from_preset().with_csl(fit)
