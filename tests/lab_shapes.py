"""Write real triaxial records in the file shapes laboratories publish (fixtures of the importer tests).

Each writer takes the arrays of one test (internal units: strain as a fraction, kPa) and lays them
out the way lab exports do; nothing in the numbers is changed except the units of the layout and,
where a writer says so, injected strain noise.  Used on the shipped GrainLearning curves (the files in
``tests/data/fixtures`` were written by ``python tests/lab_shapes.py``) and, at test time only, on the
Bio-Bio files (which may not be redistributed, even re-laid).

Shapes
- ``aligned_units_row``: a names row space-aligned with names containing blanks ("Axial strain",
  "eta = q/p"), a units row ``[%]  [kPa]  [-]``, a blank line, then tab-separated data;
- ``single_space_names``: names separated by single blanks ("Axial strain Deviator stress"), aligned
  over the columns of a bracketed units row, whitespace data;
- ``csv_paren_units``: a title line, names row, units row ``(%),(kPa),(-)``, a blank line, comma data;
- ``plain_units``: names row ``eps_a  q  p'  e``, units row ``%  MPa  MPa  -`` (bare units), data;
- ``undrained_total_pore``: ``sigma3`` (cell, total), ``sigma3'``, ``u`` (total pore pressure, back
  pressure included), ``sigma1'``, ``p`` (= p'), ``q``, axial strain; no void ratio.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "data" / "fixtures"


def _fmt(x, digits=8):
    return f"{x:.{digits}g}"


def _aligned(cells, widths):
    return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()


def inject_strain_noise(eps, steps, at):
    """A copy of the axial strains with the samples ``at`` moved back by ``steps`` [1] below their
    predecessor's strain (the way a noisy LVDT reading steps back)."""
    eps = np.array(eps, float)
    for i, d in zip(at, steps):
        eps[i] = eps[i - 1] - d
    return eps


def aligned_units_row(path, t):
    """Drained record: Axial strain [%], Volumetric strain [%], Deviator stress [kPa],
    Mean effective stress [kPa], eta = q/p [-], Void ratio [-]."""
    names = ["Axial strain", "Volumetric strain", "Deviator stress", "Mean effective stress", "eta = q/p", "Void ratio"]
    unit = ["[%]", "[%]", "[kPa]", "[kPa]", "[-]", "[-]"]
    cols = [100 * t["eps_a"], 100 * t["eps_v"], t["q"], t["p"], t["q"] / t["p"], t["e"]]
    widths = [max(len(n), len(u)) + 2 for n, u in zip(names, unit)]
    lines = [_aligned(names, widths), _aligned(unit, widths), ""]
    lines += ["\t".join(_fmt(c[i]) for c in cols) for i in range(len(cols[0]))]
    Path(path).write_text("\n".join(lines) + "\n")


