# -*- coding: utf-8 -*-
"""YADE driver script for triaxds DEM tests.  Runs INSIDE YADE (``yade -n -x yade_script.py JOB.json``),
with the system python: it must not import triaxds.  Input and output are plain JSON/CSV files.

Job keys: ``mode`` in {"prepare", "test"}, ``spec`` (TestSpec.to_dict()), ``out_dir``, ``state``
(prepared specimen for "test").  Every output is written to a temporary name then renamed, so an
interrupted run leaves nothing half-written.  Exit status 3 = specimen did not reach equilibrium,
4 = wall-clock limit, 5 = bad job.

Stages (Li et al., "Specimen Creation" and "Numerical Simulation Process"):
  prepare: Talbot sizes (from the parent) -> random loose cloud (radii x0.8, box at e_generation) ->
           radius expansion to the final sizes in the fixed box -> isotropic 15 kPa with friction mu_ini
           (contacts softened by prep_stiffness_factor for this low-pressure collapse only) -> friction
           0.5 -> stiffness ramped back to Table 2 -> (calibration) consolidation to p_cal, e measured.
           mu_ini is found by halving/doubling then regula falsi so that e(p_cal) = e0 within e0_tol;
           the 15 kPa specimen (mu = 0.5) of the best trial is saved.
  test:    load it -> isotropic consolidation to sigma_3 (equilibrium: unbalanced force ratio below
           calibration_unbalanced_tol, then on towards unbalanced_tol for at most consolidation_extra_iter
           iterations) -> drained shearing: top and bottom walls at a constant strain rate, the four
           lateral walls servo-controlled at sigma_3; a record every record_interval of axial strain.
"""
import json
import math
import os
import sys
import time

import numpy as np
from yade import utils
from yade.wrapper import *  # noqa: F401,F403

T_START = time.time()
try:
    from yade import config as _cfg
    ENGINE_VERSION = "YADE " + str(_cfg.version)
except Exception:  # noqa: BLE001
    ENGINE_VERSION = "YADE (unknown version)"
WALLS = 6  # ids 0..5: left, right, bottom, top, back, front (TriaxialStressController defaults); y is axial


class Stop(Exception):
    def __init__(self, code, msg):
        Exception.__init__(self, msg)
        self.code = code


def log(*a):
    print("[triaxds]", *a)
    sys.stdout.flush()


def atomic_write(path, text):
    tmp = path + ".tmp%d" % os.getpid()
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def check_clock(spec):
    if time.time() - T_START > spec["timeout_s"]:
        raise Stop(4, "wall-clock limit of %.0f s reached" % spec["timeout_s"])


