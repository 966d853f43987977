"""Text-table importer on real files and on real records re-laid in the shapes labs publish.

Real files: GrainLearning (GrainLearning/grainLearning, BSD-3, shipped in src/triaxds/data/grainlearning)
and Bio-Bio sand (kokerozas/AdvanceHypoplasticModel2026, thesis data of Cuitino; not redistributable,
read from ../shared/data, skipped when absent).  Fixtures (tests/data/fixtures, written by
tests/lab_shapes.py) re-lay the GrainLearning numbers; the Bio-Bio numbers are re-laid at test time
only.  Bio-Bio sand's grading is not in the data: Cu is left unknown (NaN).
"""

import numpy as np
import pytest
from lab_shapes import (
    FIXTURES,
    GL_NOISE,
    aligned_units_row,
    csv_paren_units,
    grainlearning_arrays,
    inject_strain_noise,
    undrained_total_pore,
)

import triaxds
from triaxds.io.tables import combine, monotonic_strain, parse_table, read_table

DRAINED = {"eps1": "eps_a", "q": "q", "epsv": "eps_v"}
DRAINED_UNITS = {"eps_a": "%", "q": "kPa", "eps_v": "%"}
GL_COLUMNS = {"e_z": "eps_a", "e_v": "eps_v", "s33_over_s11": "stress_ratio"}


def _cuitino(path):
    """eps_max;p0;e0 per line (TMD_tmd_biobio_cuitino.txt, TMU_TMU_biobiosand.txt)."""
    return [tuple(float(x) for x in ln.split(";")) for ln in path.read_text().split() if ln.strip()]


# ---------------------------------------------------------------------------------------------
# Bio-Bio (../shared/data/biobio)
# ---------------------------------------------------------------------------------------------
def test_biobio_drained_tests_import_and_derive(biobio_data):
    meta = _cuitino(biobio_data / "TMD_tmd_biobio_cuitino.txt")
    assert [m[2] for m in meta] == [0.890, 0.738, 0.688, 0.644]
    tests = [
        read_table(
            biobio_data / f"TMD_DR{i + 1}.dat",
            columns=DRAINED,
            units=DRAINED_UNITS,
            material="biobio",
            drainage="drained",
            confinement=p0,
            e0=e0,
        )
        for i, (_, p0, e0) in enumerate(meta)
    ]
    ds = combine(tests)
    raw = np.loadtxt(biobio_data / "TMD_DR4.dat", skiprows=1)
    assert ds.sizes["test"] == 4 and ds.sizes["step"] == 707 and np.isnan(ds.Cu.values).all()
    assert int(np.isfinite(ds.eps_a.values[3]).sum()) == raw.shape[0]
    np.testing.assert_allclose(ds.eps_a.values[3, : raw.shape[0]], raw[:, 0] / 100)  # % -> fraction
    # p derived on the drained path p = sigma_3 + q/3, e from e0 and eps_v
    np.testing.assert_allclose(ds.p.values[3, : raw.shape[0]], 100 + raw[:, 1] / 3)
    np.testing.assert_allclose(ds.e.values[3, : raw.shape[0]], 0.644 - 1.644 * raw[:, 3] / 100)
    assert list(ds.derived.values) == ["p,e"] * 4 and "e0" in ds.e.attrs["comment"]
    assert list(ds.dropped_samples.values) == [""] * 4
    triaxds.validate(ds)
    # the files' own "p" column is (sigma_1 + sigma_3)/2 (p - 100 = q/2 exactly): refused, with the right advice
    with pytest.raises(triaxds.ReadError, match=r"TMD_DR1.dat: field 'p'.*MIT mean stress, effective.*to 's'"):
        read_table(
            biobio_data / "TMD_DR1.dat",
            columns={**DRAINED, "p": "p"},
            units={**DRAINED_UNITS, "p": "kPa"},
            material="biobio",
            drainage="drained",
            confinement=100,
            e0=0.89,
        )
    # mapped as the MIT stress s, it gives the same p as the derivation
    via_s = read_table(
        biobio_data / "TMD_DR1.dat",
        columns={**DRAINED, "p": "s"},
        units={**DRAINED_UNITS, "s": "kPa"},
        material="biobio",
        drainage="drained",
        confinement=100,
        e0=0.89,
    )
    np.testing.assert_allclose(via_s.p.values, tests[0].p.values, rtol=1e-8)


