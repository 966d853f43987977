"""GDSLAB-style reader: a synthetic export written from a known closed-form test is recovered exactly.

No real GDSLAB file is available; the file below follows GDSLAB's column names and header layout.
"""

import numpy as np
import pytest

import triaxds
from triaxds.io.gdslab import read_gdslab

H0, D0 = 140.0, 70.0  # mm
A0 = np.pi * D0**2 / 4
V0 = A0 * H0


def _path(n=80):
    eps_a = np.linspace(0, 0.2, n)
    q = 900 * eps_a / (0.01 + eps_a) * (1 - 0.5 * eps_a)
    eps_v = 0.02 * eps_a - 0.3 * eps_a**2  # contraction then dilation
    u = 60 * np.sin(8 * eps_a)
    return eps_a, q, eps_v, u


def _write(tmp_path, *, drained=True, with_deviator=True, name="gds.csv"):
    eps_a, q, eps_v, u = _path()
    cell, back = 700.0, 300.0  # effective confinement 400 kPa
    pore = back + (0 * u if drained else u)
    disp = 3.25 + eps_a * H0  # the stage starts at a non-zero displacement
    vol = 1234.0 + eps_v * V0
    area = A0 * (1 - eps_v) / (1 - eps_a)
    force = q * area / 1e6  # kPa * mm² -> kN
    cols = [
        "Stage Number",
        "Time since start of test (s)",
        "Radial Pressure (kPa)",
        "Back Pressure (kPa)",
        "Pore Pressure (kPa)",
        "Axial Displacement (mm)",
        "Volume Change (mm³)",
        "Axial Force (kN)",
    ]
    rows = [np.r_[3.0, 100 + 10 * i, cell, back, pore[i], disp[i], vol[i], force[i]] for i in range(eps_a.size)]
    if with_deviator:
        cols.append("Deviator Stress (kPa)")
        rows = [np.r_[r, qq] for r, qq in zip(rows, q)]
    head = [
        "GDSLAB export",
        "Test Name:,synthetic",
        f"Specimen Height (mm):,{H0}",
        f"Specimen Diameter (mm):,{D0}",
        ",".join(f'"{c}"' for c in cols),
    ]
    earlier = [",".join(["2", "50", "700", "300", "300", "0", "1000", "0"] + (["0"] if with_deviator else []))]
    f = tmp_path / name
    f.write_text("\n".join(head + earlier + [",".join(f"{x:.12g}" for x in r) for r in rows]) + "\n")
    return f


KW = dict(height_mm=H0, diameter_mm=D0, e0=0.7, material="synthetic", Cu=2.0)


@pytest.mark.parametrize("with_deviator", [True, False])
def test_drained_export_recovered(tmp_path, with_deviator):
    eps_a, q, eps_v, _ = _path()
    ds = read_gdslab(_write(tmp_path, with_deviator=with_deviator), drainage="drained", **KW)
    # stage 2 (one row before the shearing stage) is skipped: the last stage is read
    assert ds.sizes["step"] == eps_a.size
    np.testing.assert_allclose(ds.eps_a.values[0], eps_a, atol=1e-12)
    np.testing.assert_allclose(ds.eps_v.values[0], eps_v, atol=1e-10)
    # q from the exported deviator, or from force with the area correction A0 (1-eps_v)/(1-eps_a)
    np.testing.assert_allclose(ds.q.values[0], q, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ds.p.values[0], 400 + q / 3, rtol=1e-9)
    np.testing.assert_allclose(ds.e.values[0], 0.7 - 1.7 * eps_v, atol=1e-10)
    assert ds.confinement.item() == 400.0 and "u" not in ds


def test_undrained_export_recovers_u(tmp_path):
    _eps_a, q, _, u = _path()
    ds = read_gdslab(_write(tmp_path, drained=False), drainage="undrained", **KW)
    np.testing.assert_allclose(ds.u.values[0], u, atol=1e-9)
    np.testing.assert_allclose(ds.p.values[0], 400 + q / 3 - u, rtol=1e-9)
    triaxds.validate(ds)


def test_bad_gdslab_input(tmp_path):
    f = _write(tmp_path)
    text = f.read_text()
    (tmp_path / "nodisp.csv").write_text(text.replace("Axial Displacement (mm)", "Axial Displ (mm)"))
    with pytest.raises(triaxds.ReadError, match="'Axial Displacement' not found; available columns") as err:
        read_gdslab(tmp_path / "nodisp.csv", drainage="drained", **KW)
    assert "nodisp.csv" in str(err.value)
    (tmp_path / "badunit.csv").write_text(text.replace("Radial Pressure (kPa)", "Radial Pressure (kPx)"))
    with pytest.raises(triaxds.ReadError, match="unknown units 'kPx'"):
        read_gdslab(tmp_path / "badunit.csv", drainage="drained", **KW)
    with pytest.raises(triaxds.ReadError, match="stage 7"):
        read_gdslab(f, drainage="drained", stage=7, **KW)


def test_displacement_noise_dropped_and_reversal_refused(tmp_path):
    f = _write(tmp_path)
    lines = f.read_text().splitlines()
    k = 6 + 40  # the 41st row of the shearing stage (header lines, one row of stage 2, then the stage)
    fields = lines[k].split(",")
    prev = float(lines[k - 1].split(",")[5])
    noisy, back = list(lines), list(lines)
    noisy[k] = ",".join(fields[:5] + [f"{prev - 0.01:.12g}"] + fields[6:])  # 0.01 mm back: 7e-5 of strain
    back[k] = ",".join(fields[:5] + [f"{prev - 2.0:.12g}"] + fields[6:])  # 2 mm back: unloading
    (tmp_path / "noisy.csv").write_text("\n".join(noisy) + "\n")
    (tmp_path / "back.csv").write_text("\n".join(back) + "\n")
    ds = read_gdslab(tmp_path / "noisy.csv", drainage="drained", **KW)
    assert ds.sizes["step"] == 79 and f"line(s) {k + 1} dropped" in ds.dropped_samples.item()
    with pytest.raises(
        triaxds.ReadError,
        match=r"field 'Axial Displacement': axial strain reverses at line "
        rf"{k + 1}",
    ):
        read_gdslab(tmp_path / "back.csv", drainage="drained", **KW)
    first = read_gdslab(tmp_path / "back.csv", drainage="drained", on_reversal="truncate", **KW)
    assert first.sizes["step"] == 40
