"""Named steps of Model-Ig's kernel and batch integration, the drivers' programmes, the model registry and the
Model-Ig fits' metadata (issue 25)."""

from __future__ import annotations

import hashlib
import math
import warnings

import numpy as np
import pytest

from triaxds.models import model_ig
from triaxds.models.model_ig import ModelIg

#: sha256 of a batch of Model-Ig runs (:func:`_batch_digest`) made by the kernel before it was cut into named
#: steps (issue 25): the steps must give the same bits (same operations in the same order).  Made on
#: x86-64 Linux; a platform whose libm differs in the last bit would need its own value.
KERNEL_DIGEST = "39d9717ec1ae58698dc151dfea1bfcc6c3c256f8da51a6a9e75112d7d541516b"


def _batch_digest() -> str:
    """Every loading, both state terms, monotonic and unloading paths, a start at q0 > 0, liquefied and
    failed tests among them: the outputs, |f| per test, plastic steps, flags and messages, hashed."""
    rng = np.random.default_rng(7)
    n = 12
    cu, p0, e0 = rng.uniform(1.05, 8.0, n), rng.uniform(30, 800, n), rng.uniform(0.5, 0.75, n)
    path = np.concatenate([np.linspace(0, 1, 121), np.linspace(1, 0.4, 41)[1:], np.linspace(0.4, 1.5, 81)[1:]])
    h = hashlib.sha256()
    for st in ("additive", "multiplicative"):
        m = ModelIg.from_preset("glass_beads_ig", state_terms=st, rtol=None)
        for ld in ("drained", "undrained", "isotropic", "constant_p", "oedometric"):
            emax = {"isotropic": 0.002, "oedometric": 0.05}.get(ld, 0.3)
            q0 = 0.05 * p0 if ld in ("drained", "undrained") else 0.0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                res = [
                    m.integrate_batch(ld, Cu=cu, confinement=p0, e0=e0, eps_max=emax, n_increments=400),
                    m.integrate_batch(ld, Cu=cu, confinement=p0, e0=e0, eps_max=emax, path=path, record_every=2, q0=q0),
                ]
            for r in res:
                for a in (r["eps_a"], r["eps_v"], r["q"], r["p"], r["e"], r["u"], r["info"]["max_abs_f_per_test"]):
                    a = np.ascontiguousarray(a, dtype=float)
                    h.update(np.where(np.isnan(a), np.nan, a).tobytes())
                h.update(np.asarray(r["info"]["n_plastic_steps"], np.int64).tobytes())
                h.update("|".join(r["status"].tolist() + list(r["info"]["messages"])).encode())
    return h.hexdigest()


def test_kernel_steps_give_the_bits_of_the_kernel_before_the_split():
    assert _batch_digest() == KERNEL_DIGEST


def test_pass1_start_extrapolates_the_last_roots():
    # a quadratic sequence of roots 1, 4, 9 (oldest first) continues with 16; no error: no shift
    g1, start = model_ig._pass1_start(9.0, 4.0, 1.0, 0.0)
    assert g1 == 16.0 and start == 16.0
    assert model_ig._pass1_start(3.0, 2.0, 0.0, 0.0)[0] == 4.0  # two roots: linear
    assert model_ig._pass1_start(3.0, 0.0, 0.0, 0.0)[0] == 3.0  # one: constant
    # the start moves to the plastic side by twice the last error, never below half the prediction
    assert model_ig._pass1_start(3.0, 0.0, 0.0, 0.5)[1] == 2.0
    assert model_ig._pass1_start(3.0, 0.0, 0.0, 5.0)[1] == 1.5


def test_pass2_start_adds_the_last_correction():
    assert model_ig._pass2_start(2.0, 1.5, 1.0, 0.0) == (2.5, 2.5)
    assert model_ig._pass2_start(2.0, 1.5, 0.0, 0.0) == (2.0, 2.0)  # no last pass-1 root
    assert model_ig._start_error(2.0, 2.5) == 0.5 and model_ig._start_error(0.0, 2.5) == 0.0


def test_next_iterate_newton_bisection_and_doubling():
    assert model_ig._next_iterate(1.0, 1.0, -2.0, True, 0.0, 10.0, 0.1) == 1.5  # Newton inside the bracket
    assert model_ig._next_iterate(1.0, 100.0, -2.0, True, 0.0, 10.0, 0.1) == 5.0  # outside: bisection
    assert model_ig._next_iterate(1.0, 1.0, -2.0, False, 0.0, 10.0, 0.1) == 5.0  # inadmissible: bisection
    assert model_ig._next_iterate(1.0, 1.0, 2.0, True, 0.0, math.inf, 0.1) == 2.0  # no upper end: double
    assert model_ig._next_iterate(0.0, 1.0, -1.0, False, 0.0, math.inf, 0.1) == 0.1  # from 0: |d eps_a|
    assert model_ig._bracket_closed(1.0, 1.0) and not model_ig._bracket_closed(0.0, math.inf)