def test_biobio_undrained_tests_derive_p_from_u(biobio_data):
    meta = _cuitino(biobio_data / "TMU_TMU_biobiosand.txt")
    tests = [
        read_table(
            biobio_data / f"TMU_TMU{i + 1}.dat",
            columns={"eps1": "eps_a", "q": "q", "u": "u"},
            units={"eps_a": "%", "q": "kPa", "u": "kPa"},
            material="biobio",
            drainage="undrained",
            confinement=p0,
            e0=e0,
        )
        for i, (_, p0, e0) in enumerate(meta)
    ]
    ds = combine(tests)
    raw = np.loadtxt(biobio_data / "TMU_TMU1.dat", skiprows=1)
    np.testing.assert_allclose(ds.p.values[0], 100 + raw[:, 1] / 3 - raw[:, 3])  # p' = sigma_3' + q/3 - u
    assert np.all(ds.eps_v.values == 0) and np.allclose(ds.e.values[2], 0.74)  # constant volume
    assert list(ds.e0.values) == [0.598, 0.644, 0.74] and ds.derived.values[0] == "p,eps_v,e"
    # TMU1's own p column is sigma_1' = 100 + q - u exactly: the advice names sigma_a, not s
    with pytest.raises(triaxds.ReadError, match=r"TMU_TMU1.dat: field 'p'.*axial effective stress.*'sigma_a'"):
        read_table(
            biobio_data / "TMU_TMU1.dat",
            columns={"eps1": "eps_a", "q": "q", "p": "p", "u": "u"},
            units={"eps_a": "%", "q": "kPa", "u": "kPa", "p": "kPa"},
            material="biobio",
            drainage="undrained",
            confinement=100,
            e0=0.598,
        )
    # and mapped as sigma_a (with q), it gives p' = sigma_1' - 2q/3, the same as from u
    via_sa = read_table(
        biobio_data / "TMU_TMU1.dat",
        columns={"eps1": "eps_a", "q": "q", "p": "sigma_a"},
        units={"eps_a": "%", "q": "kPa", "sigma_a": "kPa"},
        material="biobio",
        drainage="undrained",
        confinement=100,
        e0=0.598,
    )
    np.testing.assert_allclose(via_sa.p.values, tests[0].p.values, atol=1e-6)
    np.testing.assert_allclose(via_sa.u.values, tests[0].u.values, atol=1e-6)
    # without e0 an undrained file without void ratio is refused, asking for e0
    with pytest.raises(triaxds.ReadError, match=r"field 'e0': no void ratio.*pass e0="):
        read_table(
            biobio_data / "TMU_TMU1.dat",
            columns={"eps1": "eps_a", "q": "q", "u": "u"},
            units={"eps_a": "%", "q": "kPa", "u": "kPa"},
            material="biobio",
            drainage="undrained",
            confinement=100,
        )


def test_biobio_relaid_in_lab_shapes(biobio_data, tmp_path):
    """The Bio-Bio records re-laid (at test time only) as labs publish them import by column name, with
    the units from the file, and give the same tests; injected strain noise is dropped and recorded."""
    meta = _cuitino(biobio_data / "TMD_tmd_biobio_cuitino.txt")
    rng = np.random.default_rng(6)
    for i, (_, p0, e0) in enumerate(meta):
        direct = read_table(
            biobio_data / f"TMD_DR{i + 1}.dat",
            columns=DRAINED,
            units=DRAINED_UNITS,
            material="biobio",
            drainage="drained",
            confinement=p0,
            e0=e0,
        )
        t = {k: direct[k].values[0][np.isfinite(direct.eps_a.values[0])] for k in ("eps_a", "eps_v", "q", "p", "e")}
        aligned_units_row(tmp_path / "a.txt", t)
        a = read_table(
            tmp_path / "a.txt",
            columns={
                "Axial strain": "eps_a",
                "Volumetric strain": "eps_v",
                "Deviator stress": "q",
                "Mean effective stress": "p",
                "eta = q/p": "ignore",
                "Void ratio": "e",
            },
            material="biobio",
            drainage="drained",
            confinement=p0,
        )
        for k in ("eps_a", "eps_v", "q", "p", "e"):
            np.testing.assert_allclose(a[k].values[0], t[k], rtol=1e-7, atol=1e-9, err_msg=k)
        assert a.e0.item() == pytest.approx(e0)
        # noise in the strain of a 570-708 sample record: two readings step back by 1e-6 and 5e-4
        at = sorted(rng.choice(np.arange(50, t["eps_a"].size - 50), 2, replace=False))
        noisy = dict(t, eps_a=inject_strain_noise(t["eps_a"], (1e-6, 5e-4), at))
        csv_paren_units(tmp_path / "b.csv", noisy)
        b = read_table(
            tmp_path / "b.csv",
            columns={"Axial strain": "eps_a", "Deviator stress": "q", "Volumetric strain": "eps_v", "Void ratio": "e"},
            material="biobio",
            drainage="drained",
            confinement=p0,
        )
        assert b.sizes["step"] == t["eps_a"].size - 2
        note = str(b.dropped_samples.values[0])
        assert note.startswith("2 sample(s) at line(s)") and "stepped back by 1e-06-0.0005" in note
        lines = [a + 5 for a in at]  # title, names, units, blank line, then the data from line 5
        assert all(str(x) in note for x in lines)
        keep = np.ones(t["eps_a"].size, bool)
        keep[at] = False
        np.testing.assert_allclose(b.q.values[0], t["q"][keep], rtol=1e-7)


