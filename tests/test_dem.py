"""DEM runner (YADE): specification, grading, mechanics of a small specimen, engine failures, campaigns.

The engine tests need YADE (Debian package ``yade``) and are marked ``dem``; together they take about a
minute on 2 cores (a 250-sphere specimen sheared to 3 % axial strain, a 120-sphere mu_ini calibration
and a 100-sphere campaign).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from triaxds.dem import TestSpec, campaign, campaign_specs, run
from triaxds.dem.campaign import failures
from triaxds import grading as gr
from triaxds.exceptions import DEMError
from triaxds.schema import validate

SMALL = dict(Cu=1.4, n_particles=250, confinement=200.0, eps_max=0.03, record_interval=0.0025, e0=None,
             strain_rate=None, inertial_number_max=2.5e-3, timeout_s=300.0, seed=3)


# ------------------------------------------------------------------------------ specification
def test_spec_toml_round_trip(tmp_path):
    spec = TestSpec(Cu=1.6, n_particles=321, e0=None, strain_rate=None, mu_ini=0.12, d_min=0.003,
                    confinement=750.0, seed=7, label="x")
    p = tmp_path / "s.toml"
    p.write_text(spec.to_toml())
    back = TestSpec.from_toml(p)
    assert back == spec
    assert back.cache_key() == spec.cache_key()


def test_cache_key_stability():
    a = TestSpec(Cu=1.2, confinement=500, n_particles=800)
    b = TestSpec(Cu=1.2, confinement=500.0, n_particles=800, timeout_s=5.0, yade="/opt/yade", label="other")
    assert a.cache_key() == b.cache_key()  # int/float and non-physical fields do not change the key
    assert a.replace(kn=1.4e8).cache_key() != a.cache_key()
    assert a.replace(seed=2).cache_key() != a.cache_key()
    # tests at another confinement share the preparation, not the result
    c = a.replace(confinement=1000.0)
    assert c.preparation_key() == a.preparation_key()
    assert c.cache_key() != a.cache_key()
    assert a.replace(mu_ini_max=0.4).preparation_key() != a.preparation_key()
    # a field added later keeps the keys of specs that leave it at its default (run caches stay valid)
    assert a.replace(consolidation_extra_iter=20_000).cache_key() == a.cache_key()
    assert a.replace(consolidation_extra_iter=5_000).cache_key() != a.cache_key()
    # pinned: the key of the shipped campaign's cache; a change of defaults must be deliberate
    assert a.cache_key() == "7ed6dd0f1e29d11a"
    # the same key in a fresh interpreter with another hash seed (keys name files of the run cache)
    code = "from triaxds.dem import TestSpec; print(TestSpec(Cu=1.2, confinement=500, n_particles=800).cache_key())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONHASHSEED="12345")).stdout.strip()
    assert out == a.cache_key()


def test_spec_bad_input(tmp_path):
    with pytest.raises(DEMError, match="n_partcles"):
        TestSpec.from_dict({"n_partcles": 100})
    with pytest.raises(DEMError, match="drainage"):
        TestSpec(drainage="undrained")
    with pytest.raises(DEMError, match="eps_max"):
        TestSpec(eps_max=0.0)
    bad = tmp_path / "c.toml"
    bad.write_text("[defaults]\nn_particles = 100\n")
    with pytest.raises(DEMError, match="c.toml.*grading"):
        campaign_specs(bad)
    bad.write_text("[defaults\n")
    with pytest.raises(DEMError, match="not valid TOML"):
        campaign_specs(bad)
    with pytest.raises(DEMError, match="no such"):
        TestSpec.from_toml(tmp_path / "missing.toml")


def test_campaign_spec_expansion_and_shipped_spec():
    from triaxds.dem.campaign import campaign_spec_path

    specs = campaign_specs(campaign_spec_path())
    ids = [s.test_id() for s in specs]
    assert len(ids) == len(set(ids))
    cus = sorted({s.Cu for s in specs})
    assert cus == [1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0]
    for cu in cus:
        confs = {s.confinement for s in specs if s.Cu == cu and s.seed == 1}
        assert min(confs) <= 100.0 and max(confs) >= 2500.0 and len(confs) >= 3
    # priority order: every grading's first confinement before any second one; second seeds last
    assert {s.confinement for s in specs[:7]} == {500.0}
    assert all(s.seed == 2 for s in specs[-2:])
    assert all(s.e0 == 0.687 for s in specs)


# ------------------------------------------------------------------------------ grading
def test_truncated_talbot_mass_distribution():
    alpha, dmax, dmin = 1.4, 8.0, 1.5
    d = gr.talbot_diameters(4000, alpha, dmax, dmin)
    sizes = np.array([2.0, 3.0, 4.5, 6.0, 7.5])
    expected = (sizes ** alpha - dmin ** alpha) / (dmax ** alpha - dmin ** alpha)
    np.testing.assert_allclose(gr.mass_passing(d, sizes), expected, atol=2e-3)
    assert d.min() >= dmin and d.max() <= dmax


def test_measured_cu_limits():
    # a barely truncated Talbot grading has Cu = 6^(1/alpha) (Eq. 2); Cu = 1 is monodisperse
    d = gr.talbot_diameters(20000, gr.alpha_from_cu(1.6), 1.0, 0.05)
    assert gr.sphere_cu(d) == pytest.approx(1.6, rel=0.01)
    assert gr.sphere_cu(gr.talbot_diameters(50, math.inf, 1.0, 1.0)) == pytest.approx(1.0)
    # truncation narrows the grading: d_min = d_max / 6 cannot carry Cu = 6
    s = TestSpec(Cu=6.0)
    assert s.d_min_used == pytest.approx(s.d_max / 6)
    assert 2.0 < s.grading_summary()["Cu_measured"] < 3.5


# ------------------------------------------------------------------------------ engine: mechanics
@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    cache = tmp_path_factory.mktemp("dem_cache")
    spec = TestSpec(**SMALL)
    t0 = time.time()
    ds = run(spec, cache_dir=cache)
    return spec, ds, time.time() - t0


@pytest.mark.dem
def test_small_specimen_schema_and_attrs(small_run):
    spec, ds, wall = small_run
    validate(ds)
    assert wall < 180
    assert ds["source"].item() == "DEM" and ds["drainage"].item() == "drained"
    assert json.loads(ds.attrs["dem_spec"]) == spec.to_dict()
    assert ds.attrs["engine_version"].startswith("YADE")
    assert ds["Cu"].item() == pytest.approx(spec.grading_summary()["Cu_measured"], rel=1e-3)
    assert ds["e0"].item() == pytest.approx(ds.attrs["e0_achieved"])
    n = int(np.isfinite(ds["eps_a"].values[0]).sum())
    eps = ds["eps_a"].values[0, :n]
    assert eps[-1] >= spec.eps_max and np.all(np.diff(eps) > 0)
    # records every record_interval of axial strain (first one at the start of shearing)
    assert n == pytest.approx(spec.eps_max / spec.record_interval + 1, abs=1)
    for v in ("eps_a", "q", "p", "e", "eps_v", "coordination_number", "inertial_number"):
        assert "units" in ds[v].attrs and "long_name" in ds[v].attrs


def _rec(ds, name):
    v = ds[name].values[0]
    return v[np.isfinite(ds["eps_a"].values[0])]


@pytest.mark.dem
def test_lateral_stress_held(small_run):
    spec, ds, _ = small_run
    lat = _rec(ds, "sigma_lateral")
    assert np.max(np.abs(lat / spec.confinement - 1.0)) < 0.02


@pytest.mark.dem
def test_strains_from_wall_positions(small_run):
    _, ds, _ = small_run
    w, h, d = _rec(ds, "width"), _rec(ds, "height"), _rec(ds, "depth")
    np.testing.assert_allclose(_rec(ds, "eps_a"), (h[0] - h) / h[0], atol=1e-7)
    np.testing.assert_allclose(_rec(ds, "eps_v"), 1.0 - w * h * d / (w[0] * h[0] * d[0]), atol=1e-7)
    # the specimen does change volume, and the lateral walls do move
    assert np.ptp(w) > 1e-4 * w[0]


@pytest.mark.dem
def test_void_ratio_follows_volumetric_strain(small_run):
    _, ds, _ = small_run
    e0 = ds["e0"].item()
    np.testing.assert_allclose(_rec(ds, "e"), e0 - (1.0 + e0) * _rec(ds, "eps_v"), atol=1e-7)
    # e0 from the box volume and the solid volume of the spheres
    info = json.loads(ds["dem_run"].item())
    v0 = np.prod(info["dims0"])
    assert e0 == pytest.approx(v0 / info["solid_volume"] - 1.0, rel=1e-9)
    assert 0.5 < e0 < 1.2


@pytest.mark.dem
def test_q_from_wall_forces(small_run):
    _, ds, _ = small_run
    sa, sl = _rec(ds, "sigma_axial"), _rec(ds, "sigma_lateral")
    np.testing.assert_allclose(_rec(ds, "q"), sa - sl, rtol=1e-7, atol=1e-6)  # CSV: 10 digits
    np.testing.assert_allclose(_rec(ds, "p"), (sa + 2 * sl) / 3.0, rtol=1e-7, atol=1e-6)
    # independent measure: YADE's own TriaxialStressController stress on the top wall
    top = _rec(ds, "sigma_top_yade")
    np.testing.assert_allclose(top[1:], sa[1:], rtol=0.05)
    q = _rec(ds, "q")
    assert q[0] == pytest.approx(0.0, abs=0.02 * ds["confinement"].item())  # isotropic start
    assert np.max(q) > 0.3 * ds["confinement"].item()  # the specimen carries a deviator


@pytest.mark.dem
def test_strain_rate_capped_by_inertial_number(small_run):
    spec, ds, _ = small_run
    g = spec.grading_summary()
    cap = spec.inertial_number_max * math.sqrt(spec.confinement * 1e3 / g["rho_eff"]) / g["d50"]
    assert ds.attrs["strain_rate"] == pytest.approx(cap, rel=1e-9)
    inum = _rec(ds, "inertial_number")[1:]
    assert np.all(inum <= 1.05 * spec.inertial_number_max)
    # and the paper's 2 %/s is kept where the cap allows it
    assert spec.replace(strain_rate=0.02).strain_rate == 0.02


@pytest.mark.dem
def test_mu_ini_calibration(tmp_path):
    # a 120-sphere specimen (loose: wall layers of a 5-diameter box): e at 300 kPa after preparation
    # with mu_ini within 0.006 of a target between the e reached with mu_ini = 0.05 and 0.5
    spec = TestSpec(Cu=1.4, n_particles=120, e0=0.90, e0_tol=0.006, calibration_pressure=300.0, mu_ini=0.5,
                    confinement=300.0, eps_max=0.0025, record_interval=0.0025, strain_rate=None,
                    inertial_number_max=2.5e-3, max_calibration_trials=6, timeout_s=300.0)
    ds = run(spec, cache_dir=tmp_path)
    trials = json.loads(ds.attrs["calibration_trials"])
    assert len(trials) >= 1
    es = np.array([t["e_cal"] for t in trials])
    mus = np.array([t["mu_ini"] for t in trials])
    assert abs(ds.attrs["e_calibration"] - 0.90) <= 0.006, trials
    assert 0.0 < ds.attrs["mu_ini"] <= 0.5
    # the test consolidated to the calibration pressure starts from that void ratio
    assert ds["e0"].item() == pytest.approx(ds.attrs["e_calibration"], abs=0.005)
    if len(trials) > 1:  # looser with more friction during the 15 kPa stage
        order = np.argsort(mus)
        assert es[order][-1] > es[order][0]


# ------------------------------------------------------------------------------ engine: failures
@pytest.mark.dem
def test_missing_engine(tmp_path):
    with pytest.raises(DEMError, match="not found.*nonexistent"):
        run(TestSpec(**{**SMALL, "yade": str(tmp_path / "nonexistent" / "yade")}), cache_dir=tmp_path)


@pytest.mark.dem
def test_engine_crash_gives_log_tail(tmp_path):
    fake = tmp_path / "yade"
    fake.write_text("#!/bin/sh\necho 'Segmentation fault in the engine'\nexit 139\n")
    fake.chmod(0o755)
    with pytest.raises(DEMError, match="(?s)exit status 139.*Segmentation fault"):
        run(TestSpec(**{**SMALL, "yade": str(fake)}), cache_dir=tmp_path / "c")
    assert not list((tmp_path / "c").glob("prep/*"))  # nothing half-written


@pytest.mark.dem
def test_engine_hang_is_killed(tmp_path):
    fake = tmp_path / "yade"
    fake.write_text("#!/bin/sh\necho 'engine started'\nexec sleep 60\n")
    fake.chmod(0o755)
    t0 = time.time()
    with pytest.raises(DEMError, match="(?s)exceeded.*engine started"):
        run(TestSpec(**{**SMALL, "yade": str(fake), "timeout_s": 1.0}), cache_dir=tmp_path / "c")
    assert time.time() - t0 < 20


@pytest.mark.dem
def test_wall_clock_limit_in_yade(tmp_path):
    # the real engine, a specimen far too big for 3 s: YADE stops itself, the log tail names the limit
    spec = TestSpec(**{**SMALL, "n_particles": 3000, "timeout_s": 4.0})
    with pytest.raises(DEMError, match="(?s)wall-clock.*\\[triaxds\\]"):
        run(spec, cache_dir=tmp_path)
    assert not list(tmp_path.glob("prep/*")) and not list(tmp_path.glob("runs/*"))


@pytest.mark.dem
def test_no_equilibrium_is_reported(tmp_path):
    spec = TestSpec(**{**SMALL, "n_particles": 120, "max_iter_equilibrium": 400})
    with pytest.raises(DEMError, match="no equilibrium"):
        run(spec, cache_dir=tmp_path)


# ------------------------------------------------------------------------------ campaigns
@pytest.mark.dem
def test_campaign_cache_and_failures(tmp_path):
    base = dict(Cu=1.2, n_particles=100, eps_max=0.01, record_interval=0.0025, e0=None, strain_rate=None,
                inertial_number_max=2.5e-3, timeout_s=200.0)
    good = [TestSpec(**base, confinement=c) for c in (200.0, 800.0)]
    bad = TestSpec(**base, confinement=300.0, yade=str(tmp_path / "no_yade"))
    ds = campaign(good + [bad], workers=1, cache_dir=tmp_path, progress=False)
    failed = failures(ds)
    assert list(failed) == [bad.test_id()] and "not found" in failed[bad.test_id()]
    validate(ds)
    assert sorted(ds["confinement"].values.tolist()) == [200.0, 800.0]
    assert len(list((tmp_path / "prep").iterdir())) == 1  # one preparation for both confinements
    # resume: finished runs come from the cache (a broken engine path does not matter any more)
    t0 = time.time()
    again = campaign([g.replace(yade=str(tmp_path / "no_yade")) for g in good], workers=1,
                     cache_dir=tmp_path, progress=False)
    assert not failures(again) and again.sizes["test"] == 2
    np.testing.assert_array_equal(again["q"].values, ds["q"].values)
    assert time.time() - t0 < 60


@pytest.mark.dem
def test_cli_dem_run(tmp_path):
    from triaxds.cli import main
    from triaxds.io.archive import open_tests

    spec = TestSpec(Cu=1.0, n_particles=100, eps_max=0.005, record_interval=0.0025, e0=None, strain_rate=None,
                    inertial_number_max=2.5e-3, confinement=400.0, timeout_s=200.0)
    p = tmp_path / "s.toml"
    p.write_text(spec.to_toml())
    out = tmp_path / "o.nc"
    assert main(["dem", "run", str(p), "-o", str(out), "--cache", str(tmp_path / "c")]) == 0
    ds = open_tests(out)
    assert ds.sizes["test"] == 1 and ds["confinement"].item() == 400.0
    assert main(["dem", "run", str(tmp_path / "missing.toml"), "-o", str(out)]) == 2


# ------------------------------------------------------------------------------ shipped campaign
def test_shipped_campaign_matches_its_spec():
    from triaxds.dem import load_campaign
    from triaxds.dem.campaign import campaign_spec_path

    ds = load_campaign()
    validate(ds)
    specs = {s.cache_key(): s for s in campaign_specs(campaign_spec_path())}
    # every shipped test was produced by a specification of the shipped TOML (so the TOML regenerates it)
    for js in ds["dem_spec"].values:
        assert TestSpec.from_dict(json.loads(str(js))).cache_key() in specs
    assert (ds["source"].values == "DEM").all()
    # every nominal grading of the programme is there at 500 kPa, sheared to eps_max
    at500 = ds["confinement"].values == 500.0
    assert set(np.round(ds["Cu_nominal"].values[at500], 1)) == {1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0}
    eps_end = np.nanmax(ds["eps_a"].values, axis=1)
    assert np.all(eps_end >= 0.30 - 1e-9)
    # measured Cu grows with the nominal one (truncation narrows the wide gradings)
    order = np.argsort(ds["Cu_nominal"].values)
    assert np.all(np.diff(ds["Cu"].values[order]) >= -1e-9)
    # drained tests: lateral stress held at the confinement throughout (2 %)
    lat = ds["sigma_lateral"].values / ds["confinement"].values[:, None]
    assert np.nanmax(np.abs(lat - 1.0)) < 0.02
