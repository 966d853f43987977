"""Shapes of real lab files that used to stop the chain (issue 24): a units row wrong for one column,
decorated names, back pressures per file, other spellings of input names, and errors spelled for the
interface in use.  Each fixture is built here, in the shape labs publish."""

from __future__ import annotations

import re

import numpy as np
import pytest

import triaxds
from triaxds.cli import main
from triaxds.io.tables import INPUT_NAMES, undecorated

E_PERCENT = "eps  q  ev  e\n[%]  [kPa]  [%]  [%]\n\n0 0 0 0.70\n1 50 0.1 0.69\n2 80 0.15 0.68\n3 90 0.1 0.69\n"
COLS = {"eps": "eps_a", "q": "q", "ev": "eps_v", "e": "e"}
KW = dict(material="m", drainage="drained", confinement=100.0)


def _cli(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_a_void_ratio_labelled_percent_is_named_with_its_remedy_and_the_callers_unit_wins(tmp_path):
    f = tmp_path / "e_percent.txt"
    f.write_text(E_PERCENT)
    with pytest.raises(triaxds.ReadError) as exc:
        triaxds.read_table(f, columns=COLS, **KW)
    msg = str(exc.value)
    # the column, the unit the file states, the values as written and the remedy in Python's spelling
    assert "field 'e'" in msg and "column 'e'" in msg and "the file states '%'" in msg
    assert "(0.68-0.7) are ratios" in msg and "units={'e': '1'}" in msg and "--units" not in msg
    ds = triaxds.read_table(f, columns=COLS, units={"e": "1"}, **KW)
    np.testing.assert_allclose(ds.e.values[0], [0.70, 0.69, 0.68, 0.69])
    assert ds.e0.item() == pytest.approx(0.70)
    assert str(ds.units_overridden.values[0]) == "e (column 'e'): the file states '%', units= gives '1'"
    assert ds.units_overridden.attrs["long_name"]


def test_the_command_line_spells_remedies_as_options(tmp_path, capsys):
    f = tmp_path / "e_percent.txt"
    f.write_text(E_PERCENT)
    out = tmp_path / "a.nc"
    base = ["import", "table", f, "--columns", "eps=eps_a,q=q,ev=eps_v,e=e", "--material", "m"]
    base += ["--drainage", "drained", "--confinement", "100", "-o", out]
    rc, _, err = _cli(capsys, *base)
    assert rc == 2 and "--units e=1" in err and "units={" not in err and not out.exists()
    assert len(err.strip().splitlines()) == 1
    rc, stdout, err = _cli(capsys, *base, "--units", "e=1")
    assert rc == 0, err
    assert "units given over the file's: e (column 'e'): the file states '%', units= gives '1'" in stdout
    # the accepted names are listed by --help
    with pytest.raises(SystemExit):
        main(["import", "table", "--help"])
    helptext = capsys.readouterr().out
    for name in INPUT_NAMES:
        assert name in helptext, name
    assert "sigma1'" in helptext


def test_python_remedies_become_options_on_the_command_line():
    e = triaxds.FitError("none at critical state; pass include_all=True to use the final-window averages")
    assert e.for_interface("cli") == "none at critical state; pass --include-all to use the final-window averages"
    assert e.for_interface() == str(e)
    r = triaxds.ReadError("f.txt", "pass e0=<value> (or e0=nan), back_pressure= or columns={file name: schema name}")
    cli = r.for_interface("cli")
    assert "--e0 VALUE" in cli and "--e0 nan" in cli and "--back-pressure" in cli and "--columns NAME=" in cli
    assert "=<" not in cli and "{" not in cli


def _message_literals():
    """The string literals of triaxds's source that name a Python keyword with a dict or a call (``name={``),
    docstrings and comments left out: the remedies that error messages spell."""
    import ast
    from pathlib import Path

    found = []
    for path in Path(triaxds.__file__).parent.rglob("*.py"):
        tree = ast.parse(path.read_text())
        docs = {
            id(node.body[0].value)
            for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and node.body
            and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)
        }
        texts = []
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr):  # an f-string: its fields read as a number
                parts = [v.value if isinstance(v, ast.Constant) else "1" for v in node.values]
                docs.update(id(v) for v in node.values)
                texts.append("".join(str(part) for part in parts))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
                texts.append(node.value)
        found += [(path.name, t) for t in texts if re.search(r"\b[a-z_]+=\{'", t)]
    return found


