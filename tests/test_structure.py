"""The package's layering holds: no import circle between triaxds modules, and only ``triaxds.cli`` parses
arguments or prints (issue 15, section 1).

The import graph is built from the source with :mod:`ast` (every ``import`` statement, including those inside
functions: a circle closed by a lazy import is still a circle in the design; only ``if TYPE_CHECKING:`` blocks,
which never run, are left out).
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

from radon.complexity import cc_visit

import triaxds

PACKAGE = Path(triaxds.__file__).parent
#: the YADE driver runs inside YADE's own interpreter (``yade -n -x``) and imports no triaxds; its log lines
#: go to the run's stdout file, which the runner keeps
OUTSIDE_PYTHON = {"triaxds.dem.yade_script"}


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = list(f.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (f, is_pkg)
    return out


MODULES = _modules()


def _known(name: str) -> str | None:
    """``name`` or its closest enclosing triaxds module."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, is_pkg: bool, node) -> set[str]:
    """The triaxds modules one import statement of ``module`` loads by name."""
    if isinstance(node, ast.Import):
        return {m for a in node.names if (m := _known(a.name))}
    if node.level:
        base = module.split(".") if is_pkg else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target.split(".")[0] != "triaxds":
        return set()
    # ``from pkg import sub`` loads the submodule; ``from mod import name`` loads mod, and a public name of
    # the package's face the module its ``__getattr__`` imports
    loaded = {f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else _known(target) for a in node.names}
    lazy = _lazy_exports(target)
    loaded |= {lazy[a.name] for a in node.names if a.name in lazy}
    return _with_parents(module, loaded - {None})


def _lazy_exports(package: str) -> dict[str, str]:
    """The public names a package's ``__getattr__`` imports on first use (its ``_EXPORTS``), with the
    module each comes from."""
    if package not in MODULES or not MODULES[package][1]:
        return {}
    exports = getattr(importlib.import_module(package), "_EXPORTS", {})
    return {k: v if v.startswith("triaxds.") else f"{package}.{v}" for k, v in exports.items()}


def _with_parents(module: str, loaded: set[str]) -> set[str]:
    """``loaded`` and the packages above each (``triaxds.models.registry`` runs ``triaxds/models/__init__``
    first), except the root, which is loaded before anything, and the packages that hold ``module``."""
    own = {module.rsplit(".", k)[0] for k in range(module.count(".") + 1)}
    out = set(loaded)
    for name in loaded:
        parts = name.split(".")
        out |= {".".join(parts[:k]) for k in range(2, len(parts))} - own
    return out


