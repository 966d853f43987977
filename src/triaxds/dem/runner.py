"""Run one DEM specimen/test in YADE (subprocess) and return a triaxds schema dataset.

The YADE side is :mod:`triaxds.dem.yade_script` (run by ``yade -n -x``, system python, no triaxds).
The parent writes a JSON job, starts YADE in its own process group with a parent-death signal (the
engine never outlives the process that started it), and reads JSON/CSV results.  Engine failures (YADE
missing, crash, iteration limit, no equilibrium, wall-clock backstop) raise
:class:`~triaxds.exceptions.DEMError` carrying the tail of the engine log.  YADE writes every output under
a temporary name and renames it; the temporary folders carry the host and pid of their owner, and the
next run on that host removes those of dead owners.

The engine is chosen by the caller (``yade=``), else ``$TRIAXDS_YADE``, else ``yade`` on the PATH, and
never by a specification file.
"""

from __future__ import annotations

import ctypes
import functools
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from ..exceptions import DEMError
from ..schema import build_tests, load_registry
from . import quasistatic
from .spec import ENGINE_ENV, TestSpec

SCRIPT = Path(__file__).with_name("yade_script.py")
MATERIAL = "DEM spheres"
SOURCE = "DEM"
#: exit codes of the YADE script
_CODES = {3: "no equilibrium", 4: "iteration limit", 5: "bad job", 9: "parent died"}
_HOST = re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname()) or "host"
_TMP_RE = re.compile(r"^(?:prep|test|triaxds_dem)-(?P<host>[A-Za-z0-9_]+)-(?P<pid>\d+)-")


# ------------------------------------------------------------------------------ engine and processes
def engine(yade: str | None = None) -> str:
    """The DEM engine to run: ``yade`` if given, else ``$TRIAXDS_YADE``, else ``yade`` on the PATH.

    Returns the resolved path; raises DEMError if it is missing or not executable.
    """
    name = yade or os.environ.get(ENGINE_ENV) or "yade"
    if os.sep in name:
        path = name
        if not os.path.exists(path):
            raise DEMError(
                f"DEM engine not found: {name!r} (install YADE, e.g. apt-get install yade, or set "
                f"${ENGINE_ENV} / --yade)"
            )
    else:
        found = shutil.which(name)
        if found is None:
            raise DEMError(
                f"DEM engine not found: {name!r} is not on the PATH (install YADE, e.g. apt-get "
                f"install yade, or set ${ENGINE_ENV} / --yade)"
            )
        path = found
    if os.path.isdir(path) or not os.access(path, os.X_OK):
        raise DEMError(f"DEM engine {path!r} is not executable")
    return os.path.abspath(path)


def _libc_prctl():
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return None


_PRCTL = _libc_prctl() if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1
_SETPRIV = shutil.which("setpriv") if sys.platform.startswith("linux") else None


def _pdeathsig():  # pragma: no cover - runs in the child between fork and exec
    if _PRCTL is not None:  # only installed as preexec_fn where prctl exists (_popen)
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _popen(cmd, **kw) -> subprocess.Popen:
    """Start ``cmd`` in its own process group, killed (SIGKILL) when this process dies (Linux prctl
    PR_SET_PDEATHSIG, through util-linux ``setpriv`` where available: no Python between fork and exec)."""
    kw["start_new_session"] = True
    if _SETPRIV:
        cmd = [_SETPRIV, "--pdeathsig", "KILL", "--"] + list(cmd)
    elif _PRCTL is not None:  # pragma: no cover - Linux without util-linux
        kw["preexec_fn"] = _pdeathsig
    return subprocess.Popen(cmd, **kw)


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:  # pragma: no cover
        pass


