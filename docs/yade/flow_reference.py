"""YADE's FlowEngine (DEM-PFV) on a packing in mesoscales' text format: the reference that
tests/test_yade_reference.py holds mesoscales.flow to.

Run with YADE (tested with Debian's yade 2023.02a):

    yade -n -x docs/yade/flow_reference.py DIR [--conductances]

It reads ``DIR/packing.txt`` (``x y z r`` and its ``# box`` line), places the spheres between
six ``utils.wall`` planes at the box faces, and solves the steady flow along x, y and z in turn:
10 Pa on the -axis wall, 0 on the +axis wall, viscosity 1e-3 Pa s, no conductance clamping
(``clampKValues=False``: mesoscales clamps none by default) and no-slip walls
(``slipBoundary=False``: the walls count in the solid surfaces, as the spheres do). It writes
``DIR/yade_flow.json``: per axis the flux through the outlet wall and the apparent permeability
k = Q mu L / (A dp) [m2], L and A those of the wall box; and ``DIR/yade_constrictions.txt``:
``i j k r`` per facet of three spheres (rows of packing.txt, sorted) with YADE's constriction
radius (``getConstrictionsFull``: the circle in the facet tangent to its three spheres). With
``--conductances``, also ``DIR/yade_conductances.txt``: ``i j k g`` per facet of three spheres
between two cells without a wall vertex, with YADE's conductance g [m3 / (Pa s)]
(``getConductivity``, at viscosity 1e-3 Pa s, unclamped).
"""
import json
import os
import sys

from yade import O, utils
from yade.wrapper import FlowEngine, ForceResetter, FrictMat

DP, MU = 10.0, 1e-3


def read_packing(path):
    box, rows = None, []
    for line in open(path):
        text = line.strip()
        if text.startswith("#"):
            words = text[1:].split()
            if words[:1] == ["box"]:
                box = [float(v) for v in words[1:7]]
            continue
        if text:
            rows.append([float(v) for v in text.replace(",", " ").split()[:4]])
    if box is None:
        raise SystemExit(f"{path}: no '# box xlo xhi ylo yhi zlo zhi' line: the walls are needed")
    return box, rows


def _constrictions(flow, n_walls, path):
    """The facets of three spheres: their sphere rows and YADE's constriction radius."""
    with open(path, "w") as f:
        for c in flow.getConstrictionsFull():
            a, b, radius = c[0], c[1], c[2]
            facet = sorted(set(flow.getVertices(a)) & set(flow.getVertices(b)))
            if len(facet) == 3 and min(facet) >= n_walls:  # the walls are bodies 0-5
                f.write(" ".join(str(v - n_walls) for v in facet) + f" {radius:.17g}\n")


def _conductances(flow, n_walls, path):
    """YADE's conductance of each facet of three spheres between two cells without a wall vertex."""
    with open(path, "w") as f:
        for c in range(flow.nCells()):
            vc = set(flow.getVertices(c))
            if min(vc) < n_walls:
                continue
            for t, nb in enumerate(flow.getNeighbors(c)):
                if nb <= c or min(flow.getVertices(nb)) < n_walls:
                    continue
                facet = sorted(vc & set(flow.getVertices(nb)))
                f.write(" ".join(str(v - n_walls) for v in facet) + f" {flow.getConductivity(c, t):.17g}\n")


def main(d, conductances=False):
    box, rows = read_packing(os.path.join(d, "packing.txt"))
    mat = O.materials.append(FrictMat(young=3.56e8, poisson=0.42, frictionAngle=0.61, density=3000))
    walls = []  # xlo, xhi, ylo, yhi, zlo, zhi: FlowEngine's wallIds order
    for a in range(3):
        for k, sense in ((0, 1), (1, -1)):
            walls.append(O.bodies.append(utils.wall(box[2 * a + k], axis=a, sense=sense, material=mat)))
    for x, y, z, r in rows:
        O.bodies.append(utils.sphere((x, y, z), r, material=mat))
    L = [box[2 * a + 1] - box[2 * a] for a in range(3)]
    try:
        yade_version = version  # noqa: F821 (a builtin of YADE's scripts)
    except NameError:
        yade_version = ""
    out = {"yade_version": yade_version, "dp": DP, "viscosity": MU,
           "n_spheres": len(rows), "box": box}
    for a, name in enumerate("xyz"):
        bc, val = [0] * 6, [0.0] * 6
        bc[2 * a] = bc[2 * a + 1] = 1
        val[2 * a] = DP
        flow = FlowEngine(dead=0, meshUpdateInterval=-1, useSolver=3, permeabilityFactor=1, viscosity=MU,
                          bndCondIsPressure=bc, bndCondValue=val, boundaryUseMaxMin=[0] * 6, wallIds=walls,
                          wallThickness=0, clampKValues=False, slipBoundary=False)
        O.engines = [ForceResetter(), flow]
        O.dt = 1e-7
        O.run(1, True)
        q = flow.getBoundaryFlux(walls[2 * a + 1])
        out[name] = {"outlet_flux": q, "permeability": abs(q) * MU * L[a] / (L[(a + 1) % 3] * L[(a + 2) % 3] * DP),
                     "n_cells": flow.nCells()}
        print(name, out[name])
        if a == 0:
            _constrictions(flow, len(walls), os.path.join(d, "yade_constrictions.txt"))
            if conductances:
                _conductances(flow, len(walls), os.path.join(d, "yade_conductances.txt"))
    with open(os.path.join(d, "yade_flow.json"), "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[2:] not in ([], ["--conductances"]):
        sys.exit("usage: yade -n -x flow_reference.py DIR [--conductances]")
    main(sys.argv[1], conductances=sys.argv[2:] == ["--conductances"])
