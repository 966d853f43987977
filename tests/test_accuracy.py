"""Accuracy of the three models at their default (error-controlled) integration, specimen by specimen.

Each specimen's curve is checked against its own scale -- q over the specimen's largest q, e over e -- at 1,
5, 10, 20 and 30 % axial strain, against a converged reference: fixed increments, 30 x 2^12 and 30 x 2^13
of them (Model-Ig: 2^9, 2^10), Richardson-extrapolated to the order of the scheme.  The programmes hold
drained and undrained tests at 100, 500 and 2,500 kPa from dense (strongly dilating) to loose (liquefying
undrained): the goal of the default tolerance is 0.1 % for every specimen.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from triaxds.models import ModelCu, ModelIg, NorSand
from triaxds.models.protocol import DEFAULT_RTOL

CHECK = np.array([1, 5, 10, 20, 30])  # sample indices: % of axial strain, 30 samples to 30 %
OFFSETS = (-0.2, -0.1, -0.03, 0.02, 0.06)  # e0 - e_c(p'0)
MODELS = {
    "Model-Cu": (ModelCu, "glass_beads", 1),
    "Model-Ig": (ModelIg, "glass_beads_ig", 2),
    "NorSand": (NorSand, "nerlerk_270_1", 1),
}


def _programme(model):
    p0 = np.repeat([100.0, 500.0, 2500.0], len(OFFSETS))
    if isinstance(model, NorSand):
        ec = model.critical_void_ratio(p0)
    elif isinstance(model, ModelIg):
        ec = model.csl_specific_volume(p0, Cu=1.0) - 1.0
    else:
        ec = model.critical_void_ratio(p0, 1.0)
    return dict(Cu=1.0, confinement=p0, e0=ec + np.tile(OFFSETS, 3), eps_max=0.3)


def _integrate(model, loading, kw, n, r):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the loose undrained specimens liquefy, on purpose
        return model.integrate_batch(loading, n_increments=n, record_every=r, **kw)


@pytest.fixture(scope="module")
def references():
    """(model name, loading) -> (programme, converged q and e at the 30 samples, status)."""
    refs = {}
    for name, (cls, preset, order) in MODELS.items():
        fixed = cls.from_preset(preset, rtol=None)
        kw = _programme(fixed)
        k = 9 if cls is ModelIg else 12
        for loading in ("drained", "undrained"):
            a = _integrate(fixed, loading, kw, 30 * 2**k, 2**k)
            b = _integrate(fixed, loading, kw, 30 * 2 ** (k + 1), 2 ** (k + 1))
            w = 1.0 / (2.0**order - 1.0)
            refs[name, loading] = (kw, {v: b[v] + w * (b[v] - a[v]) for v in ("q", "e")}, b["status"])
    return refs


def _errors(out, ref):
    """Per specimen: the largest relative error of q (over its largest q) and of e at the checked strains."""
    scale = np.nanmax(np.abs(ref["q"]), axis=1, keepdims=True)
    dq = np.abs(out["q"][:, CHECK] - ref["q"][:, CHECK]) / scale
    de = np.abs(out["e"][:, CHECK] - ref["e"][:, CHECK]) / ref["e"][:, CHECK]
    both = np.isfinite(out["q"][:, CHECK]) & np.isfinite(ref["q"][:, CHECK])
    return np.where(both, dq, 0.0).max(axis=1), np.where(both, de, 0.0).max(axis=1), both.sum(axis=1)


@pytest.mark.parametrize("loading", ["drained", "undrained"])
@pytest.mark.parametrize("name", list(MODELS))
def test_default_integration_is_within_0p1_percent_of_converged_for_every_specimen(references, name, loading):
    cls, preset, _ = MODELS[name]
    kw, ref, status = references[name, loading]
    model = cls.from_preset(preset)
    assert model.rtol == DEFAULT_RTOL
    out = _integrate(model, loading, kw, 3000, 100)  # the default increments' count, 30 samples kept
    np.testing.assert_array_equal(out["status"], status)  # the same specimens liquefy
    dq, de, checked = _errors(out, ref)
    assert (checked >= 1).all()  # every specimen is checked (a liquefied one up to where it liquefied)
    reached = np.isfinite(out["q"]).sum(axis=1) - np.isfinite(ref["q"]).sum(axis=1)
    assert np.all(np.abs(reached) <= 1)  # it liquefies at the same strain, to the 1 % of a sample
    assert np.all(dq < 1e-3), (name, loading, dq)
    assert np.all(de < 1e-3), (name, loading, de)
    # the recorded error estimate (accumulated local estimates of the unextrapolated halves) bounds the error
    est = out["info"]["error_estimate"]
    assert np.all(est >= np.maximum(dq, de)) and np.all(est < 0.1), est
    if loading == "undrained" and name == "Model-Cu":
        assert (status == "liquefied").sum() >= 3  # the programme holds liquefying specimens


@pytest.mark.parametrize("name", list(MODELS))
def test_error_falls_with_the_tolerance(references, name):
    """Convergence under refinement of the tolerance: a tenfold smaller rtol, about a tenfold smaller error."""
    cls, preset, _ = MODELS[name]
    kw, ref, _ = references[name, "undrained"]
    worst = []
    for rtol in (1e-3, 1e-4, 1e-5):
        dq, de, _ = _errors(_integrate(cls.from_preset(preset, rtol=rtol), "undrained", kw, 30, 1), ref)
        worst.append(max(dq.max(), de.max()))
    assert worst[0] > 4 * worst[1] > 16 * worst[2], worst


def test_fixed_increments_stay_an_option():
    """``rtol=None``: one increment per interval of the path, the first-order scheme of before (its error
    halves with the increment)."""
    kw = _programme(ModelCu.from_preset("glass_beads"))
    m = ModelCu.from_preset("glass_beads", rtol=None)
    out = _integrate(m, "drained", kw, 300, 10)
    assert (out["info"]["n_steps"] == 300).all() and (out["info"]["error_estimate"] == 0).all()
    assert out["info"]["rtol"] is None and "fixed increments" in out["info"]["scheme"]
    finer = _integrate(m, "drained", kw, 600, 20)
    best = _integrate(m, "drained", kw, 1200, 40)
    d1 = np.abs(out["q"] - best["q"]).max()
    d2 = np.abs(finer["q"] - best["q"]).max()
    assert 2.5 < d1 / d2 < 3.5  # first order: e(h) - e(h/4) = 3 (e(h/2) - e(h/4))


def test_simulate_records_each_tests_integration_error(tmp_path):
    """The per-test estimate goes into the schema dataset (and through an archive), 0 with fixed increments."""
    import triaxds
    from triaxds.drivers import simulate, test_programme

    prog = test_programme(
        material="glass_beads", Cu=1.0, confinement=[100.0, 500.0], e0=[0.6, 0.7], drainage=["drained", "undrained"]
    )
    sims = {}
    for rtol in (DEFAULT_RTOL, None):
        model = ModelCu.from_preset("glass_beads", rtol=rtol)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sims[rtol] = simulate(model, prog, n_increments=300)
    err = sims[DEFAULT_RTOL]["integration_error"]
    assert err.attrs["units"] == "1" and "integration error" in err.attrs["long_name"]
    assert np.all((err.values > 0) & (err.values < 0.1))
    np.testing.assert_array_equal(sims[None]["integration_error"].values, 0.0)
    path = triaxds.to_archive(sims[DEFAULT_RTOL], tmp_path / "sim.nc")
    back = triaxds.open_archive(path)["tests"].to_dataset()
    np.testing.assert_array_equal(back["integration_error"].values, err.values)