def test_biobio_undrained_relaid_with_total_pore_pressure(biobio_data, tmp_path):
    meta = _cuitino(biobio_data / "TMU_TMU_biobiosand.txt")
    for i, (_, p0, e0) in enumerate(meta):
        direct = read_table(
            biobio_data / f"TMU_TMU{i + 1}.dat",
            columns={"eps1": "eps_a", "q": "q", "u": "u"},
            units={"eps_a": "%", "q": "kPa", "u": "kPa"},
            material="biobio",
            drainage="undrained",
            confinement=p0,
            e0=e0,
        )
        t = {k: direct[k].values[0] for k in ("eps_a", "q", "u")}
        t["confinement"] = p0
        undrained_total_pore(tmp_path / "u.txt", t, back=250.0)
        got = read_table(
            tmp_path / "u.txt",
            columns={
                "eps_a": "eps_a",
                "sigma3": "cell_pressure",
                "sigma3'": "sigma_r",
                "u": "pore_pressure",
                "sigma1'": "sigma_a",
                "p": "p",
                "q": "q",
            },
            material="biobio",
            drainage="undrained",
            e0=e0,
        )
        assert got.confinement.item() == pytest.approx(p0)
        for k in ("eps_a", "q", "u", "p"):  # 8 significant digits of 250 kPa + u in the file
            np.testing.assert_allclose(got[k].values[0], direct[k].values[0], rtol=1e-7, atol=1e-4, err_msg=k)


