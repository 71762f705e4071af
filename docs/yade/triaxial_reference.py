"""The drained triaxial test of mesoscales' DEM, run in YADE on the same packing: a check of the
whole DEM chain (contact law, walls, damping, servo, stress and strain measures) against a code
we did not write.

Run with YADE (tested with Debian's yade 2023.02a):

    yade -n -x docs/yade/triaxial_reference.py PACKING OUT_JSON [--strain 0.05] [--rate 5] ...

PACKING is a plain-text packing ``x y z r`` with its ``# box xlo xhi ylo yhi zlo zhi`` line (e.g.
a ``prepared_<name>.txt`` of a study), started from rest without contact history, as
``mesoscales triaxial PACKING`` starts. The physics is mesoscales' DEM model with
``material.restitution = 1`` (YADE's FrictPhys has no contact dashpot) and no density scaling:

- spheres: FrictMat, k_n = 2 E r1 r2 / (r1 + r2), k_t = 0.42 k_n, tan(35 deg), 3000 kg/m3
  (YADE's Ip2_FrictMat_FrictMat_FrictPhys gives exactly this law; mesoscales bins the radii into
  16 types, so its k_n is within 7.5 % of it);
- walls: six frictionless ``utils.wall`` planes at the box faces, of a material 1e4 times as stiff
  as the spheres, so that a sphere-wall contact has k_n = 2 E r (mesoscales' wall; a wall of the
  spheres' material gives E r in YADE);
- NewtonIntegrator damping 0.2 (Cundall's local damping, as ``fix damping/cundall``);
- time step 0.3 sqrt(m_min / (2 E r_min)) of the packing's smallest sphere;
- the servo is mesoscales' ``WallServo`` (mesoscales.dem.protocol), written out here: chunks of
  ``--chunk`` steps; per axis v = v_P + v_I, v_P = gain (F - sigma_t A) / (K M dt) with F and K the
  two faces' mean normal force and summed contact stiffness, v_I += v_P / ``--integral`` chunks,
  both capped at ``--max-wall-rate`` L / 2; isotropic consolidation to ``--confining`` on all
  three axes until every wall stress is within ``--pressure-tol`` and YADE's unbalanced force
  within ``--unbalanced-tol`` (checked every tenth chunk; or for ``--consolidation-chunks``), then z shortened at ``--rate`` (each z
  wall moving in at rate L0_z / 2) with x and y held at the confining stress.

OUT_JSON gets the records of every chunk of the shear: axial strain, the three wall stresses
[Pa] (face force over the current face area), the volumetric strain, and the run's settings and
wall time. ``docs/yade/triaxial_compare.py`` compares them with mesoscales' macro file.
"""
import argparse
import json
import math
import os
import sys
import time

import yade.config
from yade import O, utils
from yade.wrapper import (Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter, FrictMat, Ig2_Sphere_Sphere_ScGeom,
                          Ig2_Wall_Sphere_ScGeom, InsertionSortCollider, InteractionLoop, Ip2_FrictMat_FrictMat_FrictPhys,
                          Law2_ScGeom_FrictPhys_CundallStrack, NewtonIntegrator)


def parse(argv):
    ap = argparse.ArgumentParser(prog="triaxial_reference.py")
    ap.add_argument("packing")
    ap.add_argument("out")
    ap.add_argument("--strain", type=float, default=0.05)
    ap.add_argument("--rate", type=float, default=5.0)
    ap.add_argument("--confining", type=float, default=1e5)
    ap.add_argument("--chunk", type=int, default=100)
    ap.add_argument("--gain", type=float, default=1.0)
    ap.add_argument("--integral", type=float, default=5.0)
    ap.add_argument("--max-wall-rate", type=float, default=20.0)
    ap.add_argument("--pressure-tol", type=float, default=0.03)
    ap.add_argument("--unbalanced-tol", type=float, default=0.02)
    ap.add_argument("--young", type=float, default=3.56e8)
    ap.add_argument("--stiffness-ratio", type=float, default=0.42)
    ap.add_argument("--friction-deg", type=float, default=35.0)
    ap.add_argument("--density", type=float, default=3000.0)
    ap.add_argument("--damping", type=float, default=0.2)
    ap.add_argument("--timestep-factor", type=float, default=0.3)
    ap.add_argument("--consolidation-chunks", type=int, default=0,
                    help="end the consolidation after exactly this many chunks instead of by its criteria "
                         "(the number mesoscales' own run took, to start both shears from the same instant)")
    ap.add_argument("--max-steps", type=int, default=2_000_000)
    return ap.parse_args(argv)


def read_packing(path):
    box, rows = None, []
    with open(path) as fh:
        for line in fh:
            s = line.split()
            if not s:
                continue
            if s[0] == "#":
                if len(s) == 8 and s[1] == "box":
                    box = [float(v) for v in s[2:]]
                continue
            rows.append([float(v) for v in s[:4]])
    if box is None:
        raise SystemExit(f"{path}: no '# box xlo xhi ylo yhi zlo zhi' line")
    return box, rows


