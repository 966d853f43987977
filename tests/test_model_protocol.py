"""One model interface (issue 15, section 3): both models follow :class:`TriaxialModel` exactly, and a third
model defined here -- a linear-elastic, perfectly plastic (Drucker-Prager in triaxial compression, q <= M p',
no plastic volume change) test double -- runs through simulate, calibrate, compare and the command line with
no change anywhere else in triaxds.

The double has a closed-form solution, so the tests check it against the theory of elastoplasticity:
drained compression (dq = 3 dp') is elastic with Young's modulus E = 9KG/(3K + G) up to the yield stress
q_y = M p'0 / (1 - M/3) (the Mohr-Coulomb triaxial peak with M = 6 sin phi / (3 - sin phi)), undrained
compression keeps p' = p'0 (no plastic volume change) and stops at q = M p'0 with u = q/3.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import ClassVar

import numpy as np
import pytest

from triaxds.calibration import calibrate
from triaxds.compare import compare
from triaxds.drivers import simulate, test_programme
from triaxds.exceptions import ModelError
from triaxds.models import ModelCu, ModelIg, NorSand
from triaxds.models.params import Parameters, param
from triaxds.models.protocol import (
    ARRAYS,
    INFO_KEYS,
    STATUSES,
    BatchInfo,
    BatchResult,
    TriaxialModel,
    check_errors,
    check_result,
    record_slice,
)
from triaxds.models.registry import MODELS, get_model, register, unregister


# ------------------------------------------------------------------------------------------------
# the test double: everything it needs lives in this block
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LeppParameters(Parameters):
    model: ClassVar[str] = "LEPP"

    G: float = param("kPa", "shear modulus", 0.0, 1e7, lo_open=True)
    K: float = param("kPa", "bulk modulus", 0.0, 1e7, lo_open=True)
    M: float = param("1", "critical stress ratio q/p' at yield", 0.0, 2.9, lo_open=True)


class LinearElasticPerfectlyPlastic:
    """Linear elasticity (G, K) and a yield surface q = M p' with zero dilatancy, closed form."""

    source = "LEPP"

    def __init__(self, params, *, material=None):
        self.params = params if isinstance(params, LeppParameters) else LeppParameters.from_dict(dict(params))
        self.material = material

    def to_dict(self) -> dict:
        return {"model": self.source, "material": self.material, "parameters": self.params.to_dict()}

    @classmethod
    def from_dict(cls, d):
        return cls(d["parameters"], material=d.get("material"))

    @classmethod
    def from_preset(cls, name, **kw):
        from triaxds.presets import get_preset

        pre = get_preset(name)
        return cls(pre["parameters"], material=pre.get("material"), **kw)

    def integrate_batch(
        self,
        loading,
        *,
        Cu,
        confinement,
        e0,
        eps_max,
        n_increments=2000,
        path=None,
        record_every=1,
        reference=False,
        errors="flag",
        **options,
    ):
        check_errors(errors)
        if options:
            raise ModelError(f"unknown LEPP option(s) {sorted(options)}")
        _, p0, e0, em = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(v, float)) for v in (Cu, confinement, e0, eps_max))
        )
        frac = np.linspace(0.0, 1.0, int(n_increments) + 1) if path is None else np.asarray(path, float)
        r = record_slice(frac.size - 1, record_every, self.source)
        ea = em[:, None] * frac[None, ::r]
        G, K, M = self.params.G, self.params.K, self.params.M
        p0c = p0[:, None]
        if loading == "drained":  # dq = 3 dp', elastic slope E until q = M p'
            q = np.minimum(9 * K * G / (3 * K + G) * ea, M * p0c / (1 - M / 3))
            p = p0c + q / 3
            ev = (p - p0c) / K
        elif loading in ("undrained", "constant_p"):  # no volume change: p' stays p'0
            q = np.minimum(3 * G * ea, M * p0c)
            p = np.broadcast_to(p0c, q.shape).copy()
            ev = np.zeros_like(q)
        elif loading == "isotropic":
            ev = 3 * ea
            p = p0c + K * ev
            q = np.zeros_like(p)
        else:
            raise ModelError(f"LEPP: loading {loading!r} unknown")
        u = p0c + q / 3 - p if loading == "undrained" else np.zeros_like(q)
        e = e0[:, None] - (1 + e0[:, None]) * ev
        plastic = (q >= M * p * (1 - 1e-12)) & (q > 0)
        return {
            "eps_a": ea,
            "eps_v": ev,
            "q": q,
            "p": p,
            "e": e,
            "u": u,
            "status": np.full(p0.size, "ok"),
            "info": {
                "source": self.source,
                "loading": loading,
                "tolerance": 1e-12,
                "max_abs_f": float(np.max(np.abs(q - M * p)[plastic] / p[plastic], initial=0.0)),
                "n_plastic_steps": plastic[:, 1:].sum(axis=1),
                "messages": [""] * p0.size,
                "scheme": "closed form",
            },
        }


