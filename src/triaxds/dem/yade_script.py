# mypy: disable-error-code="name-defined"
# (the YADE names, O, Vector3, the engines ..., come from `from yade.wrapper import *`, which exists only
# inside YADE: mypy cannot see them; the script is checked by running it, tests/test_dem.py)
"""YADE driver script for triaxds DEM tests.  Runs INSIDE YADE (``yade -n -x yade_script.py JOB.json``),
with the system python: it must not import triaxds.  Input and output are plain JSON/CSV files.

Job keys: ``mode`` in {"prepare", "test"}, ``spec`` (TestSpec.to_dict() plus derived keys), ``out_dir``,
``state`` (prepared specimen for "test"), ``parent_pid``.  Every output is written to a temporary name
then renamed, so an interrupted run leaves nothing half-written.  Exit status 3 = no equilibrium,
4 = iteration limit (``spec["max_iterations"]``, counted by the engine: deterministic, whatever the
machine's speed), 5 = bad job, 9 = the parent process died (the engine does not outlive it).

Boundaries (``spec["boundary"]``):
  walls:    six frictionless rigid walls (the paper's container); y is axial.  Stresses from the wall
            forces; the Love-Weber stress of the contacts and the stress of the particles' unbalanced
            forces are recorded beside them (identity: wall = contact + unbalanced, see ``measures``).
  periodic: a periodic cell driven by PeriTriaxController (no walls, no wall layers); stresses are the
            Love-Weber stress of the contacts, the quantity the controller holds.

Damping during shearing (``spec["damping_mode"]``): YADE's NewtonIntegrator damps the *absolute* velocity
of an aperiodic scene, so in a wall box it drags against the mean deformation of the specimen
("absolute").  In a periodic scene it damps the fluctuation about the cell's affine field.  The mode
"fluctuation" uses that for the wall box: the specimen is centred on the origin inside a periodic cell
three times larger than the box (no particle ever meets a periodic image), whose velocity gradient is
set to the box's strain rates (``homoDeform`` off: the cell moves no particle), so that only the
fluctuation about the affine field of the box is damped.  The periodic boundary always damps the
fluctuation.

Stages (Li et al. 2015, "Specimen Creation" and "Numerical Simulation Process"):
  prepare: Talbot sizes (from the parent) -> random loose cloud (radii x0.8, at e_generation) -> radius
           expansion to the final sizes in the fixed box / cell -> isotropic 15 kPa with friction mu_ini
           (contacts softened by prep_stiffness_factor for this low-pressure collapse only) -> friction
           0.5 -> stiffness ramped back to Table 2 -> (calibration) consolidation to p_cal, e measured.
           mu_ini is bracketed then found by regula falsi so that e(p_cal) = e0 within e0_tol; the
           15 kPa specimen (mu = 0.5) of the best trial is saved.
  test:    load it -> isotropic consolidation to sigma_3 -> drained shearing: axial strain at a
           constant rate, lateral stress servo-controlled at sigma_3; a record every record_interval of
           axial strain.
"""

import json
import math
import os
import sys
import time

import numpy as np
from yade import utils
from yade.wrapper import *

T_START = time.time()
try:
    from yade import config as _cfg

    ENGINE_VERSION = "YADE " + str(_cfg.version)
except Exception:  # noqa: BLE001
    ENGINE_VERSION = "YADE (unknown version)"
#: collider Verlet distance (negative: in smallest radii) while the wall box sits in the damping cell
FLUCTUATION_VERLET_DIST = -1.5
WALLS = 6  # wall ids 0..5: left, right, bottom, top, back, front (TriaxialStressController); y is axial
PARENT: dict = {"pid": None}
ITER: dict = {"used": 0, "max": None}


class Stop(Exception):
    def __init__(self, code, msg):
        Exception.__init__(self, msg)
        self.code = code


def log(*a):
    print("[triaxds] %7.1f s" % (time.time() - T_START), *a)
    sys.stdout.flush()


def atomic_write(path, text):
    tmp = path + ".tmp%d" % os.getpid()
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def watch(n=0):
    """Count ``n`` more engine iterations against the budget; stop if the parent process died."""
    ITER["used"] += n
    if PARENT["pid"] is not None and os.getppid() != PARENT["pid"]:
        log("parent process %d died: stopping" % PARENT["pid"])
        os._exit(9)
    if ITER["max"] is not None and ITER["used"] > ITER["max"]:
        raise Stop(4, "iteration limit of %d engine iterations reached" % ITER["max"])


def threads():
    """OpenMP threads of this engine (``yade -jN``)."""
    try:
        return int(O.numThreads)
    except Exception:  # noqa: BLE001 - older YADE
        return int(os.environ.get("OMP_NUM_THREADS", "1"))


def periodic_spec(spec):
    return spec["boundary"] == "periodic"