@contextmanager
def _terminate_cleanly():
    """SIGTERM raises SystemExit(143) in the main thread while a run is in progress, so that the engine's
    process group is killed and the temporary folders removed (``finally`` blocks run)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _mkdtemp(prefix: str, parent) -> Path:
    return Path(tempfile.mkdtemp(prefix=f"{prefix}-{_HOST}-{os.getpid()}-", dir=parent))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(folder) -> list[Path]:
    """Remove the temporary run folders in ``folder`` left by dead processes of this host.

    Folders are named ``{prep,test,triaxds_dem}-HOST-PID-*``; only those of this host whose PID is no
    longer alive are removed (other hosts may share the folder).  Returns the removed paths.
    """
    removed: list[Path] = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        m = _TMP_RE.match(p.name)
        if m and p.is_dir() and m.group("host") == _HOST and not _alive(int(m.group("pid"))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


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
    job.update(
        {
            "_diameters": spec.diameters().tolist(),
            "_d50": g["d50"],
            "_rho_eff": g["rho_eff"],
            "e_generation": spec.e_generation_used,
            "mu_ini": spec.mu_ini_guess if spec.e0 is not None else spec.mu_ini,
        }
    )
    return job


def call_yade(
    mode: str,
    spec: TestSpec,
    out_dir: Path,
    *,
    state: str | None = None,
    timeout_s: float | None = None,
    yade: str | None = None,
    threads: int = 1,
) -> dict:
    """Run the YADE script in ``mode`` ('prepare' or 'test'); return its JSON result.

    The engine runs in its own process group with a parent-death signal; it is killed (with its
    group) when the limit ``timeout_s`` (wall-clock backstop) passes or this call is interrupted.
    """
    exe = engine(yade)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    limit = float(timeout_s if timeout_s is not None else spec.timeout_s)
    job: dict[str, Any] = {
        "mode": mode,
        "spec": engine_job(spec),
        "out_dir": str(out_dir),
        "state": state,
        "parent_pid": os.getpid(),
    }
    job["spec"]["timeout_s"] = limit
    job_path = out_dir / f"{mode}_job.json"
    job_path.write_text(json.dumps(job))
    log_path = out_dir / f"{mode}.log"
    threads = max(1, int(threads))
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    cmd = [exe, "-n", f"-j{threads}", "-x", str(SCRIPT), str(job_path)]
    grace = min(60.0, max(2.0, 0.5 * limit))
    t0 = time.time()
    with open(log_path, "w") as log:
        proc = _popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=out_dir)
        try:
            rc = proc.wait(timeout=limit + grace)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            raise DEMError(
                f"YADE {mode} of {spec.test_id()} exceeded the wall-clock backstop of "
                f"{limit + grace:.0f} s; engine log tail:\n" + _tail(log_path)
            ) from None
        except BaseException:
            _kill_group(proc)
            raise
        finally:
            if proc.poll() is None:  # pragma: no cover - defensive
                _kill_group(proc)
    res_path = out_dir / f"{mode}.json"
    if rc != 0 or not res_path.exists():
        why = _CODES.get(rc, f"exit status {rc}")
        raise DEMError(
            f"YADE {mode} of {spec.test_id()} failed ({why}) after {time.time() - t0:.0f} s; "
            f"engine log tail:\n" + _tail(log_path)
        )
    res = json.loads(res_path.read_text())
    res["log_tail"] = _tail(log_path, 12)
    return res


def prepare(
    spec: TestSpec, cache_dir=None, *, timeout_s: float | None = None, yade: str | None = None, threads: int = 1
) -> dict:
    """Prepare (or fetch from ``cache_dir``) the specimen of ``spec`` at p_initial, friction restored.

    Returns the preparation record (``state`` = path of the saved YADE specimen, ``mu_ini``, trials ...).
    The record is found again by its key under ``cache_dir/prep``; paths are resolved against the cache
    folder, so a cache on a shared filesystem serves hosts that mount it elsewhere.
    """
    if cache_dir is None:
        raise DEMError("prepare: a cache_dir is needed to keep the prepared specimen")
    cache = Path(cache_dir)
    pdir = cache / "prep" / spec.preparation_key()
    done = pdir / "prepare.json"
    if done.exists() and (pdir / "prepared.yade.gz").exists():
        rec = json.loads(done.read_text())
        rec["state"] = str(pdir / "prepared.yade.gz")
        return rec
    cache.mkdir(parents=True, exist_ok=True)
    clean_stale(cache)
    tmp = _mkdtemp("prep", cache)
    try:
        rec = call_yade("prepare", spec, tmp, timeout_s=timeout_s, yade=yade, threads=threads)
        rec.pop("state", None)
        (tmp / "prepare.json").write_text(json.dumps(rec))
        pdir.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(tmp, pdir)  # a complete folder appears at once
        except OSError:
            if not (done.exists() and (pdir / "prepared.yade.gz").exists()):
                raise
            rec = json.loads(done.read_text())  # another worker finished the same preparation first
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    rec["state"] = str(pdir / "prepared.yade.gz")
    return rec


def run(
    spec: TestSpec, cache_dir=None, *, keep_files: bool = False, yade: str | None = None, threads: int = 1
) -> xr.Dataset:
    """Prepare the specimen of ``spec`` and run its drained triaxial test; return a schema dataset.

    Parameters
    ----------
    spec : the specimen and test
    cache_dir : folder keeping the prepared specimen (reused by tests that differ only in the test
        stage); without it a temporary folder is used and removed
    yade : the DEM engine (default ``$TRIAXDS_YADE``, else ``yade`` on the PATH)
    threads : YADE threads (``yade -jN``)
    """
    t0 = time.time()
    exe = engine(yade)
    own = cache_dir is None
    with _terminate_cleanly():
        if own:
            clean_stale(tempfile.gettempdir())
        cache = _mkdtemp("triaxds_dem", None) if own else Path(cache_dir)
        cache.mkdir(parents=True, exist_ok=True)
        try:
            prep = prepare(spec, cache, timeout_s=spec.timeout_s, yade=exe, threads=threads)
            left = spec.timeout_s - (time.time() - t0)
            if left <= 0:
                raise DEMError(f"{spec.test_id()}: timeout of {spec.timeout_s:.0f} s used up by the preparation")
            tdir = _mkdtemp("test", cache)
            try:
                res = call_yade("test", spec, tdir, state=prep["state"], timeout_s=left, yade=exe, threads=threads)
                rec = pd.read_csv(tdir / "records.csv")
            finally:
                if not keep_files:
                    shutil.rmtree(tdir, ignore_errors=True)
            return to_dataset(spec, prep, res, rec, wall_time_s=time.time() - t0)
        finally:
            if own:
                shutil.rmtree(cache, ignore_errors=True)


# ------------------------------------------------------------------------------ dataset
def _lateral(rec: pd.DataFrame, what: str) -> np.ndarray:
    return 0.5 * (rec[f"{what}_x"].to_numpy() + rec[f"{what}_z"].to_numpy())


def _test_dict(spec: TestSpec, prep: dict, res: dict, rec: pd.DataFrame) -> dict:
    g = spec.grading_summary()
    e0 = float(res["e0"])
    sa, sl = rec["sigma_y"].to_numpy(), _lateral(rec, "sigma")
    ca, cl = rec["sigma_contact_y"].to_numpy(), _lateral(rec, "sigma_contact")
    return {
        "test_id": spec.test_id(),
        "material": MATERIAL,
        "source": SOURCE,
        "Cu": float(spec.Cu),
        "confinement": float(spec.confinement),
        "drainage": spec.drainage,
        "e0": e0,
        "eps_a": rec["eps_a"].to_numpy(),
        "eps_v": rec["eps_v"].to_numpy(),
        "q": rec["q"].to_numpy(),
        "p": rec["p"].to_numpy(),
        "e": rec["e"].to_numpy(),
        "coordination_number": rec["coordination_number"].to_numpy(),
        "unbalanced_force_ratio": rec["unbalanced_force_ratio"].to_numpy(),
        "inertial_number": rec["inertial_number"].to_numpy(),
        "sigma_lateral": sl,
        "sigma_axial": sa,
        "sigma_top_yade": rec["sigma_top_yade"].to_numpy(),
        "sigma_contact_axial": ca,
        "sigma_contact_lateral": cl,
        "q_contact": ca - cl,
        "p_contact": (ca + 2.0 * cl) / 3.0,
        "sigma_unbalanced_axial": rec["sigma_unbalanced_y"].to_numpy(),
        "sigma_unbalanced_lateral": _lateral(rec, "sigma_unbalanced"),
        "kinetic_energy_ratio": rec["kinetic_energy_ratio"].to_numpy(),
        "e_interior": rec["e_interior"].to_numpy(),
        "width": rec["width"].to_numpy(),
        "height": rec["height"].to_numpy(),
        "depth": rec["depth"].to_numpy(),
        # per-test extras
        "Cu_measured": round(float(g["Cu_measured"]), 4),
        "Cu_nominal": float(spec.Cu),
        "boundary": spec.boundary,
        "seed": int(spec.seed),
        "n_particles": int(res["n_particles"]),
        "mu_ini": float(prep["mu_ini"]),
        "e_calibration": _e_calibration(prep),
        "strain_rate": float(res["strain_rate"]),
        "inertial_number_max": float(spec.inertial_number_max),
        "shear_damping": float(res["shear_damping"]),
        "damping_mode": str(res["damping_mode"]),
        "dem_spec": json.dumps(spec.to_dict(), sort_keys=True),
        "dem_run": json.dumps(
            {k: v for k, v in {**res, "preparation": prep}.items() if k != "log_tail"}, sort_keys=True, default=str
        ),
    }


@functools.cache
def dem_variable_attrs() -> dict[str, dict[str, str]]:
    """``units`` and ``long_name`` of the variables a DEM run adds to its tests group, from the registry
    (``dem_variables`` of ``data_schema/triaxds-1.1.json``; a variable without units gets none)."""
    spec = load_registry()["dem_variables"]["variables"]
    return {k: {a: v[a] for a in ("units", "long_name") if a in v} for k, v in spec.items()}


def _e_calibration(prep: dict) -> float:
    """Void ratio the preparation reached at the calibration pressure (NaN: no e0 target, no calibration)."""
    e = prep.get("e_calibration")
    return float(e) if e is not None else float("nan")


def finish(ds: xr.Dataset) -> xr.Dataset:
    """Attributes (units, long_name) of the DEM-specific variables of ``ds``."""
    for k, a in dem_variable_attrs().items():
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
        "e_calibration": _e_calibration(prep),
        "calibration_trials": json.dumps(prep.get("trials", [])),
        "wall_time_s": float(wall_time_s),
        "wall_time_test_s": float(res["wall_time_s"]),
        "wall_time_preparation_s": float(prep["wall_time_s"]),
        # engine CPU time (all its threads): the cost, whatever else the machine was doing
        "cpu_time_test_s": float(res.get("cpu_time_s", float("nan"))),
        "cpu_time_preparation_s": float(prep.get("cpu_time_s", float("nan"))),
        "iterations_test": int(res["iterations_shear"] + res["iterations_consolidation"]),
        "iterations_preparation": int(prep["iterations"]),
        "strain_rate": float(res["strain_rate"]),
        "strain_rate_cap": float(res["strain_rate_cap"]),
        "unbalanced_force_ratio_at_shear_start": float(res.get("unbalanced_start", float("nan"))),
        "inertial_number_max_recorded": float(np.nanmax(rec["inertial_number"].to_numpy()[1:]))
        if len(rec) > 1
        else float("nan"),
        "grading": json.dumps(g),
        "contact_stiffness_convention": "entity stiffnesses of Table 2; contact stiffness = series combination "
        "(PFC3D linear model): sphere-sphere kn = kn/2, ks = ks/2",
        "mass_scaling": (
            f"spheres finer than {spec.mass_scaling_d:g} m weigh as much as a sphere of that size"
            if spec.mass_scaling_d > 0
            else "none"
        ),
        "quasi_static_criteria": (
            f"final {100 * quasistatic.WINDOW:g} % of axial strain: wall and contact stresses "
            f"within {100 * quasistatic.STRESS_TOL:g} % (axial, lateral, eta), mean "
            f"unbalanced-force ratio <= {quasistatic.UNBALANCED_MAX:g}"
        ),
    }
    ds = build_tests([_test_dict(spec, prep, res, rec)], attrs=attrs)
    return finish(quasistatic.flag_tests(ds))


__all__ = [
    "MATERIAL",
    "SCRIPT",
    "SOURCE",
    "call_yade",
    "clean_stale",
    "dem_variable_attrs",
    "engine",
    "engine_job",
    "finish",
    "prepare",
    "run",
    "to_dataset",
]
