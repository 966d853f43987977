"""The critical-state line as one type (:class:`triaxds.csl.CriticalStateLine`): Eq. 3 and Eq. 4 with the
paper's Table 3 (DEM column), the limit cases of Eq. 3, the fits it reads (noise-free critical states on
the DEM line give the line back), its dataset round trip, and the models that take their CSL from it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds.csl import CriticalStateLine
from triaxds.exceptions import CalibrationError, ModelError
from triaxds.models import ModelCu, NorSand

# Li et al. (2015), Table 3, DEM column, and xi = 0.9 (Eq. 3)
DEM = dict(a_e=0.354, b_e=0.624, c_e=0.356, a_lambda=5.61e-4, b_lambda=4.39e-3, c_lambda=1.85)
XI, P_AT = 0.9, 101.3


def _paper_e_c(p, cu):
    """Eqs. 3-4 typed out from the paper, independently of the package."""
    e_ref = DEM["a_e"] + DEM["b_e"] * math.exp(-DEM["c_e"] * cu)
    lam = DEM["a_lambda"] + DEM["b_lambda"] * math.exp(-DEM["c_lambda"] * cu)
    return e_ref - lam * (p / P_AT) ** XI


def _states_on(line_of_cu, cus, pressures):
    """Critical states (the layout of extract_critical_state) exactly on a CSL, no noise."""
    cu = np.repeat(cus, len(pressures))
    p = np.tile(pressures, len(cus))
    e = np.array([line_of_cu(pi, ci) for pi, ci in zip(p, cu)])
    n = cu.size
    return xr.Dataset(
        {
            "p_cs": ("test", p),
            "q_cs": ("test", 0.737 * p),
            "e_cs": ("test", e),
            "at_critical_state": ("test", np.ones(n, bool)),
        },
        coords={"material": ("test", ["dem"] * n), "Cu": ("test", cu), "confinement": ("test", p)},
    )


def test_grading_law_line_is_the_papers_eqs_3_and_4():
    line = CriticalStateLine("grading", DEM, XI, P_AT, "dem")
    for cu in (1.0, 1.8, 6.0):
        for p in (100.0, 500.0, 2500.0):
            assert float(line.e_c(p, cu)) == pytest.approx(_paper_e_c(p, cu), rel=1e-12)
    # Eq. 3's limits: e_c -> e_ref as p' -> 0, and e_c = e_ref - lambda at p' = p_at
    e_ref, lam = line.e_ref_lambda(1.0)
    assert float(line.e_c(1e-12, 1.0)) == pytest.approx(float(e_ref), abs=1e-12)
    assert float(line.e_c(P_AT, 1.0)) == pytest.approx(float(e_ref - lam), rel=1e-12)
    # the CSL shifts down as Cu grows (the paper's finding, Fig. 8): e_c decreases with Cu at every p'
    cus = np.array([1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0])
    assert np.all(np.diff(line.e_c(500.0, cus)) < 0)
    # the model's own CSL is the same line
    model = ModelCu.from_preset("dem")
    assert np.allclose(model.critical_void_ratio(np.array([100.0, 2500.0]), 3.6), line.e_c([100.0, 2500.0], 3.6))


def test_a_grading_law_needs_cu_and_a_line_needs_its_values():
    with pytest.raises(ModelError, match="needs the coefficient of uniformity"):
        CriticalStateLine("grading", DEM, XI).e_c(100.0)
    with pytest.raises(ModelError, match="has the values"):
        CriticalStateLine("power", {"e_ref": 0.8}, XI)
    with pytest.raises(ModelError, match="not finite"):
        CriticalStateLine("power", {"e_ref": 0.8, "lambda": float("nan")}, XI)


def test_fits_read_back_the_line_the_states_lie_on():
    cus = np.array([1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0])
    pressures = np.array([100.0, 200.0, 500.0, 1000.0, 1500.0, 2000.0, 2500.0]) / (1 - 0.737 / 3)
    cs = _states_on(_paper_e_c, cus, pressures)
    per_grading = triaxds.fit_csl(cs, xi=XI, sigma_e=0.002)  # a stated accuracy of e: the stage-one weights
    line = CriticalStateLine.from_fit(per_grading, Cu=3.6)
    assert line.form == "power" and line.material == "dem"
    assert float(line.e_c(800.0)) == pytest.approx(_paper_e_c(800.0, 3.6), abs=1e-9)
    with pytest.raises(ModelError, match="choose one with Cu="):
        CriticalStateLine.from_fit(per_grading)
    with pytest.raises(CalibrationError, match="CSL: no grading Cu = 2.5"):
        CriticalStateLine.from_fit(per_grading, Cu=2.5, who="CSL", error=CalibrationError)
    law = CriticalStateLine.from_fit(triaxds.fit_grading_law(per_grading))
    assert law.form == "grading"
    for k, v in DEM.items():
        assert law.values[k] == pytest.approx(v, rel=1e-5), k


def test_the_dataset_round_trip_keeps_the_line():
    line = CriticalStateLine("grading", DEM, XI, 100.0, "dem")
    ds = line.to_dataset()
    assert ds["a_e"].attrs["units"] == "1" and "Eq. 4" in ds["a_e"].attrs["long_name"]
    assert CriticalStateLine.from_fit(ds) == line
    power = CriticalStateLine("power", {"e_ref": 0.79, "lambda": 0.0125}, 0.7, P_AT)
    assert CriticalStateLine.from_fit(power.to_dataset()) == power


def test_a_value_not_determined_is_refused():
    ds = CriticalStateLine("power", {"e_ref": 0.79, "lambda": 0.0125}, XI).to_dataset()
    ds["lambda_determined"] = ((), 0)
    ds["not_determined"] = ((), "lambda: standard error above the value")
    with pytest.raises(ModelError, match=r"does not determine \['lambda'\] \(lambda: standard error"):
        CriticalStateLine.from_fit(ds)


def test_the_models_take_the_line_they_are_given():
    line = CriticalStateLine("grading", DEM, XI, P_AT, "dem")
    cu_model = ModelCu.from_preset("hostun").with_csl(line.to_dataset())
    p = np.array([50.0, 400.0, 3000.0])
    assert np.allclose(cu_model.critical_void_ratio(p, 1.4), line.e_c(p, 1.4), rtol=0, atol=1e-12)
    power = CriticalStateLine("power", {"e_ref": 0.85, "lambda": 0.02}, 0.7, 100.0)
    ns = NorSand.from_preset("nerlerk_270_1").with_csl(power.to_dataset())
    # NorSand converts a line of another reference pressure exactly (lambda scaled by (p_at'/p_at)^xi)
    assert np.allclose(ns.critical_void_ratio(p), power.e_c(p), rtol=0, atol=1e-12)
