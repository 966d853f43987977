"""The public names of ``triaxds`` (issue 15 section 5, issue 12): each lazily loaded name is the object its
module defines, no submodule import replaces one (``triaxds.compare`` stays the function after
``import triaxds.calibration``, as the README example needs), no listed name is a phantom, and ``__all__`` is a
literal list that IDEs and ``help()`` read.

Each check runs in a fresh interpreter: in this one other tests have already imported the submodules.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import triaxds

INIT = Path(triaxds.__file__)

#: imports every submodule (the YADE driver runs inside YADE only), then reports on the public names
_CHECK = r"""
import importlib, json, pkgutil, sys, types
import triaxds
order = sys.argv[1]
before = {n: getattr(triaxds, n) for n in triaxds.__all__} if order == "names-first" else None
mods = sorted(m.name for m in pkgutil.walk_packages(triaxds.__path__, "triaxds.")
              if m.name != "triaxds.dem.yade_script")
for m in mods:
    importlib.import_module(m)
problems = []
for n in triaxds.__all__:
    obj = getattr(triaxds, n)
    home = triaxds._EXPORTS.get(n)
    if isinstance(obj, types.ModuleType):
        problems.append(f"{n} is the module {obj.__name__}")
    if home is not None and obj is not getattr(importlib.import_module(home), n):
        problems.append(f"{n} is not {home}.{n}")
    if before is not None and obj is not before[n]:
        problems.append(f"{n} changed after importing the submodules")
for n in triaxds._SUBMODULES:
    if getattr(triaxds, n) is not sys.modules[f"triaxds.{n}"]:
        problems.append(f"triaxds.{n} is not the submodule")
top = sorted({m.split(".")[1] for m in mods if not m.split(".")[1].startswith("_")})
import pydoc
text = pydoc.plain(pydoc.render_doc(triaxds))
print(json.dumps({"problems": problems, "top": top, "compare": triaxds.compare.__module__ + "." + triaxds.compare.__name__,
                  "help_has_compare": "compare(reference" in text, "dir": dir(triaxds)}))
"""


def _run(order: str) -> dict:
    res = subprocess.run([sys.executable, "-c", _CHECK, order], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_public_names_survive_importing_every_submodule():
    for order in ("names-first", "modules-first"):
        out = _run(order)
        assert out["problems"] == [], order
        assert out["compare"] == "triaxds.compare.compare", order
        assert out["help_has_compare"]


def test_readme_example_after_import_of_calibration():
    # issue 12: ``import triaxds.calibration`` used to make triaxds.compare the module
    code = (
        "import triaxds, triaxds.calibration, triaxds.reproduce, triaxds.cli\n"
        "from triaxds.compare import ranked_table\n"
        "assert callable(triaxds.compare) and triaxds.compare.__name__ == 'compare'\n"
        "assert triaxds.ranked_table is ranked_table\n"
        "assert sys.modules['triaxds.compare'].compare is triaxds.compare\n"
    )
    res = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]


def test_no_phantom_and_no_missing_names():
    out = _run("modules-first")
    subs = set(triaxds._SUBMODULES)
    # every listed submodule exists and every public top-level module is listed (compare is the function)
    assert subs <= set(out["top"]) | {"accessor"}
    assert set(out["top"]) - subs == {"compare"}
    assert {"equations", "figures"} <= subs and not {"plotting", "datasets"} & subs
    assert set(triaxds.__all__) <= set(out["dir"]) and subs <= set(out["dir"])
    for name in ("plotting", "datasets"):
        assert not hasattr(triaxds, name)


def test_all_is_a_literal_list_that_static_tools_read():
    tree = ast.parse(INIT.read_text(encoding="utf-8"))
    literal = [
        ast.literal_eval(node.value)
        for node in tree.body
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in node.targets)
    ]
    assert len(literal) == 1 and literal[0] == triaxds.__all__
    eager = {
        "ArchiveError",
        "CalibrationError",
        "DEMError",
        "FitError",
        "ModelError",
        "ReadError",
        "SchemaError",
        "TriaxdsError",
        "SCHEMA_VERSION",
        "build_tests",
        "combine",
        "validate",
    }
    assert set(triaxds.__all__) == set(triaxds._EXPORTS) | eager
    assert len(set(triaxds.__all__)) == len(triaxds.__all__)
    # the TYPE_CHECKING imports spell out every lazy name for type checkers
    typed = {
        a.asname or a.name
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING"
        for stmt in node.body
        for a in stmt.names
    }
    assert typed == set(triaxds._EXPORTS)