# ----------------------------------------------------------------------------------------------
# specimen: the parent computes the diameters (triaxds.grading.talbot_diameters; triaxds is not
# importable here; the parent passes the diameters explicitly, this is only the consumer)
# ----------------------------------------------------------------------------------------------
def build_specimen(spec):
    d = np.asarray(spec["_diameters"], dtype=float)  # [m], from the parent (triaxds.grading)
    rng = np.random.RandomState(spec["seed"])
    c = spec
    rho = c["density"]
    vs = float(np.sum(np.pi / 6 * d ** 3))
    vbox = vs * (1.0 + spec["e_generation"])
    lx = (vbox / 2.0) ** (1.0 / 3.0)
    dims = np.array([lx, 2 * lx, lx])
    shrink = 0.8  # placement radii; the expansion brings them to the final sizes
    r = np.sort(d / 2.0)[::-1] * shrink
    pos = np.zeros((len(r), 3))
    placed = 0
    cell = 2 * r[0]
    grid = {}
    for i, ri in enumerate(r):
        if i % 100 == 0:
            check_clock(spec)
        for _ in range(20000):
            x = ri + rng.rand(3) * (dims - 2 * ri)
            key = tuple((x // cell).astype(int))
            ok = True
            cand = []
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        cand.extend(grid.get((key[0] + dx, key[1] + dy, key[2] + dz), ()))
            if cand:
                cand = np.asarray(cand)
                dist = np.linalg.norm(pos[cand] - x, axis=1)
                ok = bool(np.all(dist >= r[cand] + ri))
            if ok:
                pos[i] = x
                grid.setdefault(key, []).append(i)
                placed += 1
                break
        else:
            raise Stop(5, "could not place sphere %d of %d in the loose box" % (i, len(r)))
    # materials: linear contacts with constant entity stiffness k (PFC convention: contact stiffness =
    # series combination of the two entities).  FrictPhys gives kn = 2 E1R1 E2R2 / (E1R1 + E2R2), so a
    # per-sphere Young modulus E = k / (2 R) gives exactly the series value, whatever the radii.
    kn, ks, kw = c["kn"], c["ks"], c["kn_wall"]
    rref = 0.5 * spec["_d50"]
    wall_mat = O.materials.append(FrictMat(young=kw / (2 * rref), poisson=c["ks_wall"] / kw, frictionAngle=0.0,
                                           density=0.0, label="walls"))
    thick = 2 * r[0] / shrink
    mn, mx = Vector3(0, 0, 0), Vector3(*dims)
    O.bodies.append(utils.aabbWalls([mn, mx], thickness=thick, material=wall_mat))
    ds_ref = spec["mass_scaling_d"]  # [m]; 0 = no mass scaling
    for i, ri in enumerate(r):
        R = ri / shrink
        dens = rho
        if ds_ref > 0 and 2 * R < ds_ref:
            dens = rho * (ds_ref / (2 * R)) ** 3  # every sphere at least as heavy as a d_ref sphere
        m = O.materials.append(FrictMat(young=kn / (2 * R), poisson=ks / kn, frictionAngle=0.0, density=dens))
        O.bodies.append(utils.sphere(Vector3(*pos[i]), ri, material=m))
    return thick


def engines(spec, thick):
    c = spec
    triax = TriaxialStressController(
        thickness=thick, stressMask=7, internalCompaction=False, label="triax",
        max_vel=spec["max_vel"], stressDamping=spec["stress_damping"],
        goal1=0, goal2=0, goal3=0)
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                        [Ip2_FrictMat_FrictMat_FrictPhys()],
                        [Law2_ScGeom_FrictPhys_CundallStrack()]),
        GlobalStiffnessTimeStepper(active=1, timeStepUpdateInterval=100,
                                   timestepSafetyCoefficient=spec["timestep_safety"]),
        triax,
        NewtonIntegrator(damping=c["local_damping"], gravity=(0, 0, 0)),
    ]
    return triax


def set_friction(mu):
    utils.setContactFriction(math.atan(mu))


def solid_volume():
    return sum(4.0 / 3.0 * math.pi * b.shape.radius ** 3 for b in O.bodies if b.id >= WALLS)


def box_dims():
    # inner faces of the walls (centre +- thickness/2); same as TriaxialStressController width/height/depth
    t = triax.thickness
    p = [O.bodies[i].state.pos for i in range(WALLS)]
    return (p[1][0] - p[0][0] - t, p[3][1] - p[2][1] - t, p[5][2] - p[4][2] - t)


def wall_stresses():
    """sigma_x, sigma_y, sigma_z [Pa], compression positive: mean of the two opposite wall forces / area."""
    w, h, dpt = box_dims()
    f = [O.forces.f(i) for i in range(WALLS)]
    sx = 0.5 * (abs(f[0][0]) + abs(f[1][0])) / (h * dpt)
    sy = 0.5 * (abs(f[2][1]) + abs(f[3][1])) / (w * dpt)
    sz = 0.5 * (abs(f[4][2]) + abs(f[5][2])) / (w * h)
    return sx, sy, sz


def coordination():
    """Mechanical coordination number 2 N_c / N_spheres (sphere-sphere contacts; rattlers included).
    Counted in C++ (countReal, withBody): a Python loop over O.interactions would cost ~5 % of the run."""
    nc = O.interactions.countReal() - sum(len(O.interactions.withBody(w)) for w in range(WALLS))
    return 2.0 * nc / max(1, len(O.bodies) - WALLS)


def equilibrate(spec, goal_pa, tol, what, max_iter=None):
    """Servo all six walls to an isotropic stress goal_pa [Pa] until unbalancedForce() < tol and the
    three wall stresses are within spec['stress_tol'] of the goal."""
    triax.stressMask = 7
    triax.goal1 = triax.goal2 = triax.goal3 = -goal_pa
    max_iter = max_iter or spec["max_iter_equilibrium"]
    chunk = 200
    n = 0
    while True:
        O.run(chunk, True)
        n += chunk
        check_clock(spec)
        unb = utils.unbalancedForce()
        s = wall_stresses()
        err = max(abs(si - goal_pa) for si in s) / goal_pa
        if unb < tol and err < spec["stress_tol"]:
            log("%s: equilibrium after %d it, unbalanced %.2e, stress error %.3f" % (what, n, unb, err))
            return n
        if n % 20000 == 0:
            log("%s: %d iterations, unbalanced %.2e, stress error %.3f" % (what, n, unb, err))
        if n >= max_iter:
            raise Stop(3, "%s: no equilibrium after %d iterations (unbalanced force ratio %.3g, stress error %.3g, "
                       "goal %.0f Pa, stresses %s)" % (what, n, unb, err, goal_pa, ["%.0f" % x for x in s]))