TRUE = {"G": 20_000.0, "K": 30_000.0, "M": 1.2}


@pytest.fixture
def lepp():
    register(LinearElasticPerfectlyPlastic)
    yield LinearElasticPerfectlyPlastic(TRUE, material="toy_sand")
    unregister("LEPP")


# ------------------------------------------------------------------------------------------------
# the protocol itself
# ------------------------------------------------------------------------------------------------
MODELS_UNDER_TEST = [
    pytest.param(lambda: ModelCu.from_preset("hostun"), id="Model-Cu"),
    pytest.param(lambda: ModelIg.from_preset("glass_beads_ig"), id="Model-Ig"),
    pytest.param(lambda: NorSand.from_preset("nerlerk_270_1"), id="NorSand"),
    pytest.param(lambda: LinearElasticPerfectlyPlastic(TRUE), id="LEPP"),
]


@pytest.mark.parametrize("make", MODELS_UNDER_TEST)
@pytest.mark.parametrize("loading", ["drained", "undrained", "isotropic", "constant_p"])
def test_every_model_returns_the_one_result_layout(make, loading):
    model = make()
    assert isinstance(model, TriaxialModel)
    kw = dict(
        Cu=[1.1, 2.5, 5.0],
        confinement=[100.0, 200.0, 400.0],
        e0=[0.62, 0.6, 0.58],
        eps_max=0.004 if loading == "isotropic" else 0.05,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = model.integrate_batch(loading, n_increments=200, record_every=4, **kw)
    check_result(out, 3, model.source)
    assert out["q"].shape == (3, 51) and set(out["info"]) >= set(INFO_KEYS)
    assert out["status"].dtype.kind == "U" and set(out["status"]) <= set(STATUSES)
    assert np.asarray(out["info"]["n_plastic_steps"]).shape == (3,) and len(out["info"]["messages"]) == 3
    ok = out["status"] == "ok"
    # the shared definitions of the layout hold for every model: start of shearing, e from eps_v, u
    np.testing.assert_allclose(out["eps_a"][:, -1][ok], kw["eps_max"])
    np.testing.assert_allclose(out["p"][:, 0], kw["confinement"])
    np.testing.assert_allclose(
        out["e"][ok], (np.array(kw["e0"])[:, None] - (1 + np.array(kw["e0"])[:, None]) * out["eps_v"])[ok], rtol=1e-12
    )
    if loading == "undrained":
        np.testing.assert_allclose(
            out["u"][ok], (np.array(kw["confinement"])[:, None] + out["q"] / 3 - out["p"])[ok], rtol=1e-9, atol=1e-9
        )
        assert np.all(out["eps_v"][ok] == 0)
    else:
        assert np.all(out["u"][ok] == 0)
    # a path of eps_a / eps_max gives the same curve as the equal increments it spells out
    again = model.integrate_batch(loading, path=np.linspace(0, 1, 201), record_every=4, **kw) if ok.all() else out
    np.testing.assert_array_equal(again["q"], out["q"])


def test_the_typed_batch_result_is_the_layout_the_protocol_documents():
    """BatchResult's required keys are the arrays, status and info every model returns (ARRAYS), and every
    key of the built-in models' results and infos is declared, so mypy checks their readers."""
    assert BatchResult.__required_keys__ == {*ARRAYS, "status", "info"}
    assert set(INFO_KEYS) <= set(BatchInfo.__annotations__)
    for make in (lambda: ModelCu.from_preset("hostun"), lambda: NorSand.from_preset("nerlerk_270_1")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out = make().integrate_batch("undrained", Cu=2.0, confinement=200.0, e0=0.6, eps_max=0.05, n_increments=50)
        assert set(out) <= set(BatchResult.__annotations__), set(out) - set(BatchResult.__annotations__)
        assert set(out["info"]) <= set(BatchInfo.__annotations__), set(out["info"]) - set(BatchInfo.__annotations__)
    out = ModelIg.from_preset("glass_beads_ig").integrate_batch(
        "drained", Cu=2.0, confinement=200.0, e0=0.6, eps_max=0.05, n_increments=50
    )
    assert set(out) <= set(BatchResult.__annotations__) and set(out["info"]) <= set(BatchInfo.__annotations__)


@pytest.mark.parametrize("make", MODELS_UNDER_TEST)
def test_one_spelling_for_flag_or_raise(make):
    model = make()
    with pytest.raises(ModelError, match="errors must be 'flag' or 'raise'"):
        model.integrate_batch("drained", Cu=1.1, confinement=100, e0=0.6, eps_max=0.01, errors="skip")
    with pytest.raises(ModelError, match="unknown .*option"):
        model.integrate_batch("drained", Cu=1.1, confinement=100, e0=0.6, eps_max=0.01, eps_path=[0, 0.01])
    with pytest.raises(ModelError, match="record_every"):
        model.integrate_batch("drained", Cu=1.1, confinement=100, e0=0.6, eps_max=0.01, n_increments=10, record_every=3)


@pytest.mark.parametrize(
    "make,cu,dense,loose",
    [
        (lambda: ModelCu.from_preset("hostun"), 2.5, 0.55, 0.9),
        (lambda: ModelIg.from_preset("glass_beads_ig"), 20.0, 0.35, 0.55),
    ],
    ids=["Model-Cu", "Model-Ig"],
)
def test_liquefaction_is_flagged_the_same_way_by_both_models(make, cu, dense, loose):
    # a very loose undrained specimen next to a dense one: the loose one liquefies (p' -> 0)
    model = make()
    kw = dict(Cu=cu, confinement=400.0, e0=[dense, loose], eps_max=0.3, n_increments=600)
    with pytest.warns(RuntimeWarning, match="specimen 1"):
        out = model.integrate_batch("undrained", **kw)
    assert out["status"].tolist() == ["ok", "liquefied"]
    p = out["p"][1]
    end = np.flatnonzero(np.isfinite(p))[-1]
    assert end < p.size - 1 and np.isnan(p[end + 1 :]).all() and p[end] < 0.05 * 400
    assert np.isfinite(out["q"][0]).all() and out["info"]["messages"][1] and not out["info"]["messages"][0]
    with pytest.raises(ModelError, match="specimen 1"):
        model.integrate_batch("undrained", errors="raise", **kw)


def test_reference_is_an_option_of_integrate_batch_for_both_models():
    kw = dict(Cu=[1.1, 4.0], confinement=[150.0, 400.0], e0=[0.62, 0.6], eps_max=0.1, n_increments=100)
    # Model-Ig's reference integrates fixed increments only; Model-Cu's follows the error control too
    for model in (
        ModelCu.from_preset("glass_beads"),
        ModelCu.from_preset("glass_beads", rtol=None),
        ModelIg.from_preset("glass_beads_ig", rtol=None),
    ):
        fast = model.integrate_batch("drained", **kw)
        ref = model.integrate_batch("drained", reference=True, **kw)
        np.testing.assert_allclose(fast["q"], ref["q"], rtol=1e-6)
        np.testing.assert_array_equal(fast["info"]["n_plastic_steps"], ref["info"]["n_plastic_steps"])
        assert not hasattr(model, "integrate_reference")


def test_round_trip_through_to_dict_and_the_registry():
    for model in (
        ModelCu.from_preset("hostun", hardening="printed"),
        ModelIg.from_preset("glass_beads_ig", state_terms="multiplicative"),
    ):
        d = model.to_dict()
        back = get_model(d["model"]).from_dict(d)
        assert back.to_dict() == d and type(back) is type(model)
    assert get_model("model-cu") is ModelCu and get_model("Model_Ig") is ModelIg
    with pytest.raises(ModelError, match="not available"):
        get_model("model-xx")


# ------------------------------------------------------------------------------------------------
# a third model needs no change outside its own module
# ------------------------------------------------------------------------------------------------
def test_the_double_has_the_closed_form_of_elastoplasticity(lepp):
    G, K, M = TRUE["G"], TRUE["K"], TRUE["M"]
    d = lepp.integrate_batch("drained", Cu=1.0, confinement=100.0, e0=0.7, eps_max=0.05, n_increments=5000)
    q, p = d["q"][0], d["p"][0]
    assert (q[1] - q[0]) / (d["eps_a"][0, 1]) == pytest.approx(9 * K * G / (3 * K + G))
    assert q[-1] == pytest.approx(M * 100.0 / (1 - M / 3)) and q[-1] / p[-1] == pytest.approx(M)
    # Mohr-Coulomb: the same peak from the friction angle, M = 6 sin(phi) / (3 - sin(phi))
    s = 3 * M / (6 + M)
    assert q[-1] == pytest.approx(2 * s / (1 - s) * 100.0)
    u = lepp.integrate_batch("undrained", Cu=1.0, confinement=100.0, e0=0.7, eps_max=0.05)
    assert u["q"][0, -1] == pytest.approx(M * 100.0) and np.all(u["p"] == 100.0)


def test_a_third_model_runs_through_simulate_calibrate_and_compare(lepp):
    assert MODELS["LEPP"] is LinearElasticPerfectlyPlastic
    programme = test_programme(
        material="toy_sand",
        Cu=1.0,
        confinement=[100.0, 200.0, 400.0, 200.0],
        e0=0.7,
        drainage=["drained", "drained", "drained", "undrained"],
        eps_max=0.03,
    )
    data = simulate(lepp, programme, n_increments=300)
    data = data.assign_coords(source=("test", ["experiment"] * data.sizes["test"]))
    assert data.attrs["model_source"] == "LEPP" and data.sizes["test"] == 4
    assert float(data["q"].isel(test=0)[-1]) == pytest.approx(1.2 * 100.0 / 0.6)

    start = LinearElasticPerfectlyPlastic({"G": 12_000.0, "K": 30_000.0, "M": 1.0}, material="toy_sand")
    res = calibrate(start, data, vary=["G", "M"], n_increments=300, name="lepp")
    assert res.success
    assert res.values["G"] == pytest.approx(TRUE["G"], rel=1e-4)
    assert res.values["M"] == pytest.approx(TRUE["M"], rel=1e-4)

    fitted = simulate(res.model, data, n_increments=300)
    poor = simulate(start, data, n_increments=300)
    poor = poor.assign_coords(source=("test", ["LEPP-start"] * poor.sizes["test"]))
    comp = compare(data, fitted, poor)
    nrmse = comp["nrmse_q"].sel(candidate="LEPP").values
    assert comp["matched"].sel(candidate="LEPP").all() and np.nanmax(nrmse) < 1e-3
    assert np.all(comp["nrmse_q"].sel(candidate="LEPP-start").values > 10 * np.nanmax(nrmse))


def test_a_third_model_is_found_by_the_command_line(lepp, tmp_path, monkeypatch, capsys):
    from triaxds import presets
    from triaxds.cli import main
    from triaxds.io.archive import open_tests

    monkeypatch.setitem(presets.PRESETS, "toy_sand", {"model": "LEPP", "material": "toy_sand", "parameters": TRUE})
    out = tmp_path / "toy.nc"
    assert (
        main(
            [
                "simulate",
                "--model",
                "lepp",
                "--preset",
                "toy_sand",
                "--cu",
                "1",
                "--confinement",
                "100,300",
                "--e0",
                "0.7",
                "--drained",
                "--eps-max",
                "0.05",
                "--increments",
                "200",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    ds = open_tests(out, group="simulations/lepp")
    np.testing.assert_allclose(ds["q"].values[:, -1], [1.2 * 100 / 0.6, 1.2 * 300 / 0.6])
    assert "LEPP" in capsys.readouterr().out


class _RunawayLEPP(LinearElasticPerfectlyPlastic):
    """The double with a runaway for dense specimens (e0 < 0.6): p' grows as 100 exp(60 eps_a) kPa times
    p'0, passing the schema's 1e5 kPa at eps_a = ln(1e5 / (100 p'0)) / 60 -- as NorSand's dense undrained
    Bio-Bio runs reached 1e9 kPa."""

    def integrate_batch(self, loading, **kw):
        out = super().integrate_batch(loading, **kw)
        dense = np.atleast_1d(np.asarray(kw["e0"], float)) < 0.6
        out["p"][dense] = 100.0 * out["p"][dense] * np.exp(60.0 * out["eps_a"][dense])
        return out


def test_a_runaway_specimen_is_flagged_and_the_others_kept():
    """simulate flags a specimen that leaves the schema's range (p' > 1e5 kPa) -- status 'runaway', the
    reason, NaN from the first step out of range -- and keeps the others exactly; errors='raise' names it,
    and it alone."""
    import json

    import triaxds

    model = _RunawayLEPP(TRUE, material="toy_sand")
    prog = test_programme(
        material="toy_sand",
        Cu=1.5,
        confinement=[100.0, 100.0, 200.0],
        e0=[0.7, 0.55, 0.7],
        drainage="undrained",
        eps_max=0.2,
    )
    runaway = str(prog["test_id"].values[1])
    with pytest.warns(RuntimeWarning, match=r"1 of 3 test\(s\) flagged \(1 runaway\).*p = .* kPa .*is above 100000"):
        sim = simulate(model, prog, n_increments=200)
    plain = simulate(LinearElasticPerfectlyPlastic(TRUE, material="toy_sand"), prog, n_increments=200)
    p = sim["p"].values
    eps = sim["eps_a"].values[1]
    cut = np.log(1e5 / (100.0 * 100.0)) / 60.0  # where the runaway passes 1e5 kPa
    inside = np.isfinite(p[1])
    assert inside.any() and not inside.all()
    assert np.all(eps[inside] <= cut) and np.nanmax(eps) > cut - 0.2 / 200  # kept up to the last step in range
    assert np.all(p[1][inside] <= 1e5)
    assert np.all(np.isnan(sim["q"].values[1][~inside]))  # every variable cut at the same step
    for i in (0, 2):  # the others untouched
        np.testing.assert_array_equal(p[i], plain["p"].values[i])
    assert sim["status"].values.tolist() == ["ok", "runaway", "ok"]
    assert "is above 100000" in str(sim["status_message"].values[1]) and sim["status_message"].values[0] == ""
    assert json.loads(sim.attrs["integration"])["batches"][0]["statuses"] == {"ok": 2, "runaway": 1}
    triaxds.validate(sim)
    with pytest.raises(
        ModelError, match=r"1 of 3 test\(s\) flagged.*e0 = 0.55\) runaway: p = .* is above 100000"
    ) as exc:
        simulate(model, prog, n_increments=200, errors="raise")
    others = [str(t) for t in prog["test_id"].values if str(t) != runaway]
    assert runaway in str(exc.value) and not any(t in str(exc.value) for t in others)


def test_a_runaway_specimen_is_a_failed_one_in_the_calibration_objective():
    """calibrate's objective takes each specimen's status (issue 26): a run-away record is cut where it
    leaves the schema's range, as simulate cuts it, so its samples from there on cost FAIL_RESIDUAL -- its q,
    which the runaway leaves as the data's, no longer scores a perfect fit -- and the run names it."""
    from triaxds.calibration import FAIL_RESIDUAL, _Problem

    prog = test_programme(
        material="toy_sand", Cu=1.5, confinement=100.0, e0=[0.7, 0.55], drainage="undrained", eps_max=0.2
    )
    data = simulate(LinearElasticPerfectlyPlastic(TRUE, material="toy_sand"), prog, n_increments=200)
    problem = _Problem(_RunawayLEPP(TRUE, material="toy_sand"), data, {"undrained": ("q",)}, None, 200, None)
    r = problem.residual(problem.model)
    assert [problem.status[i][0] for i in (0, 1)] == ["ok", "runaway"]
    assert "is above 100000" in problem.status[1][1] and problem.flagged() == [f"{problem.ids[1]} (runaway)"]
    first, second = r[: problem.offsets[1]], r[problem.offsets[1] :]
    np.testing.assert_allclose(first, 0.0, atol=1e-12)  # the model is the data's
    cut = np.log(1e5 / (100.0 * 100.0)) / 60.0  # where the runaway passes 1e5 kPa (the double's docstring)
    beyond = problem.curves[1].eps > cut + 1e-9
    assert beyond.any() and (~beyond).any()
    np.testing.assert_allclose(second[~beyond], 0.0, atol=1e-12)
    np.testing.assert_allclose(second[beyond], FAIL_RESIDUAL / np.sqrt(problem.curves[1].eps.size))


class _BrokenRecordLEPP(LinearElasticPerfectlyPlastic):
    """The double whose records break one of the schema's record rules in specimen 1 (``broken``): eps_a that
    reverses, a NaN inside eps_a, or q far below zero in triaxial compression -- values in range, that no
    cut at a value out of range removes."""

    broken = "reverses"

    def integrate_batch(self, loading, **kw):
        out = super().integrate_batch(loading, **kw)
        if self.broken == "reverses":
            out["eps_a"][1, 5] = out["eps_a"][1, 3]  # decreases from step 4 to 5
        elif self.broken == "hole":
            out["eps_a"][1, 5] = np.nan
        else:
            out["q"][1, 5] = -50.0  # 50 % of the 100 kPa confinement: not load-cell noise
        return out


@pytest.mark.parametrize(
    "broken, message",
    [
        ("reverses", "'eps_a' of test .*-1:LEPP is not monotonic: decreases at step 5"),
        ("hole", "'eps_a' of test .*-1:LEPP has NaN inside the record"),
        ("negative_q", "'q' of test .*-1:LEPP falls to -50 kPa"),
    ],
)
def test_simulate_validates_its_records_from_the_one_scan(broken, message):
    """simulate checks its records once (check_records' scan) and validates the dataset from that scan: a
    record rule the model breaks is still refused, with validate's own message naming the test."""
    from triaxds.exceptions import SchemaError

    model = _BrokenRecordLEPP(TRUE, material="toy_sand")
    model.broken = broken
    prog = test_programme(material="toy_sand", Cu=1.5, confinement=100.0, e0=[0.7, 0.65, 0.6], eps_max=0.2)
    with pytest.raises(SchemaError, match=message):
        simulate(model, prog, n_increments=20)
    assert simulate(LinearElasticPerfectlyPlastic(TRUE, material="toy_sand"), prog, n_increments=20).sizes["test"] == 3


def test_the_compiled_scan_agrees_with_the_numpy_reference():
    """check_records' one pass (numba) gives the cut, the monotonic flag, the values present and the lowest q
    of the numpy reference, on records that hit every case, on one thread and on two."""
    from triaxds.models._record_scan import scan_records, scan_reference
    from triaxds.parallel import threads

    rng = np.random.default_rng(26)
    n, m = 64, 50
    arrays = {
        "eps_a": np.cumsum(rng.uniform(0.0, 0.004, (n, m)), axis=1),
        "eps_v": rng.uniform(-0.05, 0.05, (n, m)),
        "q": rng.uniform(-20.0, 900.0, (n, m)),
        "p": rng.uniform(1.0, 900.0, (n, m)),
        "e": rng.uniform(0.5, 0.9, (n, m)),
        "u": rng.uniform(-100.0, 100.0, (n, m)),
    }
    for i in range(0, n, 8):  # trailing padding, then each way of leaving the range or breaking a rule
        arrays["eps_a"][i + 1, 30:] = np.nan
        arrays["eps_a"][i + 2, 10] = np.nan
        arrays["eps_a"][i + 3, 12] = 0.0
        arrays["p"][i + 4, 7 + i // 8] = 2e5
        arrays["e"][i + 5, 3] = 0.0  # the void ratio's bound is excluded
        arrays["q"][i + 6, 20] = -np.inf
        for k in arrays:
            arrays[k][i + 7, :] = np.nan
    ref = scan_reference(arrays)
    assert (ref["cut"] < m).sum() == 3 * n // 8 and (~ref["eps_ok"]).sum() == 2 * n // 8  # every case present
    for k in (1, 2):
        with threads(k):
            got = scan_records(arrays)
        for key in ("cut", "eps_ok", "has_value", "q_low"):
            np.testing.assert_array_equal(got[key], ref[key], err_msg=f"{key}, {k} thread(s)")


# ------------------------------------------------------------------------------------------------
# with_csl and --option: a model's CSL from a fit, a model's options from the command line
# ------------------------------------------------------------------------------------------------
def _cu_csl_fit(e_ref: float, lam: float):
    """A real ``fit_csl`` dataset (Eq. 3 of DEM-preset simulations), its values replaced by a chosen CSL."""
    from triaxds.critical_state import extract_critical_state, fit_csl

    prog = test_programme(
        material="dem", Cu=2.0, confinement=[100.0, 300.0, 600.0], e0=0.7, drainage="drained", eps_max=0.3
    )
    fit = fit_csl(
        extract_critical_state(simulate(ModelCu.from_preset("dem"), prog, n_increments=300)), include_all=True
    ).dataset
    # copy(data=...) keeps the registry's attributes whatever xarray's keep_attrs default
    return fit.assign(
        e_ref=fit["e_ref"].copy(data=np.full(fit["e_ref"].shape, e_ref)),
        **{"lambda": fit["lambda"].copy(data=np.full(fit["lambda"].shape, lam))},
    )


def test_with_csl_gives_model_cu_the_fitted_csl_and_model_ig_refuses_eq3():
    """Model-Cu.with_csl puts Eq. 3 of the fit in the model exactly (e_c = e_ref - lambda (p'/p_at)^xi with the
    fit's xi and p_at); Model-Ig's CSL is Eq. 13, which an Eq. 3 fit does not determine: a clear error."""
    fit = _cu_csl_fit(0.80, 0.02)
    model = ModelCu.from_preset("dem").with_csl(fit)
    p = np.array([50.0, 500.0, 2000.0])
    xi, p_at = float(fit["xi"].values.ravel()[0]), float(fit.attrs["p_at"])
    np.testing.assert_allclose(model.critical_void_ratio(p, 2.0), 0.80 - 0.02 * (p / p_at) ** xi, rtol=1e-12)
    with pytest.raises(ModelError, match=r"no grading Cu = 3"):
        ModelCu.from_preset("dem").with_csl(fit, Cu=3.0)
    with pytest.raises(ModelError, match=r"Eq. 13 .*does not determine it"):
        ModelIg.from_preset().with_csl(fit)


def test_simulate_csl_from_and_option_on_the_command_line(tmp_path, capsys):
    """``simulate --csl-from ARCHIVE:fits/csl``: long drained tests end on the fitted CSL (e_end = e_c(p'_end) of
    the fit, not of the preset); ``--option`` reaches the model (``hardening=printed`` is ``--hardening printed``)
    and an unknown option is one line naming it, exit 2."""
    from triaxds.cli import main
    from triaxds.io.archive import open_tests, to_archive

    fit = _cu_csl_fit(0.80, 0.02)
    src = tmp_path / "fits.nc"
    to_archive({"fits/csl": fit}, src)
    out = tmp_path / "sim.nc"
    base = [
        "simulate",
        "--model",
        "model-cu",
        "--preset",
        "dem",
        "--cu",
        "2",
        "--confinement",
        "100,400",
        "--e0",
        "0.78,0.73",
        "--drained",
        "--eps-max",
        "1.0",
        "--increments",
        "1000",
    ]
    assert main([*base, "--csl-from", f"{src}:fits/csl", "-o", str(out)]) == 0
    ds = open_tests(out, group="simulations/model_cu")
    p_end, e_end = ds["p"].values[:, -1], ds["e"].values[:, -1]
    xi, p_at = float(fit["xi"].values.ravel()[0]), float(fit.attrs["p_at"])
    np.testing.assert_allclose(e_end, 0.80 - 0.02 * (p_end / p_at) ** xi, atol=3e-3)
    assert np.all(np.abs(e_end - ModelCu.from_preset("dem").critical_void_ratio(p_end, 2.0)) > 0.05)

    a, b = tmp_path / "a.nc", tmp_path / "b.nc"
    assert (
        main([*base[:-4], "--eps-max", "0.1", "--increments", "100", "--option", "hardening=printed", "-o", str(a)])
        == 0
    )
    assert main([*base[:-4], "--eps-max", "0.1", "--increments", "100", "--hardening", "printed", "-o", str(b)]) == 0
    qa = open_tests(a, group="simulations/model_cu")["q"].values
    qb = open_tests(b, group="simulations/model_cu")["q"].values
    np.testing.assert_array_equal(qa, qb)
    capsys.readouterr()
    assert main([*base, "--option", "bogus=1", "-o", str(tmp_path / "c.nc")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bogus" in err and "hardening" in err


def test_with_options_builds_norsand_with_its_options():
    """``--option`` goes through :func:`with_options`: NorSand's ocr, cap_softening reach the constructor, which
    validates them; an unknown name lists the model's options."""
    from triaxds.models.protocol import model_options, with_options

    ns = NorSand.from_preset("nerlerk_270_1")
    assert {"ocr", "strain", "cap_softening", "pore_fluid_modulus"} <= set(model_options(ns))
    new = with_options(ns, {"ocr": 2.0, "cap_softening": False})
    assert new.ocr == 2.0 and new.cap_softening is False and new.params == ns.params
    with pytest.raises(ModelError, match=r"unknown option\(s\) \['oc'\].*ocr"):
        with_options(ns, {"oc": 2.0})


@pytest.mark.parametrize(
    "make", [lambda **o: ModelCu.from_preset("hostun", **o), lambda **o: NorSand.from_preset("nerlerk_270_1", **o)]
)
@pytest.mark.parametrize(
    ("option", "value", "needle"),
    [
        ("f_tol", 1e-3, r"'f_tol' = 0.001 out of range \(0, 1e-06\]"),
        ("p_at", True, r"'p_at' = True out of range"),  # a bool is no pressure, though Python counts it an int
        ("p_min_ratio", 0.0, r"'p_min_ratio' = 0.0 out of range \(0, 0.5\]"),
        ("max_iter", 1, "max_iter must be >= 2 and max_split >= 1"),
        ("max_split", 0, "max_iter must be >= 2 and max_split >= 1"),
    ],
)
def test_models_refuse_the_same_solver_options_alike(make, option, value, needle):
    with pytest.raises(ModelError, match=needle):
        make(**{option: value})


def test_excess_pore_pressure_in_one_pass_is_the_formula_to_the_last_bit():
    """The compiled excess pore pressure equals u = p'0 + q/3 - p' (undrained) and 0 / NaN with p' (the other
    programmes) exactly, on records with NaN tails and on strided (recorded every k-th) arrays, on one thread
    and on two."""
    from triaxds.models.protocol import excess_pore_pressure
    from triaxds.parallel import threads

    rng = np.random.default_rng(7)
    p0 = rng.uniform(50.0, 800.0, 30)
    q = rng.uniform(0.0, 1500.0, (30, 41))
    p = rng.uniform(1.0, 900.0, (30, 41))
    p[::4, 25:] = np.nan
    q[::4, 25:] = np.nan
    for k in (1, 2):
        with threads(k):
            for qq, pp in ((q, p), (q[:, ::2], p[:, ::2])):
                np.testing.assert_array_equal(
                    excess_pore_pressure("undrained", p0, qq, pp), p0[:, None] + qq / 3.0 - pp
                )
                drained = excess_pore_pressure("drained", p0, qq, pp)
                np.testing.assert_array_equal(drained, np.where(np.isnan(pp), np.nan, 0.0))


def test_not_finite_rows_finds_every_nan_and_infinity():
    """The one compiled pass Model-Cu's finish uses finds the rows with a NaN or an infinity in any array,
    as numpy does array by array."""
    from triaxds.models._record_scan import not_finite_rows

    rng = np.random.default_rng(3)
    arrays = [rng.uniform(-1.0, 1.0, (20, 33)) for _ in range(3)]
    arrays[0][2, 5] = np.nan
    arrays[1][7, 0] = np.inf
    arrays[2][11, 32] = -np.inf
    arrays[2][19, 16] = np.nan
    want = np.zeros(20, dtype=bool)
    for a in arrays:
        want |= ~np.isfinite(a).all(axis=1)
    assert want.sum() == 4
    np.testing.assert_array_equal(not_finite_rows(arrays), want)


def test_model_cu_still_refuses_a_non_finite_record_it_did_not_flag(monkeypatch):
    """Model-Cu's finish still never passes on a NaN silently: a kernel that left one in a specimen it
    called ok is a ModelError naming the array (the check now runs in one compiled pass)."""
    from triaxds.models import model_cu

    real = model_cu._k.integrate_kernel

    def leaky(*args):
        real(*args)
        args[26][0, 3] = np.nan  # q of specimen 0 (the kernel's 27th argument), status left ok

    monkeypatch.setattr(model_cu._k, "integrate_kernel", leaky)
    with pytest.raises(ModelError, match="non-finite 'q' left the integrator"):
        ModelCu.from_preset("dem").integrate_batch(
            "drained", Cu=[1.0, 2.0], confinement=500.0, e0=0.687, eps_max=0.1, n_increments=20
        )