def single_space_names(path, t):
    """Drained record with single-blank names aligned over a bracketed units row."""
    names = ["Axial strain", "Deviator stress", "Volumetric strain"]
    unit = ["[%]", "[kPa]", "[%]"]
    cols = [100 * t["eps_a"], t["q"], 100 * t["eps_v"]]
    cells = [[_fmt(c[i], 7) for c in cols] for i in range(len(cols[0]))]
    widths = [len(n) for n in names]
    widths = [max(w, max(len(r[k]) for r in cells)) for k, w in enumerate(widths)]
    # one blank between the names: only the units row and the data show where the columns are
    head = " ".join(n.ljust(w) for n, w in zip(names, widths)).rstrip()
    units = " ".join(u.ljust(w) for u, w in zip(unit, widths)).rstrip()
    body = [" ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]
    Path(path).write_text("\n".join([head, units] + body) + "\n")


def csv_paren_units(path, t, title="Triaxial test, drained"):
    """Title line, names row, ``(unit)`` row, blank line, comma-separated data."""
    names = ["Axial strain", "Deviator stress", "Volumetric strain", "Void ratio"]
    unit = ["(%)", "(kPa)", "(%)", "(-)"]
    cols = [100 * t["eps_a"], t["q"], 100 * t["eps_v"], t["e"]]
    lines = [title, ",".join(names), ",".join(unit), ""]
    lines += [",".join(_fmt(c[i]) for c in cols) for i in range(len(cols[0]))]
    Path(path).write_text("\n".join(lines) + "\n")


def plain_units(path, t):
    """Names row ``eps_a  q  p'  e`` and a bare units row ``%  MPa  MPa  -`` (stresses in MPa)."""
    names = ["eps_a", "q", "p'", "e"]
    unit = ["%", "MPa", "MPa", "-"]
    cols = [100 * t["eps_a"], t["q"] / 1000, t["p"] / 1000, t["e"]]
    w = [12] * 4
    lines = [_aligned(names, w), _aligned(unit, w)]
    lines += [_aligned([_fmt(c[i]) for c in cols], w) for i in range(len(cols[0]))]
    Path(path).write_text("\n".join(lines) + "\n")


def undrained_total_pore(path, t, *, back=300.0):
    """Undrained record as a pore-pressure-measuring lab exports it: total cell pressure and total pore
    pressure (back pressure ``back`` included), effective principal stresses, p = p', q; no void ratio.
    ``t`` holds eps_a, q, u (excess) and the confinement sigma_3' at the start of shearing."""
    s3_eff0 = float(t["confinement"])
    cell = np.full(len(t["eps_a"]), back + s3_eff0)
    pore = back + t["u"]
    s3_eff = cell - pore
    s1_eff = s3_eff + t["q"]
    p_eff = s3_eff + t["q"] / 3
    names = ["eps_a", "sigma3", "sigma3'", "u", "sigma1'", "p", "q"]
    unit = ["[%]", "[kPa]", "[kPa]", "[kPa]", "[kPa]", "[kPa]", "[kPa]"]
    cols = [100 * t["eps_a"], cell, s3_eff, pore, s1_eff, p_eff, t["q"]]
    w = [11] * len(names)
    lines = [_aligned(names, w), _aligned(unit, w), ""]
    lines += ["\t".join(_fmt(c[i]) for c in cols) for i in range(len(cols[0]))]
    Path(path).write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------
# the shipped fixtures: GrainLearning's digitised drained tests (BSD-3) re-laid
# --------------------------------------------------------------------------------------------
GL_E0 = 0.68
GL_CONFINEMENT = {"0.2": 200.0, "0.5": 500.0, "1.0": 1000.0}
#: one reading of the 1.0 MPa record steps back by 2e-4 of strain (the 12th and the 30th sample)
GL_NOISE = {"at": (12, 30), "steps": (2e-4, 3e-6)}


def grainlearning_arrays(level: str) -> dict:
    """eps_a, eps_v, q, p, e of one GrainLearning digitised test from its raw file (R = s33/s11 on a
    drained path at constant sigma_3': q = (R - 1) sigma_3', p' = sigma_3' (R + 2)/3; e0 = 0.68)."""
    from triaxds.reproduce import grainlearning_file

    raw = np.genfromtxt(grainlearning_file(f"TriaxExperimental_Test_{level}.data"), comments="#")
    raw = raw[:, :5]
    s3 = GL_CONFINEMENT[level]
    eps_a, eps_v, r = raw[:, 3] / 100, raw[:, 0] / 100, raw[:, 4]
    return {
        "eps_a": eps_a,
        "eps_v": eps_v,
        "q": (r - 1) * s3,
        "p": s3 * (r + 2) / 3,
        "e": GL_E0 - (1 + GL_E0) * eps_v,
        "confinement": s3,
    }


def write_grainlearning_fixtures(folder=FIXTURES):
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    a = grainlearning_arrays("0.2")
    b = grainlearning_arrays("0.5")
    c = grainlearning_arrays("1.0")
    c_noisy = dict(c, eps_a=inject_strain_noise(c["eps_a"], GL_NOISE["steps"], GL_NOISE["at"]))
    aligned_units_row(folder / "gl_0.2_aligned_units_row.txt", a)
    single_space_names(folder / "gl_0.5_single_space_names.txt", b)
    csv_paren_units(folder / "gl_1.0_csv_paren_units_noisy.csv", c_noisy)
    plain_units(folder / "gl_0.5_plain_units_MPa.dat", b)


if __name__ == "__main__":
    write_grainlearning_fixtures()
    print(f"written to {FIXTURES}")
