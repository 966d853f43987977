"""Analyses of triaxial compression on datasets that hold other test types: critical states, comparison
and the paper's recipe use the triaxial compression tests, name the others, and the recipe takes its
isotropic test (K0, n) from a consolidation stage of the data."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds.calibration import calibrate, calibrate_paper_recipe, with_params
from triaxds.drivers import isotropic_compression, simulate, test_programme
from triaxds.equations import critical_void_ratio
from triaxds.io.gdslab import read_gdslab_stages
from triaxds.models import ModelCu

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compression_shapes import fixture

FIX = Path(__file__).resolve().parent / "data" / "fixtures" / "compression"


def _staged():
    info = fixture("gdslab_two_stages.csv")[1]
    return read_gdslab_stages(
        FIX / "gdslab_two_stages.csv",
        height_mm=info["height_mm"],
        diameter_mm=info["diameter_mm"],
        e0=info["e0"],
        material="sand",
        Cu=1.8,
        drainage="drained",
        test_id="S1",
    )


def test_critical_states_and_comparison_leave_other_test_types_out_and_say_so():
    ds = _staged()
    cs = triaxds.extract_critical_state(ds)
    assert list(cs.test_id.values) == ["S1"] and "S1/consolidation" in cs.attrs["left_out"]
    with pytest.raises(triaxds.FitError, match="no triaxial compression test"):
        triaxds.extract_critical_state(ds.sel(test=["S1/consolidation"]))
    sim = simulate(ModelCu.from_preset("hostun", material="sand"), ds, n_increments=400)
    cmp = triaxds.compare(ds, sim)
    assert list(cmp.test_id.values) == ["S1"] and "S1/consolidation" in cmp.attrs["left_out"]
    assert int(cmp.matched.sum()) == 1
    with pytest.raises(triaxds.CalibrationError, match="is a isotropic_compression test: calibration fits triaxial"):
        calibrate(ModelCu.from_preset("hostun", material="sand"), ds, tests=["S1/consolidation"], vary=["D"])


def test_the_recipe_takes_its_isotropic_test_from_a_consolidation_stage_of_the_data():
    """As the paper's recipe with an isotropic test given as arrays (tests/test_calibration.py), but the
    isotropic compression is a test of the data, named by its id: K0 and n come back to the true set's."""
    true = ModelCu.from_preset("dem")
    cu = np.repeat([1.0, 1.8, 6.0], 2)
    prog = test_programme(material="dem", Cu=cu, confinement=np.tile([100.0, 500.0], 3), e0=0.687, eps_max=0.4)
    data = simulate(true, prog, n_increments=800).isel(step=slice(0, None, 8))
    iso = isotropic_compression(true, Cu=1.0, confinement=100.0, e0=0.7, eps_max=0.01, n_increments=400)
    iso_test = triaxds.build_tests(
        [
            dict(
                material="dem",
                source="Model-Cu",
                Cu=1.0,
                confinement=100.0,
                drainage="drained",
                e0=0.7,
                test_type="isotropic_compression",
                test_id="ISO-1",
                eps_a=iso["eps_a"][0],
                eps_v=iso["eps_v"][0],
                p=iso["p"][0],
                q=iso["q"][0],
                e=iso["e"][0],
            )
        ]
    )
    both = triaxds.combine([data, iso_test])
    rng = np.random.default_rng(3)
    cuc, pc = np.repeat([1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0], 4), np.tile([100.0, 300.0, 900.0, 2500.0], 7)
    er, lam = true.csl(cuc)
    cs = xr.Dataset(
        {
            "p_cs": ("test", pc),
            "q_cs": ("test", true.M * pc),
            "e_cs": ("test", critical_void_ratio(pc, er, lam, 0.9, 101.3) + 0.002 * rng.standard_normal(28)),
            "at_critical_state": ("test", np.ones(28, bool)),
        },
        coords={
            "Cu": ("test", cuc),
            "material": ("test", ["dem"] * 28),
            "test_id": ("test", [f"cs{i}" for i in range(28)]),
        },
    )
    f = dict(zip(["G_p", "D", "phi_mu", "K0", "G0", "n"], [1.3, 0.7, 1.3, 0.7, 0.7, 1.3]))
    start = with_params(true, {k: getattr(true.params, k) * v for k, v in f.items()})
    rr = calibrate_paper_recipe(start, both, critical_states=cs, isotropic="ISO-1")
    assert rr.params.K0 == pytest.approx(350, rel=0.03) and rr.params.n == pytest.approx(0.5, rel=0.03)
    assert any("ISO-1" in s and "left out of the one-test recipe" in s for s in rr.steps)
    assert "ISO-1" not in [str(x).split(":")[0] for x in rr.prediction.test_id.values]
    with pytest.raises(triaxds.CalibrationError, match="is a triaxial_compression test, not an isotropic"):
        calibrate_paper_recipe(start, both, critical_states=cs, isotropic=str(data.test_id.values[0]))