def scale_stiffness(f):
    """Multiply every contact stiffness (materials and existing contacts) by f."""
    # the time step must follow at once (GlobalStiffnessTimeStepper updates only every 100 iterations)
    O.dt = O.dt / math.sqrt(f) if f > 1 else O.dt
    for m in O.materials:
        m.young *= f
    for i in O.interactions:
        if i.isReal:
            i.phys.kn *= f
            i.phys.ks *= f


def void_ratio(vs):
    w, h, d = box_dims()
    v = w * h * d
    return (v - vs) / vs


# ----------------------------------------------------------------------------------------------
def prepare(job):
    spec = job["spec"]
    out = job["out_dir"]
    thick = build_specimen(spec)
    global triax
    triax = engines(spec, thick)
    triax.dead = True  # walls fixed during the expansion
    vs = solid_volume()
    # radius expansion in the fixed box (walls still), frictionless, in small increments
    steps = 10
    for k in range(steps):
        fac = (1.0 / 0.8) ** (1.0 / steps)
        utils.growParticles(fac, updateMass=True, dynamicOnly=True)
        O.run(300, True)
        check_clock(spec)
    O.interactions.clear()  # refR of FrictPhys was set at the shrunk radii: rebuild every contact
    # masses from the (possibly mass-scaled) material density at the final radii
    for b in O.bodies:
        if b.id < WALLS:
            continue
        R = b.shape.radius
        dens = b.material.density
        b.state.mass = dens * 4.0 / 3.0 * math.pi * R ** 3
        b.state.inertia = Vector3(1, 1, 1) * 0.4 * b.state.mass * R ** 2
    vs = solid_volume()
    e_gen = void_ratio(vs)
    O.run(500, True)
    log("generated %d spheres, e_generation %.4f, dt %.3g" % (len(O.bodies) - WALLS, e_gen, O.dt))
    triax.dead = False
    # low-pressure stages with softened contacts (rigid limit either way: kn / (p d) >> 1e3), restored
    # before the friction switch; cuts the iterations of the slow 15 kPa collapse by 1/sqrt(soft)
    soft = spec["prep_stiffness_factor"]
    scale_stiffness(soft)
    loose = os.path.join(out, "loose.yade.gz")
    O.save(loose)
    p15 = spec["p_initial"] * 1e3
    pcal = spec["calibration_pressure"] * 1e3
    tol_cal = spec["calibration_unbalanced_tol"]
    target = spec["e0"]
    trials = []

    def trial(mu, save=None):
        O.load(loose)
        global triax
        triax = [e for e in O.engines if isinstance(e, TriaxialStressController)][0]
        set_friction(mu)
        n1 = equilibrate(spec, p15, tol_cal, "15 kPa, mu_ini=%.4f, stiffness x%g" % (mu, soft))
        set_friction(spec["friction"])
        n2 = equilibrate(spec, p15, tol_cal, "15 kPa, mu=0.5, stiffness x%g" % soft)
        # restore the stiffness with the frictional (locked) packing: only the overlaps change.  The
        # 1e-3 equilibrium is required at the test pressure (consolidation), not at this 15 kPa stage.
        if soft < 1.0:
            # geometric ramp (12 % per 250 iterations) with the walls servoing: no elastic shock
            nramp = max(1, int(round(math.log(1.0 / soft) / math.log(1.122))))
            f = (1.0 / soft) ** (1.0 / nramp)
            for _ in range(nramp):
                scale_stiffness(f)
                O.run(250, True)
                n2 += 250
            n2 += equilibrate(spec, p15, tol_cal, "15 kPa, mu=0.5, stiffness x1")
        if save:
            O.save(save)
        e15 = void_ratio(vs)
        if target is None:
            return e15, None
        n3 = equilibrate(spec, pcal, tol_cal, "%.0f kPa (calibration)" % (pcal / 1e3))
        e = void_ratio(vs)
        trials.append({"mu_ini": mu, "e_cal": e, "e15": e15, "iterations": n1 + n2 + n3})
        log("trial mu_ini=%.4f -> e(%.0f kPa)=%.4f" % (mu, pcal / 1e3, e))
        return e15, e

    state = os.path.join(out, "prepared.yade.gz")

    def cand(mu):
        return os.path.join(out, "cand_%.6f.yade.gz" % mu)
    mu_max = spec["mu_ini_max"]
    if target is None:
        mu = spec["friction"] if spec["mu_ini"] is None else spec["mu_ini"]
        trial(mu, save=state + ".tmp.yade.gz")
        mu_best, e_best = mu, None
    else:
        etol = spec["e0_tol"]
        mu = min(mu_max, max(1e-4, spec["mu_ini"] if spec["mu_ini"] is not None else 0.1))
        lo = hi = None  # (mu, e) with e < target / e > target ; e increases with mu_ini
        best = None
        prev_e = None
        for it in range(spec["max_calibration_trials"]):
            _, e = trial(mu, save=cand(mu))
            if best is None or abs(e - target) < abs(best[1] - target):
                best = (mu, e)
            if abs(e - target) <= etol:
                break
            if e < target:
                lo = (mu, e)
            else:
                hi = (mu, e)
            if lo and hi:
                # regula falsi in the bracket, guarded towards bisection
                m = lo[0] + (target - lo[1]) * (hi[0] - lo[0]) / (hi[1] - lo[1])
                a, b = sorted((lo[0], hi[0]))
                mu = min(max(m, a + 0.1 * (b - a)), b - 0.1 * (b - a))
            elif lo:
                if lo[0] >= mu_max:
                    break  # target looser than reachable with mu_ini_max
                mu = min(mu_max, lo[0] * 2.0)
            else:
                if hi[0] <= 1e-3 or (prev_e is not None and abs(prev_e - e) < etol):
                    break  # denser than reachable (e.g. wall layers of a small box): keep the densest
                mu = max(1e-3, hi[0] / 2.0)
            prev_e = e
        mu_best, e_best = best
        os.replace(cand(mu_best), state + ".tmp.yade.gz")
    for t in trials:
        if os.path.exists(cand(t["mu_ini"])):
            os.remove(cand(t["mu_ini"]))
    os.replace(state + ".tmp.yade.gz", state)
    os.remove(loose)
    res = {"mu_ini": mu_best, "e_calibration": e_best, "trials": trials, "n_particles": len(O.bodies) - WALLS,
           "e_generation": e_gen, "solid_volume": vs, "state": state, "iterations": O.iter,
           "wall_time_s": time.time() - T_START, "dt": O.dt,
           "engine_version": ENGINE_VERSION}
    atomic_write(os.path.join(out, "prepare.json"), json.dumps(res))