# ---------------------------------------------------------------------------------------------
# GrainLearning (shipped, BSD-3)
# ---------------------------------------------------------------------------------------------
def test_grainlearning_dem_and_digitised_files(grainlearning_data, tmp_path):
    gl = grainlearning_data
    dem = read_table(
        gl / "triax_data_DEM.dat",
        columns=GL_COLUMNS,
        units={"eps_a": "%", "eps_v": "%"},
        material="GL-DEM",
        Cu=1.0,
        drainage="drained",
        confinement="0.5 MPa",
        e0=0.68,
        source="DEM",
    )
    raw = np.genfromtxt(gl / "triax_data_DEM.dat")
    r = raw[:, 7]
    np.testing.assert_allclose(dem.q.values[0], 500 * (r - 1))
    np.testing.assert_allclose(dem.p.values[0], 500 * (r + 2) / 3)
    np.testing.assert_allclose(dem.eps_a.values[0], raw[:, 4] / 100)
    # the file is compression positive already (e_z grows, e_v = e_x + e_y + e_z): no flip needed
    np.testing.assert_allclose(raw[:, 1], raw[:, 2] + raw[:, 3] + raw[:, 4], atol=1e-9)
    assert dem.confinement.item() == 500.0 and dem.derived.item() == "q,p,e"
    # an extension-positive copy of the same file is refused with a hint, and flipped gives the same test
    flipped = raw.copy()
    flipped[:, 1:5] *= -1
    path = tmp_path / "dem_extension_positive.dat"
    np.savetxt(path, flipped, header="dt e_v e_x e_y e_z numIter realTime s33_over_s11", delimiter="\t")
    kw = dict(
        columns=GL_COLUMNS,
        units={"eps_a": "%", "eps_v": "%"},
        material="GL-DEM",
        Cu=1.0,
        drainage="drained",
        confinement=500,
        e0=0.68,
        source="DEM",
    )
    with pytest.raises(triaxds.ReadError, match="extension-positive"):
        read_table(path, **kw)
    again = read_table(path, extension_positive=True, **kw)
    np.testing.assert_allclose(again.eps_v.values, dem.eps_v.values)
    # the digitised lab tests: a comment-prefixed tab header, trailing tabs on the first row
    files = [gl / f"TriaxExperimental_Test_{s}.data" for s in ("0.2", "0.5", "1.0")]
    with pytest.raises(triaxds.ReadError, match="no void ratio: e0"):
        read_table(
            files[0],
            columns=GL_COLUMNS,
            units={"eps_a": "%", "eps_v": "%"},
            material="GL",
            drainage="drained",
            confinement="0.2 MPa",
        )
    exp = [
        read_table(
            f,
            columns=GL_COLUMNS,
            units={"eps_a": "%", "eps_v": "%"},
            material="GL-exp",
            drainage="drained",
            confinement=f"{s} MPa",
            e0=float("nan"),
        )
        for f, s in zip(files, ("0.2", "0.5", "1.0"))
    ]
    ds = combine(exp)
    assert list(ds.confinement.values) == [200.0, 500.0, 1000.0] and ds.sizes["step"] == 40
    assert np.isnan(ds.e0.values).all() and "e" not in ds  # e0 explicitly unknown: no void ratio
    with pytest.warns(UserWarning, match="departs from"):
        s = read_table(
            gl / "experimental_test_drained_s3=0.2.dat",
            columns={"epsilon_axial": "eps_a", "e": "e", "p": "p", "q": "q"},
            units={"eps_a": "1", "p": "MPa", "q": "MPa"},
            material="GL-sim",
            Cu=1.0,
            drainage="drained",
            confinement=200,
        )
    raw = np.genfromtxt(gl / "experimental_test_drained_s3=0.2.dat")
    np.testing.assert_allclose(s.q.values[0], raw[:, 3] * 1000)  # MPa -> kPa
    assert s.e0.item() == raw[0, 1] and s.derived.item() == "e0,eps_v"
    np.testing.assert_allclose(s.eps_v.values[0], (raw[0, 1] - raw[:, 1]) / (1 + raw[0, 1]))
    assert 0.02 < s.p_check.item() < 0.10


def test_shipped_fixtures_import_by_name_with_units_from_the_file():
    """Each shipped fixture (GrainLearning re-laid) imports by the names of its names row, with no units=
    and no cleaning, and gives back the raw file's test."""
    kw = dict(material="toyoura_gl", drainage="drained")
    a = read_table(
        FIXTURES / "gl_0.2_aligned_units_row.txt",
        columns={
            "Axial strain": "eps_a",
            "Volumetric strain": "eps_v",
            "Deviator stress": "q",
            "Mean effective stress": "p",
            "eta = q/p": "ignore",
            "Void ratio": "e",
        },
        **kw,
    )
    b = read_table(
        FIXTURES / "gl_0.5_single_space_names.txt",
        columns={"Axial strain": "eps_a", "Deviator stress": "q", "Volumetric strain": "eps_v"},
        confinement=500,
        e0=0.68,
        **kw,
    )
    c = read_table(
        FIXTURES / "gl_1.0_csv_paren_units_noisy.csv",
        columns={"Axial strain": "eps_a", "Deviator stress": "q", "Volumetric strain": "eps_v", "Void ratio": "e"},
        confinement="1 MPa",
        **kw,
    )
    d = read_table(
        FIXTURES / "gl_0.5_plain_units_MPa.dat", columns={"eps_a": "eps_a", "q": "q", "p'": "p", "e": "e"}, **kw
    )
    for ds, level, drop in ((a, "0.2", ()), (b, "0.5", ()), (c, "1.0", GL_NOISE["at"]), (d, "0.5", ())):
        t = grainlearning_arrays(level)
        keep = np.ones(t["eps_a"].size, bool)
        keep[list(drop)] = False
        for k in ("eps_a", "q", "p", "e"):
            np.testing.assert_allclose(ds[k].values[0], t[k][keep], rtol=2e-6, atol=1e-9, err_msg=(level, k))
        assert ds.confinement.item() == pytest.approx(t["confinement"])
        # e0 given, or e at the first sample (0.5 and 1.0 MPa: the digitised records start at eps_a > 0)
        assert ds.e0.item() == pytest.approx(0.68 if ds is b else t["e"][0])
    # units came from the file: % and (kPa), bare MPa
    assert float(d.q.max()) == pytest.approx(float(b.q.max()))
    note = str(c.dropped_samples.values[0])
    assert note.startswith("2 sample(s) at line(s) 17, 35 dropped") and "3e-06-0.0002" in note
    assert a.dropped_samples.item() == ""
    # the names row, units row and blank line of the aligned file
    tab = parse_table(FIXTURES / "gl_0.2_aligned_units_row.txt")
    assert tab.names[4] == "eta = q/p" and tab.units == ["%", "%", "kPa", "kPa", "1", "1"]
    assert tab.lines[0] == 4


