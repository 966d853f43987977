"""Drivers for the test types of schema 1.1: isotropic and one-dimensional compression run to a stress,
what the models do there (no cap: elastic compression), and the tests the drivers refuse."""

from __future__ import annotations

import math

import numpy as np
import pytest

import triaxds
from triaxds import drivers
from triaxds.equations import elastic_modulus
from triaxds.models import ModelCu, ModelIg, NorSand

MODELS = {
    "Model-Cu": (lambda: ModelCu.from_preset("hostun"), dict(Cu=2.5, e0=0.80)),
    # Model-Ig's reference integrates fixed increments: so does its kernel here
    "Model-Ig": (lambda: ModelIg.from_preset("glass_beads_ig", rtol=None), dict(Cu=1.1, e0=0.65)),
    "NorSand": (lambda: NorSand.from_preset("nerlerk_270_1"), dict(Cu=1.5, e0=0.75)),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_oedometric_loading_keeps_eps_r_zero_and_the_kernel_matches_the_reference(name):
    make, kw = MODELS[name]
    m = make()
    fast = m.integrate_batch("oedometric", confinement=50.0, eps_max=0.05, n_increments=500, **kw)
    ref = m.integrate_batch("oedometric", confinement=50.0, eps_max=0.05, n_increments=500, reference=True, **kw)
    assert fast["status"][0] == "ok"
    # eps_r = (eps_v - eps_a)/2 = 0: the constraint of one-dimensional compression (exact in small-strain
    # increments; NorSand integrates natural-strain increments with e at the start of each, first order)
    assert np.allclose(fast["eps_v"], fast["eps_a"], rtol=1e-4 if name == "NorSand" else 0.0, atol=1e-12)
    for k in ("p", "q", "e"):
        assert np.allclose(fast[k], ref[k], rtol=1e-6, atol=1e-7), k
    # q grows with the load, so the shear mechanism yields on every increment (no compression cap)
    assert fast["q"][0, -1] > 0.3 * fast["p"][0, -1]
    assert int(np.asarray(fast["info"]["n_plastic_steps"])[0]) >= 490


def test_isotropic_compression_of_model_cu_is_its_elastic_law():
    """No cap: isotropic loading follows Eqs. 6-7 alone, dp' = K(e, p') d eps_v, de = -(1 + e0) d eps_v;
    the kernel converges to the ODE's solution (scipy, tight tolerances) at first order in the increment."""
    from scipy.integrate import solve_ivp

    m = ModelCu.from_preset("hostun", rtol=None)  # fixed increments: first order in the increment
    pr = m.params
    e0, p0, ev_end = 0.80, 20.0, 0.03

    def rhs(ev, y):
        p, e = y
        k = elastic_modulus(pr.K0, e, p, pr.n, m.p_at)
        return [k, -(1 + e0)]

    exact = solve_ivp(rhs, (0.0, ev_end), [p0, e0], rtol=1e-11, atol=1e-10).y[:, -1]
    errors = []
    for n in (250, 500, 1000):
        out = m.integrate_batch("isotropic", Cu=2.5, confinement=p0, e0=e0, eps_max=ev_end / 3, n_increments=n)
        assert np.abs(out["q"]).max() < 1e-9 and int(np.asarray(out["info"]["n_plastic_steps"])[0]) == 0
        assert out["e"][0, -1] == pytest.approx(exact[1], abs=1e-12)
        errors.append(abs(out["p"][0, -1] - exact[0]) / exact[0])
    assert errors[2] < 2e-3
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.15) and errors[1] / errors[2] == pytest.approx(
        2.0, rel=0.15
    )


def test_compression_to_stress_ends_at_the_stress_asked():
    m = ModelCu.from_preset("hostun")
    out = drivers.compression_to_stress(
        m, "oedometric", Cu=2.5, confinement=[20.0, 50.0], e0=[0.8, 0.75], stress_max=[1600.0, 800.0], n_increments=400
    )
    assert list(out["status"]) == ["ok", "ok"]
    top = np.nanmax(out["sigma_a"], axis=1)
    assert np.allclose(top, [1600.0, 800.0], rtol=1e-12)
    for i in range(2):
        a = out["eps_a"][i][np.isfinite(out["eps_a"][i])]
        assert np.all(np.diff(a) > 0) and np.isnan(out["sigma_a"][i, a.size :]).all()
        s = out["sigma_a"][i][: a.size]
        assert np.all(np.diff(s) > 0)
    # the strain range was grown until the stress was reached: twice as far for twice the stress ratio
    assert out["info"]["eps_max"][0] > out["info"]["eps_max"][1]
    assert "no cap" in out["info"]["compression"]
    iso = drivers.isotropic_compression(m, Cu=2.5, confinement=20.0, e0=0.8, stress_max=1000.0, n_increments=400)
    assert np.nanmax(iso["p"]) == pytest.approx(1000.0, rel=1e-12) and np.nanmax(np.abs(iso["q"])) < 1e-9
    with pytest.raises(triaxds.ModelError, match="must exceed the starting stress"):
        drivers.compression_to_stress(m, "isotropic", Cu=2.5, confinement=100.0, e0=0.8, stress_max=50.0)


