"""The triaxds data schema (``triaxds-1.0``): variable registry, construction, CF metadata, validation.

A triaxds *tests dataset* holds one entry of the ``test`` dimension per triaxial test and the samples
of each test along ``step`` (NaN-padded where tests differ in length).  Per-test coordinates are
``test_id, material, source, Cu, confinement, drainage, e0``; per-sample variables are ``eps_a, q, p``
(required) and ``eps_v, e, u`` (where known), plus DEM diagnostics.  Units inside triaxds: kPa for
stresses, strain as a fraction, compression positive.

The machine-readable registry lives in ``data_schema/triaxds-1.0.json``; it drives the CF attributes
(:func:`apply_cf`), the validation (:func:`validate`) and the schema documentation.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Hashable, Iterable, Mapping, Sequence
from importlib import resources
from pathlib import Path

import numpy as np
import xarray as xr

from .exceptions import SchemaError

SCHEMA_VERSION = "triaxds-1.0"
CONVENTIONS = "CF-1.10"
TEST_DIM = "test"
STEP_DIM = "step"
#: per-test coordinates, in the order they are written
TEST_COORDS = ("test_id", "material", "source", "Cu", "confinement", "drainage", "e0")
#: coordinates that identify a test for matching and gridding (e0 last: it separates densities)
GRID_KEYS = ("material", "Cu", "confinement", "drainage", "source")
DRAINAGE_VALUES = ("drained", "undrained")


def _registry_path(name: str = f"{SCHEMA_VERSION}.json") -> Path:
    # Installed wheels carry data_schema/ inside the package; an editable checkout has it at the root.
    try:
        packaged = resources.files("triaxds") / "data_schema" / name
        if packaged.is_file():
            return Path(str(packaged))
    except (ModuleNotFoundError, TypeError):  # pragma: no cover - odd importers
        pass
    return Path(__file__).resolve().parents[2] / "data_schema" / name


@functools.cache
def load_registry() -> dict:
    """Return the schema registry (``data_schema/triaxds-1.0.json``) as a dict."""
    with open(_registry_path(), encoding="utf-8") as fh:
        reg = json.load(fh)
    if reg.get("schema") != SCHEMA_VERSION:  # pragma: no cover - packaging error
        raise SchemaError(f"registry file declares schema {reg.get('schema')!r}, expected {SCHEMA_VERSION!r}")
    return reg


def variables() -> dict[str, dict]:
    """Registry entries by variable name (name -> dict of role, units, long_name, range ...)."""
    return load_registry()["variables"]


def sample_variables() -> list[str]:
    """Names of the per-sample (test, step) variables the schema knows."""
    return [k for k, v in variables().items() if v["role"] == "sample"]


def cf_attrs(name: str) -> dict:
    """CF attributes (``units``, ``long_name``, valid range) of a registered variable."""
    spec = variables()[name]
    attrs = {"long_name": spec["long_name"]}
    if spec.get("units") is not None:
        attrs["units"] = spec["units"]
    return attrs


# --------------------------------------------------------------------------------------------
# construction
# --------------------------------------------------------------------------------------------
def build_tests(tests: Sequence[Mapping], *, attrs: Mapping | None = None, validate_result: bool = True) -> xr.Dataset:
    """Build a schema dataset from a list of tests.

    Parameters
    ----------
    tests : sequence of mappings
        One mapping per test with the per-test keys ``test_id, material, source, Cu, confinement,
        drainage, e0`` (``test_id`` is generated when absent, ``e0`` may be NaN) and 1-D arrays for the
        per-sample variables (``eps_a, q, p`` and optionally ``eps_v, e, u`` or any registered extra),
        all in internal units (kPa, strain as a fraction, compression positive).  A test without
        samples is allowed (a loading programme to be simulated).
        Any further scalar key is stored as a per-test coordinate (e.g. ``eps_max``).
    attrs : mapping, optional
        Global attributes of the dataset.
    validate_result : bool
        Run :func:`validate` on the result (default True).

    Returns
    -------
    xarray.Dataset
        Dimensions ``test`` and ``step``; samples NaN-padded; CF attributes from the registry.
    """
    if len(tests) == 0:
        raise SchemaError("no tests given")
    reg = variables()
    sample_names: list[str] = []
    extra_coords: list[str] = []
    for t in tests:
        for k, v in t.items():
            if k in TEST_COORDS:
                continue
            if np.ndim(v) == 1:
                if k not in sample_names:
                    sample_names.append(k)
            elif k not in extra_coords:
                extra_coords.append(k)
    nstep = max((len(np.asarray(t[k])) for t in tests for k in sample_names if k in t), default=0)
    data = {}
    for k in sample_names:
        arr = np.full((len(tests), nstep), np.nan)
        for i, t in enumerate(tests):
            if k in t:
                v = np.asarray(t[k], dtype=float)
                arr[i, : len(v)] = v
        data[k] = ((TEST_DIM, STEP_DIM), arr)
    coords: dict = {}
    for k in TEST_COORDS + tuple(extra_coords):
        vals: list = []
        for i, t in enumerate(tests):
            if k == "test_id" and "test_id" not in t:
                vals.append(default_test_id(t, i))
            elif k == "e0":
                vals.append(float(t.get("e0", np.nan)))
            elif k in t:
                vals.append(t[k])
            elif k in TEST_COORDS:
                raise SchemaError(f"test {i}: missing per-test key '{k}'")
            else:
                vals.append(np.nan)
        spec = reg.get(k)
        if (spec is not None and spec["dtype"] == "str") or (spec is None and any(isinstance(v, str) for v in vals)):
            coords[k] = (TEST_DIM, np.array([str(v) for v in vals], dtype=str))
        else:
            coords[k] = (TEST_DIM, np.array(vals, dtype=float))
    ds = xr.Dataset(data, coords=coords, attrs=dict(attrs or {}))
    ds = apply_cf(ds)
    if validate_result:
        validate(ds)
    return ds


def default_test_id(t: Mapping, i: int) -> str:
    """A readable default test identifier from the test keys (``material_Cu_confinement_drainage_i``)."""
    return f"{t.get('material', 'test')}-{t.get('source', '')}-Cu{float(t.get('Cu', np.nan)):g}-p{float(t.get('confinement', np.nan)):g}-{t.get('drainage', '')}-{i}"


def apply_cf(ds: xr.Dataset) -> xr.Dataset:
    """Return ``ds`` with CF attributes from the registry and the schema's global attributes.

    Variables not in the registry are left as they are; the global ``schema`` and
    ``Conventions`` attributes are set.
    """
    ds = ds.copy()
    reg = variables()
    for name in list(ds.variables):
        if name in reg:
            attrs = dict(ds[name].attrs)
            attrs.update(cf_attrs(name))
            ds[name].attrs = attrs
    ds.attrs.setdefault("schema", SCHEMA_VERSION)
    ds.attrs.setdefault("Conventions", CONVENTIONS)
    return index_tests(ds)


#: attributes of the ``test`` index coordinate (a copy of ``test_id``)
TEST_INDEX_ATTRS = {"long_name": "test identifier (index of the test dimension, a copy of test_id)"}


def index_tests(ds: xr.Dataset) -> xr.Dataset:
    """Index the ``test`` dimension by ``test_id``, so that ``ds.sel(test="TMD_DR1")`` selects a test.

    Sets the dimension coordinate ``test`` to the values of the per-test coordinate ``test_id``
    (attributes :data:`TEST_INDEX_ATTRS`).  A dataset without ``test_id`` on ``test`` is returned
    unchanged.  Call it again after changing ``test_id``; :func:`validate` checks that both agree.
    Archives do not store the copy (:mod:`triaxds.io.archive` rebuilds it on read).
    """
    if TEST_DIM not in ds.dims or "test_id" not in ds.coords or ds["test_id"].dims != (TEST_DIM,):
        return ds
    ids = np.asarray(ds["test_id"].values).astype(str)
    if TEST_DIM in ds.coords and np.array_equal(np.asarray(ds[TEST_DIM].values).astype(str), ids) \
            and ds[TEST_DIM].attrs == TEST_INDEX_ATTRS and ds[TEST_DIM].dtype.kind == "U":
        return ds
    return ds.assign_coords({TEST_DIM: (TEST_DIM, ids, dict(TEST_INDEX_ATTRS))})


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _is_str_array(a: np.ndarray) -> bool:
    return a.dtype.kind in "USO"


#: most per-test messages of one kind listed before the rest are counted
MAX_LISTED = 20


def is_lazy(data) -> bool:
    """True when ``data`` (a variable's ``.data``) is a dask array: computed later, not in memory."""
    return type(data).__module__.split(".")[0] == "dask"


def _listed(msgs: list[str], what: str) -> list[str]:
    if len(msgs) <= MAX_LISTED:
        return msgs
    return msgs[:MAX_LISTED] + [f"... and {len(msgs) - MAX_LISTED} more test(s) with {what}"]


def value_violations(name: str, spec: Mapping, vals: np.ndarray, ids: Sequence[str] | np.ndarray | None = None) -> list[str]:
    """Violations of the value rules of a registered variable (pure function of its values).

    Rules: finite values only (``inf``/``-inf`` are never valid data; NaN is padding or unknown),
    the range ``valid_min``..``valid_max`` (``exclusive_min`` for an open lower bound), NaN in a
    per-test coordinate unless ``allow_nan``, and for ``monotonic: increasing`` a non-decreasing record
    with NaN only as trailing padding.  ``vals`` holds whole records (rows) for the monotonic rule;
    ``ids`` names the rows.  Vectorised: O(n) in the number of values.
    """
    v: list[str] = []
    vals = np.asarray(vals, dtype=float)
    units = spec.get("units") or ""
    nan = np.isnan(vals)
    inf = np.isinf(vals)
    if inf.any():
        pos = vals[inf] > 0
        signs = [s for s, there in (("-inf", not pos.all()), ("inf", pos.any())) if there]
        v.append(f"'{name}' has {int(inf.sum())} non-finite value(s) ({', '.join(signs)}); the schema needs finite values")
    if spec["role"] == "test" and not spec.get("allow_nan") and nan.any():
        v.append(f"'{name}' is NaN for {int(nan.sum())} test(s)")
    finite = vals[~nan & ~inf]
    lo, hi = spec.get("valid_min"), spec.get("valid_max")
    if lo is not None and finite.size:
        bad = (finite <= lo) if spec.get("exclusive_min") else (finite < lo)
        if bad.any():
            v.append(f"'{name}' has {int(bad.sum())} value(s) below {lo} {units}".rstrip() + f" (min {finite.min():g})")
    if hi is not None and finite.size and (finite > hi).any():
        v.append(f"'{name}' has {int((finite > hi).sum())} value(s) above {hi} (max {finite.max():g})")
    if spec.get("monotonic") == "increasing" and vals.ndim == 2 and vals.size:
        _n, m = vals.shape
        have = ~nan
        any_ = have.any(axis=1)
        last = m - 1 - np.argmax(have[:, ::-1], axis=1)
        inside = np.arange(m)[None, :] <= last[:, None]
        hole = (inside & nan).any(axis=1) & any_
        with np.errstate(invalid="ignore"):
            dec = (np.diff(vals, axis=1) < 0) & have[:, 1:] & have[:, :-1]
        down = dec.any(axis=1) & ~hole
        first = np.argmax(dec, axis=1) + 1

        def tid(i):
            return str(ids[i]) if ids is not None else str(i)

        v += _listed([f"'{name}' of test {tid(i)} has NaN inside the record (only trailing padding is allowed)"
                      for i in np.flatnonzero(hole)], "NaN inside the record")
        v += _listed([f"'{name}' of test {tid(i)} is not monotonic: decreases at step {int(first[i])}"
                      for i in np.flatnonzero(down)], "decreasing values")
    return v


def _checked_lazily(arr, name: str, spec: Mapping, ids: np.ndarray, source: str | None):
    """The dask array ``arr`` with its value rules checked block by block when it is computed."""

    def check(block, block_info=None):
        start, stop = block_info[0]["array-location"][0]
        bad = value_violations(name, spec, block, ids[start:stop])
        if bad:
            raise SchemaError(bad, source)
        return block

    if spec.get("monotonic") and arr.ndim == 2 and len(arr.chunks[1]) > 1:
        # the record rules need whole rows: check on row blocks, hand back the caller's chunks
        return arr.rechunk({1: -1}).map_blocks(check, dtype=arr.dtype, meta=arr._meta).rechunk(arr.chunks)
    return arr.map_blocks(check, dtype=arr.dtype, meta=arr._meta)


def validate(ds: xr.Dataset, *, source: str | None = None) -> xr.Dataset:
    """Check a tests dataset against the schema; raise :class:`SchemaError` listing every violation.

    Checked: schema version, dimensions, required variables and coordinates, canonical units,
    finite values, value ranges (``valid_min``/``valid_max``), allowed values of ``drainage``,
    monotonic axial strain within each test (NaN only as trailing padding), unique ``test_id`` and a
    ``test`` index equal to it.  Two tests with the same keys (material, Cu, confinement, drainage, e0)
    and different ids are replicates, not an error.  O(n) in the size of the dataset.

    Lazy (dask) per-sample variables are not read: the structure, units and per-test coordinates are
    checked now, and the values block by block when they are computed (:class:`SchemaError` then).

    Returns
    -------
    xarray.Dataset
        ``ds`` itself when every variable is in memory; else ``ds`` with its lazy variables wrapped
        in those checks.
    """
    v: list[str] = []
    if not isinstance(ds, xr.Dataset):
        raise SchemaError(f"expected an xarray.Dataset, got {type(ds).__name__}", source)
    ver = ds.attrs.get("schema")
    if ver is not None and ver != SCHEMA_VERSION:
        v.append(f"schema version {ver!r} is not {SCHEMA_VERSION!r}")
    if TEST_DIM not in ds.dims:
        v.append(f"missing dimension '{TEST_DIM}'")
        raise SchemaError(v, source)
    reg = variables()
    # a dataset without samples is a loading programme (tests to simulate): no sample variable needed
    programme = ds.sizes.get(STEP_DIM, 0) == 0
    ids = np.asarray(ds["test_id"].values).astype(str) if "test_id" in ds.variables else None
    lazy: dict[str, Mapping] = {}
    for name, spec in reg.items():
        present = name in ds.variables
        if spec.get("required") and not present and not (programme and spec["role"] == "sample"):
            v.append(f"missing {'coordinate' if spec['role'] == 'test' else 'variable'} '{name}'")
            continue
        if not present:
            continue
        da = ds[name]
        want_dims = (TEST_DIM,) if spec["role"] == "test" else (TEST_DIM, STEP_DIM)
        if da.dims != want_dims:
            v.append(f"'{name}' has dimensions {da.dims}, expected {want_dims}")
            continue
        if spec["dtype"] == "str":
            if da.dtype.kind not in "USO" or (da.dtype.kind == "O" and not _is_str_array(np.asarray(da.values))):
                v.append(f"'{name}' must hold strings, found dtype {da.dtype}")
                continue
            if spec.get("nonempty"):
                blank = int((np.char.strip(np.asarray(da.values).astype(str)) == "").sum())
                if blank:
                    v.append(f"'{name}' is empty for {blank} test(s)")
        else:
            if da.dtype.kind not in "fiu":
                v.append(f"'{name}' must be numeric, found dtype {da.dtype}")
                continue
            units = da.attrs.get("units")
            if spec.get("units") is not None and units is None:
                v.append(f"'{name}' has no units attribute (expected '{spec['units']}')")
            elif spec.get("units") is not None and str(units) != spec["units"]:
                v.append(f"'{name}' has units '{units}', expected '{spec['units']}'")
            if is_lazy(da.data):
                lazy[name] = spec
            else:
                v += value_violations(name, spec, da.values, ids)
        if "allowed" in spec:
            bad = sorted(set(np.unique(np.asarray(da.values).astype(str))) - set(spec["allowed"]))
            if bad:
                v.append(f"'{name}' has value(s) {bad}, allowed {list(spec['allowed'])}")
    if ids is not None:
        uniq, counts = np.unique(ids, return_counts=True)
        dup = uniq[counts > 1]
        if dup.size:
            v.append(f"duplicate test_id {sorted(map(str, dup))[:MAX_LISTED]}"
                     + (f" and {dup.size - MAX_LISTED} more" if dup.size > MAX_LISTED else ""))
        if TEST_DIM in ds.coords and ds[TEST_DIM].dims == (TEST_DIM,):
            index = np.asarray(ds[TEST_DIM].values).astype(str)
            if not np.array_equal(index, ids):
                v.append(f"the '{TEST_DIM}' index differs from test_id for {int((index != ids).sum())} test(s) "
                         "(call triaxds.schema.index_tests(ds) after changing test_id)")
    if v:
        raise SchemaError(v, source)
    if not lazy:
        return ds
    out = ds.copy()
    for lazy_name, lazy_spec in lazy.items():
        out[lazy_name] = out[lazy_name].copy(data=_checked_lazily(ds[lazy_name].data, lazy_name, lazy_spec,
                                                        ids if ids is not None else np.arange(ds.sizes[TEST_DIM]).astype(str),
                                                        source))
    return out


def test_key_table(ds: xr.Dataset, keys: Iterable[str] = TEST_COORDS[1:]) -> list[tuple]:
    """Per-test tuples of the given test coordinates (floats rounded to 9 significant digits)."""
    cols: list[list] = []
    for k in keys:
        vals = ds[k].values
        if vals.dtype.kind in "f":
            cols.append([float(f"{x:.9g}") if np.isfinite(x) else None for x in vals])
        else:
            cols.append([str(x) for x in vals])
    return list(zip(*cols))


def combine(datasets: Sequence[xr.Dataset]) -> xr.Dataset:
    """Concatenate tests datasets along ``test`` (NaN-padding ``step``) and re-validate.

    Per-test coordinates present in some datasets only are filled (``""`` for strings, NaN for
    numbers); per-sample variables missing from a dataset are NaN there.  Duplicate test ids raise
    :class:`~triaxds.exceptions.SchemaError` (replicates, with the same keys and other ids, are kept).
    The result is indexed by ``test_id`` (:func:`index_tests`).
    """
    datasets = list(datasets)
    if not datasets:
        raise SchemaError("nothing to combine")
    for i, ds in enumerate(datasets):
        if not isinstance(ds, xr.Dataset) or TEST_DIM not in ds.dims:
            raise SchemaError(f"item {i} is not a tests dataset")
    nstep = max(ds.sizes.get(STEP_DIM, 0) for ds in datasets)
    coords: dict[Hashable, str] = {}
    samples: dict[Hashable, dict] = {}
    for ds in datasets:
        for c in ds.coords:
            if ds[c].dims == (TEST_DIM,):
                coords.setdefault(c, ds[c].dtype.kind)
        for v in ds.data_vars:
            if ds[v].dims == (TEST_DIM, STEP_DIM):
                samples.setdefault(v, dict(ds[v].attrs))
    parts = []
    for ds in datasets:
        ds = index_tests(ds.drop_encoding())
        n = ds.sizes.get(STEP_DIM, 0)
        if n < nstep:
            ds = ds.pad({STEP_DIM: (0, nstep - n)})
        for c, kind in coords.items():
            if c not in ds.coords:
                fill = np.full(ds.sizes[TEST_DIM], "" if kind in "USO" else np.nan,
                               dtype=str if kind in "USO" else float)
                ds = ds.assign_coords({c: (TEST_DIM, fill)})
        for v, attrs in samples.items():
            if v not in ds.data_vars:
                ds[v] = ((TEST_DIM, STEP_DIM), np.full((ds.sizes[TEST_DIM], nstep), np.nan), attrs)
        parts.append(ds)
    out = xr.concat(parts, dim=TEST_DIM, data_vars="all", coords="different", compat="equals",
                    join="outer", combine_attrs="drop_conflicts")
    for c, kind in coords.items():
        if kind in "USO":
            out[c] = out[c].astype(str)
    out = apply_cf(out)
    return validate(out)


# --------------------------------------------------------------------------------------------
# selection and gridding
# --------------------------------------------------------------------------------------------
#: two tests are of the same conditions when their e0 differ by at most this [1] (a void ratio is measured to
#: about 0.005: lab records and DEM seeds of one programme differ by that much) ...
MATCH_E0_ATOL = 0.005
#: ... and their other float keys (Cu, confinement [kPa]) agree to this relative tolerance [1]
MATCH_RTOL = 1e-6


def key_matches(values, want, key: str, *, e0_tol: float = MATCH_E0_ATOL) -> np.ndarray:
    """Which of the tests' ``values`` of key ``key`` match ``want``: the one rule of "same test conditions"
    used by :func:`sel_tests`, :func:`triaxds.compare.compare` and the report's panels.

    Floats: ``e0`` within ``e0_tol`` (absolute, default :data:`MATCH_E0_ATOL`), the others within
    :data:`MATCH_RTOL` (relative); NaN (unknown) matches NaN.  Strings: equal after stripping, ignoring case.

    Returns a boolean array of the shape of ``values``.
    """
    vals = np.asarray(values)
    if vals.dtype.kind in "fiu":
        v = vals.astype(float)
        w = float(want)
        with np.errstate(invalid="ignore"):
            close = np.abs(v - w) <= e0_tol if key == "e0" else np.isclose(v, w, rtol=MATCH_RTOL, atol=0.0)
        return close | (np.isnan(v) & np.isnan(w))
    w_ = str(want).strip().lower()
    return np.array([str(x).strip().lower() == w_ for x in vals.ravel()], dtype=bool).reshape(vals.shape)


def sel_tests(ds: xr.Dataset, **keys) -> xr.Dataset:
    """Select the tests whose coordinates match ``keys`` (a value or a list of values each).

    Values match by :func:`key_matches` (``e0`` within 0.005, other floats to 1e-6 relative, strings ignoring
    case), the rule that pairs tests in :func:`triaxds.compare.compare`.  Raises :class:`SchemaError` for an
    unknown key.
    """
    mask = np.ones(ds.sizes[TEST_DIM], dtype=bool)
    for k, want in keys.items():
        if k not in ds.coords and k not in ds.variables:
            raise SchemaError(f"unknown test key '{k}' (known: {[c for c in ds.coords if ds[c].dims == (TEST_DIM,)]})")
        vals = ds[k].values
        wants = list(want) if isinstance(want, (list, tuple, set, np.ndarray)) else [want]
        m = np.zeros_like(mask)
        for w in wants:
            m |= key_matches(vals, w, k)
        mask &= m
    return ds.isel({TEST_DIM: np.flatnonzero(mask)})


def to_grid(ds: xr.Dataset, step: float = 0.001, eps_max: float | None = None,
            variables_: Sequence[str] | None = None) -> xr.Dataset:
    """Resample every test onto a common axial-strain axis and index by the test keys.

    Each per-sample variable is interpolated linearly in ``eps_a`` onto ``0, step, 2 step, ...,
    eps_max`` (default: the largest strain reached); outside a test's strain range the value is NaN.
    The result is indexed by ``material, Cu, confinement, drainage, source`` (plus ``e0`` when those
    five do not identify each test, and ``test_id`` when replicates share all six) and ``eps_a``, so that
    ``grid.sel(material="hostun", Cu=2.5, confinement=100)`` works.
    """
    if step <= 0:
        raise SchemaError(f"grid step must be positive, got {step}")
    eps = np.asarray(ds["eps_a"].values, dtype=float)
    top = float(np.nanmax(eps)) if eps_max is None else float(eps_max)
    # rounded so that labels such as 0.3 select exactly
    axis = np.round(np.arange(0.0, top + 0.5 * step, step), 12)
    names: list[Hashable] = (list(variables_) if variables_ else
                             [n for n in ds.data_vars if ds[n].dims == (TEST_DIM, STEP_DIM) and n != "eps_a"])
    out: dict[Hashable, tuple] = {}
    for n in names:
        vals = np.asarray(ds[n].values, dtype=float)
        res = np.full((eps.shape[0], axis.size), np.nan)
        for i in range(eps.shape[0]):
            ok = np.isfinite(eps[i]) & np.isfinite(vals[i])
            if ok.sum() >= 2:
                res[i] = np.interp(axis, eps[i][ok], vals[i][ok], left=np.nan, right=np.nan)
        out[n] = ((TEST_DIM, "eps_a"), res, dict(ds[n].attrs))
    keys = list(GRID_KEYS)
    for extra in ("e0", "test_id"):  # replicates (same keys, other ids) are told apart by their ids
        if len(set(test_key_table(ds, keys))) < ds.sizes[TEST_DIM]:
            keys.append(extra)
    g = xr.Dataset(out, coords={"eps_a": ("eps_a", axis, cf_attrs("eps_a"))})
    g = g.assign_coords({k: (TEST_DIM, np.asarray(ds[k].values)) for k in keys})
    g = g.set_index({TEST_DIM: keys}).unstack(TEST_DIM)  # type: ignore[dict-item]  # xarray's stub wants one name
    g = g.transpose(*keys, "eps_a")
    for k in keys:
        g[k].attrs = cf_attrs(k) if k in variables() else dict(ds[k].attrs)
    g.attrs = dict(ds.attrs)
    return g


# --------------------------------------------------------------------------------------------
# derived groups: critical states, fits, calibrations, comparisons
# --------------------------------------------------------------------------------------------
#: group attribute naming the kind of a derived group (a key of the groups registry)
KIND_ATTR = "triaxds_kind"
#: dtype names of the registry -> numpy dtype kinds accepted
_DTYPE_KINDS = {"float": "f", "int": "iu", "bool": "b", "str": "USO"}


@functools.cache
def load_group_registry() -> dict:
    """The registry of the derived groups (``data_schema/triaxds-1.0-groups.json``) as a dict.

    ``groups`` maps each kind (``critical_state``, ``fit_M``, ``fit_csl``, ``fit_grading_law``,
    ``fit_csl_joint``, ``fit_csl_comparison``, ``calibration``, ``comparison``) to its conventional
    ``path``, ``dimensions`` and ``variables`` (dims, dtype, units, long_name, ``required``);
    ``quantities`` holds the units and long_name of every fitted parameter, from which the
    ``<p>``, ``<p>_stderr`` and ``<p>_determined`` variables of a group's ``parameters`` are made.
    """
    with open(_registry_path(f"{SCHEMA_VERSION}-groups.json"), encoding="utf-8") as fh:
        reg = json.load(fh)
    if reg.get("schema") != SCHEMA_VERSION:  # pragma: no cover - packaging error
        raise SchemaError(f"group registry declares schema {reg.get('schema')!r}, expected {SCHEMA_VERSION!r}")
    return reg


def group_kinds() -> list[str]:
    """Kinds of derived groups the registry knows."""
    return list(load_group_registry()["groups"])


def quantity_attrs(name: str, *, stderr: bool = False) -> dict:
    """``units`` and ``long_name`` of a fitted parameter of the registry (``M``, ``e_ref`` ...), or of its
    standard error."""
    q = load_group_registry()["quantities"][name]
    if stderr:
        return {"units": q["units"], "long_name": f"standard error of {name}: {q['long_name']}"}
    return {"units": q["units"], "long_name": q["long_name"]}


@functools.cache
def group_variables(kind: str) -> dict[str, dict]:
    """Every variable of a derived group of kind ``kind``: name -> spec (dims, dtype, units, long_name,
    required, coordinate), with the parameter variables expanded from the quantities."""
    groups = load_group_registry()["groups"]
    if kind not in groups:
        raise SchemaError(f"unknown kind of group {kind!r} (known: {list(groups)})")
    g = groups[kind]
    out: dict[str, dict] = {}
    par = g.get("parameters")
    if par:
        dims = list(par["dims"])
        for n in par["names"]:
            out[n] = {"dims": dims, "dtype": "float", **quantity_attrs(n)}
            out[f"{n}_stderr"] = {"dims": dims, "dtype": "float", **quantity_attrs(n, stderr=True)}
        for n in list(par.get("determined", ())) + list(par.get("optional_determined", ())):
            out[f"{n}_determined"] = {
                "dims": dims, "dtype": "int", "units": "1",
                "long_name": f"{n} determined by the data (1) or not (0: outside the physical range, or standard "
                             "error above its magnitude)",
                "required": n in par.get("determined", ())}
    out.update({k: dict(v) for k, v in g["variables"].items()})
    for v in out.values():
        v.setdefault("required", True)
        v.setdefault("coordinate", False)
    return out


def kind_of(path: str, ds: xr.Dataset) -> str | None:
    """The registry kind of an archive group: its ``triaxds_kind`` attribute, else its conventional path
    (``/critical_state``, ``/fits/M`` ..., ``/calibration/<name>``, ``/comparison``); None for a group of
    tests or one the registry does not know."""
    kind = ds.attrs.get(KIND_ATTR)
    if kind:
        return str(kind)
    p = "/" + "/".join(x for x in str(path).split("/") if x)
    for k, g in load_group_registry()["groups"].items():
        if g["path"] == p or (g["path"].endswith("/<name>") and p.startswith(g["path"][: -len("<name>")])
                              and p.count("/") == g["path"].count("/")):
            return k
    return None


def _model_parameter_spec(ds: xr.Dataset) -> dict[str, dict]:
    """Units and long names of the parameters of the model a calibration group names (attribute ``model``)."""
    from .models.registry import get_model

    try:
        model = get_model(str(ds.attrs.get("model_source", ""))).from_dict(json.loads(str(ds.attrs["model"])))
    except (KeyError, ValueError, TypeError, AttributeError) as exc:
        raise SchemaError(f"calibration group: its model cannot be rebuilt from the attribute 'model' ({exc})") from None
    return type(model.params).spec()


def apply_group_cf(ds: xr.Dataset, kind: str) -> xr.Dataset:
    """``ds`` with the attribute ``triaxds_kind = kind`` and the ``units`` and ``long_name`` of every
    registered variable from the registry (other attributes are kept; a variable without units in the
    registry gets none).  The model parameters of a calibration get theirs from the model's parameter
    registry (:meth:`triaxds.models.params.Parameters.spec`)."""
    spec = group_variables(kind)
    ds = ds.copy()
    ds.attrs[KIND_ATTR] = kind
    extra: dict[str, dict] = {}
    if load_group_registry()["groups"][kind].get("model_parameters"):
        for k, s in _model_parameter_spec(ds).items():
            extra[k] = {"units": s["units"], "long_name": s["long_name"]}
            extra[f"{k}_stderr"] = {"units": s["units"], "long_name": f"standard error of the {s['long_name']}"}
            extra[f"{k}_initial"] = {"units": s["units"], "long_name": f"starting value of the {s['long_name']}"}
    for name in ds.variables:
        key = str(name)
        sv = spec.get(key) or extra.get(key)
        if sv is None:
            continue
        attrs = dict(ds[name].attrs)
        attrs["long_name"] = sv["long_name"]
        if sv.get("units") is None:
            attrs.pop("units", None)
        else:
            attrs["units"] = sv["units"]
        ds[name].attrs = attrs
    return ds


def validate_group(ds: xr.Dataset, kind: str | None = None, *, source: str | None = None) -> xr.Dataset:
    """Check a derived group against the registry; raise :class:`SchemaError` listing every violation.

    Checked: a known kind (``kind`` or the attribute ``triaxds_kind``), the required variables, no
    variable the registry does not know (a calibration's model parameters, with ``_stderr`` and
    ``_initial``, are known from the model), dimensions, dtype, ``units`` and ``long_name`` equal to the
    registry's; for a group of per-test results (critical states, comparisons) the per-test coordinates
    of the tests schema with their canonical units.  Returns ``ds``.
    """
    kind = kind or ds.attrs.get(KIND_ATTR)
    if not kind:
        raise SchemaError("derived group without a kind (attribute 'triaxds_kind')", source)
    groups = load_group_registry()["groups"]
    if kind not in groups:
        raise SchemaError(f"unknown kind of group {kind!r} (known: {list(groups)})", source)
    g = groups[kind]
    spec = group_variables(str(kind))
    v: list[str] = []
    extra: dict[str, dict] = {}
    if g.get("model_parameters"):
        try:
            for k, s in _model_parameter_spec(ds).items():
                for suffix, long in (("", s["long_name"]), ("_stderr", f"standard error of the {s['long_name']}"),
                                     ("_initial", f"starting value of the {s['long_name']}")):
                    extra[k + suffix] = {"dims": [], "dtype": "float", "units": s["units"], "long_name": long,
                                         "required": False, "coordinate": False}
        except SchemaError as exc:
            v.append(str(exc))
    tests_reg = variables()
    for name in ds.variables:
        key = str(name)
        sv = spec.get(key) or extra.get(key)
        if sv is None and g.get("test_coordinates") and ds[name].dims == (TEST_DIM,) and name in ds.coords:
            if key == TEST_DIM or key not in tests_reg:
                continue  # the test index, or a further per-test coordinate of the tests (kept as it came)
            sv = {"dims": [TEST_DIM], "dtype": tests_reg[key]["dtype"], "units": tests_reg[key].get("units"),
                  "long_name": tests_reg[key]["long_name"]}
        if sv is None:
            v.append(f"'{key}' is not a variable of a {kind} group (data_schema/{SCHEMA_VERSION}-groups.json)")
            continue
        da = ds[name]
        if list(da.dims) != list(sv["dims"]):
            v.append(f"'{key}' has dimensions {da.dims}, expected {tuple(sv['dims'])}")
        if da.dtype.kind not in _DTYPE_KINDS[sv["dtype"]] and not (sv["dtype"] == "float" and da.dtype.kind in "iu"):
            v.append(f"'{key}' must be {sv['dtype']}, found dtype {da.dtype}")
        units = da.attrs.get("units")
        if sv.get("units") is not None and str(units) != sv["units"]:
            v.append(f"'{key}' has units {units!r}, expected {sv['units']!r}")
        if key != TEST_DIM and da.attrs.get("long_name") != sv["long_name"]:
            v.append(f"'{key}' has long_name {da.attrs.get('long_name')!r}, expected {sv['long_name']!r}")
    for key, sv in spec.items():
        if sv["required"] and key not in ds.variables:
            v.append(f"missing {'coordinate' if sv['coordinate'] else 'variable'} '{key}' of a {kind} group")
    if v:
        raise SchemaError(v, source)
    return ds