def test_units_from_the_file_and_from_the_caller(tmp_path):
    f = tmp_path / "u.txt"
    f.write_text("eps  q  ev\n[%]  [kN/m2]  [%]\n\n0\t0\t0\n1\t50\t0.1\n2\t80\t0.15\n3\t90\t0.1\n")
    kw = dict(
        columns={"eps": "eps_a", "q": "q", "ev": "eps_v"}, material="m", drainage="drained", confinement=100, e0=0.7
    )
    base = read_table(f, **kw)
    # the caller's unit wins where it agrees with the file's (kN/m2 is kPa)
    same = read_table(f, units={"q": "kPa", "eps_a": "percent"}, **kw)
    np.testing.assert_array_equal(base.q.values, same.q.values)
    assert base.eps_a.values[0, -1] == pytest.approx(0.03)
    # a caller's unit that differs from the file's overrides it (a units row wrong for one column), and the
    # override is recorded on the test with both units
    over = read_table(f, units={"q": "MPa"}, **kw)
    np.testing.assert_allclose(over.q.values[0], 1000.0 * base.q.values[0])
    assert str(over.units_overridden.values[0]) == "q (column 'q'): the file states 'kN/m2', units= gives 'MPa'"
    assert "units_overridden" not in base.variables
    # a unit in the name, "q (kPa)", is the column's unit and the bare name selects it
    g = tmp_path / "v.csv"
    g.write_text("eps (%),q (MPa),ev (%)\n0,0,0\n1,0.05,0.1\n2,0.08,0.15\n")
    v = read_table(
        g, columns={"eps": "eps_a", "q": "q", "ev": "eps_v"}, material="m", drainage="drained", confinement=100, e0=0.7
    )
    np.testing.assert_allclose(v.q.values[0], [0, 50, 80])
    # an empty delimiter is refused by name (str.split would raise a bare ValueError)
    with pytest.raises(triaxds.ReadError, match=r"v.csv.*delimiter must be a non-empty string"):
        read_table(g, delimiter="", columns={"eps": "eps_a"}, material="m", drainage="drained", confinement=100, e0=0.7)


def test_strain_noise_and_reversals(tmp_path):
    eps = np.linspace(0, 10, 101)
    noisy = eps.copy()
    noisy[40] = noisy[39] - 0.03  # 3e-4 of strain in %
    q = 200 * eps / (1 + eps)
    f = tmp_path / "n.txt"
    f.write_text("eps q\n" + "\n".join(f"{a:.6f} {b:.6f}" for a, b in zip(noisy, q)) + "\n")
    kw = dict(
        columns={"eps": "eps_a", "q": "q"},
        units={"eps_a": "%", "q": "kPa"},
        material="m",
        drainage="drained",
        confinement=100,
        e0=0.7,
    )
    dropped = read_table(f, **kw)
    assert dropped.sizes["step"] == 100 and "line(s) 42 dropped" in dropped.dropped_samples.item()
    kept = read_table(f, strain_noise="keep", **kw)
    assert kept.sizes["step"] == 101 and kept.eps_a.values[0, 40] == kept.eps_a.values[0, 39]
    assert "held at the largest strain" in kept.dropped_samples.item()
    with pytest.raises(
        triaxds.ReadError,
        match=r"axial strain reverses at line 42.*step back of 0.0003 > the noise "
        r"tolerance 0.0001",
    ):
        read_table(f, strain_tolerance=1e-4, **kw)
    # an unloading-reloading cycle is a reversal: an error, or the first loading branch on request
    cyc = np.r_[np.linspace(0, 5, 51), np.linspace(4.5, 3, 20), np.linspace(3.1, 10, 70)]
    g = tmp_path / "c.txt"
    g.write_text("eps q\n" + "\n".join(f"{a:.6f} {100 + a:.6f}" for a in cyc) + "\n")
    with pytest.raises(
        triaxds.ReadError,
        match=r"field 'eps_a': axial strain reverses at line 53: 0.05 \(line 52\) "
        r"-> 0.045.*on_reversal='truncate'",
    ):
        read_table(g, **kw)
    first = read_table(g, on_reversal="truncate", **kw)
    assert first.sizes["step"] == 51 and float(first.eps_a.max()) == pytest.approx(0.05)
    assert "90 sample(s) from line 53 on dropped" in first.dropped_samples.item()
    # the pure function: noise under the tolerance, its positions and sizes
    keep, e, note, n = monotonic_strain([0, 1e-3, 2e-3, 1.9995e-3, 3e-3, 2.99999e-3, 4e-3], tolerance=1e-3)
    assert keep.tolist() == [True, True, True, False, True, False, True] and n == 2
    assert np.all(np.diff(e) > 0) and "1e-08-5e-07" in note


