"""Run one DEM specimen/test in YADE (subprocess) and return a triaxds schema dataset.

The YADE side is :mod:`triaxds.dem.yade_script` (run by ``yade -n -x``, system python, no triaxds).
The parent writes a JSON job, starts YADE with a wall-clock limit, and reads JSON/CSV results; engine
failures (YADE missing, crash, timeout, no equilibrium) raise :class:`~triaxds.exceptions.DEMError`
carrying the tail of the engine log.  YADE writes every output under a temporary name and renames it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from ..exceptions import DEMError
from ..schema import build_tests
from .spec import TestSpec

SCRIPT = Path(__file__).with_name("yade_script.py")
MATERIAL = "DEM spheres"
SOURCE = "DEM"
#: exit codes of the YADE script
_CODES = {3: "no equilibrium", 4: "wall-clock limit", 5: "bad job"}


def _tail(path: Path, n: int = 25) -> str:
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except OSError:
        return "(no engine log)"
    return "\n".join(lines[-n:])


def engine_job(spec: TestSpec) -> dict:
    """The flat dict the YADE script reads: the spec plus the derived grading (diameters [m], d50)."""
    g = spec.grading_summary()
    job = spec.to_dict()
    job.update({"_diameters": spec.diameters().tolist(), "_d50": g["d50"], "_rho_eff": g["rho_eff"],
                "e_generation": spec.e_generation_used,
                "mu_ini": spec.mu_ini_guess if spec.e0 is not None else spec.mu_ini})
    return job


def call_yade(mode: str, spec: TestSpec, out_dir: Path, *, state: str | None = None,
              timeout_s: float | None = None) -> dict:
    """Run the YADE script in ``mode`` ('prepare' or 'test'); return its JSON result."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    job = {"mode": mode, "spec": engine_job(spec), "out_dir": str(out_dir), "state": state}
    job_path = out_dir / f"{mode}_job.json"
    job_path.write_text(json.dumps(job))
    log_path = out_dir / f"{mode}.log"
    limit = float(timeout_s if timeout_s is not None else spec.timeout_s)
    job["spec"]["timeout_s"] = limit
    job_path.write_text(json.dumps(job))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [spec.yade, "-n", "-j1", "-x", str(SCRIPT), str(job_path)]
    grace = min(60.0, max(2.0, 0.5 * limit))
    t0 = time.time()
    with open(log_path, "w") as log:
        try:
            # the script watches the clock itself (exit 4); the subprocess limit is the backstop
            proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=out_dir,
                                  timeout=limit + grace)
        except FileNotFoundError:
            raise DEMError(f"DEM engine not found: {spec.yade!r} (install YADE, e.g. apt-get install yade, "
                           f"or set TestSpec.yade)") from None
        except PermissionError:
            raise DEMError(f"DEM engine {spec.yade!r} is not executable") from None
        except subprocess.TimeoutExpired:
            raise DEMError(f"YADE {mode} of {spec.test_id()} exceeded {limit + grace:.0f} s; engine log tail:\n"
                           + _tail(log_path)) from None
    res_path = out_dir / f"{mode}.json"
    if proc.returncode != 0 or not res_path.exists():
        why = _CODES.get(proc.returncode, f"exit status {proc.returncode}")
        raise DEMError(f"YADE {mode} of {spec.test_id()} failed ({why}) after {time.time() - t0:.0f} s; "
                       f"engine log tail:\n" + _tail(log_path))
    res = json.loads(res_path.read_text())
    res["log_tail"] = _tail(log_path, 12)
    return res


