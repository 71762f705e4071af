"""Export a YADE packing in mesoscales' plain-text formats (data_schema.md, "Plain-text
interchange formats"), with YADE's own per-particle stresses to check them against.

Run with YADE (tested with Debian's yade 2023.02a):

    yade -n -x docs/yade/export_packing.py OUT_DIR [N_SPHERES] [SEED]

With OUT_DIR alone it first makes a small packing to export: N_SPHERES (default 200) spheres
(radii 1-3 mm, the presets' material) between six frictionless walls, brought to 100 kPa on
every wall by a servo of the walls' speeds, with a small unbalanced force. In a YADE script of your own, call ``export(OUT_DIR)``
at the instant to analyse; it reads the scene as it is:

- ``packing.txt``: ``x y z r`` per sphere and the ``# box xlo xhi ylo yhi zlo zhi`` line of the
  six walls (bodies made by ``utils.wall``; their ``state.pos`` on their axes);
- ``contacts.txt``: ``i j fx fy fz cx cy cz`` per real interaction, ``i``, ``j`` the spheres'
  rows in packing.txt, a wall as ``j = -1 .. -6`` (xlo, xhi, ylo, yhi, zlo, zhi), ``f`` the force
  on sphere i exerted by j (YADE's Law2_ScGeom_FrictPhys_CundallStrack applies
  -(normalForce + shearForce) to id1 and the opposite to id2), ``c`` the geometry's contact point;
- ``yade_body_stress.txt``: ``utils.bodyStressTensors()`` per sphere (9 components, row-major;
  (1 / V) sum x f over the sphere's contacts, tension positive), for the test that mesoscales'
  ``particle_stress`` is its symmetric part with the sign flipped (compression positive);
- ``yade_forces.txt``: ``O.forces.f(id)`` per sphere, the sum of its contact forces.

Then ``mesoscales chains OUT_DIR/packing.txt OUT_DIR/contacts.txt --out chains.nc`` (and
``network``, ``autocorr``) analyse it.
"""
import os
import sys

from yade import O, pack, utils
from yade.wrapper import (Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter, FrictMat, Ig2_Sphere_Sphere_ScGeom,
                          Ig2_Wall_Sphere_ScGeom, InsertionSortCollider, InteractionLoop, Ip2_FrictMat_FrictMat_FrictPhys,
                          Law2_ScGeom_FrictPhys_CundallStrack, NewtonIntegrator, Sphere, Wall)

FACES = {(0, -1): -1, (0, 1): -2, (1, -1): -3, (1, 1): -4, (2, -1): -5, (2, 1): -6}  # (axis, side) -> j


def _walls():
    """Wall bodies by (axis, side): side -1 the wall below the spheres' centres, +1 above."""
    spheres = [b for b in O.bodies if isinstance(b.shape, Sphere)]
    centre = [sum(b.state.pos[a] for b in spheres) / len(spheres) for a in range(3)]
    out = {}
    for b in O.bodies:
        if isinstance(b.shape, Wall):
            a = b.shape.axis
            out[(a, -1 if b.state.pos[a] < centre[a] else 1)] = b
    if len(out) != 6:
        raise RuntimeError(f"found {len(out)} of the six walls (utils.wall bodies, one per face)")
    return out