def test_undrained_total_pore_pressure_and_back_pressure(tmp_path):
    """A Model-Cu undrained test (Hostun, Table 3) laid out with total cell and pore pressures."""
    from triaxds.models import ModelCu

    m = ModelCu.from_preset("hostun")
    out = m.integrate_batch("undrained", Cu=2.5, confinement=300.0, e0=0.70, eps_max=0.2, n_increments=400)
    t = {k: out[k][0][::4] for k in ("eps_a", "q", "u", "p")}
    t["confinement"] = 300.0
    f = tmp_path / "und.txt"
    undrained_total_pore(f, t, back=400.0)
    full = {
        "eps_a": "eps_a",
        "sigma3": "cell_pressure",
        "sigma3'": "sigma_r",
        "u": "pore_pressure",
        "sigma1'": "sigma_a",
        "p": "p",
        "q": "q",
    }
    kw = dict(material="hostun", Cu=2.5, drainage="undrained", e0=0.70)
    got = read_table(f, columns=full, **kw)
    assert got.confinement.item() == pytest.approx(300.0)
    for k in ("q", "u", "p"):
        np.testing.assert_allclose(got[k].values[0], t[k], rtol=1e-7, atol=1e-5, err_msg=k)
    # fewer columns: total pore pressure with the back pressure given, or minus its start value
    few = {"eps_a": "eps_a", "u": "pore_pressure", "q": "q"}
    a = read_table(f, columns=few, back_pressure="0.4 MPa", confinement=300, **kw)
    b = read_table(f, columns=few, confinement=300, **kw)
    np.testing.assert_allclose(a.u.values[0], t["u"], atol=1e-5)
    np.testing.assert_allclose(b.u.values[0], t["u"], atol=1e-5)
    np.testing.assert_allclose(a.p.values[0], t["p"], rtol=1e-6)
    assert "back_pressure (400 kPa)" in a.u.attrs["comment"] and "start of shearing" in b.u.attrs["comment"]
    # cell and pore pressure alone give sigma_3' sample by sample and the confinement
    c = read_table(f, columns={"eps_a": "eps_a", "sigma3": "cell_pressure", "u": "pore_pressure", "q": "q"}, **kw)
    np.testing.assert_allclose(c.p.values[0], t["p"], rtol=1e-6)
    assert c.confinement.item() == pytest.approx(300.0)
    # the total pore pressure mapped as the excess one: refused with the right advice
    with pytest.raises(
        triaxds.ReadError,
        match=r"field 'u': the excess pore pressure u starts at 400 kPa.*"
        r"'pore_pressure'",
    ):
        read_table(f, columns={"eps_a": "eps_a", "u": "u", "q": "q"}, confinement=300, **kw)
    # sigma_1' mapped as p: refused, advice sigma_a; the cell-included total mean stress likewise
    with pytest.raises(triaxds.ReadError, match=r"field 'p': the p column equals sigma_1' .*'sigma_a'"):
        read_table(f, columns={"eps_a": "eps_a", "sigma1'": "p", "u": "pore_pressure", "q": "q"}, confinement=300, **kw)
    # the total MIT stress s = sigma_3' + q/2 + u must not be mapped to 's' (effective): the advice says so
    t2 = dict(t)
    s_total = 300.0 + t["q"] / 2
    g = tmp_path / "s.txt"
    g.write_text(
        "eps_a q u s\n[%] [kPa] [kPa] [kPa]\n"
        + "\n".join(
            f"{100 * a:.8g} {b:.8g} {c:.8g} {d:.8g}" for a, b, c, d in zip(t2["eps_a"], t2["q"], t2["u"], s_total)
        )
        + "\n"
    )
    with pytest.raises(triaxds.ReadError, match=r"MIT mean stress, total\).*not to 's', which is effective"):
        read_table(g, columns={"eps_a": "eps_a", "q": "q", "u": "u", "s": "p"}, confinement=300, **kw)
    # no void ratio and no e0
    with pytest.raises(triaxds.ReadError, match="no void ratio"):
        read_table(f, columns=full, material="hostun", Cu=2.5, drainage="undrained")
    # inconsistent principal stresses and q (a mapping mistake) are named
    with pytest.raises(triaxds.ReadError, match="sigma_a - sigma_r and q disagree"):
        read_table(f, columns={**full, "sigma1'": "sigma_r", "sigma3'": "sigma_a", "sigma3": "ignore"}, **kw)


