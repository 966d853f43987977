"""The named steps of triaxds.dem (spec checks, campaign steps, the registry's DEM variables, the YADE
script's recorder) and of triaxds.reproduce (paper targets, group paths, stage rows)."""

from __future__ import annotations

import ast
import importlib
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from triaxds import reproduce, schema
from triaxds.dem import runner, spec
from triaxds.exceptions import DEMError
from triaxds.presets import PRESETS

#: the module (``campaign`` is also the name of its function in triaxds.dem)
dem_campaign = importlib.import_module("triaxds.dem.campaign")


# ------------------------------------------------------------------------------------------ dem.spec
@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"boundary": "cylinder"}, "TestSpec.boundary"),
        ({"d_min": -0.001}, "TestSpec.d_min"),
        ({"mass_scaling_d": -1.0}, "TestSpec.mass_scaling_d"),
        ({"record_interval": 0.5}, "TestSpec.record_interval"),
        ({"shear_damping": 1.0}, "TestSpec.shear_damping"),
        ({"rate_ramp_iter": -1}, "TestSpec.rate_ramp_iter"),
    ],
)
def test_each_spec_check_refuses_its_field(fields, message):
    with pytest.raises(DEMError, match=message):
        spec.TestSpec(Cu=1.2, n_particles=100, **fields)


def test_grading_specs_key_every_seed_and_confinement_by_priority(tmp_path):
    rows = spec._grading_specs(
        tmp_path, {"n_particles": 100}, {"Cu": 1.2, "confinements": [100, 200], "seeds": [1, 2]}, 3
    )
    assert [k for k, _ in rows] == [(0, 0, 3), (0, 1, 3), (1, 0, 3), (1, 1, 3)]
    assert [(s.seed, s.confinement) for _, s in rows] == [(1, 100.0), (1, 200.0), (2, 100.0), (2, 200.0)]
    with pytest.raises(DEMError, match="'seeds' must be integers"):
        spec._grading_specs(tmp_path, {"n_particles": 100}, {"Cu": 1.2, "seeds": [1.5]}, 0)


def test_a_campaign_spec_names_what_it_lacks(tmp_path):
    with pytest.raises(DEMError, match=r"\[\[extra\]\] #1: n_particles not set"):
        spec._campaign_spec(tmp_path, {"Cu": 1.2}, "[[extra]] #1")


# -------------------------------------------------------------------------------------- dem.campaign
def test_errors_of_campaign_follows_the_vocabulary_and_the_old_flag_warns():
    assert dem_campaign._errors_of("flag", None) == "flag"
    assert dem_campaign._errors_of("raise", None) == "raise"
    with pytest.raises(DEMError, match="errors must be 'flag' or 'raise'"):
        dem_campaign._errors_of("skip", None)
    with pytest.warns(DeprecationWarning, match="raise_on_failure"):
        assert dem_campaign._errors_of("flag", True) == "raise"
    with pytest.warns(DeprecationWarning):
        assert dem_campaign._errors_of("raise", False) == "flag"


def test_cached_runs_splits_the_specs_by_the_cache(tmp_path):
    a = spec.TestSpec(Cu=1.2, n_particles=100, confinement=100.0)
    b = spec.TestSpec(Cu=1.2, n_particles=100, confinement=200.0)
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / f"{b.cache_key()}.nc").write_bytes(b"")
    paths, todo = dem_campaign._cached_runs([a, b], tmp_path)
    assert todo == [a]
    assert paths == {b.test_id(): str(tmp_path / "runs" / f"{b.cache_key()}.nc")}


def test_campaign_attrs_keep_the_callers_and_list_every_run():
    d = xr.Dataset(coords={"test_id": ("test", ["T1"])}, attrs={"engine_version": "YADE x", "mu_ini": 0.1})
    info = dem_campaign._campaign_attrs([d, d], {"T2": "DEMError: no"}, {"note": "mine"}, 12.5)
    assert info["note"] == "mine" and info["n_runs"] == 2 and info["n_failed"] == 1
    assert info["engine_version"] == "YADE x" and info["campaign_wall_time_s"] == 12.5
    runs = json.loads(info["runs"])
    assert (
        runs[0]["test_id"] == "T1" and runs[0]["mu_ini"] == 0.1 and set(runs[0]) == {*dem_campaign.RUN_ATTRS, "test_id"}
    )
    assert json.loads(info["failures"]) == {"T2": "DEMError: no"}


# ---------------------------------------------------------------------------------------- dem.runner
def test_the_dem_variables_come_from_the_registry_with_a_long_name_each():
    attrs = runner.dem_variable_attrs()
    reg = schema.load_registry()["dem_variables"]["variables"]
    assert set(attrs) == set(reg) and len(attrs) >= 30
    assert all(a["long_name"] for a in attrs.values())
    assert attrs["sigma_lateral"]["units"] == "kPa" and "units" not in attrs["boundary"]
    # none of them is a variable of the schema itself (those take theirs from the schema's variables)
    assert not set(attrs) & set(schema.variables())


def test_finish_sets_the_registry_attributes():
    ds = xr.Dataset({"width": ("test", [0.1]), "boundary": ("test", ["walls"])})
    ds["boundary"].attrs["units"] = "kept"
    out = runner.finish(ds)
    assert out["width"].attrs == runner.dem_variable_attrs()["width"]
    assert out["boundary"].attrs["long_name"] == runner.dem_variable_attrs()["boundary"]["long_name"]
    assert out["boundary"].attrs["units"] == "kept"


