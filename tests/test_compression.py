"""Compression tests (isotropic, oedometer), triaxial extension and consolidation stages: importers
(text tables, GDSLAB, AGS4 CONG/CONS) and the normal compression line (triaxds.compression).

Fixtures: ``tests/data/fixtures/compression`` (written by ``tests/compression_shapes.py`` from the NCLs in
its ``TRUTH``, with the measurement noise stated there) and the BGS Portadown AGS4 file (OGL v3), whose
CONG/CONS groups hold 20 real oedometer tests of clays, silts and peats.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import schema
from triaxds.compression import compression_index, fit_ncl, ncl_void_ratio
from triaxds.io.ags4 import read_ags4
from triaxds.io.gdslab import read_gdslab, read_gdslab_stages

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compression_shapes import TRUTH, fixture

FIX = Path(__file__).resolve().parent / "data" / "fixtures" / "compression"
PORTADOWN = Path(__file__).resolve().parent / "data" / "ags4_bgs" / "19-0217_PortadownFAS1_AGS_20200717.ags"


def test_fixtures_are_the_files_the_generator_writes():
    for name in ("iso_loose_total_pressures.txt", "oedometer_clay_increments.txt", "gdslab_two_stages.csv"):
        assert (FIX / name).read_text(encoding="utf-8") == fixture(name)[0], name


def iso_loose():
    return triaxds.read_table(
        FIX / "iso_loose_total_pressures.txt",
        columns={
            "Time": "ignore",
            "Cell pressure": "cell_pressure",
            "Pore pressure": "pore_pressure",
            "Volumetric strain": "eps_v",
            "Axial strain": "eps_a",
        },
        material="sand",
        test_type="isotropic_compression",
        e0=fixture("iso_loose_total_pressures.txt")[1]["e0"],
        test_id="ISO-L1",
    )


def oedometer_clay():
    return triaxds.read_table(
        FIX / "oedometer_clay_increments.txt",
        columns={"Increment": "ignore", "Vertical stress": "sigma_a", "Void ratio": "e", "Settlement": "ignore"},
        material="clay",
        test_type="oedometer",
        test_id="OED-C1",
        e0=fixture("oedometer_clay_increments.txt")[1]["e0"],
    )


def test_isotropic_test_from_total_pressures_with_a_back_pressure():
    ds = iso_loose()
    t = ds.sel(test="ISO-L1")
    assert str(t.test_type.values) == "isotropic_compression" and str(t.drainage.values) == "drained"
    # p' = cell - pore (the 200 kPa back pressure drops out), q = 0, e from e0 and eps_v
    assert float(t.p.dropna("step")[0]) == pytest.approx(20.0, abs=0.5)
    assert float(t.p.max()) == pytest.approx(1000.0, rel=0.01)
    assert float(np.abs(t.q).max()) == 0.0 and "q = 0 (isotropic compression)" in t.q.attrs["comment"]
    e0 = float(t.e0)
    assert np.allclose(t.e.dropna("step"), e0 - (1 + e0) * t.eps_v.dropna("step"))
    assert float(t.confinement) == pytest.approx(float(t.p.dropna("step")[0]))


def test_oedometer_in_units_of_a_lab_sheet_and_its_compression_index():
    """Recompression to the preconsolidation stress (80 kPa), then the NCL: fitted above 100 kPa, the
    compression index is the generating Cc = 0.13 ln 10 = 0.299 within its standard error (x 3)."""
    ds = oedometer_clay()
    t = TRUTH["oedometer_clay_increments"]
    assert list(ds.sigma_a.dropna("step").values[0]) == [12.5 * 2**k for k in range(9)]
    assert "q" not in ds and "p" not in ds  # no lateral stress: q, p' unknown
    eps = ds.eps_a.values[0]
    assert np.allclose(eps, ds.eps_v.values[0]) and np.all(np.diff(eps) > 0)  # eps_r = 0
    fit = fit_ncl(ds, stress_min=100.0)
    one = fit.dataset.sel(test="OED-C1")
    assert int(one.n_points) == 6 and float(one.s_min) == 100.0 and str(one.stress.values) == "sigma_a"
    for name, truth in (("lambda", t["lam"]), ("e_N", t["e_N"]), ("Cc", t["lam"] * np.log(10))):
        assert abs(float(one[name]) - truth) < 3 * float(one[f"{name}_stderr"]), (name, float(one[name]), truth)
    assert float(one["lambda_stderr"]) < 0.01 * float(one["lambda"])
    # over the whole record the recompression branch flattens the line: a smaller, wrong Cc
    whole = fit_ncl(ds).dataset.sel(test="OED-C1")
    assert float(whole["Cc"]) < 0.8 * t["lam"] * np.log(10)
    assert compression_index(0.13) == pytest.approx(0.2993, abs=1e-4)


def test_power_form_recovers_the_generating_isotropic_lines():
    """Both isotropic fixtures were made from Eq. 3's form e = e_ref - lambda (p'/p_at)^xi with noise of e
    0.0008 and 0.0005: the fit finds the three parameters within 3 standard errors."""
    dense = triaxds.read_table(
        FIX / "iso_dense_MPa.csv",
        columns={"p'": "p", "Void ratio": "e"},
        material="sand",
        test_type="isotropic_compression",
        test_id="ISO-D1",
    )
    assert float(dense.p.max()) == pytest.approx(4000.0)  # MPa converted
    fit = fit_ncl(triaxds.combine([iso_loose(), dense]), "power")
    for tid, key in (("ISO-L1", "iso_loose_total_pressures"), ("ISO-D1", "iso_dense_MPa")):
        one, t = fit.dataset.sel(test=tid), TRUTH[key]
        for name, truth in (("e_ref", t["e_ref"]), ("lambda", t["lam"]), ("xi", t["xi"])):
            assert abs(float(one[name]) - truth) < 3 * float(one[f"{name}_stderr"]), (tid, name)
        assert str(one.not_determined.values) == ""
        # the residual scatter is the noise the data were made with
        assert np.sqrt(float(one.redchi)) == pytest.approx(t["sigma_e"], rel=0.35)
    e = fit.curve("ISO-D1")(np.array([101.3]))
    assert float(e[0]) == pytest.approx(TRUTH["iso_dense_MPa"]["e_ref"] - TRUTH["iso_dense_MPa"]["lam"], abs=0.002)
    # the lmfit report names each line by its test id (and the result stores under fits/ncl, its registry path)
    assert [b.splitlines()[0] for b in fit.report().split("\n\n[")][:1] == ["[ISO-L1]"]
    assert "\n\n[ISO-D1]\n" in fit.report() and fit.group == "fits/ncl"


def test_k0_compression_with_lateral_stress_gives_q_p_and_the_same_slope_in_p_and_sigma_a():
    ds = triaxds.read_table(
        FIX / "oedometer_sand_K0_cell.csv",
        columns={"sigma_a'": "sigma_a", "sigma_r'": "sigma_r", "e": "e"},
        material="sand",
        test_type="oedometer",
        test_id="K0-1",
    )
    t = ds.sel(test="K0-1")
    k0 = (t.sigma_r / t.sigma_a).dropna("step")
    assert float(k0.mean()) == pytest.approx(TRUTH["oedometer_sand_K0_cell"]["K0"], abs=0.005)
    assert np.allclose(t.q, t.sigma_a - t.sigma_r, equal_nan=True)
    by_sa = fit_ncl(ds).dataset.sel(test="K0-1")
    by_p = fit_ncl(ds, stress="p").dataset.sel(test="K0-1")
    lam = TRUTH["oedometer_sand_K0_cell"]["lam"]
    assert abs(float(by_sa["lambda"]) - lam) < 3 * float(by_sa["lambda_stderr"])
    # p' = sigma_a'(1 + 2 K0)/3 is proportional to sigma_a' with K0 constant: the same lambda, e_N shifted
    assert float(by_p["lambda"]) == pytest.approx(float(by_sa["lambda"]), rel=0.01)
    shift = float(by_sa["lambda"]) * np.log(3 / (1 + 2 * float(k0.mean())))
    assert float(by_p["e_N"]) - float(by_sa["e_N"]) == pytest.approx(-shift, abs=0.003)


def test_an_unloading_stage_is_an_error_that_says_so_or_an_explicit_first_loading_branch():
    kw = dict(columns={"Vertical stress": "sigma_a", "Void ratio": "e"}, material="clay", test_type="oedometer")
    with pytest.raises(
        triaxds.ReadError,
        match=r"unloading stage at line 10: sigma_a falls from 800 kPa .* cyclic "
        r"loading .* out of the scope",
    ):
        triaxds.read_table(FIX / "oedometer_unload_reload.txt", **kw)
    ds = triaxds.read_table(FIX / "oedometer_unload_reload.txt", on_reversal="truncate", **kw)
    assert ds.sizes["step"] == 7 and float(ds.sigma_a.max()) == 800.0
    note = str(ds.dropped_samples.values[0])
    assert "5 sample(s) from line 10 on dropped" in note and "unloading stage" in note
    t = TRUTH["oedometer_unload_reload"]
    one = fit_ncl(ds).dataset.isel(test=0)  # the first loading is the NCL itself (no noise; e to 4 decimals)
    assert float(one["lambda"]) == pytest.approx(t["lam"], rel=1e-3) and float(one["e_N"]) == pytest.approx(
        t["e_N"], abs=1e-3
    )


def test_an_unloading_after_a_plateau_falls_from_the_plateaus_last_sample():
    """The stress an unloading falls from is the last sample at the running maximum (a load held for
    several readings, then released); checked against a plain loop over the record, up to 3,000 samples."""
    from triaxds.io.records import first_loading

    s = np.array([10.0, 20.0, 40.0, 40.0, 40.0, 39.9, 20.0, 10.0, 30.0, 80.0])
    keep, note = first_loading(s, on_reversal="truncate", noise="keep")
    # 20 kPa is the unloading; the first branch ends at the plateau's last reading (line 5), not its first
    assert keep.tolist() == [True] * 5 + [False] * 5
    assert "5 sample(s) from line 6 on dropped: sigma_a falls from 40 to 20 kPa" in note
    rng = np.random.default_rng(7)
    for _ in range(20):
        r = np.round(np.cumsum(rng.uniform(-1.0, 3.0, 3000)) + 5.0, 0).clip(1.0)
        keep, note = first_loading(r, on_reversal="truncate", tolerance=0.05)
        top, j_ref, k = -np.inf, 0, None  # the plain reference: walk the record
        for i, x in enumerate(r):
            if x >= top:
                top, j_ref = x, i
            elif 1.0 - x / top > 0.05 * (1 + 1e-9):
                k = i
                break
        if k is None:
            assert keep[-1] and "first loading kept" not in note
        else:
            assert not keep[j_ref + 1 :].any()
            assert f"from line {j_ref + 2} on dropped: sigma_a falls from {r[j_ref]:g} to {r[k]:g} kPa" in note


def test_stress_noise_is_not_an_unloading_stage():
    """Transducer noise of 0.3 kPa on the pore pressure makes p' step back by less than 2 %: kept as first
    loading (the fixture's 240 readings all come in), while a real decrement is refused."""
    ds = iso_loose()
    assert ds.sizes["step"] >= 230
    assert ds.dropped_samples.values[0] == "" or "stepped back by at most" in str(ds.dropped_samples.values[0])


def test_extension_test_from_a_file_with_negative_strain_and_q():
    kw = dict(
        columns={"Axial strain": "eps_a", "Deviator stress": "q", "Volumetric strain": "eps_v"},
        material="sand",
        drainage="drained",
        e0=0.74,
        confinement=100.0,
    )
    with pytest.raises(triaxds.ReadError, match="test_type='triaxial_extension'"):
        triaxds.read_table(FIX / "extension_drained.csv", **kw)  # read as compression: refused, with the fix
    ds = triaxds.read_table(FIX / "extension_drained.csv", test_type="triaxial_extension", **kw)
    t = ds.isel(test=0)
    assert str(t.test_type.values) == "triaxial_extension"
    assert float(t.eps_a.min()) == pytest.approx(-0.12) and float(t.q.min()) < -60
    # constant cell pressure: p' = sigma_r' + q/3 falls as q goes negative; q/p' tends to -M_e (phi = 33 deg)
    assert np.allclose(t.p, 100 + t.q / 3)
    m_e = 6 * np.sin(np.radians(33)) / (3 + np.sin(np.radians(33)))
    end = float((t.q / t.p).dropna("step")[-5:].mean())
    assert -m_e < end < -0.95 * m_e


def test_gdslab_consolidation_and_shearing_are_two_stages_that_join():
    info = fixture("gdslab_two_stages.csv")[1]
    ds = read_gdslab_stages(
        FIX / "gdslab_two_stages.csv",
        height_mm=info["height_mm"],
        diameter_mm=info["diameter_mm"],
        e0=info["e0"],
        material="sand",
        Cu=1.8,
        drainage="drained",
        test_id="S1",
    )
    assert list(ds.test_id.values) == ["S1/consolidation", "S1"]
    assert list(ds.stage.values) == ["consolidation", "shearing"] and set(ds.specimen.values) == {"S1"}
    cons, shear = ds.sel(test="S1/consolidation"), ds.sel(test="S1")
    # the state at the start of shearing is the measured end of consolidation, not an assumption
    assert float(shear.e0) == pytest.approx(info["e_end_consolidation"], abs=1e-6)
    assert float(cons.p.dropna("step")[-1]) == pytest.approx(300.0, rel=1e-6) == float(shear.confinement)
    assert float(cons.p.dropna("step")[0]) == pytest.approx(20.0)
    # the consolidation follows the loose-sand NCL of the fixture (shifted to e = 0.80 at 20 kPa): same lambda, xi
    one = fit_ncl(ds, "power").dataset.sel(test="S1/consolidation")
    assert float(one["lambda"]) == pytest.approx(TRUTH["iso_loose_total_pressures"]["lam"], rel=1e-3)
    assert float(one["xi"]) == pytest.approx(TRUTH["iso_loose_total_pressures"]["xi"], rel=1e-3)
    # shearing q = F/A with the area of the consolidated specimen (H1, D1): the generating hyperbola
    eps = shear.eps_a.dropna("step").values
    q = shear.q.dropna("step").values
    assert np.allclose(q[1:], 330 * eps[1:] / (0.01 + eps[1:]), atol=2.0)
    # the shearing stage alone, read as before, is the same record
    alone = read_gdslab(
        FIX / "gdslab_two_stages.csv",
        height_mm=info["height_mm"],
        diameter_mm=info["diameter_mm"],
        stage=2,
        material="sand",
        Cu=1.8,
        drainage="drained",
    )
    assert float(alone.confinement[0]) == pytest.approx(300.0)


def test_ags4_oedometer_groups_of_a_real_file():
    """Portadown (BGS, OGL v3): CONG/CONS of 20 specimens, each loaded in three or four increments, unloaded
    to 1-4 kPa and reloaded.  Not read unless asked; asked, the unloading is refused; truncated, the first
    loading of every specimen comes in, and the coefficient of volume compressibility m_v computed from the
    imported stresses and void ratios is the one the laboratory reported (CONS_INMV)."""
    tree = read_ags4(PORTADOWN)
    assert "oedometer" not in tree.children and "20 oedometer test(s) not read" in tree.attrs["groups_not_read"]
    with pytest.raises(
        triaxds.ReadError,
        match=r"oedometer test CBH02 .* unloading stage at data row 4: CONS_INCF "
        r"falls from 80 kPa",
    ):
        read_ags4(PORTADOWN, oedometer=True)
    ds = read_ags4(PORTADOWN, oedometer=True, on_reversal="truncate")["oedometer"].to_dataset()
    assert ds.sizes["test"] == 20 and set(schema.test_types(ds)) == {"oedometer"}
    assert all("unloading stage" in str(n) for n in ds.dropped_samples.values)
    assert float(ds.e0.sel(test="CBH02_2.00_16_U_3_2.00")) == 5.684  # CONG_IVR
    assert float(ds.e.max()) > 10  # peats: e up to 13
    # m_v = (e1 - e2) / ((1 + e1) (sigma2 - sigma1)) [m2/MN] against the file's CONS_INMV, increments 2 on
    from python_ags4 import AGS4

    tables, _ = AGS4.AGS4_to_dataframe(str(PORTADOWN))
    cons = tables["CONS"][tables["CONS"]["HEADING"] == "DATA"]
    ratios = []
    for i in range(ds.sizes["test"]):
        t = ds.isel(test=i)
        rows = cons[
            (cons.LOCA_ID == str(t.loca_id.values))
            & (cons.SPEC_REF == str(t.spec_ref.values))
            & (cons.SAMP_REF == str(t.samp_ref.values))
            & (cons.SAMP_TOP.astype(float) == float(t.samp_top))
        ]
        s, e = t.sigma_a.dropna("step").values, t.e.dropna("step").values
        for k in range(1, s.size):
            mv = (e[k - 1] - e[k]) / ((1 + e[k - 1]) * (s[k] - s[k - 1])) * 1000.0
            reported = float(rows[rows.CONS_INCN.astype(int) == k + 1].CONS_INMV.iloc[0])
            ratios.append(mv / reported)
    ratios = np.array(ratios)
    assert ratios.size >= 40
    assert np.median(np.abs(ratios - 1)) < 0.05 and np.mean(np.abs(ratios - 1) < 0.15) > 0.9


def test_ncl_of_real_oedometer_tests_is_honest_about_three_points():
    """Three increments of first loading give 1 degree of freedom: every NCL has a standard error, and a
    compression index of the peats (e0 > 5) far above that of the clays, as soils of that kind have."""
    ds = read_ags4(PORTADOWN, oedometer=True, on_reversal="truncate")["oedometer"].to_dataset()
    fit = fit_ncl(ds).dataset
    assert (fit.n_points >= 3).all() and np.isfinite(fit.Cc_stderr).all() and (fit.Cc_stderr > 0).all()
    peat = fit.e0 > 5
    assert float(fit.Cc.where(peat).min()) > float(fit.Cc.where(fit.e0 < 1).max())
    assert float(fit.Cc.where(fit.e0 < 1).median()) == pytest.approx(0.08, abs=0.04)


def test_ncl_fit_refuses_what_it_cannot_determine():
    ds = oedometer_clay()
    with pytest.raises(triaxds.FitError, match="2 point"):
        fit_ncl(ds, stress_min=1600.0, errors="raise")
    with pytest.raises(triaxds.FitError, match="no isotropic or oedometer compression test"):
        fit_ncl(
            triaxds.read_table(
                FIX / "extension_drained.csv",
                test_type="triaxial_extension",
                material="sand",
                drainage="drained",
                e0=0.74,
                confinement=100.0,
                columns={"Axial strain": "eps_a", "Deviator stress": "q", "Volumetric strain": "eps_v"},
            )
        )
    skipped = fit_ncl(ds, stress_min=1600.0, errors="flag").dataset
    with pytest.warns(DeprecationWarning, match="errors='flag'"):  # the old spelling of errors="flag"
        xr.testing.assert_identical(fit_ncl(ds, stress_min=1600.0, errors="skip").dataset, skipped)
    assert np.isnan(float(skipped["lambda"][0])) and "2 point" in str(skipped.fit_message.values[0])
    # the power form on a log-linear line: xi runs to its bound and nothing is reported as a result
    lin = triaxds.read_table(
        FIX / "oedometer_unload_reload.txt",
        columns={"Vertical stress": "sigma_a", "Void ratio": "e"},
        material="clay",
        test_type="oedometer",
        on_reversal="truncate",
    )
    power = fit_ncl(lin, "power")
    assert "xi ends on its lower bound" in str(power.dataset.not_determined.values[0])
    with pytest.raises(triaxds.FitError, match="not determined"):
        power.curve()
    assert ncl_void_ratio(100.0, 1.649, 0.13) == pytest.approx(1.649 - 0.13 * np.log(100))


def test_ncl_fitted_on_an_isotropic_fixture_is_drawn_on_the_e_log_p_figure(tmp_path):
    """The figures module's e-log p' plot draws the fitted NCL (dash-dot) over the data: on the stress
    range of the record the drawn line is the line the fixture was generated from (Eq. 3's power form,
    e_ref = 0.72, lambda = 0.015, xi = 0.8) within 0.002 in e (the noise is 0.0005), the axis is
    logarithmic in kPa, and the figure is not blank."""
    import matplotlib.image as mpimg

    from triaxds.figures import plot_void_ratio

    dense = triaxds.read_table(
        FIX / "iso_dense_MPa.csv",
        columns={"p'": "p", "Void ratio": "e"},
        material="sand",
        test_type="isotropic_compression",
        test_id="ISO-D1",
    )
    fit = fit_ncl(dense, "power")
    fig = plot_void_ratio(dense, ncl=fit.curve("ISO-D1"))
    ax = fig.axes[0]
    dashdot = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-."]
    assert len(dashdot) == 1
    p, e = np.asarray(dashdot[0].get_xdata(), float), np.asarray(dashdot[0].get_ydata(), float)
    t = TRUTH["iso_dense_MPa"]
    on = (p >= t["p_from"]) & (p <= t["p_to"])
    assert on.sum() > 20
    truth = t["e_ref"] - t["lam"] * (p[on] / 101.3) ** t["xi"]
    assert np.max(np.abs(e[on] - truth)) < 0.002
    # the data are drawn too: a curve through the record's (p', e)
    rec_p, rec_e = dense.p.values[0], dense.e.values[0]
    ok = np.isfinite(rec_p)
    segments = [seg for c in ax.collections for seg in c.get_segments() if len(seg) > 10]
    assert any(np.allclose(np.interp(rec_p[ok], seg[:, 0], seg[:, 1]), rec_e[ok], atol=1e-6) for seg in segments)
    assert ax.get_xscale() == "log" and "kPa" in ax.get_xlabel()
    assert any("NCL" in txt.get_text() for txt in ax.get_legend().get_texts())
    fig.savefig(tmp_path / "ncl.png", dpi=80)
    assert mpimg.imread(tmp_path / "ncl.png")[..., :3].std() > 0.02