# ---------------------------------------------------------------------------------------------
# small synthetic files: header forms and bad input
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def table(tmp_path):
    eps = np.linspace(0, 20, 41)
    q = 300 * eps / (2 + eps)
    f = tmp_path / "t.csv"
    f.write_text(
        "Test 7, sand\n" + "eps (%),q (kPa),ev (%)\n" + "\n".join(f"{a},{b},{-0.1 * a}" for a, b in zip(eps, q)) + "\n"
    )
    return f


KW = dict(material="m", Cu=2.0, drainage="drained", confinement=100.0, e0=0.7)
COLS = {"eps (%)": "eps_a", "q (kPa)": "q", "ev (%)": "eps_v"}
UNITS = {"eps_a": "%", "q": "kPa", "eps_v": "%"}


def test_csv_with_header_lines_and_positions(table):
    ds = read_table(table, columns=COLS, units=UNITS, **KW)
    by_pos = read_table(table, columns={0: "eps_a", 1: "q", 2: "eps_v"}, units=UNITS, **KW)
    np.testing.assert_array_equal(ds.q.values, by_pos.q.values)
    assert ds.eps_a.values[0, -1] == pytest.approx(0.2) and ds.test_id.item() == "t"
    np.testing.assert_allclose(ds.e.values[0], 0.7 + 1.7 * 0.001 * np.linspace(0, 20, 41))


def _bad(tmp_path, text):
    f = tmp_path / f"bad{len(list(tmp_path.glob('bad*')))}.dat"
    f.write_text(text)
    return f


def test_bad_input_names_file_and_field(tmp_path, table):
    ok = "eps q\n0 0\n1 50\n2 80\n"
    cases = [
        (dict(path=_bad(tmp_path, "")), "empty file", None),
        (dict(path=_bad(tmp_path, "eps q\n")), "no numeric data", None),
        (
            dict(path=table, columns={"eps(%)": "eps_a", "q (kPa)": "q"}),
            r"'eps\(%\)' not found; available columns: "
            r"\['eps \(%\)', 'q \(kPa\)', 'ev \(%\)'\]",
            "eps_a",
        ),
        (
            dict(path=_bad(tmp_path, "a b c\n0 0\n1 50\n")),
            r"no names row \(header line 1 \('a b c'\) does not split "
            r"into 2 names\)",
            "eps_a",
        ),
        (dict(path=_bad(tmp_path, ok + "3 abc\n4 90\n")), "line 5: text 'abc' in numeric column 'q'", "q"),
        (dict(path=_bad(tmp_path, ok), units={"eps_a": "%", "q": "kPascal"}), "unknown units 'kPascal'", "q"),
        (dict(path=_bad(tmp_path, ok), units={"eps_a": "%", "q": "mm"}), "cannot be converted", "q"),
        (dict(path=_bad(tmp_path, ok), units={"eps_a": "%"}), "no units given for 'q'", "q"),
        (dict(path=_bad(tmp_path, "eps q\n0 0\n0.001 50\n0.002 80\n")), "look like fractions", "eps_a"),
        (dict(path=_bad(tmp_path, ok), units={"eps_a": "1", "q": "kPa"}), "look like percent", "eps_a"),
        (dict(path=_bad(tmp_path, "eps,q\n0,0\n1,\n2,\n3,60\n4,70\n")), "missing value.*line\\(s\\) 3-4", "q"),
        (dict(path=_bad(tmp_path, ok + "1.5 85\n3 90\n")), "reverses at line 5", "eps_a"),
        (dict(path=_bad(tmp_path, ok), columns={"eps": "eps_a", "q": "deviator"}), "unknown target name", "q"),
    ]
    for kw, msg, field in cases:
        kw = {"columns": {"eps": "eps_a", "q": "q"}, "units": {"eps_a": "%", "q": "kPa"}, **KW, **kw}
        path = kw.pop("path")
        with pytest.raises(triaxds.ReadError, match=msg) as err:
            read_table(path, **kw)
        assert str(path) in str(err.value)
        if field:
            assert err.value.field == field, (msg, err.value.field)