def test_e_calibration_is_nan_without_a_calibration():
    assert np.isnan(runner._e_calibration({"e_calibration": None}))
    assert np.isnan(runner._e_calibration({}))
    assert runner._e_calibration({"e_calibration": 0.69}) == 0.69


def test_the_yade_recorder_writes_one_value_per_column():
    # the script runs inside YADE only: read its source
    tree = ast.parse(Path(runner.SCRIPT).read_text())
    columns = next(
        n.value.value
        for n in tree.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "RECORD_COLUMNS"
    )
    recorder = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Recorder")
    row = next(f for f in recorder.body if isinstance(f, ast.FunctionDef) and f.name == "row")
    ret = next(n for n in ast.walk(row) if isinstance(n, ast.Return))
    assert isinstance(ret.value, ast.Tuple)
    assert len(ret.value.elts) == len(columns.split(",")) == 26
    # the columns the runner reads are among them
    for name in ("eps_a", "sigma_y", "sigma_contact_y", "kinetic_energy_ratio", "e_interior", "width"):
        assert name in columns.split(",")


# ----------------------------------------------------------------------------------------- reproduce
def test_the_paper_targets_are_read_once_and_match_the_presets():
    t = reproduce.paper_targets()
    assert t is reproduce.paper_targets()
    assert reproduce.PAPER_DEM_M == t["dem"]["M"] == PRESETS["dem"]["M_measured"]
    assert set(reproduce.LAB_PROGRAMMES) == {"hostun", "glass_beads"}
    assert reproduce.LAB_PROGRAMMES["hostun"]["drained"] == (100.0, 200.0, 400.0)
    assert reproduce.FIG21 == {"Cu": (5.0, 20.0), "confinement": (100.0, 400.0)}
    assert reproduce.TOYOURA_CSL["lambda"] == 0.019 and "Li & Wang (1998)" in reproduce.TOYOURA_CSL["source"]


@pytest.mark.parametrize(
    ("kind", "where", "path"),
    [
        ("fit_M", {}, "fits/M"),
        ("fit_M", {"variant": "lab"}, "fits_lab/M"),
        ("critical_state", {"variant": "periodic"}, "critical_state_periodic"),
        ("comparison", {"variant": "dem"}, "comparison_dem"),
        ("fit_csl", {"within": "grainlearning"}, "grainlearning/fits/csl"),
        ("calibration", {"name": "dem_paper_recipe"}, "calibration/dem_paper_recipe"),
        ("calibration", {"within": "grainlearning"}, "grainlearning/calibration"),
    ],
)
def test_group_paths_come_from_the_registry(kind, where, path):
    assert reproduce.group_path(kind, **where) == path


def test_groups_tag_the_kind_only_away_from_its_path():
    g = reproduce.Groups()
    ds = xr.Dataset()
    g.add_kind("fit_M", ds)
    g.add_kind("fit_M", ds, variant="lab")
    g.add("grainlearning/tests", ds, "tests")
    g.add("simulations/model_cu_lab", ds)
    tagged = g.tagged()
    assert list(tagged) == ["fits/M", "fits_lab/M", "grainlearning/tests", "simulations/model_cu_lab"]
    assert schema.KIND_ATTR not in tagged["fits/M"].attrs
    assert tagged["fits_lab/M"].attrs[schema.KIND_ATTR] == "fit_M"
    assert tagged["grainlearning/tests"].attrs[schema.KIND_ATTR] == "tests"
    assert schema.KIND_ATTR not in tagged["simulations/model_cu_lab"].attrs


def test_a_stage_without_its_inputs_is_named_and_a_failing_one_timed():
    out = reproduce.Outcome(Path("."))
    st = reproduce.Stages()
    reproduce._run_stage(st, out, "needs dem", lambda: None, ("dem",))
    assert out.missing == [("needs dem", "needs the output of an earlier stage (dem)")]

    def fail():
        raise FileNotFoundError("gone\nmore")

    reproduce._run_stage(st, out, "fails", fail, ())
    assert out.missing[-1] == ("fails", "FileNotFoundError: gone") and "fails" in out.timings


def test_dem_e0_row_compares_the_calibrated_gradings_only():
    first = xr.Dataset({"e0": ("test", [0.69, 0.60])})
    narrow = reproduce._dem_e0_row(first, 0, 1.2)
    wide = reproduce._dem_e0_row(first, 1, 3.6)
    assert narrow == ("DEM specimens", "e0 at Cu = 1.2", 0.69, 0.687, "500 kPa")
    assert wide[3] is None and wide[4] == "generated at e = 0.667, mu_ini = 0.5 (paper)"


def test_determined_needs_a_finite_error_below_the_value():
    assert reproduce._determined(1.0, 0.5)
    assert not reproduce._determined(1.0, 1.0)
    assert not reproduce._determined(-1.0, np.nan)


def test_csl_through_two_pressures_is_exact():
    p = np.array([250.0, 500.0, 250.0])
    e_ref, lam = 0.9, 0.03
    e = e_ref - lam * (p / reproduce.P_AT) ** reproduce.XI_PAPER
    two = reproduce._csl_through_two(xr.Dataset({"p_cs": ("test", p), "e_cs": ("test", e)}))
    assert two["e_ref"] == pytest.approx(e_ref) and two["lambda"] == pytest.approx(lam)
    assert reproduce._csl_through_two(xr.Dataset({"p_cs": ("test", p[:1]), "e_cs": ("test", e[:1])})) is None


def test_median_nrmse_row_ignores_nan():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        row = reproduce._median_nrmse_row("s", "q", np.array([0.1, np.nan, 0.3]), "n")
    assert row == ("s", "q", pytest.approx(0.2), None, "n")