def test_every_python_remedy_in_a_message_has_its_command_line_spelling():
    """A message that tells a Python caller ``csl={'lambda': ...}`` tells the command line ``--csl lambda=...``:
    no remedy written as a Python dict reaches the command line (the recipe's CSL remedy did)."""
    literals = _message_literals()
    assert len(literals) >= 3  # the scan finds the remedies (units=, csl=, bounds=)
    for where, text in literals:
        cli = triaxds.TriaxdsError(text).for_interface("cli")
        assert not re.search(r"\b[a-z_]+=\{", cli), (where, cli)


def test_decorated_and_translated_names_match_and_a_miss_lists_the_real_names(tmp_path):
    assert undecorated("** eps1") == "eps1" and undecorated('"q [kPa]"') == "q [kPa]"
    assert undecorated("sigma1'") == "sigma1'"  # a prime is part of the name
    f = tmp_path / "decorated.txt"
    f.write_text("** eps1 [%]\t** q [kPa]\tPorenzahl [-]\n\n0\t0\t0.70\n1\t50\t0.69\n2\t80\t0.68\n3\t90\t0.69\n")
    ds = triaxds.read_table(f, columns={"eps1": "eps_a", "q": "q", "Porenzahl": "e"}, **KW)
    np.testing.assert_allclose(ds.eps_a.values[0], [0, 0.01, 0.02, 0.03])
    np.testing.assert_allclose(ds.q.values[0], [0, 50, 80, 90])
    assert ds.e0.item() == pytest.approx(0.70)
    with pytest.raises(triaxds.ReadError, match=r"column 'Void ratio' not found; available columns: \['\*\* eps1"):
        triaxds.read_table(f, columns={"eps1": "eps_a", "q": "q", "Void ratio": "e"}, **KW)


def test_other_spellings_of_the_principal_stresses(tmp_path):
    f = tmp_path / "principal.csv"
    f.write_text("eps,s1,s3\n%,kPa,kPa\n0,100,100\n1,180,100\n2,240,100\n3,260,100\n")
    ds = triaxds.read_table(
        f, columns={"eps": "eps_a", "s1": "sigma1'", "s3": "sigma_3'"}, material="m", drainage="drained", e0=0.7
    )
    np.testing.assert_allclose(ds.q.values[0], [0, 80, 140, 160])
    np.testing.assert_allclose(ds.p.values[0], 100 + np.array([0, 80, 140, 160]) / 3)


def _undrained(path, pore0, header=""):
    q = np.array([0.0, 40.0, 70.0, 85.0, 90.0])
    pore = pore0 + np.array([0.0, 20.0, 35.0, 42.0, 45.0])
    rows = "\n".join(f"{0.5 * i},{qq},{uu}" for i, (qq, uu) in enumerate(zip(q, pore)))
    path.write_text(f"{header}eps,q,pore\n%,kPa,kPa\n{rows}\n")
    return q, pore


