"""Element-test drivers: loading programmes and the simulation of a dataset's tests.

Loading programmes (strain controlled, compression positive, kPa):

* ``"drained"``   -- triaxial compression at constant cell pressure (d sigma_r = 0, so dq/dp' = 3);
* ``"undrained"`` -- triaxial compression at constant volume (d eps_v = 0); the excess pore pressure is
  ``u = p - p'`` with ``p`` the total mean stress of the drained-equivalent path (cell pressure
  constant: ``p = confinement + q/3``);
* ``"isotropic"`` -- isotropic compression (eps_r = eps_a, q = 0), from p' = confinement;
* ``"constant_p"`` -- triaxial compression at constant mean effective stress.

:func:`test_programme` builds a schema dataset of tests without samples; :func:`simulate` runs every
test of a dataset through a model (any object that follows :class:`triaxds.models.protocol.TriaxialModel`)
and returns the simulated tests in the same schema.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable

import numpy as np
import xarray as xr

from .exceptions import ModelError, SchemaError, TriaxdsError
from .models.protocol import (  # noqa: F401  (LOADINGS: the programmes simulate runs)
    LOADINGS,
    check_result,
    flag_message,
    flag_out_of_range,
)
from .schema import STEP_DIM, TEST_DIM, apply_cf, build_tests, validate

#: axial strain range simulated when a test gives none [1]
DEFAULT_EPS_MAX = 0.3
#: strain increments per test used by :func:`simulate` unless told otherwise
DEFAULT_INCREMENTS = 2000
_OUTPUTS = ("eps_a", "eps_v", "q", "p", "e", "u")


# ---------------------------------------------------------------------------------------------
# loading programmes as datasets
# ---------------------------------------------------------------------------------------------
def test_programme(*, material, Cu, confinement, e0, drainage="drained", eps_max=None,
                   source: str = "programme", test_id=None) -> xr.Dataset:
    """A schema dataset of tests without samples: a loading programme to :func:`simulate`.

    Arguments broadcast like numpy: scalars repeat, arrays of equal length pair element-wise
    (``Cu=[1, 2, 5], confinement=100`` gives three tests).

    Parameters
    ----------
    material : str or sequence of str
    Cu : coefficient of uniformity [1]
    confinement : effective confining stress at the start of shearing [kPa]
    e0 : void ratio at the start of shearing [1]
    drainage : ``"drained"`` or ``"undrained"``
    eps_max : axial strain at the end of the test [1], optional (stored as the per-test
        coordinate ``eps_max``; :func:`simulate` uses 0.3 where it is absent)
    source : value of the ``source`` coordinate (default ``"programme"``)
    test_id : optional identifiers (default generated from the keys)

    Returns
    -------
    xarray.Dataset with ``test`` entries and zero ``step`` samples.

    Raises
    ------
    SchemaError
        arrays of different lengths, unknown drainage, invalid values.
    """
    cols = {"material": material, "Cu": Cu, "confinement": confinement, "e0": e0, "drainage": drainage,
            "source": source}
    if eps_max is not None:
        cols["eps_max"] = eps_max
    if test_id is not None:
        cols["test_id"] = test_id
    arrays = {}
    for k, v in cols.items():
        a = np.asarray(v, dtype=object if k in ("material", "drainage", "source", "test_id") else float) \
            if not isinstance(v, str) else np.asarray(v, dtype=object)
        if a.ndim > 1:
            raise SchemaError(f"test_programme: '{k}' must be a scalar or a 1-D sequence, got shape {a.shape}")
        arrays[k] = a
    lengths = {k: a.size for k, a in arrays.items() if a.ndim == 1}
    sizes = set(lengths.values()) - {1}
    if len(sizes) > 1:
        raise SchemaError("test_programme: arrays of different lengths cannot be paired: "
                          + ", ".join(f"{k} has {n}" for k, n in lengths.items() if n != 1))
    n = sizes.pop() if sizes else 1
    for k, a in arrays.items():
        if a.size == 0:
            raise SchemaError(f"test_programme: '{k}' is empty")
        arrays[k] = np.broadcast_to(a.reshape(-1) if a.ndim else a, (n,))
    bad = sorted({str(d) for d in arrays["drainage"]} - {"drained", "undrained"})
    if bad:
        raise SchemaError(f"test_programme: drainage {bad} not allowed (use 'drained' or 'undrained')")
    if "eps_max" in arrays and not (np.all(arrays["eps_max"] > 0) and np.all(arrays["eps_max"] <= 1.0)):
        raise SchemaError("test_programme: 'eps_max' must be in (0, 1]")
    tests = []
    for i in range(n):
        t: dict = {k: (str(a[i]) if a.dtype == object else float(a[i])) for k, a in arrays.items()}
        t["eps_a"] = np.empty(0)
        tests.append(t)
    return build_tests(tests, attrs={"title": "triaxds loading programme"})


# not a pytest test, although its name starts with "test" (tests import it by name)
test_programme.__test__ = False  # type: ignore[attr-defined]


# ---------------------------------------------------------------------------------------------
# simulation
# ---------------------------------------------------------------------------------------------
def _model_for(model, material: str):
    """The model that covers ``material`` (a single model or a mapping material -> model)."""
    from .presets import canonical_material

    key = canonical_material(material)
    if isinstance(model, dict):
        table = {canonical_material(k): m for k, m in model.items()}
        if key not in table:
            raise ModelError(f"no model parameters for material {material!r} (models given for {sorted(table)})")
        return table[key]
    own = getattr(model, "material", None)
    if own is not None and canonical_material(own) != key:
        raise ModelError(f"{getattr(model, 'source', type(model).__name__)} has parameters for material {own!r}, "
                         f"not for {material!r}; pass a mapping {{material: model}} to simulate several materials")
    return model


def _eps_max_of_tests(ds: xr.Dataset, default: float) -> np.ndarray:
    """Strain range of every test: its largest recorded eps_a (> 0), else its ``eps_max``, else ``default``."""
    n = ds.sizes[TEST_DIM]
    em = np.full(n, float(default))
    if "eps_max" in ds.variables:
        v = np.asarray(ds["eps_max"].values, dtype=float)
        ok = np.isfinite(v) & (v > 0)
        em[ok] = v[ok]
    if "eps_a" in ds.data_vars and ds.sizes.get(STEP_DIM, 0) > 0:
        a = np.asarray(ds["eps_a"].transpose(TEST_DIM, STEP_DIM).values, dtype=float)
        mx = np.max(np.where(np.isfinite(a), a, -np.inf), axis=1)
        ok = mx > 0
        em[ok] = mx[ok]
    return em


def simulate(model, like: xr.Dataset, *, n_increments: int = DEFAULT_INCREMENTS, eps_max=None,
             record_every: int = 1, progress: bool = False, **opts) -> xr.Dataset:
    """Simulate every test of a dataset with a model; return the simulated tests in the schema.

    For each test of ``like`` the programme is its material, Cu, confinement (p'0), drainage, e0 and
    strain range: the largest recorded ``eps_a`` when the test has samples, else its ``eps_max``
    coordinate, else ``eps_max`` (argument) or 0.3.  Tests are grouped by model and drainage and each
    group is integrated in one ``model.integrate_batch`` call, whose (test, step) arrays become the
    dataset's variables as they are (several groups: copied once into their rows).

    Parameters
    ----------
    model : a model (:class:`~triaxds.models.protocol.TriaxialModel`: ``ModelCu``, ``ModelIg``, ...) or a
        mapping ``material -> model``.  A model whose ``material`` is set only simulates tests of that material.
    like : schema dataset (with or without samples; e.g. from :func:`test_programme` or an archive)
    n_increments : strain increments per test
    eps_max : default axial strain range [1] for tests that give none (default 0.3)
    record_every : keep every k-th increment (it must divide ``n_increments``):
        ``n_increments / record_every + 1`` samples a test, for large programmes; the integration uses every
        increment
    progress : show a tqdm bar over the batches
    **opts : passed to ``integrate_batch`` (e.g. ``errors="raise"``: a liquefied or failed test raises
        instead of being flagged)

    Returns
    -------
    xarray.Dataset
        Schema dataset, ``source = model.source``, one test per test of ``like`` (tests that differ
        only by their source are simulated once), samples ``eps_a, eps_v, q, p, e, u``; a test the model
        flagged (liquefied, failed, or run away out of the schema's range, e.g. p' above 1e5 kPa:
        :func:`triaxds.models.protocol.flag_out_of_range`) has NaN samples after its end, and the other
        tests are kept.  Attributes ``model`` (JSON of
        ``model.to_dict()``, called once per model), ``integration`` (JSON of the settings and, per batch,
        the ``status`` and ``messages`` of every test), ``model_source`` and ``like_title``.

    Raises
    ------
    ModelError
        a test without e0, a material the model has no parameters for, a failed integration with
        ``errors="raise"``, a ``record_every`` that does not divide ``n_increments``.
    """
    validate(like)
    n_inc = int(n_increments)
    if n_inc < 1:
        raise ModelError(f"n_increments must be >= 1, got {n_increments}")
    rec = int(record_every)
    if rec < 1 or n_inc % rec:
        raise ModelError(f"record_every={record_every} must divide the {n_inc} increments")
    default = DEFAULT_EPS_MAX if eps_max is None else float(eps_max)
    mat = np.asarray(like["material"].values).astype(str)
    drn = np.asarray(like["drainage"].values).astype(str)
    cu = np.asarray(like["Cu"].values, dtype=float)
    p0 = np.asarray(like["confinement"].values, dtype=float)
    e0 = np.asarray(like["e0"].values, dtype=float)
    ids = np.asarray(like["test_id"].values).astype(str)
    emax = _eps_max_of_tests(like, default)
    bad = np.flatnonzero(~np.isfinite(e0))
    if bad.size:
        raise ModelError(f"test {ids[bad[0]]!r}: e0 is NaN; a model needs the void ratio at the start of shearing")
    # tests that differ only by source (data and DEM of the same programme) are simulated once
    keys: dict = {}
    for i, k in enumerate(zip(mat.tolist(), (f"{x:.9g}" for x in cu), (f"{x:.9g}" for x in p0), drn.tolist(),
                              (f"{x:.9g}" for x in e0))):
        j = keys.setdefault(k, i)
        if j != i:
            emax[j] = max(emax[j], emax[i])
    keep = np.array(sorted(keys.values()), dtype=np.int64)
    # the model of each material, resolved once per material
    by_material = {m_: _model_for(model, m_) for m_ in dict.fromkeys(mat[keep].tolist())}
    models = list({id(m_): m_ for m_ in by_material.values()}.values())
    index = {id(m_): j for j, m_ in enumerate(models)}
    model_of = np.array([index[id(by_material[m_])] for m_ in mat[keep].tolist()], dtype=np.int64)
    groups: dict = {}
    for r, key in enumerate(zip(model_of.tolist(), drn[keep].tolist())):
        groups.setdefault(key, []).append(r)
    it: Iterable = groups.items()
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(list(it), desc="simulate", unit="batch")
    arrays: dict[str, np.ndarray] = {}
    infos = []
    single = len(groups) == 1
    for (mj, loading), rows in it:
        m = models[mj]
        rows_a = np.asarray(rows, dtype=np.int64)
        idx = keep[rows_a]
        try:
            out = m.integrate_batch(loading, Cu=cu[idx], confinement=p0[idx], e0=e0[idx], eps_max=emax[idx],
                                    n_increments=n_inc, record_every=rec, **opts)
        except TriaxdsError as exc:
            raise type(exc)(f"{m.source}, {loading} tests {ids[idx].tolist()}: {exc}") from None
        check_result(out, idx.size, m.source)
        # a specimen that ran away (p' = 1e9 kPa) is flagged and cut, not allowed to fail the batch
        ran_away = flag_out_of_range(out, m.source, loading, cu[idx], p0[idx], e0[idx],
                                     errors=str(opts.get("errors", "flag")))
        if ran_away:
            warnings.warn(flag_message(m.source, loading, out["status"], out["info"]["messages"], cu[idx], p0[idx],
                                       e0[idx]), RuntimeWarning, stacklevel=2)
        for name in _OUTPUTS:
            a = np.asarray(out[name], dtype=float)
            if single:
                arrays[name] = a                       # the kernel's array is the dataset's variable
                continue
            if name not in arrays or arrays[name].shape[1] < a.shape[1]:
                grown = np.full((keep.size, a.shape[1]), np.nan)
                if name in arrays:
                    grown[:, :arrays[name].shape[1]] = arrays[name]
                arrays[name] = grown
            arrays[name][rows_a, :a.shape[1]] = a
        info = dict(out["info"])
        infos.append({"source": m.source, "loading": loading, "tests": ids[idx].tolist(),
                      "status": [str(s) for s in out["status"]],
                      **{k: v for k, v in info.items() if _jsonable(v)}})
    sources = sorted({m_.source for m_ in models})
    source = sources[0] if len(sources) == 1 else "+".join(sources)
    src_of = np.array([m_.source for m_ in models], dtype=str)[model_of]
    model_dicts: dict = {}
    for m_ in models:                                  # to_dict() once per model
        mkey = (m_.source if len(sources) == 1 and not isinstance(model, dict)
               else f"{getattr(m_, 'material', None)}:{m_.source}")
        if mkey not in model_dicts:
            model_dicts[mkey] = m_.to_dict()
    attrs = {
        "title": f"{source} simulations",
        "source": source,
        "model_source": source,
        "model": json.dumps(model_dicts[next(iter(model_dicts))] if len(model_dicts) == 1 else model_dicts),
        "integration": json.dumps({"n_increments": n_inc, "record_every": rec, "default_eps_max": default,
                                   "options": {k: v for k, v in opts.items() if _jsonable(v)},
                                   "batches": infos}, default=_plain),
        "like_title": str(like.attrs.get("title", "")),
    }
    coords = {
        "test_id": (TEST_DIM, np.char.add(np.char.add(ids[keep], ":"), src_of)),
        "material": (TEST_DIM, mat[keep]),
        "source": (TEST_DIM, src_of),
        "Cu": (TEST_DIM, cu[keep]),
        "confinement": (TEST_DIM, p0[keep]),
        "drainage": (TEST_DIM, drn[keep]),
        "e0": (TEST_DIM, e0[keep]),
    }
    data = {k: ((TEST_DIM, STEP_DIM), arrays[k]) for k in _OUTPUTS if k in arrays}
    return validate(apply_cf(xr.Dataset(data, coords=coords, attrs=attrs)))


def _plain(o):
    return o.tolist() if hasattr(o, "tolist") else str(o)


def _jsonable(v) -> bool:
    try:
        json.dumps(v, default=_plain)
        return True
    except (TypeError, ValueError):
        return False


# ---------------------------------------------------------------------------------------------
# single programmes as arrays (isotropic and constant-p compression are not schema tests)
# ---------------------------------------------------------------------------------------------
def _run(model, loading, Cu, confinement, e0, eps_max, n_increments, **opts) -> dict:
    return model.integrate_batch(loading, Cu=Cu, confinement=confinement, e0=e0, eps_max=eps_max,
                                 n_increments=n_increments, **opts)


def drained_compression(model, *, Cu, confinement, e0, eps_max=DEFAULT_EPS_MAX, n_increments=DEFAULT_INCREMENTS,
                        **opts) -> dict:
    """Drained triaxial compression (constant cell pressure, strain controlled): arrays (n, n_increments+1)."""
    return _run(model, "drained", Cu, confinement, e0, eps_max, n_increments, **opts)


def undrained_compression(model, *, Cu, confinement, e0, eps_max=DEFAULT_EPS_MAX,
                          n_increments=DEFAULT_INCREMENTS, **opts) -> dict:
    """Undrained triaxial compression (constant volume); ``u`` = total minus effective mean stress."""
    return _run(model, "undrained", Cu, confinement, e0, eps_max, n_increments, **opts)


def isotropic_compression(model, *, Cu, confinement, e0, eps_max=0.01, n_increments=DEFAULT_INCREMENTS,
                          **opts) -> dict:
    """Isotropic compression from p' = confinement (eps_r = eps_a, so eps_v = 3 eps_a up to 3 eps_max)."""
    return _run(model, "isotropic", Cu, confinement, e0, eps_max, n_increments, **opts)


def constant_p_compression(model, *, Cu, confinement, e0, eps_max=DEFAULT_EPS_MAX,
                           n_increments=DEFAULT_INCREMENTS, **opts) -> dict:
    """Triaxial compression at constant mean effective stress p' = confinement."""
    return _run(model, "constant_p", Cu, confinement, e0, eps_max, n_increments, **opts)