def test(job):
    spec = job["spec"]
    out = job["out_dir"]
    O.load(job["state"])
    global triax
    triax = [e for e in O.engines if isinstance(e, TriaxialStressController)][0]
    triax.max_vel = spec["max_vel"]
    triax.stressDamping = spec["stress_damping"]
    vs = solid_volume()
    s3 = spec["confinement"] * 1e3
    # consolidation: first to the preparation tolerance, then on towards unbalanced_tol for at most
    # consolidation_extra_iter iterations (large polydisperse packings creep towards 1e-3 very slowly);
    # the ratio reached is recorded (first record's unbalanced_force_ratio and test.json)
    n_cons = equilibrate(spec, s3, spec["calibration_unbalanced_tol"], "consolidation to %.0f kPa" % spec["confinement"])
    extra = int(spec.get("consolidation_extra_iter", 20000))
    n_extra = 0
    while utils.unbalancedForce() >= spec["unbalanced_tol"] and n_extra < extra:
        O.run(200, True)
        n_extra += 200
        check_clock(spec)
    n_cons += n_extra
    unb_start = utils.unbalancedForce()
    log("consolidation: unbalanced force ratio %.2e after %d more iterations (target %.0e)"
        % (unb_start, n_extra, spec["unbalanced_tol"]))
    w0, h0, d0 = box_dims()
    v0 = w0 * h0 * d0
    e0 = (v0 - vs) / vs
    it0 = O.iter
    # strain rate: the spec's rate, capped so that I = rate d50 sqrt(rho/p) <= I_max (GDR MiDi 2004)
    rho_eff = spec["_rho_eff"]
    d50 = spec["_d50"]
    rate_cap = spec["inertial_number_max"] * math.sqrt(s3 / rho_eff) / d50
    rate = rate_cap if spec["strain_rate"] is None else min(spec["strain_rate"], rate_cap)
    triax.stressMask = 5  # x and z stress-controlled, y (axial) strain-controlled
    triax.goal1 = triax.goal3 = -s3
    triax.goal2 = -rate
    triax.strainDamping = 0.0  # apply the rate at once (no ramp), so eps_a(t) is the prescribed rate
    rows = []
    nxt = [0.0]
    last = [0.0, O.time]
    dstep = spec["record_interval"]
    emax = spec["eps_max"]

    def record():
        w, h, d = box_dims()
        eps_a = (h0 - h) / h0
        if eps_a + 1e-12 < nxt[0] and eps_a < emax:
            return
        sx, sy, sz = wall_stresses()
        v = w * h * d
        eps_v = (v0 - v) / v0
        p = (sx + sy + sz) / 3.0
        q = sy - 0.5 * (sx + sz)
        dt_ = O.time - last[1]
        rate_now = (eps_a - last[0]) / dt_ if dt_ > 0 else rate
        last[0], last[1] = eps_a, O.time
        inum = abs(rate_now) * d50 * math.sqrt(rho_eff / max(p, 1.0))
        rows.append((O.iter - it0, O.time, eps_a, eps_v, sx / 1e3, sy / 1e3, sz / 1e3, p / 1e3, q / 1e3,
                     (v - vs) / vs, coordination(), utils.unbalancedForce(), inum, w, h, d,
                     abs(triax.stress(triax.wall_top_id)[1]) / 1e3, abs(triax.stress(triax.wall_right_id)[0]) / 1e3))
        nxt[0] += dstep
        if len(rows) % 20 == 1:
            log("shearing: eps_a %.4f, q %.1f kPa, p %.1f kPa, e %.4f, iteration %d" % (eps_a, q / 1e3, p / 1e3,
                                                                                      rows[-1][9], O.iter))
        if eps_a >= emax:
            O.pause()
        check_clock(spec)

    # record the initial state, then run with a PyRunner checking the strain (cheap: every 50 iterations)
    record()
    O.engines = O.engines + [PyRunner(iterPeriod=spec["check_period"], command="record()", label="rec")]
    globals()["record"] = record
    t_shear = time.time()
    O.run()
    O.wait()
    t_shear = time.time() - t_shear
    if rows[-1][2] < emax - 1e-9:
        raise Stop(4, "shearing stopped at eps_a = %.4f before eps_max" % rows[-1][2])
    header = "iter,time,eps_a,eps_v,sigma_x,sigma_y,sigma_z,p,q,e,coordination_number,unbalanced_force_ratio," \
             "inertial_number,width,height,depth,sigma_top_yade,sigma_right_yade"
    txt = header + "\n" + "\n".join(",".join("%.10g" % x for x in r) for r in rows) + "\n"
    atomic_write(os.path.join(out, "records.csv"), txt)
    res = {"e0": e0, "iterations_consolidation": n_cons, "unbalanced_start": unb_start, "iterations_shear": O.iter - it0,
           "iterations": O.iter, "strain_rate": rate, "wall_time_shear_s": t_shear, "strain_rate_cap": rate_cap,
           "wall_time_s": time.time() - T_START, "dt": O.dt, "n_particles": len(O.bodies) - WALLS,
           "dims0": [w0, h0, d0], "solid_volume": vs,
           "engine_version": ENGINE_VERSION}
    atomic_write(os.path.join(out, "test.json"), json.dumps(res))


def main():
    try:
        with open(sys.argv[1]) as fh:
            job = json.load(fh)
        mode = job["mode"]
    except Exception as exc:  # noqa: BLE001
        log("bad job file: %r" % exc)
        sys.exit(5)
    try:
        if mode == "prepare":
            prepare(job)
        elif mode == "test":
            test(job)
        else:
            raise Stop(5, "unknown mode %r" % mode)
    except Stop as exc:
        log("FAILED: %s" % exc)
        sys.stdout.flush()
        os._exit(exc.code)
    log("done in %.1f s" % (time.time() - T_START))
    sys.stdout.flush()
    os._exit(0)


main()
