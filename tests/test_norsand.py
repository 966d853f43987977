"""NorSand (triaxds.models.norsand) against its theory, its plain-Python reference and J&B's own program.

Sources
-------
* J&B: Jefferies & Been (2016), Soil Liquefaction: A Critical State Approach, 2nd ed., CRC Press.
* NorTxl2: the triaxial NorSand program that accompanies J&B (Excel/VBA, GPL-2, (c) 2015 Jefferies, Shuttle
  & Been; release 4, 2016-10-10), file "NorTxl2_r4_Nerlerk270.xlsm" (J&B's calibration file for Nerlerk
  270/1 sand).  The three runs tabulated below are the "Txl SimResults" sheets of copies of that file
  stored in the public repository github.com/luisez1988/NorSand-VT (commit c9b7eee, 2020), folders
  incrementalDriver/Drained_verification (NorTxl2_r4_Nerlerk270.xlsm: loose drained;
  CUTest_NorTxl2_r4_Nerlerk270.xlsm: J&B's parameter set for Golder's test CIU_G108) and
  incrementalDriver/Triaxial_jeffereis (dense drained).  Their VBA is NorTxl2 r4 unchanged (checked by
  extracting it); values are the program's output rounded to 5 significant digits.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from triaxds.calibration import calibrate
from triaxds.compare import compare, ranked_table
from triaxds.drivers import simulate, test_programme
from triaxds.exceptions import ModelError
from triaxds.models import ModelCu, ModelIg, NorSand, NorSandParameters, TriaxialModel
from triaxds.models import norsand_eqs as eq
from triaxds.models.protocol import DEFAULT_RTOL, INFO_KEYS, check_result
from triaxds.models.registry import get_model, presets_for
from triaxds.presets import PRESETS

P_AT = 101.3


def nerlerk(**kw):
    return NorSand.from_preset("nerlerk_270_1", **kw)


def e0_for(model, psi0, p0, cu=1.0):
    """Void ratio of a given state parameter (Eq. 2)."""
    return psi0 + model.critical_void_ratio(p0, cu)


def nortxl_model(pl, gmax_at_p0, p0, ocr=1.0, **kw):
    """NorSand with a NorTxl2 parameter set: CSL of the Nerlerk file, G = Gmax(p'0) (p'/p'0)^0.4, nu = 0.15."""
    par = dict(Gamma=0.875, lam=0.048 / 2.3, G_ref=gmax_at_p0 * (P_AT / p0) ** 0.4, m_G=0.4, nu=0.15, **pl)
    return NorSand(par, ocr=ocr, **kw)


# ------------------------------------------------------------------------------------------------
# parameters, presets, protocol
# ------------------------------------------------------------------------------------------------
def test_parameter_forms_are_exclusive_and_errors_name_the_problem():
    base = dict(M_tc=1.27, N=0.4, chi_tc=4.2, H0=75.0, H_y=200.0, nu=0.15, Ir=300.0)
    assert NorSandParameters.from_dict(dict(base, Gamma=0.875, lam=0.02)).csl_form == "semilog"
    assert NorSandParameters.from_dict(dict(base, e_ref=0.9, lam=0.03, xi=0.7)).csl_form == "power"
    grading = dict(a_e=0.59, b_e=0.18, c_e=0.12, a_lambda=0.005, b_lambda=0.006, c_lambda=0.14, xi=0.9)
    assert NorSandParameters.from_dict(dict(base, **grading)).csl_form == "grading"
    with pytest.raises(ModelError, match="exactly one CSL"):
        NorSandParameters.from_dict(dict(base, Gamma=0.875, lam=0.02, e_ref=0.9, xi=0.7))
    with pytest.raises(ModelError, match="needs \\['xi'\\]"):
        NorSandParameters.from_dict(dict(base, e_ref=0.9, lam=0.03))
    with pytest.raises(ModelError, match="Ir .* or as G_ref"):
        NorSandParameters.from_dict(dict(base, Gamma=0.875, lam=0.02, G_ref=4e4, m_G=0.4))
    with pytest.raises(ModelError, match="'N' = 1 1 is out of range"):
        NorSandParameters.from_dict(dict(base, Gamma=0.875, lam=0.02, N=1.0))
    with pytest.raises(ModelError, match="lambda chi_tc"):  # chi_i of Eq. 3 undefined
        NorSandParameters.from_dict(dict(base, Gamma=0.875, lam=0.35))


def test_every_preset_number_has_a_source_and_partial_presets_say_what_is_missing():
    names = presets_for("norsand")
    assert {"nerlerk_270_1", "cheng_jefferies_2020", "erksak_330_0.7", "ticino_4", "toyoura", "fraser_river"} <= set(
        names
    )
    for name in names:
        pre = PRESETS[name]
        assert set(pre["parameters"]) <= set(pre["sources"]), name
        assert pre["reference"]
    # J&B Table 2.1 tabulates lambda_10: the preset holds the natural-log slope
    assert PRESETS["erksak_330_0.7"]["parameters"]["lam"] * math.log(10) == pytest.approx(0.031)
    with pytest.raises(ModelError, match=r"also needs \['N', 'H0', 'H_y', 'nu', 'Ir \(or G_ref and m_G\)'\]"):
        NorSand.from_preset("erksak_330_0.7")
    m = NorSand.from_preset("erksak_330_0.7", N=0.3, H0=100.0, H_y=0.0, Ir=300.0, nu=0.15)
    assert m.material == "erksak_330_0.7" and m.params.Gamma == 0.816
    assert NorSand.from_preset("cheng_jefferies_2020").p_at == 100.0


def test_norsand_follows_the_model_protocol_for_every_loading():
    model = nerlerk()
    assert isinstance(model, TriaxialModel) and get_model("norsand") is NorSand
    e0 = [e0_for(model, psi, p) for psi, p in ((-0.1, 100.0), (0.02, 200.0), (0.06, 400.0))]
    for loading in ("drained", "undrained", "isotropic", "constant_p"):
        kw = dict(Cu=1.0, confinement=[100.0, 200.0, 400.0], e0=e0, eps_max=0.004 if loading == "isotropic" else 0.1)
        out = model.integrate_batch(loading, n_increments=200, record_every=4, **kw)
        check_result(out, 3, "NorSand")
        assert set(out["info"]) >= set(INFO_KEYS) and (out["status"] == "ok").all()
        ev = out["eps_v"]
        np.testing.assert_allclose(out["e"], np.array(e0)[:, None] - (1 + np.array(e0)[:, None]) * ev, rtol=1e-12)
        np.testing.assert_allclose(out["p"][:, 0], kw["confinement"])
        if loading == "undrained":
            assert np.all(ev == 0.0)
            np.testing.assert_allclose(out["u"], np.array(kw["confinement"])[:, None] + out["q"] / 3 - out["p"])
        else:
            assert np.all(out["u"] == 0.0)
        if loading == "constant_p":
            np.testing.assert_allclose(
                out["p"], np.array(kw["confinement"])[:, None] * np.ones_like(out["p"]), rtol=1e-12
            )
        if loading == "isotropic":  # elastic (no isotropic hardening): the yield surface keeps R
            np.testing.assert_allclose(out["p_i"] / out["p"], 1 / math.e, rtol=1e-12)
            assert np.all(out["info"]["n_plastic_steps"] == 0) and np.all(out["q"] == 0)
        again = model.integrate_batch(loading, path=np.linspace(0, 1, 201), record_every=4, **kw)
        np.testing.assert_array_equal(again["q"], out["q"])
    d = model.to_dict()
    back = get_model(d["model"]).from_dict(d)
    assert back.to_dict() == d and type(back) is NorSand


def test_bad_input_gets_a_clear_error():
    m = nerlerk()
    kw = dict(Cu=1.0, confinement=200.0, e0=0.7, eps_max=0.1)
    with pytest.raises(ModelError, match="unknown NorSand integration option"):
        m.integrate_batch("drained", hardening="x", **kw)
    with pytest.raises(ModelError, match="'eps_max' = 1 .* for natural strain"):
        m.integrate_batch("drained", **dict(kw, eps_max=1.0))
    with pytest.raises(ModelError, match="ocr = 0.5 .* must be a finite number >= 1"):
        m.integrate_batch("drained", ocr=[1.0, 0.5], **kw)
    with pytest.raises(ModelError, match="largest ocr this state allows is"):
        m.integrate_batch("drained", ocr=50.0, **dict(kw, e0=e0_for(m, 0.05, 200.0)))
    with pytest.raises(ModelError, match="M_i = .* <= 0"):
        m.integrate_batch("drained", **dict(kw, e0=e0_for(m, 0.9, 200.0)))
    # only the grading-law CSL (Eq. 4) reads Cu: an unknown grading is accepted otherwise
    assert m.integrate_batch("drained", **dict(kw, Cu=np.nan))["status"].tolist() == ["ok"]
    graded = NorSand(
        {k: v for k, v in m.params.to_dict().items() if k not in ("Gamma", "lam")}
        | dict(a_e=0.59, b_e=0.18, c_e=0.12, a_lambda=0.005, b_lambda=0.006, c_lambda=0.14, xi=0.9)
    )
    with pytest.raises(ModelError, match="'Cu' = nan"):
        graded.integrate_batch("drained", **dict(kw, Cu=np.nan))
    with pytest.raises(ModelError, match="strain 'lagrangian' unknown"):
        NorSand(m.params, strain="lagrangian")


# ------------------------------------------------------------------------------------------------
# the numerics: consistency, reference, refinement
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("strain", ["natural", "engineering"])
def test_kernel_agrees_with_the_plain_reference(strain):
    m = nerlerk(strain=strain, rtol=None)  # fixed increments: the same steps in both
    e0 = [e0_for(m, psi, p) for psi, p in ((-0.12, 100.0), (0.0, 300.0), (0.07, 500.0))]
    kw = dict(Cu=1.0, confinement=[100.0, 300.0, 500.0], e0=e0, eps_max=0.2, n_increments=150)
    for loading in ("drained", "undrained", "constant_p"):
        fast = m.integrate_batch(loading, **kw)
        ref = m.integrate_batch(loading, reference=True, **kw)
        for k in ("q", "p", "e", "p_i"):
            np.testing.assert_allclose(fast[k], ref[k], rtol=1e-8, err_msg=f"{loading} {k}")
        np.testing.assert_array_equal(fast["info"]["n_plastic_steps"], ref["info"]["n_plastic_steps"])


@pytest.mark.parametrize("rtol,f_max", [(None, 1e-9), (DEFAULT_RTOL, 1e-6)])
@pytest.mark.parametrize("loading", ["drained", "undrained", "constant_p"])
def test_consistency_condition_holds_at_every_plastic_step(loading, rtol, f_max):
    """Eq. 5 recomputed from the recorded states (e, p', q, p_i) with the documented equations.  Fixed
    increments end on the yield surface (|f| <= f_tol); an error-controlled step records the extrapolation of
    two states on it, which lies off it by about the local error squared and is pulled back by the next
    step's return mapping (the drift does not accumulate)."""
    m = nerlerk(rtol=rtol)
    p0 = np.array([100.0, 200.0, 400.0, 400.0])
    psi0 = np.array([-0.15, -0.05, 0.03, 0.08])
    e0 = e0_for(m, psi0, p0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the loosest undrained specimen may liquefy
        out = m.integrate_batch(
            loading, Cu=1.0, confinement=p0, e0=e0, eps_max=0.25, n_increments=1000, ocr=[3.0, 1.5, 1.1, 1.0]
        )
    assert out["info"]["tolerance"] == 1e-10 and out["info"]["max_abs_f"] <= 1e-10
    chi_i = m.initial_state(1.0, p0, e0)["chi_i"][:, None]
    psii = out["e"] - m.critical_void_ratio(out["p_i"])
    f = eq.yield_function(out["p"], out["q"], out["p_i"], eq.image_stress_ratio(psii, 1.27, 0.4, chi_i))
    plastic = np.diff(out["eps_qp"], axis=1) > 0
    ok = np.isfinite(f[:, 1:]) & plastic
    assert ok.sum() > 1000 and np.max(np.abs(f[:, 1:][ok])) < f_max
    # inside the yield surface (elastic start of the over-consolidated specimens) f < 0
    elastic = ~plastic & np.isfinite(f[:, 1:])
    assert elastic.any() and np.all(f[:, 1:][elastic] <= 1e-10)


def test_convergence_under_step_refinement():
    m = nerlerk(rtol=None)  # fixed increments (the error-controlled default: tests/test_accuracy.py)
    p0 = np.array([100.0, 400.0, 400.0])
    kw = dict(Cu=1.0, confinement=p0, e0=e0_for(m, np.array([-0.15, -0.02, 0.05]), p0), eps_max=0.3)
    at = np.linspace(0.01, 0.3, 30)

    def q_at(n, loading):
        out = m.integrate_batch(loading, n_increments=n, **kw)
        return np.array([np.interp(at, out["eps_a"][i], out["q"][i]) for i in range(3)])

    for loading in ("drained", "undrained"):
        q = {n: q_at(n, loading) for n in (500, 1000, 2000, 4000)}
        d = [np.max(np.abs(q[n] - q[2 * n]) / np.max(np.abs(q[4000]))) for n in (500, 1000, 2000)]
        # first-order scheme: each halving of the increment halves the change (ratios ~2)
        assert d[0] > d[1] > d[2] and 1.5 < d[0] / d[1] < 2.6 and 1.5 < d[1] / d[2] < 2.6, (loading, d)
        assert d[2] < 1e-3  # 2,000 increments over 30 % strain: q within 0.1 % of the batch's largest q
        # ... and each specimen against its own scale (the batch's largest q hides a small specimen's error):
        # first order for every specimen whose change is above rounding, and the stated accuracy of the
        # default 2,000 increments holds specimen by specimen (0.35 % for the loose undrained one here)
        own = np.array(
            [np.max(np.abs(q[n] - q[2 * n]), axis=1) / np.max(np.abs(q[4000]), axis=1) for n in (500, 1000, 2000)]
        )
        for i in range(own.shape[1]):
            di = own[:, i]
            assert di[0] > di[1] > di[2] and 1.5 < di[0] / di[1] < 3.0 and 1.5 < di[1] / di[2] < 3.0, (loading, i, di)
        assert np.all(own[2] < 5e-3), (loading, own[2])


# ------------------------------------------------------------------------------------------------
# the science: image condition, peak strength, critical state, undrained behaviour
# ------------------------------------------------------------------------------------------------
def _plastic_volumetric_strain(model, out, i=0):
    """eps_v^p from the recorded strains: natural eps_v minus the elastic part int dp'/K (Eq. 11)."""
    g_ref, m_g = model.params.elasticity(model.p_at)
    kg = eq.bulk_to_shear_ratio(model.params.nu)
    e0 = out["e"][i, 0]
    ev_nat = np.log((1 + e0) / (1 + out["e"][i]))
    p = out["p"][i]
    ev_e = model.p_at**m_g / (kg * g_ref) * (p ** (1 - m_g) - p[0] ** (1 - m_g)) / (1 - m_g)
    return ev_nat - ev_e


@pytest.mark.parametrize("psi0", [-0.05, -0.1, -0.15, -0.2])
def test_image_condition_and_peak_strength_in_drained_tests(psi0):
    """J&B Ch. 2-3: (i) the image condition -- plastic volume change stops (D^p = 0) when eta reaches
    M_i = M_tc (1 - chi_i N |psi_i| / M_tc) < M_tc; (ii) maximum dilatancy D_min = chi_tc psi (the definition
    of chi_tc; chi_i = chi_tc / (1 - lambda chi_tc / M_tc) makes the model reproduce it, J&B's approximation);
    (iii) Nova's stress-dilatancy at peak, eta_max = M_tc - (1 - N) D_min (eta_max grows with -psi).
    Dilatancy is measured from the strains, D^p = d eps_v^p / d eps_q^p."""
    m = nerlerk()
    p0 = 200.0
    e0 = e0_for(m, psi0, p0)
    out = m.integrate_batch("drained", Cu=1.0, confinement=p0, e0=e0, eps_max=0.3, n_increments=6000)
    evp = _plastic_volumetric_strain(m, out)
    eqp = out["eps_qp"][0]
    dp = np.diff(evp) / np.diff(eqp)  # D^p on each increment
    mid = lambda a: 0.5 * (a[1:] + a[:-1])  # noqa: E731
    eta, e, p, pi = mid(out["q"][0] / out["p"][0]), mid(out["e"][0]), mid(out["p"][0]), mid(out["p_i"][0])
    chi_i = m.initial_state(1.0, p0, e0)["chi_i"][0]
    psi = e - m.critical_void_ratio(p)
    psii = e - m.critical_void_ratio(pi)
    # (i) image condition where D^p changes sign (contraction -> dilation), located between the samples by
    # linear interpolation: the error-controlled integration meets it to ~1e-5 (fixed increments: 2.4e-3)
    k = int(np.flatnonzero((dp[:-1] > 0) & (dp[1:] <= 0))[0])
    w = dp[k] / (dp[k] - dp[k + 1])
    mi = 1.27 * (1 - chi_i * 0.4 * abs(psii[k] + w * (psii[k + 1] - psii[k])) / 1.27)
    assert eta[k] + w * (eta[k + 1] - eta[k]) == pytest.approx(mi, rel=1e-4) and mi < 1.27
    # (ii) maximum dilatancy
    j = int(np.argmin(dp))
    assert dp[j] / psi[j] == pytest.approx(4.2, rel=0.05)
    # (iii) peak stress ratio (drained: at peak q)
    eta_max = float(np.max(out["q"][0] / out["p"][0]))
    assert eta_max == pytest.approx(1.27 - (1 - 0.4) * dp[j], rel=0.01)


@pytest.mark.parametrize("psi0,p0", [(0.06, 300.0), (-0.08, 100.0), (-0.15, 400.0)])
def test_critical_state_is_reached_at_large_strain(psi0, p0):
    """eta -> M_tc, psi -> 0 and dilatancy -> 0 at large strain, drained and at constant p' (J&B Ch. 3)."""
    m = nerlerk()
    e0 = e0_for(m, psi0, p0)
    for loading in ("drained", "constant_p"):
        out = m.integrate_batch(loading, Cu=1.0, confinement=p0, e0=e0, eps_max=0.95, n_increments=6000)
        q, p, e = out["q"][0], out["p"][0], out["e"][0]
        assert q[-1] / p[-1] == pytest.approx(1.27, rel=0.01), loading
        assert abs(e[-1] - m.critical_void_ratio(p[-1])) < 0.003, loading
        assert abs(psi0) > 10 * abs(e[-1] - m.critical_void_ratio(p[-1]))
        assert abs(np.diff(out["eps_v"][0][-100:]).sum()) < 1e-3


def test_undrained_tests_are_at_constant_volume_and_end_on_the_csl():
    """Undrained: e stays e0, so the critical state is at p'_cs = exp((Gamma - e0)/lambda) (Eq. 1); a dense
    specimen dilates (p' rises), a loose one contracts, and a very loose one liquefies statically."""
    m = nerlerk()
    p0 = np.array([200.0, 200.0])
    e0 = e0_for(m, np.array([-0.08, 0.03]), p0)
    out = m.integrate_batch("undrained", Cu=1.0, confinement=p0, e0=e0, eps_max=0.9, n_increments=6000)
    assert np.all(out["eps_v"] == 0) and np.all(out["e"] == e0[:, None])
    p_cs = np.exp((0.875 - e0) / (0.048 / 2.3))
    np.testing.assert_allclose(out["p"][:, -1], p_cs, rtol=0.02)
    np.testing.assert_allclose(out["q"][:, -1] / out["p"][:, -1], 1.27, rtol=0.01)
    assert p_cs[0] > p0[0] > p_cs[1]
    with pytest.warns(RuntimeWarning, match="static liquefaction"):
        loose = m.integrate_batch(
            "undrained", Cu=1.0, confinement=400.0, e0=e0_for(m, 0.2, 400.0), eps_max=0.3, n_increments=3000
        )
    assert loose["status"].tolist() == ["liquefied"]
    qq = loose["q"][0][np.isfinite(loose["q"][0])]
    assert qq.max() > 10 * qq[-1]  # peak, then collapse of strength


def test_cap_softening_only_acts_in_undrained_loading():
    """Cheng & Jefferies (2020), Fig. 5: with the softening term the undrained strength falls faster with
    strain; J&B's NorTxl2 applies it to undrained loading only."""
    kw = dict(Cu=1.0, confinement=400.0, eps_max=0.1, n_increments=2000)
    on, off = nerlerk(), nerlerk(cap_softening=False)
    e0 = e0_for(on, 0.05, 400.0)
    u_on = on.integrate_batch("undrained", e0=e0, **kw)
    u_off = off.integrate_batch("undrained", e0=e0, **kw)
    k = np.searchsorted(u_on["eps_a"][0], 0.03)
    assert u_on["q"][0, k] < 0.9 * u_off["q"][0, k]
    np.testing.assert_array_equal(
        on.integrate_batch("drained", e0=e0, **kw)["q"], off.integrate_batch("drained", e0=e0, **kw)["q"]
    )


def test_over_consolidation_gives_an_elastic_start():
    """Inside the yield surface (R > 1) the response is elastic: q = E eps_a (natural strain), E = 9KG/(3K + G)
    at p' varying along dq = 3 dp'."""
    m = NorSand.from_preset("cheng_jefferies_2020", ocr=1.5)  # m_G = 1: G = I_r p' with I_r = 300
    p0 = 100.0
    out = m.integrate_batch("drained", Cu=1.0, confinement=p0, e0=e0_for(m, -0.1, p0), eps_max=0.002, n_increments=400)
    n_el = int(np.argmax(np.diff(out["eps_qp"][0]) > 0))
    assert n_el > 10
    q = out["q"][0, :n_el]
    ea = -np.log(1 - out["eps_a"][0, :n_el])
    ir, kg = 300.0, eq.bulk_to_shear_ratio(0.15)
    # elastic drained path with G = I_r p': dq = E d eps_a and dp' = dq / 3 give q = 3 p'0 (exp(E' eps_a) - 1)
    e_over_p = 9 * kg * ir / (3 * kg + 1)
    np.testing.assert_allclose(q, 3 * p0 * (np.exp(e_over_p * ea / 3) - 1), rtol=1e-3)  # first-order steps


# ------------------------------------------------------------------------------------------------
# worked examples: J&B's NorTxl2 program (see the module docstring)
# ------------------------------------------------------------------------------------------------
# (eps_a [%], q [kPa], p' [kPa], eps_v [%]) of NorTxl2's output
NORTXL_LOOSE_DRAINED = [
    (0.49821, 160.37, 553.46, 0.4034),
    (0.99991, 280.04, 593.35, 0.76001),
    (1.99701, 450.59, 650.20, 1.3591),
    (5.00191, 735.68, 745.23, 2.6532),
    (10.00005, 967.69, 822.56, 4.0245),
    (20.0014, 1211.9, 903.98, 5.5567),
]
NORTXL_DENSE_DRAINED = [
    (0.50115, 369.56, 624.88, 0.31552),
    (0.99948, 607.82, 704.30, 0.51981),
    (2.00315, 919.36, 808.14, 0.69356),
    (4.99868, 1312.6, 939.22, 0.24764),
    (8.46943, 1398.9, 967.98, -0.87862),
    (15.00217, 1309.2, 938.10, -2.8629),
]
NORTXL_CIU_G108 = [
    (0.502, 232.39, 331.51, 0.01635),
    (0.99748, 208.84, 228.83, 0.02661),
    (2.00001, 137.21, 128.55, 0.03664),
    (4.99813, 53.146, 43.379, 0.04515),
    (10.00148, 39.102, 30.821, 0.04641),
    (19.70864, 38.731, 30.497, 0.04644),
]


@pytest.mark.parametrize(
    "pl,gmax,p0,psi0,ocr,drainage,table",
    [
        # NorTxl2 inputs: Mtc, N, chi_tc, H0, Hy; Gmax at p'0 [kPa]; p'0; psi0; OCR; drainage; table
        pytest.param(
            dict(M_tc=1.45, N=0.43, chi_tc=3.4, H0=50.0, H_y=0.0),
            71500.0,
            500.0,
            0.108,
            1.0,
            "drained",
            NORTXL_LOOSE_DRAINED,
            id="loose-drained",
        ),
        pytest.param(
            dict(M_tc=1.27, N=0.4, chi_tc=3.5, H0=65.0, H_y=70.0),
            80000.0,
            501.0,
            -0.105,
            1.05,
            "drained",
            NORTXL_DENSE_DRAINED,
            id="dense-drained",
        ),
        # J&B's own Nerlerk 270/1 parameter set for test CIU_G108 ('Summary & Properties', data set 10)
        pytest.param(
            dict(M_tc=1.27, N=0.4, chi_tc=4.2, H0=70.0, H_y=180.0),
            65000.0,
            495.0,
            0.059,
            1.13,
            "undrained",
            NORTXL_CIU_G108,
            id="J&B-CIU_G108",
        ),
    ],
)
def test_agreement_with_nortxl2(pl, gmax, p0, psi0, ocr, drainage, table):
    """Tolerances: q within 1 % of the test's largest q, p' within 1 % of p'0, eps_v within 0.01 % strain
    (NorTxl2 steps in plastic shear strain, 3,700 steps to 22 %, we in axial strain; its undrained pore fluid
    has K_f = 1e6 kPa, given here as pore_fluid_modulus)."""
    m = nortxl_model(pl, gmax, p0, ocr, pore_fluid_modulus=1e6)
    t = np.array(table)
    out = m.integrate_batch(drainage, Cu=1.0, confinement=p0, e0=e0_for(m, psi0, p0), eps_max=0.21, n_increments=4200)
    ea = 100 * out["eps_a"][0]
    q = np.interp(t[:, 0], ea, out["q"][0])
    p = np.interp(t[:, 0], ea, out["p"][0])
    ev = np.interp(t[:, 0], ea, 100 * out["eps_v"][0])
    qmax = t[:, 1].max()
    assert np.max(np.abs(q - t[:, 1])) < 0.01 * qmax
    assert np.max(np.abs(p - t[:, 2])) < 0.01 * p0
    assert np.max(np.abs(ev - t[:, 3])) < 0.01
    if drainage == "drained" and psi0 < 0:  # the peak: 1398.9 kPa at eps_a = 8.47 % in NorTxl2
        k = int(np.argmax(out["q"][0]))
        assert out["q"][0, k] == pytest.approx(1398.9, rel=0.005) and ea[k] == pytest.approx(8.469, rel=0.05)
    if drainage == "undrained":  # J&B's 'key results': peak (instability) and steady state
        assert out["q"][0].max() == pytest.approx(233.17, rel=0.01)
        assert out["q"][0, -1] == pytest.approx(38.731, rel=0.01)


# ------------------------------------------------------------------------------------------------
# CSL from a triaxds fit, calibration and comparison with the other models
# ------------------------------------------------------------------------------------------------
def test_the_csl_can_be_taken_from_a_triaxds_fit(tmp_path):
    """fit_csl (Eq. 3) on critical states of NorSand simulations gives back the CSL they were made with; with_csl
    puts a /fits/csl group into the model (the fit's p_at converted)."""
    from triaxds.critical_state import extract_critical_state, fit_csl
    from triaxds.io import to_archive
    from triaxds.io.archive import read_group

    truth = NorSand.from_preset("nerlerk_270_1").with_csl(_power_fit(e_ref=0.85, lam=0.05, xi=0.6, p_at=100.0))
    assert truth.params.csl_form == "power"
    assert truth.params.lam == pytest.approx(0.05 * (P_AT / 100.0) ** 0.6)
    np.testing.assert_allclose(
        truth.critical_void_ratio([50.0, 500.0]), 0.85 - 0.05 * (np.array([50, 500]) / 100) ** 0.6
    )
    prog = test_programme(
        material="nerlerk_270_1",
        Cu=1.0,
        confinement=[50.0, 150.0, 400.0, 800.0],
        e0=[0.80, 0.78, 0.75, 0.73],
        drainage="drained",
        eps_max=0.9,
    )
    sims = simulate(truth, prog, n_increments=3000)
    cs = extract_critical_state(sims)
    fit = fit_csl(cs, xi=0.6, include_all=True)
    to_archive({"fits/csl": fit.dataset}, tmp_path / "csl.nc")  # the CSL as a user's archive holds it
    model = nerlerk().with_csl(read_group(tmp_path / "csl.nc", "fits/csl"))
    assert model.params.e_ref == pytest.approx(0.85, abs=0.003)
    assert model.params.lam == pytest.approx(truth.params.lam, rel=0.05)
    with pytest.raises(ModelError, match="neither e_ref"):
        nerlerk().with_csl(cs)


def _power_fit(**v):
    import xarray as xr

    return xr.Dataset(
        {k: ("material", [v[k]]) for k in ("e_ref", "xi")} | {"lambda": ("material", [v["lam"]])},
        coords={"material": ["nerlerk_270_1"]},
        attrs={"p_at": v["p_at"]},
    )


def test_calibrate_recovers_norsand_parameters():
    truth = nerlerk()
    p0 = np.array([100.0, 300.0, 300.0])
    prog = test_programme(
        material="nerlerk_270_1",
        Cu=1.0,
        confinement=p0,
        e0=e0_for(truth, np.array([-0.1, -0.05, 0.04]), p0),
        drainage=["drained", "drained", "undrained"],
        eps_max=0.2,
    )
    data = simulate(truth, prog, n_increments=400)
    data = data.assign_coords(source=("test", ["experiment"] * data.sizes["test"]))
    start = nerlerk(H0=150.0, chi_tc=3.0)
    res = calibrate(start, data, vary=["H0", "chi_tc"], n_increments=400, name="ns")
    assert res.success
    assert res.values["H0"] == pytest.approx(75.0, rel=1e-3) and res.values["chi_tc"] == pytest.approx(4.2, rel=1e-3)


def test_compare_and_the_report_rank_norsand_beside_model_cu_and_model_ig(tmp_path):
    """The three models on the same tests through simulate and compare: on data made by NorSand, NorSand ranks
    first (zero error), the ranking table lists every model, and the report's comparison names all three."""
    from triaxds.io import to_archive
    from triaxds.report import build_report

    truth = nerlerk(material="glass_beads")
    p0 = np.array([100.0, 400.0])
    prog = test_programme(
        material="glass_beads",
        Cu=1.1,
        confinement=p0,
        e0=e0_for(truth, np.array([-0.08, 0.0]), p0),
        drainage="drained",
        eps_max=0.15,
    )
    data = simulate(truth, prog, n_increments=500).assign_coords(source=("test", ["experiment"] * 2))
    cands = [
        simulate(m, data, n_increments=500)
        for m in (
            nerlerk(material="glass_beads"),
            ModelCu.from_preset("glass_beads"),
            ModelIg.from_preset("glass_beads_ig"),
        )
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        comp = compare(data, *cands)
    assert set(comp["candidate"].values) == {"NorSand", "Model-Cu", "Model-Ig"}
    assert float(comp["nrmse_q"].sel(candidate="NorSand").max()) < 1e-6
    table = ranked_table(comp)
    first = table.sort_values("rank").iloc[0]
    assert first["candidate"] == "NorSand"
    groups = {"tests": data, "comparison": comp}
    groups.update({f"simulations/{c.attrs['model_source'].lower().replace('-', '_')}": c for c in cands})
    to_archive(groups, tmp_path / "three.nc")
    html = build_report(tmp_path / "three.nc", tmp_path / "three.html").read_text(encoding="utf-8")
    assert "Data vs Model-Cu, Model-Ig, NorSand" in html
    assert html.count("NorSand") >= 3


def test_a_state_beyond_the_cap_softening_term_is_flagged_not_integrated():
    """Cap softening (Eq. 10) divides by eta_L = M_i - chi_i psi_i; in a strongly dilating undrained test with
    a steep curved CSL eta_L falls towards 0, the term outruns the stress and no plastic state satisfies the
    consistency condition.  The specimen is flagged where that happens (kernel and reference alike); without
    the term it reaches its critical state."""
    par = {**nerlerk().params.to_dict(), "M_tc": 1.494, "chi_tc": 7.112, "H0": 46.33, "G_ref": 3.795e4}
    par = {k: v for k, v in par.items() if k not in ("Gamma", "lam")} | {"e_ref": 0.8772, "lam": 0.03, "xi": 0.9}
    kw = dict(Cu=1.0, confinement=100.0, e0=0.598, eps_max=0.2, n_increments=400)
    with pytest.warns(RuntimeWarning, match="no plastic state satisfies the consistency condition"):
        out = NorSand(par).integrate_batch("undrained", **kw)
    with pytest.warns(RuntimeWarning, match="no plastic state satisfies the consistency condition"):
        ref = NorSand(par).integrate_batch("undrained", reference=True, **kw)
    assert out["status"].tolist() == ref["status"].tolist() == ["failed"]
    n = int(np.isfinite(out["q"][0]).sum())
    assert 20 < n < 400 and n == int(np.isfinite(ref["q"][0]).sum())
    full = NorSand(par, cap_softening=False).integrate_batch("undrained", **kw)
    assert full["status"].tolist() == ["ok"]


# ------------------------------------------------------------------------------------------------
# real data (shipped GrainLearning files, ../shared/data Bio-Bio; loaders and protocol of
# benchmarks/real_data_three_models.py)
# ------------------------------------------------------------------------------------------------
def _study():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "real_data_three_models.py"
    spec = importlib.util.spec_from_file_location("real_data_three_models", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _one_test_calibration(study, data, cal, csl, fit_position):
    model, vary, _ = study.starting_models(str(data["material"].values[0]), csl, fit_position)["NorSand"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = calibrate(model, data, vary=vary, tests=[cal], n_increments=400, errors="flag")
        start = compare(data, simulate(model, data, n_increments=400))
        pred = simulate(res.model, data, n_increments=400)
        comp = compare(data, pred)
    return res, start, pred, comp


def test_biobio_one_density_predicts_the_others(biobio_data):
    """Bío-Bío sand (kokerozas/AdvanceHypoplasticModel2026 @ 6d9427f, thesis data of Cuitiño): four drained
    tests at 100 kPa, e0 = 0.890-0.644.  NorSand calibrated on DR3 alone (e0 = 0.688; the CSL position with it,
    slope assumed) predicts the measured peak strength of the three other densities within 6 %, in the
    measured order, because it carries density through psi; every predicted q curve beats the start."""
    study = _study()
    data = study.biobio(biobio_data)
    data = data.isel(test=np.flatnonzero(data["drainage"].values.astype(str) == "drained"))
    csl = {"e_ref": study.end_state_e_ref(data, "DR3"), "lam": study.LAM, "xi": study.XI}
    res, start, pred, comp = _one_test_calibration(study, data, "DR3", csl, True)
    assert res.success
    q_data = np.nanmax(data["q"].values, axis=1)
    q_pred = np.nanmax(pred["q"].values, axis=1)
    assert np.all(np.diff(q_data) > 0) and np.all(np.diff(q_pred) > 0)  # denser, stronger
    np.testing.assert_allclose(q_pred, q_data, rtol=0.06)
    n_start, n_cal = start["nrmse_q"].values.ravel(), comp["nrmse_q"].values.ravel()
    assert np.all(n_cal < n_start) and np.max(n_cal) < 0.15


def test_grainlearning_one_pressure_predicts_the_others():
    """GrainLearning digitised drained tests on Toyoura sand (GrainLearning/grainLearning, BSD-3, shipped with
    triaxds) at 0.2, 0.5 and 1.0 MPa with the CSL of Li & Wang (1998): NorSand calibrated on 0.5 MPa alone predicts the peak
    strength at 0.2 and 1.0 MPa within 10 %, and the calibrated M_tc and chi_tc come out close to J&B's
    Table 2.1 values for Toyoura sand (1.24, 2.9) that the calibration did not use."""
    study = _study()
    data = study.grainlearning()
    res, _start, pred, comp = _one_test_calibration(study, data, "GL-0.5MPa", study.toyoura_csl(), False)
    assert res.success
    np.testing.assert_allclose(np.nanmax(pred["q"].values, axis=1), np.nanmax(data["q"].values, axis=1), rtol=0.10)
    assert res.values["M_tc"] == pytest.approx(PRESETS["toyoura"]["parameters"]["M_tc"], rel=0.1)
    assert res.values["chi_tc"] == pytest.approx(PRESETS["toyoura"]["parameters"]["chi_tc"], rel=0.15)
    assert np.max(comp["nrmse_q"].values) < 0.1
