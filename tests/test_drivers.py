"""Loading programmes, simulate() and the ``triaxds simulate`` verb."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest

from triaxds import drivers
from triaxds.cli import main
from triaxds.exceptions import ModelError, SchemaError
from triaxds.models import ModelCu
from triaxds.schema import validate


def test_programme_broadcasting():
    ds = drivers.test_programme(
        material="hostun", Cu=[1.1, 2.5, 5.0], confinement=100, e0=0.8, drainage="drained", eps_max=0.25
    )
    validate(ds)
    assert ds.sizes["test"] == 3 and ds.sizes["step"] == 0
    np.testing.assert_array_equal(ds["Cu"].values, [1.1, 2.5, 5.0])
    np.testing.assert_array_equal(ds["confinement"].values, [100, 100, 100])
    assert list(ds["source"].values) == ["programme"] * 3
    np.testing.assert_array_equal(ds["eps_max"].values, 0.25)
    # equal-length arrays pair element-wise
    ds = drivers.test_programme(
        material="glass_beads", Cu=[1.1, 10.0], confinement=[100, 400], e0=[0.6, 0.5], drainage=["drained", "undrained"]
    )
    assert list(zip(ds["Cu"].values, ds["confinement"].values, ds["drainage"].values)) == [
        (1.1, 100.0, "drained"),
        (10.0, 400.0, "undrained"),
    ]
    assert "eps_max" not in ds.variables


def test_programme_errors():
    with pytest.raises(SchemaError, match="different lengths"):
        drivers.test_programme(material="dem", Cu=[1, 2, 3], confinement=[100, 200], e0=0.7)
    with pytest.raises(SchemaError, match="drainage"):
        drivers.test_programme(material="dem", Cu=1.0, confinement=100, e0=0.7, drainage="cyclic")
    with pytest.raises(SchemaError, match="eps_max"):
        drivers.test_programme(material="dem", Cu=1.0, confinement=100, e0=0.7, eps_max=2.0)
    with pytest.raises(SchemaError, match="confinement"):
        drivers.test_programme(material="dem", Cu=1.0, confinement=-5, e0=0.7)
    # replicates (same keys, their own ids) are two tests (issue 12)
    rep = drivers.test_programme(material="dem", Cu=[1.0, 1.0], confinement=100, e0=0.7)
    assert rep.sizes["test"] == 2 and len(set(rep.test_id.values)) == 2


def test_simulate_programme_matches_direct_integration():
    m = ModelCu.from_preset("hostun")
    prog = drivers.test_programme(
        material="hostun",
        Cu=[1.1, 2.5, 2.5],
        confinement=[100, 400, 400],
        e0=[0.75, 0.66, 0.66],
        drainage=["drained", "drained", "undrained"],
        eps_max=[0.2, 0.3, 0.25],
    )
    ds = drivers.simulate(m, like=prog, n_increments=500)
    validate(ds)
    assert ds.sizes["test"] == 3 and set(ds["source"].values) == {"Model-Cu"}
    assert ds.attrs["source"] == "Model-Cu"
    attrs = json.loads(ds.attrs["model"])
    assert attrs["hardening"] == "kp_equals_Gp" and attrs["parameters"]["D"] == 0.8
    integ = json.loads(ds.attrs["integration"])
    assert integ["n_increments"] == 500 and all(b["max_abs_f"] < 1e-8 for b in integ["batches"])
    for v in ("eps_a", "q", "p", "e", "u", "eps_v"):
        assert ds[v].attrs["units"] and ds[v].attrs["long_name"]
    # each test equals its own integration (grouping by drainage does not mix tests)
    direct = m.integrate_batch("undrained", Cu=2.5, confinement=400, e0=0.66, eps_max=0.25, n_increments=500)
    np.testing.assert_allclose(ds["q"].values[2], direct["q"][0], rtol=1e-12)
    np.testing.assert_allclose(ds["u"].values[2], direct["u"][0], rtol=1e-12)
    assert ds["eps_a"].values[0, -1] == pytest.approx(0.2) and ds["eps_a"].values[1, -1] == pytest.approx(0.3)
    assert np.all(ds["u"].values[:2] == 0)


def test_simulate_uses_data_strain_range_and_is_reproducible():
    m = ModelCu.from_preset("dem")
    prog = drivers.test_programme(material="dem", Cu=[1.0, 3.6], confinement=500, e0=0.687, eps_max=0.15)
    first = drivers.simulate(m, like=prog, n_increments=300)
    # a dataset with samples: its largest eps_a sets the range (here 0.15), e0 etc. are kept
    again = drivers.simulate(m, like=first, n_increments=300, eps_max=0.5)
    np.testing.assert_allclose(again["q"].values, first["q"].values, rtol=1e-12)
    # no eps_max anywhere: the default
    bare = drivers.test_programme(material="dem", Cu=1.0, confinement=500, e0=0.687)
    d = drivers.simulate(m, like=bare, n_increments=100)
    assert d["eps_a"].values[0, -1] == pytest.approx(drivers.DEFAULT_EPS_MAX)


def test_simulate_material_checks():
    dem = ModelCu.from_preset("dem")
    prog = drivers.test_programme(material=["dem", "hostun"], Cu=1.5, confinement=200, e0=0.7)
    with pytest.raises(ModelError, match="hostun"):
        drivers.simulate(dem, like=prog, n_increments=50)
    both = drivers.simulate({"dem": dem, "Hostun sand": ModelCu.from_preset("hostun")}, like=prog, n_increments=50)
    assert both.sizes["test"] == 2
    # the two materials really used their own parameters
    assert both["q"].values[0, -1] != pytest.approx(both["q"].values[1, -1], rel=0.05)
    with pytest.raises(ModelError, match="glass_beads"):
        drivers.simulate(
            {"dem": dem},
            like=drivers.test_programme(material="glass_beads", Cu=1.5, confinement=200, e0=0.7),
            n_increments=50,
        )
    nan_e0 = drivers.test_programme(material="dem", Cu=1.0, confinement=100, e0=np.nan)
    with pytest.raises(ModelError, match="e0"):
        drivers.simulate(dem, like=nan_e0)


def test_simulate_puts_each_batch_into_its_rows_and_records_every_kth(monkeypatch):
    # two materials (two models), drained and undrained, a DEM twin of one programme (same keys, other
    # source: simulated once): four batches scattered back into the rows of the kept tests
    # fixed increments: every k-th sample of the same integration (error-controlled steps would land on the
    # recorded samples only, other steps)
    models = {"dem": ModelCu.from_preset("dem", rtol=None), "hostun": ModelCu.from_preset("hostun", rtol=None)}
    calls = {"dem": 0, "hostun": 0}
    for name, m in models.items():
        orig = m.to_dict

        def counted(orig=orig, name=name):
            calls[name] += 1
            return orig()

        monkeypatch.setattr(m, "to_dict", counted)
    prog = drivers.test_programme(
        material=["dem", "hostun", "dem", "hostun", "dem"],
        Cu=[1.0, 2.5, 3.6, 1.5, 1.0],
        confinement=[500, 100, 200, 400, 500],
        e0=[0.687, 0.70, 0.60, 0.8, 0.687],
        drainage=["drained", "undrained", "undrained", "drained", "drained"],
        source=["programme"] * 4 + ["DEM"],
        eps_max=[0.2, 0.3, 0.25, 0.1, 0.3],
    )
    # the dense Cu = 3.6 DEM specimen liquefies (p' -> 0 undrained): flagged with a warning, not raised
    with pytest.warns(RuntimeWarning, match=r"1 liquefied.*Cu = 3.6.*static liquefaction"):
        ds = drivers.simulate(models, like=prog, n_increments=400)
    validate(ds)
    assert calls == {"dem": 1, "hostun": 1}  # once per model, not once per test
    assert ds.sizes["test"] == 4 and list(ds["material"].values) == ["dem", "hostun", "dem", "hostun"]
    assert list(ds["test_id"].values) == [f"{t}:Model-Cu" for t in prog["test_id"].values[:4]]
    # the twin's strain range (0.3) extends the first test's (0.2)
    assert ds["eps_a"].values[0, -1] == pytest.approx(0.3)
    for i, emax in enumerate([0.3, 0.3, 0.25, 0.1]):
        m = models[str(ds["material"].values[i])]
        with pytest.warns(RuntimeWarning, match="liquefaction") if i == 2 else contextlib.nullcontext():
            direct = m.integrate_batch(
                str(ds["drainage"].values[i]),
                Cu=float(ds["Cu"][i]),
                confinement=float(ds["confinement"][i]),
                e0=float(ds["e0"][i]),
                eps_max=emax,
                n_increments=400,
            )
        for v in ("eps_a", "eps_v", "q", "p", "e", "u"):
            # a specimen's integration does not depend on its batch: equal to the last bit
            np.testing.assert_array_equal(ds[v].values[i], direct[v][0], err_msg=v)
    with pytest.warns(RuntimeWarning, match="liquefaction"):
        thin = drivers.simulate(models, like=prog, n_increments=400, record_every=40)
    assert thin.sizes["step"] == 11 and json.loads(thin.attrs["integration"])["record_every"] == 40
    for v in ("eps_a", "q", "p", "e", "u"):
        np.testing.assert_array_equal(thin[v].values, ds[v].values[:, ::40], err_msg=v)
    with pytest.raises(ModelError, match="record_every"):
        drivers.simulate(models, like=prog, n_increments=400, record_every=7)


def test_isotropic_and_constant_p_drivers():
    m = ModelCu.from_preset("glass_beads")
    iso = drivers.isotropic_compression(m, Cu=2.0, confinement=50, e0=0.6, eps_max=0.002, n_increments=200)
    assert np.all(np.diff(iso["p"][0]) > 0) and np.all(iso["q"] == 0)
    cp = drivers.constant_p_compression(m, Cu=2.0, confinement=200, e0=0.6, eps_max=0.1, n_increments=200)
    np.testing.assert_allclose(cp["p"], 200, rtol=1e-10)
    assert cp["q"][0, -1] > 0


def test_cli_simulate_writes_archive(tmp_path, capsys):
    from triaxds.io import archive as io

    out = tmp_path / "out.nc"
    rc = main(
        [
            "simulate",
            "--model",
            "model-cu",
            "--preset",
            "hostun",
            "--cu",
            "1.1,2.5",
            "--confinement",
            "100",
            "--e0",
            "0.75",
            "--drained",
            "--eps-max",
            "0.2",
            "--increments",
            "200",
            "-o",
            str(out),
        ]
    )
    assert rc == 0
    tree = io.open_archive(out)
    ds = tree["/simulations/model_cu"].to_dataset()
    assert ds.sizes["test"] == 2 and set(ds["source"].values) == {"Model-Cu"}
    assert float(np.nanmax(ds["eps_a"].values)) == pytest.approx(0.2)
    assert "2 test(s) simulated with Model-Cu (ok 2) ->" in capsys.readouterr().out  # counted by status
    # --like: simulate the archive's own tests again (undrained this time through a new programme)
    rc = main(
        [
            "simulate",
            "--model",
            "model-cu",
            "--preset",
            "hostun",
            "--like",
            str(out),
            "--like-group",
            "simulations/model_cu",
            "--increments",
            "200",
            "-o",
            str(out),
            "--group",
            "simulations/again",
        ]
    )
    assert rc == 0
    again = io.open_archive(out)["/simulations/again"].to_dataset()
    np.testing.assert_allclose(again["q"].values, ds["q"].values, rtol=1e-10)
    # bad input: one line, exit 2
    rc = main(
        ["simulate", "--model", "model-cu", "--preset", "hostun", "--cu", "1.1", "--confinement", "100", "-o", str(out)]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--e0" in err[0]


# ------------------------------------------------------------------------------------------------
# issue 26: a status per test, and errors="raise" naming the flagged tests only
# ------------------------------------------------------------------------------------------------
def _undrained_batch(n_ok: int = 4):
    """Undrained DEM-preset tests: ``n_ok`` medium-dense ones at 500 kPa that run to the end, then two loose
    ones that liquefy (p' -> 0: Model-Cu ends them early)."""
    return drivers.test_programme(
        material="dem",
        Cu=np.linspace(1.0, 1.15, n_ok).tolist() + [3.6, 2.0],
        confinement=[500.0] * n_ok + [200.0, 300.0],
        e0=[0.687] * n_ok + [0.6, 0.687],
        drainage="undrained",
        eps_max=0.25,
    )


def test_simulate_gives_each_test_a_status_that_the_archive_keeps(tmp_path):
    """Every simulated test carries its status (and why it ended early), registered with a long_name; the
    status says what its record shows (a liquefied test stops early at p' ~ 0, an ok one reaches eps_max);
    an archive round-trips it, and combined with unsimulated tests their status is ''."""
    import triaxds
    from triaxds.schema import cf_attrs, combine

    prog = _undrained_batch()
    with pytest.warns(RuntimeWarning, match=r"Model-Cu: 2 of 6 test\(s\) flagged \(2 liquefied\)"):
        ds = drivers.simulate(ModelCu.from_preset("dem"), like=prog, n_increments=400)
    status = ds["status"].values.astype(str)
    assert status.tolist() == ["ok"] * 4 + ["liquefied"] * 2
    assert ds["status"].attrs["long_name"] == cf_attrs("status")["long_name"]
    messages = ds["status_message"].values.astype(str)
    assert all(("liquefaction" in msg) == (st != "ok") for st, msg in zip(status, messages))
    assert all(m == "" for m in messages[status == "ok"])
    eps, p = ds["eps_a"].values, ds["p"].values
    for i in range(ds.sizes["test"]):
        last = np.flatnonzero(np.isfinite(p[i]))[-1]
        if status[i] == "ok":
            assert np.nanmax(eps[i]) == pytest.approx(0.25)
        else:
            assert np.nanmax(eps[i]) < 0.25 and p[i, last] < 0.01 * float(ds["confinement"][i])
    path = tmp_path / "a.nc"
    triaxds.to_archive(ds, path, group="simulations/cu")
    back = triaxds.open_tests(path, group="simulations/cu").compute()
    assert back["status"].values.astype(str).tolist() == status.tolist()
    assert back["status_message"].values.astype(str).tolist() == messages.tolist()
    eps = np.linspace(0.0, 0.1, 6)
    lab = {"test_id": "lab-1", "material": "dem", "source": "lab", "Cu": 1.5, "confinement": 100.0}
    lab.update(drainage="drained", e0=0.7, eps_a=eps, q=2000.0 * eps, p=100.0 + 2000.0 * eps / 3.0)
    both = combine([ds, triaxds.build_tests([lab])])
    assert both["status"].values.astype(str).tolist() == status.tolist() + [""]


def test_simulate_errors_raise_names_the_flagged_tests_only():
    """errors="raise": the ModelError names the tests that liquefied, with their reason, and none of the
    tests that ran to their end (it once listed every test of the batch)."""
    prog = _undrained_batch(n_ok=30)
    ids = [str(t) for t in prog["test_id"].values]
    with pytest.raises(ModelError, match=r"2 of 32 test\(s\) flagged \(2 liquefied\).*static liquefaction") as exc:
        drivers.simulate(ModelCu.from_preset("dem"), like=prog, n_increments=200, errors="raise")
    text = str(exc.value)
    assert ids[-2] in text and ids[-1] in text
    assert not [t for t in ids[:-2] if f"'{t}'" in text]