def prepare(spec: TestSpec, cache_dir=None, *, timeout_s: float | None = None) -> dict:
    """Prepare (or fetch from ``cache_dir``) the specimen of ``spec`` at p_initial, friction restored.

    Returns the preparation record (``state`` = path of the saved YADE specimen, ``mu_ini``, trials ...).
    """
    if cache_dir is None:
        raise DEMError("prepare: a cache_dir is needed to keep the prepared specimen")
    pdir = Path(cache_dir) / "prep" / spec.preparation_key()
    done = pdir / "prepare.json"
    if done.exists():
        rec = json.loads(done.read_text())
        if Path(rec["state"]).exists():
            return rec
    tmp = Path(tempfile.mkdtemp(prefix="prep_", dir=Path(cache_dir)))
    try:
        rec = call_yade("prepare", spec, tmp, timeout_s=timeout_s)
        # move the finished preparation into place (rename of a complete folder)
        if pdir.exists():
            shutil.rmtree(pdir)
        pdir.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, pdir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    rec["state"] = str(pdir / "prepared.yade.gz")
    (pdir / "prepare.json").write_text(json.dumps(rec))
    return rec


def run(spec: TestSpec, cache_dir=None, *, keep_files: bool = False) -> xr.Dataset:
    """Prepare the specimen of ``spec`` and run its drained triaxial test; return a schema dataset.

    ``cache_dir`` keeps the prepared specimen (reused by tests that differ only in the test stage);
    without it a temporary folder is used and removed.
    """
    t0 = time.time()
    own = cache_dir is None
    cache = Path(tempfile.mkdtemp(prefix="triaxds_dem_")) if own else Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    try:
        prep = prepare(spec, cache, timeout_s=spec.timeout_s)
        left = spec.timeout_s - (time.time() - t0)
        if left <= 0:
            raise DEMError(f"{spec.test_id()}: timeout of {spec.timeout_s:.0f} s used up by the preparation")
        tdir = Path(tempfile.mkdtemp(prefix="test_", dir=cache))
        try:
            res = call_yade("test", spec, tdir, state=prep["state"], timeout_s=left)
            rec = pd.read_csv(tdir / "records.csv")
        finally:
            if not keep_files:
                shutil.rmtree(tdir, ignore_errors=True)
        return to_dataset(spec, prep, res, rec, wall_time_s=time.time() - t0)
    finally:
        if own:
            shutil.rmtree(cache, ignore_errors=True)


def _test_dict(spec: TestSpec, prep: dict, res: dict, rec: pd.DataFrame) -> dict:
    g = spec.grading_summary()
    e0 = float(res["e0"])
    return {
        "test_id": spec.test_id(), "material": MATERIAL, "source": SOURCE, "Cu": round(g["Cu_measured"], 4),
        "confinement": float(spec.confinement), "drainage": spec.drainage, "e0": e0,
        "eps_a": rec["eps_a"].to_numpy(), "eps_v": rec["eps_v"].to_numpy(), "q": rec["q"].to_numpy(),
        "p": rec["p"].to_numpy(), "e": rec["e"].to_numpy(),
        "coordination_number": rec["coordination_number"].to_numpy(),
        "unbalanced_force_ratio": rec["unbalanced_force_ratio"].to_numpy(),
        "inertial_number": rec["inertial_number"].to_numpy(),
        "sigma_lateral": 0.5 * (rec["sigma_x"].to_numpy() + rec["sigma_z"].to_numpy()),
        "sigma_axial": rec["sigma_y"].to_numpy(),
        "sigma_top_yade": rec["sigma_top_yade"].to_numpy(),
        "width": rec["width"].to_numpy(), "height": rec["height"].to_numpy(), "depth": rec["depth"].to_numpy(),
        # per-test extras
        "Cu_nominal": float(spec.Cu), "seed": int(spec.seed), "n_particles": int(res["n_particles"]),
        "mu_ini": float(prep["mu_ini"]),
        "e_calibration": float(prep["e_calibration"]) if prep.get("e_calibration") is not None else np.nan,
        "strain_rate": float(res["strain_rate"]),
        "inertial_number_max": float(spec.inertial_number_max),
        "dem_spec": json.dumps(spec.to_dict(), sort_keys=True),
        "dem_run": json.dumps({k: v for k, v in {**res, "preparation": prep}.items() if k != "log_tail"},
                              sort_keys=True, default=str),
    }