def _increment_args(model, dea, guess):
    par = model.params.as_array()
    p, q, v, x = 200.0, 100.0, 1.65, 0.01
    k, g = model_ig._moduli(par, v - 1.0, p)
    v_ref = float(model.reference_volume(0.3))
    psi = v - float(model.csl_specific_volume(p, I_g=0.3))
    d = model_ig.dilatancy_ig(q / p, psi, par[6], par[7], par[9], False)
    return (0, dea, d, k, g, p, q, v, v, x, par, v_ref, False, guess)


@pytest.mark.parametrize("guess", [0.0, 1e-5, 1e-3, 1.0])
def test_solve_dx_finds_the_root_of_the_yield_condition_from_any_start(guess):
    model = ModelIg.from_preset("glass_beads_ig")
    args = _increment_args(model, 1e-3, guess)
    st, dx, ok, *_state, f = model_ig._solve_dx(*args)
    assert st == 0 and ok and dx > 0.0 and abs(f) < model_ig.F_SOLVE
    ddev = model_ig._ddev(args[0], args[2], args[3], args[4])
    assert model_ig._residual(dx, *args[:5], ddev, *args[5:13])[0] == pytest.approx(f, abs=1e-15)


def test_solve_dx_unloading_is_elastic():
    model = ModelIg.from_preset("glass_beads_ig")
    st, dx, _ok, *_state, f = model_ig._solve_dx(*_increment_args(model, -1e-3, 0.0))
    assert st == 0 and dx == 0.0 and f <= 0.0


def test_flag_failures_names_the_increment_and_cuts_a_yield_violation():
    out = {"q": np.ones((3, 4))}
    runs = {
        "status": np.array([0, 5, 0]),
        "fail_step": np.array([0, 2, 0]),
        "max_f": np.array([0.0, 0.0, 1e-6]),
        "n_plastic": np.zeros(3, np.int64),
    }
    flags, messages = model_ig._flag_failures(out, runs, np.full(3, 0.1), np.linspace(0, 1, 4))
    assert flags.tolist() == ["ok", "liquefied", "failed"]
    assert messages[0] == "" and "increment 2 (eps_a=0.06667)" in messages[1] and "liquefaction" in messages[1]
    assert "yield condition violated" in messages[2]
    assert np.isnan(out["q"][2, 1:]).all() and out["q"][2, 0] == 1.0 and np.isfinite(out["q"][:2]).all()


# --- drivers ----------------------------------------------------------------------------------------
def test_programme_columns_broadcast_and_pair():
    from triaxds import drivers

    arrays, n = drivers._broadcast_columns(
        {"Cu": drivers._column_array("Cu", [1, 2, 5]), "material": drivers._column_array("material", "sand")}
    )
    assert n == 3 and arrays["Cu"].tolist() == [1.0, 2.0, 5.0] and arrays["material"].tolist() == ["sand"] * 3
    assert drivers._column_array("test_id", [1, 2]).dtype == object  # text columns stay text
    with pytest.raises(drivers.SchemaError, match="Cu has 3, e0 has 2"):
        drivers._broadcast_columns({"Cu": np.ones(3), "e0": np.ones(2)})
    with pytest.raises(drivers.SchemaError, match="'Cu' is empty"):
        drivers._broadcast_columns({"Cu": np.ones(0)})
    with pytest.raises(drivers.SchemaError, match="1-D"):
        drivers._column_array("Cu", np.ones((2, 2)))


def test_programme_rules_name_what_is_wrong():
    from triaxds import drivers

    ok = {"drainage": np.array(["drained"], object), "test_type": np.array(["oedometer"], object)}
    with pytest.raises(drivers.SchemaError, match="stress_max"):
        drivers._check_programme(ok)
    drivers._check_programme({**ok, "stress_max": np.array([400.0])})
    with pytest.raises(drivers.SchemaError, match="drained"):
        drivers._check_programme({**ok, "stress_max": np.array([400.0]), "drainage": np.array(["undrained"], object)})
    with pytest.raises(drivers.SchemaError, match="eps_max"):
        drivers._check_programme(
            {**ok, "test_type": np.array(["triaxial_compression"], object), "eps_max": np.array([2.0])}
        )