def _runtime_nodes(tree):
    """Every node of ``tree`` except the bodies of ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", "")) == "TYPE_CHECKING":
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def import_graph() -> dict[str, set[str]]:
    graph = {}
    for mod, (path, is_pkg) in MODULES.items():
        deps = set()
        for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps |= _imports(mod, is_pkg, node)
        graph[mod] = deps - {mod}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_the_imports_it_must():
    # the checker would pass vacuously if it missed relative, lazy or package imports
    g = import_graph()
    assert "triaxds.io.units" in g["triaxds.io.tables"]  # from .units import ...
    assert "triaxds.io.archive" in g["triaxds.cli.io"]  # from ..io.archive import ... inside a function
    assert "triaxds.schema" in g["triaxds.cli.io"]  # from .. import schema
    assert "triaxds.exceptions" in g["triaxds"]  # the package itself
    assert "triaxds.calibration" not in g["triaxds"]  # only under TYPE_CHECKING there
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    # a submodule's import runs its package first: schema's import of models.registry runs models/__init__
    assert "triaxds.models" in g["triaxds.schema"]
    assert "triaxds.models" not in g["triaxds.models.protocol"]  # a module's own package is no edge
    assert "triaxds.io.archive" in g["triaxds.results"]  # from .io import to_archive: io's __getattr__


#: imports that close a circle today, each with why it stays for now: an entry may go (then remove it),
#: no new one may come
KNOWN_CIRCLE_EDGES: dict[tuple[str, str], str] = {}


def test_no_import_circle():
    g = import_graph()
    for (module, target), where in KNOWN_CIRCLE_EDGES.items():
        assert target in g[module], f"{where} no longer imports {target}: remove its KNOWN_CIRCLE_EDGES entry"
        g[module] -= _with_parents("", {target})
    cycles = _cycles(g)
    assert not cycles, "import circles between triaxds modules: " + "; ".join(" <-> ".join(c) for c in cycles)


def _is_cli(mod: str) -> bool:
    return mod == "triaxds.cli" or mod.startswith("triaxds.cli.")


def test_only_the_cli_parses_arguments_or_prints():
    offences = []
    for mod, (path, _) in MODULES.items():
        if _is_cli(mod) or mod in OUTSIDE_PYTHON:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "argparse" for a in node.names):
                offences.append(f"{mod}:{node.lineno}: imports argparse")
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "argparse":
                offences.append(f"{mod}:{node.lineno}: imports argparse")
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                offences.append(f"{mod}:{node.lineno}: calls print")
            elif (
                isinstance(node, ast.Attribute)
                and node.attr == "write"
                and isinstance(node.value, ast.Attribute)
                and node.value.attr in ("stdout", "stderr")
            ):
                offences.append(f"{mod}:{node.lineno}: writes to sys.{node.value.attr}")
    assert not offences, "\n".join(offences)


def test_the_yade_script_is_outside_the_package_imports():
    # the one module allowed to print is a program YADE runs, never imported by triaxds
    g = import_graph()
    assert all("triaxds.dem.yade_script" not in deps for deps in g.values())
    assert "triaxds" not in {d.split(".")[0] for d in g["triaxds.dem.yade_script"]}


def test_science_modules_do_not_import_the_cli():
    g = import_graph()
    bad = sorted(m for m, deps in g.items() if not _is_cli(m) and any(_is_cli(d) for d in deps))
    assert not bad, f"modules outside triaxds.cli import it: {bad}"


#: body lines above which a function is split into named steps (issue 25), and the functions still longer,
#: with their length today: a listed function may shrink (then lower or remove its entry) but not grow.  None
#: is listed today: the kernels too are named steps (numba inlines them).
MAX_BODY_LINES = 80
LONGER_TODAY: dict[str, int] = {}


def _body_lines() -> dict[str, int]:
    """Lines of every function's body (its docstring left out), by dotted name under ``triaxds``."""
    out = {}

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                body = child.body
                if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                    body = body[1:]
                out[prefix + child.name] = child.end_lineno - body[0].lineno + 1
                walk(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")

    for mod, (path, _) in MODULES.items():
        walk(ast.parse(path.read_text(encoding="utf-8")), mod.removeprefix("triaxds.") + ".")
    return out


def test_functions_stay_short_or_shrink():
    lines = _body_lines()
    assert lines["schema.validate"] < MAX_BODY_LINES  # the walk finds module functions by their names
    grown = {f: n for f, n in lines.items() if n > LONGER_TODAY.get(f, MAX_BODY_LINES)}
    assert not grown, f"functions above {MAX_BODY_LINES} body lines (or longer than listed): {grown}"
    stale = {f: n for f, n in LONGER_TODAY.items() if lines.get(f, 0) < n}
    assert not stale, f"shorter than LONGER_TODAY says: lower or remove their entries {stale}"


#: cyclomatic complexity above which a function is split into named steps (issue 25), measured with radon
#: (which counts every boolean operator and comprehension as a branch, unlike ruff's mccabe), and the
#: functions still above it with their complexity today: a listed one may fall (then lower or remove its
#: entry) but not rise.
MAX_COMPLEXITY = 20
COMPLEX_TODAY: dict[str, int] = {}


def _complexities() -> dict[str, int]:
    """Radon's cyclomatic complexity of every function and method, by dotted name under ``triaxds``."""
    out = {}

    def walk(blocks, prefix, in_class=False):
        for b in blocks:
            if hasattr(b, "methods"):  # a class: its methods under its name
                walk(b.methods, f"{prefix}{b.name}.", in_class=True)
                continue
            if b.is_method and not in_class:  # radon lists methods beside their class too
                continue
            out[prefix + b.name] = b.complexity
            walk(b.closures, f"{prefix}{b.name}.")

    for mod, (path, _) in MODULES.items():
        walk(cc_visit(path.read_text(encoding="utf-8")), mod.removeprefix("triaxds.") + ".")
    return out


def test_no_function_above_the_complexity_limit_or_rising():
    cc = _complexities()
    assert cc["schema.validate"] > 1  # the walk finds module functions by their names
    high = {f: c for f, c in cc.items() if c > COMPLEX_TODAY.get(f, MAX_COMPLEXITY)}
    assert not high, f"functions above cyclomatic complexity {MAX_COMPLEXITY} (or above their entry): {high}"
    stale = {f: c for f, c in COMPLEX_TODAY.items() if cc.get(f, 0) < c}
    assert not stale, f"simpler than COMPLEX_TODAY says: lower or remove their entries {stale}"


def test_every_public_module_declares_its_public_names():
    """Each module whose name has no leading underscore lists its public names in ``__all__``, and every
    listed name exists (a stale entry would break ``from triaxds.x import *`` and the API pages)."""
    missing, stale = [], {}
    for mod in MODULES:
        if mod in OUTSIDE_PYTHON or any(part.startswith("_") for part in mod.split(".")[1:] if part != "__init__"):
            continue
        m = importlib.import_module(mod)
        if not hasattr(m, "__all__"):
            missing.append(mod)
            continue
        gone = [n for n in m.__all__ if not hasattr(m, n)]
        if gone:
            stale[mod] = gone
    assert not missing, f"public modules without __all__: {missing}"
    assert not stale, f"names in __all__ that the module does not define: {stale}"


def _functions_with_errors_argument():
    """(dotted name, default) of every function and method of triaxds with an ``errors`` parameter."""
    import inspect

    found = {}
    for mod in MODULES:
        if mod in OUTSIDE_PYTHON:
            continue
        m = importlib.import_module(mod)
        for name, obj in vars(m).items():
            members = [(name, obj)]
            if inspect.isclass(obj):
                members = [(f"{name}.{k}", v) for k, v in vars(obj).items() if callable(v)]
            for qual, f in members:
                f = inspect.unwrap(f) if callable(f) else f
                if inspect.isfunction(f) and getattr(f, "__module__", None) == mod:
                    p = inspect.signature(f).parameters.get("errors")
                    if p is not None and p.default is not inspect.Parameter.empty:
                        found[f"{mod}.{qual}"] = p.default
    return found


def test_one_default_for_errors():
    """Every ``errors=`` of triaxds defaults to ``DEFAULT_ERRORS`` ("flag"): one vocabulary, one default."""
    from triaxds.exceptions import DEFAULT_ERRORS

    found = _functions_with_errors_argument()
    assert "triaxds.calibration.calibrate" in found and "triaxds.models.model_cu.ModelCu.integrate_batch" in found
    other = {f: d for f, d in found.items() if d != DEFAULT_ERRORS}
    assert not other, f"errors= defaults other than {DEFAULT_ERRORS!r}: {other}"