def test_back_pressure_per_file_and_from_the_header(tmp_path, capsys):
    # two undrained tests whose pore pressures include back pressures of 800 and 500 kPa, the first
    # sample already 5 kPa above them (a pore pressure read a moment after the start of shearing)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _, pa = _undrained(a, 805.0)
    _, pb = _undrained(b, 505.0)
    out = tmp_path / "u.nc"
    rc, _, err = _cli(
        capsys, "import", "table", a, b, "--columns", "eps=eps_a,q=q,pore=pore_pressure", "--material", "m",
        "--drainage", "undrained", "--confinement", "200", "--e0", "0.7", "--back-pressure", "800,500", "-o", out,
    )  # fmt: skip
    assert rc == 0, err
    ds = triaxds.open_tests(out).load()
    np.testing.assert_allclose(ds.u.values[0], pa - 800.0)
    np.testing.assert_allclose(ds.u.values[1], pb - 500.0)
    # the header of a file may state its back pressure, with units
    c = tmp_path / "c.csv"
    _, pc = _undrained(c, 305.0, header="# back_pressure = 0.3 MPa\n")
    one = triaxds.read_table(
        c,
        columns={"eps": "eps_a", "q": "q", "pore": "pore_pressure"},
        material="m",
        drainage="undrained",
        confinement=200.0,
        e0=0.7,
    )
    np.testing.assert_allclose(one.u.values[0], pc - 300.0)
    with pytest.raises(triaxds.ReadError, match="back_pressure conflict"):
        triaxds.read_table(
            c,
            columns={"eps": "eps_a", "q": "q", "pore": "pore_pressure"},
            material="m",
            drainage="undrained",
            confinement=200.0,
            e0=0.7,
            back_pressure=250.0,
        )


def _oedometer_with_seating_and_a_loop(path):
    """An oedometer record as labs publish it: a 0 kPa seating reading, first loading on the NCL
    e = 1.0 - 0.1 ln(s/10), an unload-reload loop from 200 kPa on the swelling line (kappa 0.02), then
    loading on.  Returns the stresses and void ratios of the virgin loading."""
    ncl = lambda s: 1.0 - 0.1 * np.log(s / 10.0)  # noqa: E731
    swell = lambda s: ncl(200.0) - 0.02 * np.log(s / 200.0)  # noqa: E731
    rows = [(0.0, 1.30)]
    rows += [(s, ncl(s)) for s in (12.5, 25.0, 50.0, 100.0, 200.0)]
    rows += [(s, swell(s)) for s in (100.0, 50.0, 100.0, 200.0)]
    rows += [(s, ncl(s)) for s in (400.0, 800.0, 1600.0)]
    path.write_text("Vertical stress [kPa],Void ratio [-]\n" + "\n".join(f"{s:g},{e:.6f}" for s, e in rows) + "\n")
    virgin = np.array([12.5, 25.0, 50.0, 100.0, 200.0, 400.0, 800.0, 1600.0])
    return virgin, ncl(virgin)


def test_oedometer_seating_reading_is_dropped_and_loops_are_refused_with_their_remedies(tmp_path, capsys):
    f = tmp_path / "oedo.csv"
    virgin, e_virgin = _oedometer_with_seating_and_a_loop(f)
    kw = dict(columns={"Vertical stress": "sigma_a", "Void ratio": "e"}, material="clay", test_type="oedometer")
    with pytest.raises(triaxds.ReadError) as exc:
        triaxds.read_table(f, **kw)
    msg = str(exc.value)
    assert "an unloading stage at line 8" in msg and "on_reversal='envelope'" in msg and "--on-reversal" not in msg
    # the virgin loading: the seating reading and the loop left out, both recorded
    ds = triaxds.read_table(f, on_reversal="envelope", **kw)
    n = int(np.isfinite(ds.sigma_a.values[0]).sum())
    np.testing.assert_allclose(ds.sigma_a.values[0, :n], virgin)
    np.testing.assert_allclose(ds.e.values[0, :n], e_virgin, atol=1e-6)
    note = str(ds.dropped_samples.values[0])
    assert "1 seating sample(s) at line(s) 2 dropped" in note and "4 sample(s) of unload-reload loops" in note
    # ... on which the NCL is the generating line (lambda = 0.1 of e = e_N - lambda ln s)
    fit = triaxds.compression.fit_ncl(ds).dataset
    assert float(fit["lambda"].values[0]) == pytest.approx(0.1, rel=1e-6)
    # the first loading branch alone stops at the loop
    first = triaxds.read_table(f, on_reversal="truncate", **kw)
    assert float(np.nanmax(first.sigma_a.values)) == 200.0
    # the command line spells the remedy as its option, and takes it
    base = ["import", "table", f, "--test-type", "oedometer", "--columns", "Vertical stress=sigma_a,Void ratio=e"]
    base += ["--material", "clay", "-o", tmp_path / "o.nc"]
    rc, _, err = _cli(capsys, *base)
    assert rc == 2 and "--on-reversal envelope" in err and "on_reversal=" not in err
    rc, out, err = _cli(capsys, *base, "--on-reversal", "envelope")
    assert rc == 0 and "seating" in out, err