def test_keep_run_fails_a_specimen_below_its_stress():
    from triaxds import drivers

    out = {k: np.full((2, 3), np.nan) for k in drivers._OUTPUTS}
    runs = {
        "status": np.full(2, "ok", object),
        "messages": ["", ""],
        "n_plastic_steps": np.zeros(2, np.int64),
        "max_abs_f": 0.0,
    }
    res = {k: np.ones((1, 3)) for k in drivers._OUTPUTS}
    res["info"] = {"n_plastic_steps": np.array([7]), "max_abs_f": 1e-10, "messages": [""]}
    drivers._keep_run(out, runs, res, 0, 1, 150.0, np.array([0.0, 200.0]), "p'")
    assert runs["status"].tolist() == ["ok", "failed"] and runs["n_plastic_steps"].tolist() == [0, 7]
    assert runs["messages"][1] == "the axial strain reached 100 %, before p' reached 200 kPa (it reached 150 kPa)"
    assert (out["q"][1] == 1.0).all() and np.isnan(out["q"][0]).all() and runs["max_abs_f"] == 1e-10


# --- the model registry -------------------------------------------------------------------------------
def test_the_registry_imports_no_model_until_one_is_asked_for():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from triaxds.models.registry import MODELS, cli_names, get_model\n"
        "loaded = lambda: sorted(m for m in sys.modules if m.split('.')[-1] in ('model_cu', 'model_ig', 'norsand'))\n"
        "assert loaded() == [], loaded()\n"
        "assert cli_names() == ['model-cu', 'model-ig', 'norsand'] and loaded() == []\n"
        "cls = get_model('model_ig')\n"
        "assert cls.__name__ == 'ModelIg' and loaded() == ['triaxds.models.model_ig'], loaded()\n"
        "assert MODELS['Model-Ig'] is cls and MODELS.entry('Model-Cu') == 'triaxds.models.model_cu:ModelCu'\n"
        "from triaxds.models import ModelCu\n"
        "assert MODELS.entry('Model-Cu') is ModelCu and dict(MODELS)['NorSand'].__name__ == 'NorSand'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]


def test_register_refuses_another_class_under_a_builtin_name():
    from triaxds.exceptions import ModelError
    from triaxds.models.registry import register

    class Impostor:
        source = "model_cu"

    with pytest.raises(ModelError, match="registered already"):
        register(Impostor)


# --- the Model-Ig fits' metadata ----------------------------------------------------------------------
def _ig_points():
    from triaxds.equations import specific_volume_csl_ig
    from triaxds.grading import grading_index

    rng = np.random.default_rng(3)
    cus = np.repeat([1.2, 2.5, 6.0], 5)
    ps = np.tile([30, 100, 300, 800, 2000.0], 3)
    vref = 2.3 - 0.3 * np.array([grading_index(cu=c) for c in cus])
    e = specific_volume_csl_ig(ps, vref, 0.3, 500.0, 0.6) - 1 + rng.normal(0, 0.002, ps.size)
    return {"p": ps, "e": e, "Cu": cus}


def test_ig_fits_take_units_and_long_names_from_the_registry():
    from triaxds import schema
    from triaxds.models.ig_fits import fit_csl_ig, fit_vref_ig

    csl = fit_csl_ig(_ig_points())
    for fit, kind in ((csl, "fit_csl_ig"), (fit_vref_ig(csl), "fit_vref_ig")):
        ds = fit.dataset
        assert ds.attrs[schema.KIND_ATTR] == kind
        schema.validate_group(ds)  # every variable registered, with the registry's units and long_name
        spec = schema.group_variables(kind)
        assert set(map(str, ds.variables)) == set(spec)
        for name in ds.variables:
            assert ds[name].attrs["long_name"] == spec[str(name)]["long_name"], name
            assert ds[name].attrs.get("units") == spec[str(name)]["units"], name


def test_ig_fits_on_another_grading_keep_the_attributes_but_not_the_kind():
    from triaxds import schema
    from triaxds.models.ig_fits import fit_csl_ig, fit_vref_ig

    pts = _ig_points()
    ds = fit_csl_ig({"p": pts["p"], "e": pts["e"], "D": pts["Cu"]}, grading="D").dataset
    assert schema.KIND_ATTR not in ds.attrs and ds["D"].attrs == {"units": "1", "long_name": "D"}
    assert ds["v_ref"].attrs == {"units": "1", "long_name": "specific volume of the Model-Ig CSL at p' = 0 (Eq. 13)"}
    law = fit_vref_ig(v_ref=[2.1, 2.0, 1.9], Cu=[1.2, 2.5, 6.0], dv=0.3).dataset
    assert schema.KIND_ATTR not in law.attrs and law["grading"].attrs["long_name"] == "coefficient of uniformity"
    assert law["v0_stderr"].attrs == {"units": "1", "long_name": "standard error of v0"}