def export(out):
    os.makedirs(out, exist_ok=True)
    spheres = [b for b in O.bodies if isinstance(b.shape, Sphere)]
    row = {b.id: k for k, b in enumerate(spheres)}
    walls = _walls()
    wall_j = {b.id: FACES[key] for key, b in walls.items()}
    box = [walls[(a, s)].state.pos[a] for a in range(3) for s in (-1, 1)]
    with open(os.path.join(out, "packing.txt"), "w") as f:
        f.write("# box " + " ".join(f"{v:.17g}" for v in box) + "\n")
        for b in spheres:
            f.write(" ".join(f"{v:.17g}" for v in (*b.state.pos, b.shape.radius)) + "\n")
    with open(os.path.join(out, "contacts.txt"), "w") as f:
        for I in O.interactions:
            if not I.isReal:
                continue
            fo = -(I.phys.normalForce + I.phys.shearForce)  # on id1, exerted by id2
            ids = [(I.id1, I.id2, fo), (I.id2, I.id1, -fo)]
            # a sphere first: a sphere-sphere pair as it is, a wall-sphere pair turned round
            i, j, fi = next((a, b, g) for a, b, g in ids if a in row)
            jj = row[j] if j in row else wall_j[j]
            f.write(" ".join(f"{v:.17g}" for v in (row[i], jj, *fi, *I.geom.contactPoint)) + "\n")
    stress = utils.bodyStressTensors()
    with open(os.path.join(out, "yade_body_stress.txt"), "w") as f:
        for b in spheres:
            s = stress[b.id]
            f.write(" ".join(f"{s[a, c]:.17g}" for a in range(3) for c in range(3)) + "\n")
    with open(os.path.join(out, "yade_forces.txt"), "w") as f:
        for b in spheres:
            f.write(" ".join(f"{v:.17g}" for v in O.forces.f(b.id)) + "\n")


def make_packing(n, seed, *, pressure=1e5):
    """n spheres (radii 1-3 mm) between six walls, brought to ``pressure`` [Pa] on every wall
    by a proportional servo of the walls' speeds, then held until the unbalanced force is small."""
    O.reset()
    mat = O.materials.append(FrictMat(young=3.56e8, poisson=0.42, frictionAngle=0.61, density=3000))
    wmat = O.materials.append(FrictMat(young=3.56e8, poisson=0.42, frictionAngle=0.0, density=3000))
    sp = pack.SpherePack()
    edge = 0.045 * (n / 200) ** (1 / 3)  # a dilute cloud (~7 % solid) that makeCloud can place
    sp.makeCloud((0, 0, 0), (edge, edge, edge), rMean=0.002, rRelFuzz=0.5, num=n, seed=seed)
    sp.toSimulation(material=mat)
    for a in range(3):
        for pos, sense in ((0.0, 1), (edge, -1)):
            O.bodies.append(utils.wall(pos, axis=a, sense=sense, material=wmat))
    O.engines = [ForceResetter(), InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()]),
                 InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()], [Ip2_FrictMat_FrictMat_FrictPhys()],
                                 [Law2_ScGeom_FrictPhys_CundallStrack()]),
                 NewtonIntegrator(damping=0.4)]
    O.dt = 0.5 * utils.PWaveTimeStep()
    walls = _walls()

    def stresses():
        L = [walls[(a, 1)].state.pos[a] - walls[(a, -1)].state.pos[a] for a in range(3)]
        return [sum(abs(O.forces.f(walls[(a, s)].id)[a]) for s in (-1, 1)) / 2 / (L[(a + 1) % 3] * L[(a + 2) % 3])
                for a in range(3)]

    for _ in range(20000):
        err = [(pressure - sa) / pressure for sa in stresses()]
        if max(abs(e) for e in err) < 0.01 and utils.unbalancedForce() < 0.005:
            break
        for (a, s), w in walls.items():  # inward where the stress is below the target
            v = [0.0, 0.0, 0.0]
            v[a] = -s * 0.05 * max(-1.0, min(1.0, err[a]))
            w.state.vel = v
        O.run(100, True)
    else:
        raise RuntimeError(f"the walls' servo did not settle: wall stresses {stresses()} Pa, "
                           f"unbalanced force {utils.unbalancedForce():.3g}")
    for w in walls.values():
        w.state.vel = [0, 0, 0]
    O.run(1, True)  # the forces of the state exported, with the walls at rest
    return sum(stresses()) / 3


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: yade -n -x export_packing.py OUT_DIR [N_SPHERES] [SEED]")
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 200
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    p = make_packing(n, seed)
    export(sys.argv[1])
    n = sum(1 for b in O.bodies if isinstance(b.shape, Sphere))
    print(f"exported {n} spheres and {sum(1 for I in O.interactions if I.isReal)} contacts to {sys.argv[1]} "
          f"(mean wall stress {p:.4g} Pa)")