# ----------------------------------------------------------------------------------------------
# specimen: the parent computes the diameters (triaxds.grading.talbot_diameters; triaxds is not
# importable here; the parent passes the diameters explicitly, this is only the consumer)
# ----------------------------------------------------------------------------------------------
def place_cloud(r, dims, rng):
    """Random non-overlapping centres for radii ``r`` (largest first) inside a box [0, dims]."""
    pos = np.zeros((len(r), 3))
    cell = 2 * r[0]
    grid: dict = {}
    for i, ri in enumerate(r):
        for _ in range(20000):
            x = ri + rng.rand(3) * (dims - 2 * ri)
            key = tuple((x // cell).astype(int))
            cand = []
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        cand.extend(grid.get((key[0] + dx, key[1] + dy, key[2] + dz), ()))
            ok = True
            if cand:
                near = np.asarray(cand)
                ok = bool(np.all(np.linalg.norm(pos[near] - x, axis=1) >= r[near] + ri))
            if ok:
                pos[i] = x
                grid.setdefault(key, []).append(i)
                break
        else:
            raise Stop(5, "could not place sphere %d of %d in the loose box" % (i, len(r)))
    return pos


def build_specimen(spec):
    d = np.asarray(spec["_diameters"], dtype=float)  # [m], from the parent (triaxds.grading)
    rng = np.random.RandomState(spec["seed"])
    vs = float(np.sum(np.pi / 6 * d**3))
    vbox = vs * (1.0 + spec["e_generation"])
    if periodic_spec(spec):
        lx = vbox ** (1.0 / 3.0)
        dims = np.array([lx, lx, lx])  # a cube: the cell shortens by eps_max axially
    else:
        lx = (vbox / 2.0) ** (1.0 / 3.0)
        dims = np.array([lx, 2 * lx, lx])  # Table 1: 1 x 2 x 1 boxes
    shrink = 0.8  # placement radii; the expansion brings them to the final sizes
    r = np.sort(d / 2.0)[::-1] * shrink
    pos = place_cloud(r, dims, rng)
    # materials: linear contacts with constant entity stiffness k (PFC convention: contact stiffness =
    # series combination of the two entities).  FrictPhys gives kn = 2 E1R1 E2R2 / (E1R1 + E2R2), so a
    # per-sphere Young modulus E = k / (2 R) gives exactly the series value, whatever the radii.
    kn, ks, kw = spec["kn"], spec["ks"], spec["kn_wall"]
    thick = 2 * r[0] / shrink
    if periodic_spec(spec):
        O.periodic = True
        O.cell.setBox(*dims)
    else:
        rref = 0.5 * spec["_d50"]
        wall_mat = O.materials.append(
            FrictMat(young=kw / (2 * rref), poisson=spec["ks_wall"] / kw, frictionAngle=0.0, density=0.0, label="walls")
        )
        O.bodies.append(utils.aabbWalls([Vector3(0, 0, 0), Vector3(*dims)], thickness=thick, material=wall_mat))
    ds_ref = spec["mass_scaling_d"]  # [m]; 0 = no mass scaling
    for i, ri in enumerate(r):
        R = ri / shrink
        dens = spec["density"]
        if ds_ref > 0 and 2 * R < ds_ref:
            dens = dens * (ds_ref / (2 * R)) ** 3  # every sphere at least as heavy as a d_ref sphere
        m = O.materials.append(FrictMat(young=kn / (2 * R), poisson=ks / kn, frictionAngle=0.0, density=dens))
        O.bodies.append(utils.sphere(Vector3(*pos[i]), ri, material=m))
    return thick


def engines(spec, thick):
    if periodic_spec(spec):
        # dynamic cell: the strain rate of each stress-controlled axis obeys d(rate)/dt = (goal - stress) / M
        # with Cundall damping (growDamping); M is set from the specimen (cell_mass) once it is built
        ctrl = PeriTriaxController(
            label="ptc",
            dynCell=True,
            growDamping=0.6,
            stressMask=7,
            goal=(0, 0, 0),
            maxStrainRate=(0, 0, 0),
            maxUnbalanced=-1.0,
            globUpdate=5,
            mass=1.0,
        )
        shapes = [Bo1_Sphere_Aabb()]
        geoms = [Ig2_Sphere_Sphere_ScGeom()]
    else:
        ctrl = TriaxialStressController(
            thickness=thick,
            stressMask=7,
            internalCompaction=False,
            label="triax",
            max_vel=spec["max_vel"],
            stressDamping=spec["stress_damping"],
            goal1=0,
            goal2=0,
            goal3=0,
        )
        shapes = [Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]
        geoms = [Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()]
    O.engines = [
        ForceResetter(),
        InsertionSortCollider(shapes),
        InteractionLoop(geoms, [Ip2_FrictMat_FrictMat_FrictPhys()], [Law2_ScGeom_FrictPhys_CundallStrack()]),
        GlobalStiffnessTimeStepper(
            active=1, timeStepUpdateInterval=100, timestepSafetyCoefficient=spec["timestep_safety"]
        ),
        ctrl,
        NewtonIntegrator(damping=spec["local_damping"], gravity=(0, 0, 0), label="newton"),
    ]


def controller():
    for e in O.engines:
        if isinstance(e, (TriaxialStressController, PeriTriaxController)):
            return e
    raise Stop(5, "no stress controller in the saved scene")


def cell_mass(spec):
    """Inertia of the periodic cell's strain [kg/m]: total sphere mass over the mean cell size, so that the
    cell's own oscillation, omega^2 = E / M, is about as slow as an elastic wave across the specimen."""
    m = sum(O.bodies[i].state.mass for i in sphere_ids(spec))
    s = O.cell.size
    return 0.25 * m / ((s[0] + s[1] + s[2]) / 3.0)


def set_friction(mu):
    utils.setContactFriction(math.atan(mu))


def sphere_ids(spec):
    return range(0 if periodic_spec(spec) else WALLS, len(O.bodies))


def solid_volume(spec):
    return sum(4.0 / 3.0 * math.pi * O.bodies[i].shape.radius ** 3 for i in sphere_ids(spec))


def box_dims(spec):
    """Specimen dimensions (x, y axial, z) [m]: cell size, or the inner faces of the walls."""
    if periodic_spec(spec):
        s = O.cell.size
        return (s[0], s[1], s[2])
    t = controller().thickness
    p = [O.bodies[i].state.pos for i in range(WALLS)]
    return (p[1][0] - p[0][0] - t, p[3][1] - p[2][1] - t, p[5][2] - p[4][2] - t)


def box_centre():
    p = [O.bodies[i].state.pos for i in range(WALLS)]
    return np.array([0.5 * (p[0][0] + p[1][0]), 0.5 * (p[2][1] + p[3][1]), 0.5 * (p[4][2] + p[5][2])])


def box_rates(spec):
    """Axial and lateral rates of the box, diag(velGrad) [1/s] (wall velocities over distances)."""
    if periodic_spec(spec):
        g = O.cell.velGrad
        return np.array([g[0, 0], g[1, 1], g[2, 2]])
    v = [O.bodies[i].state.vel for i in range(WALLS)]
    w, h, d = box_dims(spec)
    return np.array([(v[1][0] - v[0][0]) / w, (v[3][1] - v[2][1]) / h, (v[5][2] - v[4][2]) / d])


def boundary_stresses(spec):
    """sigma_x, sigma_y, sigma_z [Pa], compression positive: the stresses the boundary applies (mean of
    the two opposite wall forces over the wall area; periodic: the Love-Weber stress of the cell)."""
    if periodic_spec(spec):
        s = controller().stress  # YADE convention: compression negative
        return (-s[0], -s[1], -s[2])
    w, h, dpt = box_dims(spec)
    f = [O.forces.f(i) for i in range(WALLS)]
    sx = 0.5 * (abs(f[0][0]) + abs(f[1][0])) / (h * dpt)
    sy = 0.5 * (abs(f[2][1]) + abs(f[3][1])) / (w * dpt)
    sz = 0.5 * (abs(f[4][2]) + abs(f[5][2])) / (w * h)
    return sx, sy, sz


def contact_stress(spec, vol):
    """Love-Weber stress of the contacts (diagonal [Pa], compression positive) and the elastic energy
    stored in them [J]: (sc, e_el).  Sphere-wall contacts take the arm from the sphere centre to the
    contact point (the walls are not part of the specimen); periodic contacts cross the cell by cellDist."""
    per = periodic_spec(spec)
    hs = O.cell.hSize if per else None
    sc = np.zeros(3)
    e_el = 0.0
    for i in O.interactions:
        if not i.isReal:
            continue
        f = i.phys.normalForce + i.phys.shearForce  # force on id2
        fn2 = i.phys.normalForce.squaredNorm()
        fs2 = i.phys.shearForce.squaredNorm()
        e_el += 0.5 * (fn2 / i.phys.kn + (fs2 / i.phys.ks if i.phys.ks > 0 else 0.0))
        a, b = i.id1, i.id2
        if not per and (a < WALLS or b < WALLS):
            s, fs = (b, f) if a < WALLS else (a, -f)
            arm = i.geom.contactPoint - O.bodies[s].state.pos
            for k in range(3):
                sc[k] -= arm[k] * fs[k]
            continue
        br = O.bodies[b].state.pos - O.bodies[a].state.pos
        if per:
            br = br + hs * Vector3(i.cellDist[0], i.cellDist[1], i.cellDist[2])
        for k in range(3):
            sc[k] += f[k] * br[k]
    return sc / vol, e_el


def particle_sums(spec, vol, c):
    """Stress of the particles' unbalanced forces, -(1/V) sum_p (x_p - c) (x) F_p (diagonal [Pa]; NaN in
    a periodic cell), and the kinetic energy of the fluctuation about the affine field [J]: (su, ek)."""
    per = periodic_spec(spec)
    su = np.zeros(3)
    ek = 0.0
    rates = box_rates(spec)
    for j in sphere_ids(spec):
        st = O.bodies[j].state
        x = np.array([st.pos[0], st.pos[1], st.pos[2]]) - c
        if not per:
            fp = O.forces.f(j)
            for k in range(3):
                su[k] -= x[k] * fp[k]
        vf = np.array([st.vel[0], st.vel[1], st.vel[2]]) - rates * x
        ek += 0.5 * st.mass * float(vf.dot(vf)) + 0.5 * float(st.inertia[0]) * st.angVel.squaredNorm()
    return (su / vol if not per else np.full(3, np.nan)), ek


def interior_void_ratio(spec, dims):
    """Void ratio of the wall box's interior, one d_max from every wall face, by voxels (NaN when the box
    is too small to have one)."""
    dmax = 2 * max(O.bodies[j].shape.radius for j in sphere_ids(spec))
    cc = box_centre()
    half = np.array(dims) / 2.0 - dmax
    if not np.all(half > 0):
        return float("nan")
    lo, hi = cc - half, cc + half
    n = utils.voxelPorosity(150, Vector3(*lo), Vector3(*hi))
    return n / (1.0 - n)


def measures(spec, interior=False):
    """Stress measures of the specimen (diagonal components [Pa], compression positive).

    contact: Love-Weber stress of the contacts, sigma = (1/V) sum_c f_c (x) l_c, with f the force on
    the second particle and l the branch vector between the centres (sphere-sphere contacts) or from the
    sphere centre to the contact point (sphere-wall contacts, walls not being part of the specimen).
    unbalanced: the stress of the particles' unbalanced forces, -(1/V) sum_p (x_p - c) (x) F_p.  For the
    walls these add up exactly to the boundary stress -(1/V) sum_wall-contacts x_c (x) f (internal
    contact forces cancel pairwise): wall = contact + unbalanced.  Also: kinetic energy of the
    fluctuation about the affine field over the elastic energy stored in the contacts, and the void
    ratio of the interior (``interior``: walls only, one d_max from every wall face, by voxels).
    """
    per = periodic_spec(spec)
    w, h, d = box_dims(spec)
    vol = w * h * d
    c = np.zeros(3) if per else box_centre()
    sc, e_el = contact_stress(spec, vol)
    su, ek = particle_sums(spec, vol, c)
    e_int = interior_void_ratio(spec, (w, h, d)) if interior and not per else float("nan")
    return {
        "contact": sc,
        "unbalanced": su,
        "kinetic_ratio": ek / e_el if e_el > 0 else float("nan"),
        "e_interior": e_int,
        "volume": vol,
    }


def coordination(spec):
    """Mechanical coordination number 2 N_c / N_spheres (sphere-sphere contacts; rattlers included).
    Counted in C++ (countReal, withBody): a Python loop over O.interactions would cost ~5 % of the run."""
    if periodic_spec(spec):
        return 2.0 * O.interactions.countReal() / max(1, len(O.bodies))
    nc = O.interactions.countReal() - sum(len(O.interactions.withBody(w)) for w in range(WALLS))
    return 2.0 * nc / max(1, len(O.bodies) - WALLS)


def set_isotropic_goal(spec, goal_pa):
    ctrl = controller()
    if periodic_spec(spec):
        ctrl.stressMask = 7
        ctrl.goal = (-goal_pa, -goal_pa, -goal_pa)
        r = spec["consolidation_strain_rate"]
        ctrl.maxStrainRate = (r, r, r)
    else:
        ctrl.stressMask = 7
        ctrl.goal1 = ctrl.goal2 = ctrl.goal3 = -goal_pa


def equilibrate(spec, goal_pa, tol, what, max_iter=None):
    """Servo the boundary to an isotropic stress goal_pa [Pa] until unbalancedForce() < tol and the
    three boundary stresses are within spec['stress_tol'] of the goal."""
    set_isotropic_goal(spec, goal_pa)
    max_iter = max_iter or spec["max_iter_equilibrium"]
    chunk = 200
    n = 0
    while True:
        O.run(chunk, True)
        n += chunk
        watch(chunk)
        unb = utils.unbalancedForce()
        s = boundary_stresses(spec)
        err = max(abs(si - goal_pa) for si in s) / goal_pa
        if unb < tol and err < spec["stress_tol"]:
            log("%s: equilibrium after %d it, unbalanced %.2e, stress error %.3f" % (what, n, unb, err))
            return n
        if n % 20000 == 0:
            log("%s: %d iterations, unbalanced %.2e, stress error %.3f" % (what, n, unb, err))
        if n >= max_iter:
            raise Stop(
                3,
                "%s: no equilibrium after %d iterations (unbalanced force ratio %.3g, stress error %.3g, "
                "goal %.0f Pa, stresses %s)" % (what, n, unb, err, goal_pa, ["%.0f" % x for x in s]),
            )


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


def void_ratio(spec, vs):
    w, h, d = box_dims(spec)
    return (w * h * d - vs) / vs


# ----------------------------------------------------------------------------------------------
def expand_radii(spec):
    """Grow the placement radii to the final sizes in the fixed box / cell (frictionless, in small
    increments), then rebuild every contact and set the masses and inertias at the final radii."""
    steps = 10
    for _ in range(steps):
        fac = (1.0 / 0.8) ** (1.0 / steps)
        utils.growParticles(fac, updateMass=True, dynamicOnly=True)
        O.run(300, True)
        watch(300)
    O.interactions.clear()  # refR of FrictPhys was set at the shrunk radii: rebuild every contact
    # masses from the (possibly mass-scaled) material density at the final radii
    for j in sphere_ids(spec):
        b = O.bodies[j]
        R = b.shape.radius
        b.state.mass = b.material.density * 4.0 / 3.0 * math.pi * R**3
        b.state.inertia = Vector3(1, 1, 1) * 0.4 * b.state.mass * R**2


def generate(spec):
    """Build the specimen and its engines, expand it in the fixed boundary; returns the solid volume
    [m^3] and the void ratio at generation: (vs, e_gen)."""
    thick = build_specimen(spec)
    engines(spec, thick)
    ctrl = controller()
    ctrl.dead = True  # box / cell fixed during the expansion
    expand_radii(spec)
    vs = solid_volume(spec)
    e_gen = void_ratio(spec, vs)
    if periodic_spec(spec):
        ctrl.mass = cell_mass(spec)
    O.run(500, True)
    watch(500)
    log(
        "generated %d spheres (%s), e_generation %.4f, dt %.3g"
        % (len(list(sphere_ids(spec))), spec["boundary"], e_gen, O.dt)
    )
    ctrl.dead = False
    return vs, e_gen


def restore_stiffness(spec, p15, tol_cal, soft):
    """Ramp the softened contacts back to Table 2's stiffness at 15 kPa with the boundary servoing, then
    equilibrate; returns the iterations."""
    # restore the stiffness with the frictional (locked) packing: only the overlaps change.  The
    # 1e-3 equilibrium is required at the test pressure (consolidation), not at this 15 kPa stage.
    if not soft < 1.0:
        return 0
    # geometric ramp (12 % per 250 iterations) with the boundary servoing: no elastic shock
    nramp = max(1, round(math.log(1.0 / soft) / math.log(1.122)))
    f = (1.0 / soft) ** (1.0 / nramp)
    n = 0
    for _ in range(nramp):
        scale_stiffness(f)
        O.run(250, True)
        watch(250)
        n += 250
    return n + equilibrate(spec, p15, tol_cal, "15 kPa, mu=0.5, stiffness x1")


def mu_ini_trial(spec, loose, vs, trials):
    """The trial of one mu_ini: ``trial(mu, save=None) -> (e at 15 kPa, e at the calibration pressure or
    None)`` from the loose specimen ``loose``, saving the 15 kPa specimen (mu = 0.5) to ``save`` and
    appending each calibration to ``trials``."""
    soft = spec["prep_stiffness_factor"]
    p15 = spec["p_initial"] * 1e3
    pcal = spec["calibration_pressure"] * 1e3
    tol_cal = spec["calibration_unbalanced_tol"]

    def trial(mu, save=None):
        O.load(loose)
        set_friction(mu)
        n1 = equilibrate(spec, p15, tol_cal, "15 kPa, mu_ini=%.3g, stiffness x%g" % (mu, soft))
        set_friction(spec["friction"])
        n2 = equilibrate(spec, p15, tol_cal, "15 kPa, mu=0.5, stiffness x%g" % soft)
        n2 += restore_stiffness(spec, p15, tol_cal, soft)
        if save:
            O.save(save)
        e15 = void_ratio(spec, vs)
        if spec["e0"] is None:
            return e15, None
        n3 = equilibrate(spec, pcal, tol_cal, "%.0f kPa (calibration)" % (pcal / 1e3))
        e = void_ratio(spec, vs)
        trials.append({"mu_ini": mu, "e_cal": e, "e15": e15, "iterations": n1 + n2 + n3})
        log("trial mu_ini=%.4g -> e(%.0f kPa)=%.4f" % (mu, pcal / 1e3, e))
        return e15, e

    return trial


def prepare(job):
    """Prepare a specimen (module docstring, stage "prepare"): ``prepared.yade.gz`` and ``prepare.json``
    in ``job["out_dir"]``."""
    spec = job["spec"]
    out = job["out_dir"]
    vs, e_gen = generate(spec)
    # low-pressure stages with softened contacts (rigid limit either way: kn / (p d) >> 1e3), restored
    # before the friction switch; cuts the iterations of the slow 15 kPa collapse by 1/sqrt(soft)
    scale_stiffness(spec["prep_stiffness_factor"])
    loose = os.path.join(out, "loose.yade.gz")
    O.save(loose)
    trials: list = []
    trial = mu_ini_trial(spec, loose, vs, trials)
    state = os.path.join(out, "prepared.yade.gz")

    def cand(mu):
        return os.path.join(out, "cand_%.8f.yade.gz" % mu)

    if spec["e0"] is None:
        mu = spec["friction"] if spec["mu_ini"] is None else spec["mu_ini"]
        trial(mu, save=state + ".tmp.yade.gz")
        mu_best, e_best = mu, None
    else:
        mu_best, e_best = search_mu_ini(spec, trial, cand, trials)
        os.replace(cand(mu_best), state + ".tmp.yade.gz")
    for t in trials:
        if os.path.exists(cand(t["mu_ini"])):
            os.remove(cand(t["mu_ini"]))
    os.replace(state + ".tmp.yade.gz", state)
    os.remove(loose)
    res = {
        "mu_ini": mu_best,
        "e_calibration": e_best,
        "trials": trials,
        "n_particles": len(list(sphere_ids(spec))),
        "e_generation": e_gen,
        "solid_volume": vs,
        "iterations": ITER["used"],
        "wall_time_s": time.time() - T_START,
        "cpu_time_s": time.process_time(),
        "dt": O.dt,
        "engine_version": ENGINE_VERSION,
        "boundary": spec["boundary"],
        "threads": threads(),
    }
    atomic_write(os.path.join(out, "prepare.json"), json.dumps(res))


def search_mu_ini(spec, trial, cand, trials):
    """The mu_ini whose packing reaches the target e0 at the calibration pressure: (mu_ini, e) of the
    closest trial.  e increases with mu_ini; regula falsi in a bracket, guarded towards bisection, after
    doubling (too dense) or quartering (too loose) to find one; it stops at the tolerance, a collapsed
    bracket (the packings scatter more than the tolerance) or a bound of mu_ini."""
    target, etol = spec["e0"], spec["e0_tol"]
    mu_max, mu_min = spec["mu_ini_max"], spec["mu_ini_min"]
    mu = min(mu_max, max(mu_min, spec["mu_ini"] if spec["mu_ini"] is not None else 0.1))
    lo = hi = None  # (mu, e) with e < target / e > target
    best = None
    for _ in range(spec["max_calibration_trials"]):
        _, e = trial(mu, save=cand(mu))
        if best is None or abs(e - target) < abs(best[1] - target):
            best = (mu, e)
        if abs(e - target) <= etol:
            break
        if e < target:
            lo = (mu, e) if lo is None or mu > lo[0] else lo
        else:
            hi = (mu, e) if hi is None or mu < hi[0] else hi
        if lo and hi:
            if abs(hi[0] - lo[0]) < 1e-3 * max(hi[0], lo[0]):
                break  # bracket collapsed: the packings scatter more than the tolerance
            m = lo[0] + (target - lo[1]) * (hi[0] - lo[0]) / (hi[1] - lo[1])
            a, b = sorted((lo[0], hi[0]))
            mu = min(max(m, a + 0.1 * (b - a)), b - 0.1 * (b - a))
        elif lo:
            if lo[0] >= mu_max:
                break  # target looser than reachable with mu_ini_max
            mu = min(mu_max, lo[0] * 2.0)
        else:
            assert hi is not None  # neither lo nor both: the trials were all too loose
            if hi[0] <= mu_min:
                break  # denser than reachable (wall layers of a small box): keep the densest
            # the densest state is reached by mu_ini -> 0: try the floor early
            mu = max(mu_min, hi[0] / 4.0 if len(trials) < 2 else mu_min)
    return best


def fluctuation_damping_cell(spec):
    """Wall box in a periodic cell three times larger, centred on the origin: NewtonIntegrator then damps
    v - velGrad x, the fluctuation about the box's affine field (see the module docstring)."""
    c = box_centre()
    shift = Vector3(-c[0], -c[1], -c[2])
    for b in O.bodies:
        b.state.pos = b.state.pos + shift
    # the periodic collider needs every body (the walls: 1.5 times the box at generation) shorter than
    # half the cell along every axis, for the whole test (the cell follows the box: eps_max axially)
    span = np.zeros(3)
    for i in range(WALLS):
        ext = O.bodies[i].shape.extents
        span = np.maximum(span, [2 * ext[0], 2 * ext[1], 2 * ext[2]])
    size = 3.0 * span / (1.0 - spec["eps_max"])
    O.periodic = True
    O.cell.setBox(float(size[0]), float(size[1]), float(size[2]))
    O.cell.homoDeform = 0  # the cell moves no particle: it only defines the affine field of the damping
    # the cell's size changes about six times faster than any particle moves, and NewtonIntegrator reports
    # that as the fastest motion: with the default Verlet distance (half the smallest radius) the collider
    # would run six times as often as the particles need (2.5 times the cost of a run).  1.5 smallest radii
    # (three times the default) bring it back to about +20 % (contact detection stays exact: only the
    # collider's schedule changes).
    for e in O.engines:
        if isinstance(e, InsertionSortCollider):
            e.verletDist = FLUCTUATION_VERLET_DIST
    O.cell.velGrad = Matrix3(0, 0, 0, 0, 0, 0, 0, 0, 0)


def update_affine_field():
    r = box_rates_walls()
    O.cell.velGrad = Matrix3(r[0], 0, 0, 0, r[1], 0, 0, 0, r[2])


def box_rates_walls():
    v = [O.bodies[i].state.vel for i in range(WALLS)]
    t = controller().thickness
    p = [O.bodies[i].state.pos for i in range(WALLS)]
    w, h, d = p[1][0] - p[0][0] - t, p[3][1] - p[2][1] - t, p[5][2] - p[4][2] - t
    return ((v[1][0] - v[0][0]) / w, (v[3][1] - v[2][1]) / h, (v[5][2] - v[4][2]) / d)


#: columns of records.csv, one row per record of the shearing (stresses in kPa, lengths in m)
RECORD_COLUMNS = (
    "iter,time,eps_a,eps_v,sigma_x,sigma_y,sigma_z,p,q,e,coordination_number,unbalanced_force_ratio,"
    "inertial_number,width,height,depth,sigma_top_yade,sigma_right_yade,sigma_contact_x,sigma_contact_y,"
    "sigma_contact_z,sigma_unbalanced_x,sigma_unbalanced_y,sigma_unbalanced_z,kinetic_energy_ratio,"
    "e_interior"
)


def consolidate(spec, s3):
    """Isotropic consolidation to sigma_3 = ``s3`` [Pa]: first to the preparation tolerance, then on
    towards unbalanced_tol for at most consolidation_extra_iter iterations; returns (iterations, the
    unbalanced force ratio reached)."""
    # large polydisperse packings creep towards 1e-3 very slowly: the ratio reached is recorded (first
    # record's unbalanced_force_ratio and test.json)
    n_cons = equilibrate(
        spec, s3, spec["calibration_unbalanced_tol"], "consolidation to %.0f kPa" % spec["confinement"]
    )
    extra = int(spec["consolidation_extra_iter"])
    n_extra = 0
    while utils.unbalancedForce() >= spec["unbalanced_tol"] and n_extra < extra:
        O.run(200, True)
        n_extra += 200
        watch(200)
    unb_start = utils.unbalancedForce()
    log(
        "consolidation: unbalanced force ratio %.2e after %d more iterations (target %.0e)"
        % (unb_start, n_extra, spec["unbalanced_tol"])
    )
    return n_cons + n_extra, unb_start


def shear_rate(spec, s3):
    """Axial strain rate of the shearing [1/s] and its cap: the spec's rate, capped so that
    I = rate d50 sqrt(rho/p) <= I_max (GDR MiDi 2004) at p = ``s3`` [Pa]; (rate, rate_cap)."""
    rate_cap = spec["inertial_number_max"] * math.sqrt(s3 / spec["_rho_eff"]) / spec["_d50"]
    rate = rate_cap if spec["strain_rate"] is None else min(spec["strain_rate"], rate_cap)
    return rate, rate_cap


def install_rate_ramp(ctrl, lat, rate, ramp):
    """Periodic cell: raise the axial strain rate linearly to ``rate`` over ``ramp`` iterations (a PyRunner
    before NewtonIntegrator), the lateral caps staying at ``lat``."""
    # a step from the consolidation servo to the full rate sends a transient through the lateral servo
    start = O.iter
    ramper = PyRunner(iterPeriod=1, command="ramp_rate()")

    def ramp_rate():
        k = min(1.0, (O.iter - start + 1.0) / ramp)
        ctrl.maxStrainRate = (lat, k * rate, lat)
        if k >= 1.0:
            ramper.dead = True

    globals()["ramp_rate"] = ramp_rate
    eng = list(O.engines)
    at = next(k for k, e in enumerate(eng) if isinstance(e, NewtonIntegrator))
    eng.insert(at, ramper)  # NewtonIntegrator stays last (the recorder goes before it)
    O.engines = eng


def start_shearing(spec, ctrl, s3, rate, mode):
    """Set the boundary to drained shearing: axial strain at ``rate`` [1/s], lateral stresses held at
    ``s3`` [Pa]; a wall box damped on the fluctuation goes into its damping cell."""
    if periodic_spec(spec):
        ctrl.stressMask = 5  # x and z stress-controlled, y (axial) strain-controlled
        ctrl.goal = (-s3, -1.0, -s3)  # natural strain goal beyond reach: the rate cap sets the axial rate
        lat = spec["lateral_rate_factor"] * rate
        ramp = int(spec["rate_ramp_iter"])
        ctrl.maxStrainRate = (lat, rate / ramp if ramp > 0 else rate, lat)
        if ramp > 0:
            install_rate_ramp(ctrl, lat, rate, ramp)
        return
    if mode == "fluctuation":
        fluctuation_damping_cell(spec)
    ctrl.stressMask = 5
    ctrl.goal1 = ctrl.goal3 = -s3
    ctrl.goal2 = -rate
    ctrl.strainDamping = 0.0  # apply the rate at once (no ramp), so eps_a(t) is the prescribed rate


class Recorder:
    """The shearing's recorder (``record()`` of a PyRunner): a row of :data:`RECORD_COLUMNS` every
    record_interval of axial strain, pausing the engine at eps_max or at the iteration limit (``stop``)."""

    def __init__(self, spec, ctrl, vs, rate, mode):
        self.spec, self.ctrl, self.vs, self.rate, self.mode = spec, ctrl, vs, rate, mode
        self.per = periodic_spec(spec)
        self.it0 = O.iter
        self.used0 = ITER["used"]
        self.rows = []
        self.next = 0.0
        self.last = (0.0, O.time)
        self.stop = None
        dstep = spec["record_interval"]
        self.every = max(1, round(spec["interior_interval"] / dstep)) if spec["interior_interval"] > 0 else 0
        self.ref: tuple = ()  # (w0, h0, d0) of the first record: the start of shearing, eps_a = eps_v = 0 there

    def over_budget(self):
        """Whether the iteration limit (or the parent's death) stops the run: ``stop`` set, engine paused."""
        try:
            watch(0)
            if ITER["max"] is not None and self.used0 + (O.iter - self.it0) > ITER["max"]:
                raise Stop(4, "iteration limit of %d engine iterations reached" % ITER["max"])
        except Stop as exc:
            self.stop = (exc.code, str(exc))
            O.pause()
            return True
        return False

    def __call__(self):
        if self.mode == "fluctuation" and not self.per:
            update_affine_field()
        dims = box_dims(self.spec)
        if not self.ref:
            # the first record is the start of shearing, whatever the sign of the residual motion of
            # the consolidation servo (a periodic cell still expanding axially has eps_a = -1.7e-8 after
            # one iteration): its dimensions are the reference of every strain
            self.ref = dims
        eps_a = (self.ref[1] - dims[1]) / self.ref[1]
        if self.over_budget():
            return
        emax = self.spec["eps_max"]
        if self.rows and eps_a + 1e-12 < self.next and eps_a < emax:
            return
        self.rows.append(self.row(eps_a, dims))
        self.next += self.spec["record_interval"]
        if len(self.rows) % 20 == 1:
            r = self.rows[-1]
            log(
                "shearing: eps_a %.4f, q %.1f kPa, p %.1f kPa, e %.4f, q contact %.1f kPa, iteration %d"
                % (eps_a, r[8], r[7], r[9], r[19] - 0.5 * (r[18] + r[20]), O.iter)
            )
        if eps_a >= emax:
            O.pause()

    def row(self, eps_a, dims):
        """One row of :data:`RECORD_COLUMNS` at axial strain ``eps_a`` and box dimensions ``dims`` [m]."""
        spec = self.spec
        ms = measures(spec, interior=bool(self.every) and len(self.rows) % self.every == 0)
        # periodic cell: the boundary stress is the contact stress of this very configuration (the
        # controller's own value is refreshed every globUpdate iterations only)
        sx, sy, sz = ms["contact"] if self.per else boundary_stresses(spec)
        w, h, d = dims
        v0 = self.ref[0] * self.ref[1] * self.ref[2]
        v = w * h * d
        p = (sx + sy + sz) / 3.0
        q = sy - 0.5 * (sx + sz)
        dt_ = O.time - self.last[1]
        rate_now = (eps_a - self.last[0]) / dt_ if dt_ > 0 else self.rate
        self.last = (eps_a, O.time)
        inum = abs(rate_now) * spec["_d50"] * math.sqrt(spec["_rho_eff"] / max(p, 1.0))
        if self.per:
            top, right = sy, sx
        else:
            ctrl = self.ctrl
            top, right = abs(ctrl.stress(ctrl.wall_top_id)[1]), abs(ctrl.stress(ctrl.wall_right_id)[0])
        sc, su = ms["contact"], ms["unbalanced"]
        return (
            O.iter - self.it0,
            O.time,
            eps_a,
            (v0 - v) / v0,
            sx / 1e3,
            sy / 1e3,
            sz / 1e3,
            p / 1e3,
            q / 1e3,
            (v - self.vs) / self.vs,
            coordination(spec),
            utils.unbalancedForce(),
            inum,
            w,
            h,
            d,
            top / 1e3,
            right / 1e3,
            sc[0] / 1e3,
            sc[1] / 1e3,
            sc[2] / 1e3,
            su[0] / 1e3,
            su[1] / 1e3,
            su[2] / 1e3,
            ms["kinetic_ratio"],
            ms["e_interior"],
        )


def shear(spec, recorder):
    """Run the shearing with ``recorder`` before NewtonIntegrator until it pauses the engine; returns the
    wall time of the shearing [s]."""
    # the recorder runs before NewtonIntegrator: forces, contact points, positions and wall forces of one
    # and the same configuration (the stress identity holds at the recorded instant)
    globals()["record"] = recorder
    eng = list(O.engines)
    eng.insert(len(eng) - 1, PyRunner(iterPeriod=spec["check_period"], command="record()", label="rec"))
    O.engines = eng
    O.run(1, True)  # first record: the state at the start of shearing (the runner fires at iteration 0 mod period)
    if not recorder.rows:
        recorder.next = 0.0
        recorder()
    t_shear = time.time()
    O.run()
    O.wait()
    t_shear = time.time() - t_shear
    ITER["used"] = recorder.used0 + (O.iter - recorder.it0)
    if recorder.stop is not None:
        raise Stop(*recorder.stop)
    if recorder.rows[-1][2] < spec["eps_max"] - 1e-9:
        raise Stop(3, "shearing stopped at eps_a = %.4f before eps_max" % recorder.rows[-1][2])
    return t_shear


def write_records(path, rows):
    """The records as CSV (:data:`RECORD_COLUMNS`), written atomically."""
    txt = RECORD_COLUMNS + "\n" + "\n".join(",".join("%.10g" % x for x in r) for r in rows) + "\n"
    atomic_write(path, txt)


def test(job):
    """Consolidate the prepared specimen and shear it (module docstring, stage "test"): ``records.csv``
    and ``test.json`` in ``job["out_dir"]``."""
    spec = job["spec"]
    out = job["out_dir"]
    per = periodic_spec(spec)
    O.load(job["state"])
    ctrl = controller()
    if not per:
        ctrl.max_vel = spec["max_vel"]
        ctrl.stressDamping = spec["stress_damping"]
    newton = next(e for e in O.engines if isinstance(e, NewtonIntegrator))
    newton.damping = spec["local_damping"]
    vs = solid_volume(spec)
    s3 = spec["confinement"] * 1e3
    n_cons, unb_start = consolidate(spec, s3)
    rate, rate_cap = shear_rate(spec, s3)
    damping = spec["local_damping"] if spec["shear_damping"] is None else spec["shear_damping"]
    newton.damping = damping
    mode = "fluctuation" if per else spec["damping_mode"]
    start_shearing(spec, ctrl, s3, rate, mode)
    recorder = Recorder(spec, ctrl, vs, rate, mode)
    t_shear = shear(spec, recorder)
    w0, h0, d0 = recorder.ref
    write_records(os.path.join(out, "records.csv"), recorder.rows)
    res = {
        "e0": (w0 * h0 * d0 - vs) / vs,
        "iterations_consolidation": n_cons,
        "unbalanced_start": unb_start,
        "iterations_shear": O.iter - recorder.it0,
        "iterations": ITER["used"],
        "strain_rate": rate,
        "wall_time_shear_s": t_shear,
        "strain_rate_cap": rate_cap,
        "wall_time_s": time.time() - T_START,
        "cpu_time_s": time.process_time(),
        "dt": O.dt,
        "n_particles": len(list(sphere_ids(spec))),
        "dims0": [w0, h0, d0],
        "solid_volume": vs,
        "shear_damping": damping,
        "damping_mode": mode,
        "boundary": spec["boundary"],
        "engine_version": ENGINE_VERSION,
        "threads": threads(),
    }
    atomic_write(os.path.join(out, "test.json"), json.dumps(res))


def main():
    try:
        with open(sys.argv[1]) as fh:
            job = json.load(fh)
        mode = job["mode"]
        PARENT["pid"] = job.get("parent_pid")
        ITER["max"] = job["spec"].get("max_iterations")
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
    log("done in %.1f s, %d engine iterations" % (time.time() - T_START, ITER["used"]))
    sys.stdout.flush()
    os._exit(0)


#: the script's own names (it runs as a script inside YADE; nothing imports it)
__all__ = [
    "FLUCTUATION_VERLET_DIST",
    "ITER",
    "PARENT",
    "RECORD_COLUMNS",
    "T_START",
    "WALLS",
    "Recorder",
    "Stop",
    "atomic_write",
    "boundary_stresses",
    "box_centre",
    "box_dims",
    "box_rates",
    "box_rates_walls",
    "build_specimen",
    "cell_mass",
    "consolidate",
    "contact_stress",
    "controller",
    "coordination",
    "engines",
    "equilibrate",
    "expand_radii",
    "fluctuation_damping_cell",
    "generate",
    "install_rate_ramp",
    "interior_void_ratio",
    "log",
    "main",
    "measures",
    "mu_ini_trial",
    "particle_sums",
    "periodic_spec",
    "place_cloud",
    "prepare",
    "restore_stiffness",
    "scale_stiffness",
    "search_mu_ini",
    "set_friction",
    "set_isotropic_goal",
    "shear",
    "shear_rate",
    "solid_volume",
    "sphere_ids",
    "start_shearing",
    "test",
    "threads",
    "update_affine_field",
    "void_ratio",
    "watch",
    "write_records",
]


main()