def test_combine_pads_and_refuses_duplicates(table):
    a = read_table(table, columns=COLS, units=UNITS, **KW)
    b = read_table(
        table,
        columns={"eps (%)": "eps_a", "q (kPa)": "q"},
        units={"eps_a": "%", "q": "kPa"},
        **{**KW, "Cu": 3.0},
        test_id="b",
    )
    c = combine([a, b.isel(step=slice(0, 10))])
    assert c.sizes == {"test": 2, "step": 41} and np.isnan(c.q.values[1, 10:]).all()
    assert np.isnan(c.eps_v.values[1]).all() and list(c.derived.values) == ["p,e", "p"]
    with pytest.raises(triaxds.SchemaError, match="duplicate test_id"):
        combine([a, a])
    # the same keys under another id are a replicate (issue 12), not an error
    assert combine([a, a.assign_coords(test_id=("test", ["other"]))]).sizes["test"] == 2


def test_undrained_principal_stress_checked_against_u(tmp_path):
    """Undrained at a constant cell pressure, sigma_3' = sigma_3'0 - u. A file whose 'sigma_1' column is the
    total axial stress net of the back pressure (sigma_3'0 + q, as the Bio-Bio TMU2 record of
    kokerozas/AdvanceHypoplasticModel2026 has it) was read as effective, and p' silently ignored u."""
    from triaxds.models import ModelCu

    m = ModelCu.from_preset("hostun")
    out = m.integrate_batch("undrained", Cu=2.5, confinement=100.0, e0=0.62, eps_max=0.2, n_increments=400)
    eps, q, u, p = (out[k][0][::8] for k in ("eps_a", "q", "u", "p"))
    assert np.ptp(u) > 20.0  # the pore pressure changes: the check can tell the columns apart
    kw = dict(material="hostun", Cu=2.5, drainage="undrained", e0=0.62)

    def write(name, s1):
        f = tmp_path / name
        rows = "\n".join(f"{100 * a:.8g} {b:.8g} {c:.8g} {d:.8g}" for a, b, c, d in zip(eps, q, s1, u))
        f.write_text("eps1 q s1 u\n" + rows + "\n")
        return f

    cols = {"eps1": "eps_a", "q": "q", "s1": "sigma_a", "u": "u"}
    units = {"eps_a": "%", "q": "kPa", "sigma_a": "kPa", "u": "kPa"}
    # effective sigma_1' = sigma_3'0 - u + q agrees with u: p' is Model-Cu's
    good = read_table(write("good.txt", 100.0 - u + q), columns=cols, units=units, **kw)
    np.testing.assert_allclose(good.p.values[0], p, rtol=1e-6)
    # total sigma_1 (net of the back pressure), a few samples stray as in a digitised record: named
    s1 = 100.0 + q
    s1[3] -= 4.0
    with pytest.raises(triaxds.ReadError, match=r"field 'sigma_a'.*total stresses.*map the stress column to 'ignore'"):
        read_table(write("total.txt", s1), columns=cols, units=units, **kw)
    # ... and as 'p' it is recognised as the total axial stress despite the stray sample
    with pytest.raises(triaxds.ReadError, match=r"field 'p': the p column equals sigma_1 = sigma_3' \+ q \+ u"):
        no_sa = {"eps_a": "%", "q": "kPa", "p": "kPa", "u": "kPa"}
        read_table(write("total_p.txt", s1), columns={**cols, "s1": "p"}, units=no_sa, **kw)
    # a pore pressure that belongs to another test: the columns disagree, neither is picked silently
    with pytest.raises(triaxds.ReadError, match=r"field 'u': the principal stresses and u disagree"):
        read_table(write("other.txt", 100.0 - 0.5 * u + q), columns=cols, units=units, **kw)
    # the remedy works: the stress column ignored, p' comes from u
    no_s1 = {k: v for k, v in units.items() if k != "sigma_a"}
    fixed = read_table(
        write("total2.txt", 100.0 + q), columns={**cols, "s1": "ignore"}, units=no_s1, confinement=100, **kw
    )
    np.testing.assert_allclose(fixed.p.values[0], p, rtol=1e-6)