def main(argv):
    a = parse(argv)
    box, rows = read_packing(a.packing)
    O.reset()
    mat = O.materials.append(FrictMat(young=a.young, poisson=a.stiffness_ratio, frictionAngle=math.radians(a.friction_deg),
                                      density=a.density))
    wmat = O.materials.append(FrictMat(young=1e4 * a.young, poisson=a.stiffness_ratio, frictionAngle=0.0, density=a.density))
    for x, y, z, r in rows:
        O.bodies.append(utils.sphere((x, y, z), r, material=mat))
    walls = {}
    for ax in range(3):
        for side, sense in ((0, 1), (1, -1)):
            walls[(ax, side)] = O.bodies.append(utils.wall(box[2 * ax + side], axis=ax, sense=sense, material=wmat))
    O.engines = [ForceResetter(), InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()]),
                 InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()], [Ip2_FrictMat_FrictMat_FrictPhys()],
                                 [Law2_ScGeom_FrictPhys_CundallStrack()]),
                 NewtonIntegrator(damping=a.damping)]
    r_min = min(r for *_, r in rows)
    m_min = a.density * 4 / 3 * math.pi * r_min ** 3
    O.dt = a.timestep_factor * math.sqrt(m_min / (2 * a.young * r_min))
    M = a.chunk
    tau = M * O.dt

    def pos(ax, side):
        return O.bodies[walls[(ax, side)]].state.pos[ax]

    def lengths():
        return [pos(ax, 1) - pos(ax, 0) for ax in range(3)]

    def faces(ax):
        """Mean normal force [N] and mean summed contact stiffness [N/m] of the two faces of ax."""
        F = K = 0.0
        for side in (0, 1):
            wid = walls[(ax, side)]
            F += abs(O.forces.f(wid)[ax])
            K += sum(I.phys.kn for I in O.interactions.withBody(wid) if I.isReal)
        return F / 2, K / 2

    def stresses():
        L = lengths()
        return [faces(ax)[0] / (L[(ax + 1) % 3] * L[(ax + 2) % 3]) for ax in range(3)]

    class Servo:
        def __init__(self, axes):
            self.axes, self.v_int = axes, [0.0, 0.0, 0.0]

        def update(self):
            L = lengths()
            for ax in self.axes:
                vcap = a.max_wall_rate * L[ax] / 2
                fm, km = faces(ax)
                area = L[(ax + 1) % 3] * L[(ax + 2) % 3]
                if km > 0:
                    vp = a.gain * (fm - a.confining * area) / (km * tau)
                    self.v_int[ax] = max(-vcap, min(vcap, self.v_int[ax] + vp / a.integral))
                    v = vp + self.v_int[ax]
                else:
                    v = -vcap
                v = max(-vcap, min(vcap, v))  # outward speed of each wall
                set_speed(ax, v)

    def set_speed(ax, v_out):
        for side, sgn in ((0, -1), (1, 1)):
            vel = [0.0, 0.0, 0.0]
            vel[ax] = sgn * v_out
            O.bodies[walls[(ax, side)]].state.vel = vel

    t_start = time.perf_counter()
    O.run(1, True)  # interactions and forces of the initial state
    servo, k = Servo((0, 1, 2)), 0
    while True:
        if a.consolidation_chunks > 0:
            if k == a.consolidation_chunks:
                break
        elif k % 10 == 0:
            s = stresses()
            if max(abs(v / a.confining - 1) for v in s) < a.pressure_tol and utils.unbalancedForce() < a.unbalanced_tol:
                break
        if O.iter > a.max_steps:
            raise SystemExit(f"consolidation did not converge in {a.max_steps} steps: stresses {stresses()}")
        servo.update()
        O.run(M, True)
        k += 1
    for ax in range(3):
        set_speed(ax, 0.0)
    cons_steps = O.iter
    L0 = lengths()
    V0 = L0[0] * L0[1] * L0[2]
    vz = a.rate * L0[2] / 2
    servo = Servo((0, 1))
    rec = {"axial_strain": [], "stress_xx": [], "stress_yy": [], "stress_zz": [], "volumetric_strain": [], "time": []}
    t0 = O.time

    def record():
        L = lengths()
        s = stresses()
        rec["axial_strain"].append((L0[2] - L[2]) / L0[2])
        for key, v in zip(("stress_xx", "stress_yy", "stress_zz"), s):
            rec[key].append(v)
        rec["volumetric_strain"].append(L[0] * L[1] * L[2] / V0 - 1)
        rec["time"].append(O.time - t0)

    record()
    while rec["axial_strain"][-1] < a.strain - 1e-12:
        if O.iter > a.max_steps:
            raise SystemExit(f"the shear did not reach {a.strain} in {a.max_steps} steps")
        servo.update()
        for side, sgn in ((0, 1), (1, -1)):
            O.bodies[walls[(2, side)]].state.vel = [0.0, 0.0, sgn * vz]
        O.run(M, True)
        record()
    out = {"settings": vars(a), "dt": O.dt, "n_spheres": len(rows), "consolidation_steps": cons_steps,
           "shear_steps": O.iter - cons_steps, "wall_time_s": time.perf_counter() - t_start,
           "consolidated_void_ratio": V0 / sum(4 / 3 * math.pi * r ** 3 for *_, r in rows) - 1,
           "yade_version": yade.config.version, "records": rec}
    tmp = a.out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(out, fh)
    os.replace(tmp, a.out)
    print(f"wrote {a.out}: {len(rec['time'])} records, {O.iter} steps in {out['wall_time_s']:.0f} s")


main(sys.argv[1:])