_EXTRA_ATTRS = {
    "sigma_lateral": {"units": "kPa", "long_name": "mean lateral wall stress (sigma_x + sigma_z) / 2"},
    "sigma_axial": {"units": "kPa", "long_name": "axial stress from the top and bottom wall forces"},
    "sigma_top_yade": {"units": "kPa", "long_name": "axial stress on the top wall as reported by YADE's "
                                                    "TriaxialStressController (independent check)"},
    "width": {"units": "m", "long_name": "specimen width between the inner wall faces (x)"},
    "height": {"units": "m", "long_name": "specimen height between the inner wall faces (y, axial)"},
    "depth": {"units": "m", "long_name": "specimen depth between the inner wall faces (z)"},
    "Cu_nominal": {"units": "1", "long_name": "nominal uniformity coefficient of the Talbot law (Eq. 2)"},
    "seed": {"units": "1", "long_name": "random seed of the specimen generation"},
    "n_particles": {"units": "1", "long_name": "number of spheres"},
    "mu_ini": {"units": "1", "long_name": "interparticle friction during the 15 kPa preparation"},
    "e_calibration": {"units": "1", "long_name": "void ratio at the calibration pressure after preparation"},
    "strain_rate": {"units": "s-1", "long_name": "axial strain rate of the shearing"},
    "inertial_number_max": {"units": "1", "long_name": "inertial-number cap of the strain rate"},
    "dem_spec": {"units": "1", "long_name": "TestSpec of the run (JSON)"},
    "dem_run": {"units": "1", "long_name": "engine record of the run: iterations, timings, preparation (JSON)"},
}


def finish(ds: xr.Dataset) -> xr.Dataset:
    for k, a in _EXTRA_ATTRS.items():
        if k in ds.variables:
            ds[k].attrs.update(a)
    return ds


def to_dataset(spec: TestSpec, prep: dict, res: dict, rec: pd.DataFrame, wall_time_s: float) -> xr.Dataset:
    """Wrap one run's records into a schema dataset (attrs: spec JSON, engine, e0, mu_ini, timings)."""
    g = spec.grading_summary()
    attrs = {
        "title": f"DEM drained triaxial test {spec.test_id()} (YADE)",
        "dem_spec": json.dumps(spec.to_dict(), sort_keys=True),
        "engine_version": res.get("engine_version", "YADE"),
        "e0_achieved": float(res["e0"]),
        "mu_ini": float(prep["mu_ini"]),
        "e_calibration": float(prep["e_calibration"]) if prep.get("e_calibration") is not None else float("nan"),
        "calibration_trials": json.dumps(prep.get("trials", [])),
        "wall_time_s": float(wall_time_s),
        "wall_time_test_s": float(res["wall_time_s"]),
        "wall_time_preparation_s": float(prep["wall_time_s"]),
        "iterations_test": int(res["iterations_shear"] + res["iterations_consolidation"]),
        "iterations_preparation": int(prep["iterations"]),
        "strain_rate": float(res["strain_rate"]),
        "strain_rate_cap": float(res["strain_rate_cap"]),
        "unbalanced_force_ratio_at_shear_start": float(res.get("unbalanced_start", float("nan"))),
        "inertial_number_max_recorded": float(np.nanmax(rec["inertial_number"].to_numpy()[1:]))
        if len(rec) > 1 else float("nan"),
        "grading": json.dumps(g),
        "contact_stiffness_convention": "entity stiffnesses of Table 2; contact stiffness = series combination "
                                        "(PFC3D linear model): sphere-sphere kn = kn/2, ks = ks/2",
        "mass_scaling": (f"spheres finer than {spec.mass_scaling_d:g} m weigh as much as a sphere of that size"
                         if spec.mass_scaling_d > 0 else "none"),
    }
    ds = build_tests([_test_dict(spec, prep, res, rec)], attrs=attrs)
    return finish(ds)