def test_model_cu_one_dimensional_compression_settles_near_a_constant_stress_ratio():
    """Under eps_r = 0 the stress ratio of Model-Cu falls from 1 (the isotropic start) within the first
    per cent of strain and then drifts slowly with the density: a K0 the paper's model predicts without a
    parameter of its own, of the size of Jaky's 1 - sin(phi_mu)."""
    m = ModelCu.from_preset("hostun")
    out = drivers.oedometric_compression(m, Cu=2.5, confinement=50.0, e0=0.80, eps_max=0.10, n_increments=2000)
    k0 = out["sigma_r"][0] / out["sigma_a"][0]
    assert k0[0] == pytest.approx(1.0) and k0[200] < 0.7  # most of the fall within 1 % strain
    late = k0[1000:]  # 5 to 10 % strain
    assert late.max() - late.min() < 0.03
    jaky = 1 - math.sin(math.radians(m.params.phi_mu))
    assert abs(late[-1] - jaky) < 0.1


def _iso_test(**kw):
    p = np.geomspace(20, 1000, 30)
    e = 0.95 - 0.02 * (p / 101.3) ** 0.7
    base = dict(
        material="hostun",
        source="experiment",
        Cu=2.5,
        confinement=20.0,
        drainage="drained",
        e0=float(e[0]),
        test_type="isotropic_compression",
        test_id="ISO",
        p=p,
        q=np.zeros(30),
        e=e,
        eps_a=(e[0] - e) / (1 + e[0]) / 3,
    )
    base.update(kw)
    return base


def test_simulate_runs_compression_tests_to_their_stress_and_says_the_model_has_no_cap():
    sa = np.geomspace(10, 1600, 12)
    e = 0.9 - 0.05 * np.log(sa / 10)
    oed = dict(
        material="hostun",
        source="experiment",
        Cu=2.5,
        confinement=10.0,
        drainage="drained",
        e0=0.9,
        test_type="oedometer",
        test_id="OED",
        sigma_a=sa,
        e=e,
        eps_a=(0.9 - e) / 1.9,
    )
    data = triaxds.build_tests([_iso_test(), oed])
    sim = triaxds.simulate(ModelCu.from_preset("hostun"), data, n_increments=500)
    assert list(sim.test_type.values) == ["isotropic_compression", "oedometer"]
    assert float(sim.p.sel(test="ISO:Model-Cu").max()) == pytest.approx(1000.0)
    assert float(sim.sigma_a.sel(test="OED:Model-Cu").max()) == pytest.approx(1600.0)
    assert "no cap" in sim.attrs["compression"] and "elastic" in sim.attrs["compression"]
    # elastic isotropic compression: the model's e - p' curve is not the data's NCL (it flattens with p')
    from triaxds.compression import fit_ncl

    line = fit_ncl(data.sel(test=["ISO"]), "power").dataset.sel(test="ISO")
    model_line = fit_ncl(sim.sel(test=["ISO:Model-Cu"]), "power").dataset.isel(test=0)
    assert float(model_line.xi) < 0.7 < float(line.xi) + 0.01


def test_simulate_refuses_extension_and_starts_anisotropically_consolidated_shearing_where_it_starts():
    eps = -np.linspace(0, 0.1, 11)
    q = -60 * (-eps) / (0.01 - eps)
    ext = dict(
        material="hostun",
        source="experiment",
        Cu=2.5,
        confinement=100.0,
        drainage="drained",
        e0=0.8,
        test_type="triaxial_extension",
        test_id="EXT",
        eps_a=eps,
        q=q,
        p=100 + q / 3,
    )
    with pytest.raises(triaxds.ModelError, match=r"\['EXT'\]: triaxial extension is not simulated"):
        triaxds.simulate(ModelCu.from_preset("hostun"), triaxds.build_tests([ext]))
    eps = np.linspace(0, 0.1, 11)
    k0 = dict(
        material="hostun",
        source="experiment",
        Cu=2.5,
        confinement=60.0,
        drainage="drained",
        e0=0.8,
        test_id="K0S",
        eps_a=eps,
        q=75 + 200 * eps / (0.01 + eps),
        p=60 + (75 + 200 * eps / (0.01 + eps)) / 3,
    )
    # a K0-consolidated test starts shearing at q0 = 75 kPa, sigma_3' = 60 kPa: every model starts there,
    # at p'0 = 60 + 75/3 = 85 kPa, and shears on from it (drained: sigma_3' stays 60 kPa).  Model-Ig's
    # glass-bead parameters hold eta0 = 0.88 only in a dense state (its peak ratio M - k_R psi falls
    # below eta0 for psi > -0.04): it gets a denser specimen, and a loose one is refused by name
    models = (
        (ModelCu.from_preset("hostun"), 0.8),
        (ModelIg.from_preset(material="hostun"), 0.45),
        (NorSand.from_preset("nerlerk_270_1", material="hostun"), 0.8),
    )
    with pytest.raises(triaxds.ModelError, match="starts at eta0 = q0/p'0 = 0.8824, at or above its peak"):
        triaxds.simulate(models[1][0], triaxds.build_tests([k0]))
    for model, e0 in models:
        sim = triaxds.simulate(model, triaxds.build_tests([{**k0, "e0": e0}]), n_increments=400)
        q, p = sim.q.values[0], sim.p.values[0]
        assert q[0] == pytest.approx(75.0) and p[0] == pytest.approx(85.0), model.source
        assert sim.confinement.item() == pytest.approx(60.0)
        np.testing.assert_allclose(p - q / 3.0, 60.0, rtol=1e-9, err_msg=model.source)
        assert q[5] > q[0], model.source
    prog = triaxds.build_tests(
        [{k: v for k, v in _iso_test().items() if k not in ("p", "q", "e")} | {"eps_a": np.empty(0)}]
    )
    with pytest.raises(triaxds.ModelError, match="no stress to load it to"):
        triaxds.simulate(ModelCu.from_preset("hostun"), prog)