def test_an_unloading_to_zero_is_an_unloading_and_names_with_equals_signs_map(tmp_path, capsys):
    # an oedometer unloaded to 0 kPa and reloaded (the loop of a lab's record): the unloading is judged as
    # such, with its remedies, before the zero reading is taken for an unloaded specimen
    f = tmp_path / "oedo_zero.txt"
    rows = [(10.0, 0.90), (20.0, 0.88), (40.0, 0.86), (20.0, 0.862), (0.0, 0.866), (20.0, 0.864), (80.0, 0.84)]
    f.write_text(
        "sigma1   eps1   Void ratio\n[kPa]    [%]    [-]\n\n" + "\n".join(f"{s} 0 {e}" for s, e in rows) + "\n"
    )
    kw = dict(columns={"sigma1": "sigma_a", "Void ratio": "e"}, material="m", test_type="oedometer")
    with pytest.raises(triaxds.ReadError, match="an unloading stage at line 7"):
        triaxds.read_table(f, **kw)
    ds = triaxds.read_table(f, on_reversal="envelope", **kw)
    n = int(np.isfinite(ds.sigma_a.values[0]).sum())
    np.testing.assert_allclose(ds.sigma_a.values[0, :n], [10.0, 20.0, 40.0, 80.0])
    # a column named "eta = q/p" maps on the command line (each pair splits at its last '=')
    g = tmp_path / "eta.txt"
    g.write_text(
        "eps1  q  p  eta = q/p\n[%]  [kPa]  [kPa]  [-]\n\n0 0 100 0\n1 60 120 0.5\n2 90 130 0.69\n3 100 133.3 0.75\n"
    )
    out = tmp_path / "eta.nc"
    rc, _, err = _cli(
        capsys, "import", "table", g, "--columns", "eps1=eps_a,q=q,p=p,eta = q/p=ignore", "--material", "m",
        "--drainage", "drained", "--e0", "nan", "-o", out,
    )  # fmt: skip
    assert rc == 0, err


def test_two_columns_of_one_name_with_different_values_are_refused(tmp_path):
    # issue 29: the first of two 'q' columns was used without a word
    from triaxds.exceptions import ReadError
    from triaxds.io.tables import read_table

    f = tmp_path / "twin.csv"
    f.write_text("eps_a,q,q,eps_v\n%,kPa,kPa,%\n0,0,0,0\n1,50,51,0.1\n2,80,82,0.2\n")
    keys = dict(drainage="drained", Cu=1.5, confinement=100.0, e0=0.7, material="m")
    with pytest.raises(ReadError, match=r"2 columns are named 'q' \(positions \[1, 2\]\).*columns=\{1: 'q'\}"):
        read_table(f, **keys)
    same = tmp_path / "same.csv"
    same.write_text("eps_a,q,q,eps_v\n%,kPa,kPa,%\n0,0,0,0\n1,50,50,0.1\n2,80,80,0.2\n")
    assert float(read_table(same, **keys)["q"].max()) == 80.0  # identical copies are harmless
    chosen = read_table(f, columns={"eps_a": "eps_a", 2: "q", "eps_v": "eps_v"}, **keys)
    assert float(chosen["q"].max()) == 82.0  # the one named by position
