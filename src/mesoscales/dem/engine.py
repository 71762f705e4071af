"""A LAMMPS granular system between six frictionless planar walls, driven from Python in chunks.

Walls are moving ``region plane`` + ``fix wall/gran/region`` pairs (one fix per face and wall
group, so the wall stiffness 2 E r follows the particle's size), displaced continuously by
internal variables set before each chunk of ``run M``. Each fix acts on the spheres of its group
near the walls (re-assigned when the chunks' travel since the last assignment needs it). Per-face
forces come from two ``fix store/force`` around the wall fixes: their difference is each
sphere's wall force, which a frictionless axis-aligned plane exerts along its axis only, so the
force's components split it between the faces exactly.

Under ``mpiexec -n N`` every rank runs the same Python code and LAMMPS splits the atoms: per-atom
arrays and the wall contacts are gathered to every rank (ordered by atom id), the pair contacts
(a local compute) reach rank 0 through ``write_dump`` (for snapshots: recomputed by a serial
process from a restart file, see ``_serial_contacts``), and scalars that only rank 0 can compute
are broadcast with :meth:`Engine.broadcast`, so that every rank takes the same decisions.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .._portable import sphere_volumes
from ..cell import minimum_image, wrap
from ..config import DAMPING_FRAMES, MaterialConfig
from ..io import Packing
from ..schema import WALL_NAMES
from ..snapshots import Contacts
from . import _lammps
from .contact import assign_types, bin_edges, material_pair_coeffs, normal_stiffness, representative_radii


_log = logging.getLogger(__name__)
_BCAST_WIDTH = 8  # columns of the per-atom broadcast channel (a flag and 7 values)


#: Version of the DEM model (what a trajectory depends on beyond the config), stored with every DEM
#: product as ``dem_model``; a product of another model is not reused (``dem.study``).
#: 1: mesoscales 0.1.0, Cundall damping before the wall fixes (it saw the pair forces only).
#: 2: Cundall damping the last force fix (it sees the whole force, walls included); with it (0.2.0)
#: ``volumetric_strain`` became the box's (V - V0)/V0 (it was the sum of the engineering strains).
#: 3: each wall group's stiffness from the mean radius of its spheres weighted by radius
#: (``material.wall_group_radius = "weighted"``; "centre" gives model 2's walls).
DEM_MODEL = 3
DEM_MODEL_CHANGES = {
    1: "Cundall damping saw the pair forces only, which inflated the walled stresses (README, Damping)",
    2: "Cundall damping on each sphere's whole force, walls included",
    3: "wall stiffness from each wall group's radius-weighted mean radius, not its range's centre",
}
#: The boundaries (``Config.boundary``) whose trajectories model k changed from model k - 1 (a
#: periodic cell has no walls, so models 2 and 3 changed nothing there).
DEM_MODEL_AFFECTS = {2: frozenset({"walls"}), 3: frozenset({"walls"})}


class DEMError(RuntimeError):
    """The DEM failed (lost particles, servo instability, unreachable target)."""


@dataclass
class WallState:
    """Wall planes ``lo[a]``, ``hi[a]`` [m] for axes a = 0, 1, 2."""

    lo: np.ndarray
    hi: np.ndarray

    @property
    def lengths(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def box(self) -> np.ndarray:
        return np.stack([self.lo, self.hi], axis=1)

    def as_vector(self) -> np.ndarray:
        """(xlo, xhi, ylo, yhi, zlo, zhi)."""
        return self.box.ravel().copy()


#: neighbour-list skin [units of the smallest radius]: the preparation's, and the triaxial's default
DEFAULT_SKIN_FACTOR = 0.2


class Engine:
    """One LAMMPS instance holding a packing between walls.

    Parameters
    ----------
    packing : Packing
        Spheres and wall box.
    material : MaterialConfig
    density : float
        Particle density [kg/m3].
    timestep_factor : float
        dt = factor * sqrt(m_min / k_max(r_min)), k_max(r_min) = 2 E r_min (small sphere on a
        large one or on a wall: the stiffest spring a smallest mass sees).
    edges : ndarray, optional
        Radius bin edges (defaults to log bins spanning the radii).
    mass_floor : float
        Density scaling [m]: spheres smaller than this radius get the mass of a sphere of this
        radius (0: none). The time step, set by min_i sqrt(m_i / (2 E r_i)), grows by
        ``mass_floor / r_min`` when a sphere has about the floor radius (a continuous PSD). The
        floor follows uniform radius growth: ``fix adapt ... scale yes mass yes`` multiplies each
        mass by the cube of the radius ratio (per-atom density kept), so a grown packing carries
        the floor ``mass_floor * scale``.
    skin_factor : float
        Neighbour-list skin in units of the smallest radius at construction (a restart keeps
        the skin it was written with).
    """

    periodic = False
    mass_floor = 0.0
    wall_shells = True  # wall fixes on the near-wall groups (``_define_shells``)
    reuse_shells = True  # ... kept over chunks while the travel since their assignment allows it
    use_face_groups = True  # ... on each face's part of them, where LAMMPS has groups enough
    damping_frame = "absolute"  # the velocity the Cundall damping opposes (set_damping_frame)

    def __init__(self, packing: Packing, material: MaterialConfig, density: float, *, timestep_factor: float = 0.3,
                 edges: np.ndarray | None = None, friction: float | None = None, mass_floor: float = 0.0,
                 skin_factor: float = DEFAULT_SKIN_FACTOR):
        if packing.box is None:
            raise DEMError("the packing needs a wall box")
        self.mat = material
        self.density = float(density)
        self.n = packing.n
        self.lmp = _lammps.open_lammps()
        self.K = _lammps.constants()
        self._init_parallel()
        self.edges = edges if edges is not None else bin_edges(packing.radii.min(), packing.radii.max(), material.n_types)
        self.n_types = len(self.edges) - 1
        self.scale = 1.0  # current radius / radius at construction (uniform radius changes)
        self._coeff_scale = None
        self.friction = math.tan(math.radians(material.friction_deg)) if friction is None else float(friction)
        self.walls = WallState(packing.box[:, 0].astype(float).copy(), packing.box[:, 1].astype(float).copy())
        self.time = 0.0
        self.steps = 0
        self._wall_init = None  # wall reference positions, set by _define_walls
        self.mass_floor = float(mass_floor)
        self._skin_factor = float(skin_factor)
        self._setup(packing, timestep_factor)

    @classmethod
    def from_restart(cls, path: str, material: MaterialConfig, density: float, *, edges: np.ndarray, walls: WallState,
                     friction: float, scale: float, dt: float, skin: float, wall_init: np.ndarray | None = None,
                     time: float = 0.0, steps: int = 0) -> "Engine":
        """An engine continuing from a LAMMPS restart file written by :meth:`write_restart`.

        The restart holds the atoms (positions, velocities, spins, radii, masses, types), the
        groups, the pair style with its coefficients and its contact history; the rest (walls
        at ``walls``, time step ``dt``, neighbour skin, fixes, computes) is set up as in a new
        engine, from the state the caller saved with the restart file. ``wall_init`` must be the
        wall planes' reference positions of the engine that wrote the file (its ``wall_init``):
        the restart carries each wall region's last displacement, from which LAMMPS takes the
        wall velocity of the first step, so the regions must be displaced in the same frame.
        """
        return cls._from_restart(path, material, density, edges=edges, walls=walls, friction=friction,
                                 scale=scale, dt=dt, skin=skin, wall_init=wall_init, time=time, steps=steps)

    @classmethod
    def _from_restart(cls, path, material, density, *, edges, walls, friction, scale, dt, skin, wall_init, time,
                      steps) -> "Engine":
        self = cls.__new__(cls)
        self._wall_init = None if wall_init is None else np.asarray(wall_init, float).copy()
        self.mat = material
        self.density = float(density)
        self.lmp = _lammps.open_lammps()
        self.K = _lammps.constants()
        self._init_parallel()
        self.edges = np.asarray(edges, float)
        self.n_types = len(self.edges) - 1
        self.scale = float(scale)
        self._coeff_scale = None
        self.friction = float(friction)
        self.walls = WallState(np.asarray(walls.lo, float).copy(), np.asarray(walls.hi, float).copy())
        self.time = float(time)
        self.steps = int(steps)
        try:
            # step counter back to 0 (time kept): at step > 0 a new moving region takes its first
            # velocity from a stale previous displacement, which gave the walls a spurious
            # speed of ~100 m/s (and ~1e4 N damping forces) in the first step after a restart
            self.lmp.commands_list(["atom_modify map array", f"read_restart {path}", "comm_modify vel yes"])
            self.lmp.command(f"reset_timestep 0 time {float(self.lmp.get_thermo('time')):.17g}")
            self.n = int(self.lmp.get_natoms())
            self._configure(skin=skin, dt=dt, fresh=False)
        except Exception:
            self.close()
            raise
        return self

    # ------------------------------------------------------------------ set-up
    def _init_parallel(self) -> None:
        self.rank = int(self.lmp.extract_setting("world_rank"))
        self.nprocs = int(self.lmp.extract_setting("world_size"))
        env = _lammps.world()
        if (self.rank, self.nprocs) != env:
            self.close()
            raise DEMError(f"LAMMPS runs as rank {self.rank} of {self.nprocs}, the MPI environment says rank "
                           f"{env[0]} of {env[1]}: start every rank with the same mpiexec")

    def _cell(self, packing: Packing) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, str]:
        """LAMMPS boundary style, simulation box (lo, hi), atom positions and the number format of
        the box: a shrink-wrapped box twice the wall box, around the walls."""
        span = packing.box[:, 1] - packing.box[:, 0]
        return "m m m", packing.box[:, 0] - 0.5 * span, packing.box[:, 1] + 0.5 * span, packing.positions, ".12g"

    def _setup(self, packing: Packing, timestep_factor: float) -> None:
        L = self.lmp
        boundary, lo, hi, pos, f = self._cell(packing)
        types = assign_types(packing.radii, self.edges)
        cmds = [
            "units si",
            "atom_style sphere 1",
            "dimension 3",
            f"boundary {boundary}",
            "atom_modify map array",
            "comm_modify vel yes",
            f"region simbox block {lo[0]:{f}} {hi[0]:{f}} {lo[1]:{f}} {hi[1]:{f}} {lo[2]:{f}} {hi[2]:{f}}",
            f"create_box {self.n_types} simbox",
        ]
        L.commands_list(cmds)
        ids = np.arange(1, self.n + 1, dtype=np.int64)
        L.create_atoms(self.n, ids.tolist(), types.tolist(), np.asarray(pos).ravel().tolist())
        if L.get_natoms() != self.n:
            raise DEMError(f"LAMMPS created {L.get_natoms()} of {self.n} atoms")
        self._set_per_atom_radius(packing.radii)
        self._configure(skin=self._skin_factor * float(packing.radii.min()), dt=self._timestep(packing.radii, timestep_factor), fresh=True)

    def _configure(self, *, skin: float, dt: float, fresh: bool) -> None:
        """Everything a restart file does not hold: pair coefficients (and the pair style when
        ``fresh``), neighbour settings, integrator, damping, wall groups, computes, time step and
        walls; ends with a set-up run (forces and wall contacts of the current state)."""
        L = self.lmp
        self.skin = float(skin)
        # after read_restart too: re-defining pair granular (same style) keeps its contact history
        # (tangential springs come back exactly) and recomputes its cutoffs; with the restart's
        # own pair state, about 1 set-up in 100 got a corrupt neighbour cutoff in LAMMPS
        # 2024.8.29 ("box size << cutoff", "Too many neighbor bins") and the others a
        # process-dependent one, which changed the neighbour lists' order and so the results
        pair = ["pair_style granular", *self._pair_coeffs()]
        L.commands_list([
            *pair,
            f"neighbor {skin:.17g} bin",
            "neigh_modify delay 0 every 1 check yes",
            "fix integrate all nve/sphere",
        ])
        # continuous radius growth: s = exp(g (time - tg)) re-based at every run set-up (scale yes)
        L.commands_list([
            "variable grate internal 0.0",
            "variable tg internal 0.0",
            "variable gscale equal exp(v_grate*(time-v_tg))",
        ])
        self.growth_rate = 0.0
        self._grow_fix = False  # fix adapt exists only while radii grow (it costs ~30 % at N = 1000)
        self._damping_fix: list[str] = []  # the commands that remove the damping fixes
        self.n_wall = self.mat.wall_types
        # all, mesotmp, and per wall group wg, ws and six face groups: LAMMPS holds 32 groups
        self.face_groups = self.wall_shells and self.use_face_groups and 2 + 8 * self.n_wall <= 32
        per = self.n_types // self.n_wall
        for g in range(self.n_wall):  # (a restart file holds the groups; re-defining them adds nothing)
            L.command(f"group wg{g + 1} type {g * per + 1}:{(g + 1) * per}")
        if self.nprocs > 1:  # the channel of broadcast(): a per-atom array of rank 0's atoms
            L.command("fix mesobc all property/atom " + " ".join(f"d_mesobc{k}" for k in range(_BCAST_WIDTH)))
        L.commands_list([
            "compute cpl all pair/local dist force fx fy fz p1 p2 p3 cutoff radius",
            "compute cpp all property/local patom1 patom2 cutoff radius",
            "compute ke all ke",
            "thermo_style custom step atoms ke",
        ])
        self.dt = float(dt)
        L.command(f"timestep {self.dt:.17g}")
        self._wall_fixes: list[tuple[str, int]] = []
        self._wall_store = False
        types = self._types_by_id()
        self._type_counts = np.bincount(types - 1, minlength=self.n_types)[: self.n_types]
        self._wall_group = (types - 1) // (self.n_types // self.mat.wall_types)
        self._define_walls()
        self._place_walls()
        self._needs_setup = True
        L.command("run 0 post no")

    def masses(self, radii: np.ndarray) -> np.ndarray:
        """Particle masses [kg]: density x volume, with the :attr:`mass_floor` density scaling."""
        return self.density * sphere_volumes(np.maximum(radii, self.mass_floor * self.scale))

    def _timestep(self, radii: np.ndarray, factor: float) -> float:
        """factor x min_i sqrt(m_i / (2 E r_i)): the stiffest spring a sphere meets (a wall, or a much
        larger sphere: 2 E r_i) on its mass; without density scaling the smallest sphere's (a wall
        group's spring on its smallest sphere may be up to 10^(1/wall_types) times stiffer, its
        radius r_g lying within the group's range, so that sphere's step is up to sqrt(10^(1/2)) =
        1.78x shorter with two groups; factor 0.3 leaves a margin of ~3.7 to the critical step
        2 sqrt(m / k) even then)."""
        return float(factor * np.sqrt((self.masses(radii) / (2 * self.mat.young_modulus * radii)).min()))

    def _set_per_atom_radius(self, radii_by_id: np.ndarray) -> None:
        ids = self.ids()
        r = self.lmp.numpy.extract_atom("radius")
        m = self.lmp.numpy.extract_atom("rmass")
        rr = radii_by_id[ids - 1]
        r[:] = rr
        m[:] = self.masses(rr)

    def _pair_coeffs(self) -> list[str]:
        rep = representative_radii(self.edges) * self.scale
        self._coeff_scale = self.scale
        self._needs_setup = True
        return material_pair_coeffs(rep, self.mat, self.friction)

    def wall_stiffness(self) -> np.ndarray:
        """Wall stiffness 2 E r_g of each wall group, shape (wall_types,) [N/m].

        ``material.wall_group_radius`` "weighted": r_g = sum n_t r_t^2 / sum n_t r_t over the
        group's radius bins t (n_t spheres, bin radius r_t: the bins' geometric centres); "centre"
        (or a group without spheres): the geometric centre of the group's radius range. Computed
        from the atom types, which never change, so an engine from a restart file gets the same
        stiffness to the last digit."""
        per = self.n_types // self.mat.wall_types
        e = self.edges[::per]
        rep = np.sqrt(e[:-1] * e[1:])
        if self.mat.wall_group_radius == "weighted":
            r_t = representative_radii(self.edges)
            n_t = self._type_counts.astype(float)
            s1 = (n_t * r_t).reshape(-1, per).sum(1)
            s2 = (n_t * r_t**2).reshape(-1, per).sum(1)
            rep = np.where(s1 > 0, s2 / np.where(s1 > 0, s1, 1.0), rep)
        return normal_stiffness(rep * self.scale, np.inf, self.mat.young_modulus)

    def _define_walls(self) -> None:
        """Six moving plane regions, each displaced by D_f = p0_f + u_f (time - t0) - p_init_f, with
        p0, u, t0 internal variables set from Python before each chunk (continuous motion, no
        fix re-creation: re-creating ``fix wall/gran ... contacts`` leaks memory in LAMMPS)."""
        L = self.lmp
        if self._wall_init is None:
            self._wall_init = self.walls.as_vector()
        cur = self.walls.as_vector()  # = the reference positions, except when resuming from a restart
        L.command("variable wt0 internal 0.0")
        for f, name in enumerate(("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")):
            a, side = divmod(f, 2)
            L.commands_list([f"variable p0_{name} internal {cur[f]:.17g}", f"variable u_{name} internal 0.0",
                             f"variable D_{name} equal v_p0_{name}+v_u_{name}*(time-v_wt0)-{self._wall_init[f]:.17g}"])
            L.command(wall_region_command(f, self._wall_init[f], f"D_{name}"))
        if self.wall_shells:
            self._define_shells()

    def _define_shells(self) -> None:
        """Near-wall groups ``ws<g>``: the spheres of wall group g whose centre lies within the shell
        width ``shw<g>`` of a wall (outside a block that follows the walls inwards by that width),
        re-assigned before a chunk where the travel since the last assignment needs it
        (:meth:`_set_shells`; LAMMPS refuses dynamic groups for
        ``wall/gran/region``). The wall fixes act on these groups, so each of them evaluates its
        plane only for the spheres that can reach it during the chunk, not for all of them.

        The width is the group's largest radius plus a margin: the smallest radius, or four times
        the distance the fastest sphere and wall can close in during the chunk, whichever is
        larger. After each chunk, two blocks check the spheres outside the shell
        (:meth:`_check_shells`).

        Each face's fixes act on that face's part of the shell (``f<face><g>``: the spheres of
        ``ws<g>`` within the width of that face), not on the whole shell: a wall fix's cost is its
        group's size, and a sphere is near one face, seldom two (at N = 10,000 the 12 wall fixes
        cost 0.77 ms per step on whole shells and 0.53 ms on face groups, against 1.05 ms for the
        pair forces; LAMMPS timer, one core). LAMMPS holds 32 groups, so the face groups are used
        for up to three wall groups (``face_groups``)."""
        L = self.lmp
        L.command("group mesotmp empty")
        for g in range(1, self.n_wall + 1):
            for kind in ("sh", "ck", "tc"):
                L.command(f"variable {kind}w{g} internal 0.0")
                bounds = []
                for f, name in enumerate(WALL_NAMES):
                    sign = "+" if f % 2 == 0 else "-"
                    L.command(f"variable {kind}{name}{g} equal v_p0_{name}+v_u_{name}*(time-v_wt0){sign}v_{kind}w{g}")
                    bounds.append(f"v_{kind}{name}{g}")
                L.command(f"region R{kind}{g} block {' '.join(bounds)} side out units box")
            L.command(f"group ws{g} union wg{g}")
            if self.face_groups:
                for f, name in enumerate(WALL_NAMES):  # the half-space within the shell width of face f
                    a, side = divmod(f, 2)
                    bounds = ["INF"] * 6
                    bounds[2 * a + (1 - side)] = f"v_sh{name}{g}"
                    L.command(f"region Rf{name}{g} block {' '.join(bounds)} units box")
                    L.command(f"group f{name}{g} union wg{g}")
        for kind in ("ck", "tc"):  # spheres of group g within the check width of a wall, outside the shell
            L.command(f"variable {kind}miss equal " + "+".join(f"count(wg{g},R{kind}{g})-count(ws{g},R{kind}{g})"
                                                               for g in range(1, self.n_wall + 1)))
        L.commands_list(["compute vhi all reduce max vx vy vz", "compute vlo all reduce min vx vy vz"])
        self._shell_on = np.zeros(self.n_wall, bool)
        self._shell_allow = -1.0  # travel [m] the current assignment still covers (< 0: none)
        self._shell_scale = self.scale
        self.shell_assignments = 0

    def closure_bound(self, steps: int, wall_speed: float) -> float:
        """How far a sphere and a wall can close in during a chunk of ``steps`` steps [m]:
        ``(v_max + wall_speed) steps dt``, v_max the fastest sphere now (bounded by sqrt(3) times
        its largest velocity component)."""
        v = np.abs(np.r_[self._global_vector("vhi", 3), self._global_vector("vlo", 3)]).max()
        return float((math.sqrt(3.0) * v + wall_speed) * steps * self.dt)

    def shell_widths(self, steps: int, wall_speed: float, *, closure: float | None = None) -> np.ndarray:
        """Shell width of each wall group [m], shape (wall_types,), for a chunk of ``steps`` steps:
        its largest radius at the end of the chunk plus the margin ``max(r_min, 4 c)``, c the
        :meth:`closure_bound` of the chunk (``closure`` where already known)."""
        c = self.closure_bound(steps, wall_speed) if closure is None else closure
        return self._largest_radii(steps) + max(self.edges[0] * self.scale, 4.0 * c)

    def _largest_radii(self, steps: int) -> np.ndarray:
        """Largest radius of each wall group at the end of a chunk of ``steps`` steps [m]."""
        per = self.n_types // self.n_wall
        return self.edges[per::per] * self.scale * math.exp(max(self.growth_rate, 0.0) * steps * self.dt)

    def _global_vector(self, compute: str, n: int) -> np.ndarray:
        return np.array(self.lmp.numpy.extract_compute(compute, self.K.STYLE_GLOBAL, self.K.TYPE_VECTOR)[:n])

    def _set_shells(self, steps: int, vel: np.ndarray, lengths: np.ndarray) -> None:
        """Re-assign the near-wall groups for a chunk of ``steps`` steps with wall velocities ``vel``
        (shape (6,), m/s); ``lengths``: the smallest wall box lengths over the chunk, shape (3,)
        [m]. Where the width reaches 0.45 of the box, the group is its whole wall group.

        The groups are kept from an earlier chunk (``reuse_shells``) while the radii stay as they
        were and the sum of the chunks' :meth:`closure_bound` since the assignment, this one's
        included, stays within a quarter of the margin: the same factor 4 as a shell made for one
        chunk. Re-assigning them is ~50 group commands, about 3 % of a chunk's time at N =
        10,000 in shear (``benchmarks/dem_shells.py``); the trajectory is the same either way."""
        speed = float(np.abs(vel).max())
        c = self.closure_bound(steps, speed)
        if (self.reuse_shells and self.growth_rate == 0.0 and self.scale == self._shell_scale
                and c <= self._shell_allow):
            self._shell_allow -= c
            return
        L = self.lmp
        w = self.shell_widths(steps, speed, closure=c)
        r_hi = self._largest_radii(steps)
        self._shell_on = w < 0.45 * float(lengths.min())
        self.shell_assignments += 1
        # what the margin covers beyond this chunk (0 or more: the margin is at least 4 c); with
        # growing radii the widths hold for one chunk only
        self._shell_allow = max(0.0, float((w - r_hi).min()) / 4.0 - c) if self.growth_rate == 0.0 else -1.0
        self._shell_scale = self.scale
        cmds = []
        for g in range(1, self.n_wall + 1):
            cmds.append(f"group ws{g} clear")
            on = bool(self._shell_on[g - 1])
            L.set_internal_variable(f"shw{g}", float(w[g - 1]) if on else 0.0)
            # after the chunk: within half the margin (ck) or within the largest radius (tc) of a wall
            L.set_internal_variable(f"ckw{g}", float(0.5 * (w[g - 1] + r_hi[g - 1])) if on else 0.0)
            L.set_internal_variable(f"tcw{g}", float(r_hi[g - 1]) if on else 0.0)
            cmds += (["group mesotmp clear", f"group mesotmp region Rsh{g}", f"group ws{g} intersect mesotmp wg{g}"]
                     if on else [f"group ws{g} union wg{g}"])
            for name in WALL_NAMES if self.face_groups else ():
                cmds += ([f"group f{name}{g} clear", "group mesotmp clear", f"group mesotmp region Rf{name}{g}",
                          f"group f{name}{g} intersect mesotmp ws{g}"]
                         if on else [f"group f{name}{g} union wg{g}"])
        L.commands_list(cmds)

    def _check_shells(self) -> None:
        """After a chunk. A sphere outside its shell that ended within its group's largest radius of
        a wall may have touched it without a force: an error. One that ended within half the
        margin moved more than twice as far as the margin allowed for: the shells are switched
        off for the rest of this engine's life (every wall fix on its whole group; a warning)."""
        if not self._shell_on.any():
            return
        touched = int(round(self.lmp.extract_variable("tcmiss")))
        if touched:
            raise DEMError(f"{touched} spheres reached a wall from outside its near-wall group within one chunk "
                           f"(they moved over a smallest radius or 4x the fastest sphere's travel): the packing "
                           f"is exploding or the chunk is too long")
        near = int(round(self.lmp.extract_variable("ckmiss")))
        if near:
            _log.warning(
                "%d spheres came within half the margin of a wall from outside their near-wall group in one chunk: "
                "the wall fixes act on whole wall groups from now on", near)
            self.wall_shells = False
            self._shell_on[:] = False
            faces = WALL_NAMES if self.face_groups else ()
            self.lmp.commands_list([f"group {grp}{g} union wg{g}" for g in range(1, self.n_wall + 1)
                                    for grp in ("ws", *(f"f{name}" for name in faces))])

    def _place_walls(self) -> None:
        """(Re-)create the wall fixes: one per face and wall group (stiffness 2 E r_g), between two
        ``fix store/force`` (``wfa`` before them, ``wfb`` after), whose difference is the force the
        walls added to each sphere in the last step (post_force runs the fixes in the order they
        were defined). The fixes' own ``contacts`` output costs more than the pair forces: each of
        the 12 fixes clears an (atoms, 8) array every step (12 fixes at N = 10,000: 3.9 ms per
        step, against 1.2 ms for the pair forces)."""
        L = self.lmp
        for fid in [f for f, _ in self._wall_fixes] + (["wfa", "wfb"] if self._wall_store else []):
            L.command(f"unfix {fid}")
        self._wall_fixes = []
        kw = self.wall_stiffness()
        self._wall_k = kw.copy()
        L.command("fix wfa all store/force")
        for f, name in enumerate(WALL_NAMES):
            for g in range(1, self.n_wall + 1):
                fid = f"W{name}{g}"
                L.command(wall_fix_command(fid, self.wall_fix_group(name, g), kw[g - 1], self.mat.restitution,
                                           f"R{name}"))
                self._wall_fixes.append((fid, f))
        L.command("fix wfb all store/force")
        self._wall_store = True
        self._wall_scale = self.scale
        self._define_damping()
        self._needs_setup = True

    def wall_fix_group(self, face: str, g: int) -> str:
        """The group the wall fix of face ``face`` (``xlo`` ... ``zhi``) and wall group ``g`` acts on:
        that face's part of the near-wall shell, the whole shell, or the whole wall group."""
        if not self.wall_shells:
            return f"wg{g}"
        return f"f{face}{g}" if self.face_groups else f"ws{g}"

    def _define_damping(self) -> None:
        """(Re-)define Cundall's local damping as the last force fix, so that it sees each sphere's
        whole force, walls included (post_force runs the fixes in the order they were defined).
        Each force component f is damped by -g |f| sign(v): on the force a sphere feels from the
        pair forces alone, a sphere pressed on a moving wall would be damped by g times its wall
        load (20 % at g = 0.2) against the wall's motion, which adds that much to the axial wall
        stress and takes it off the lateral one (tests/test_dem_study.py); on the whole force it is
        damped by g times its unbalanced force, as in Cundall's scheme and YADE's."""
        if self.mat.cundall_damping <= 0:
            return
        if self._damping_fix:
            self.lmp.commands_list(self._damping_fix)
        g = self.mat.cundall_damping
        if self.damping_frame == "absolute" or self.periodic:
            self.lmp.command(f"fix cundall all damping/cundall {g:g} {g:g}")
            self._damping_fix = ["unfix cundall"]
        else:
            self.lmp.commands_list(affine_damping_commands(g))
            self._damping_fix = ["unfix cundall", "unfix cundallr"]

    def set_damping_frame(self, frame: str) -> None:
        """The velocity the Cundall damping opposes from the next run on: "absolute" (each
        sphere's own velocity, ``fix damping/cundall``) or "affine" (its velocity relative to
        the homogeneous deformation of the wall box, v - v_affine(x), with v_affine linear along
        each axis between the two walls' current velocities; :func:`affine_damping_commands`).
        Each force component f is damped by -g f s, s = +1 where f (v - v_affine) >= 0 and -1
        otherwise, as ``fix damping/cundall`` does with v; the torques as there. In a periodic
        cell the velocities are already relative to the cell's deformation (``remap x``): both
        frames are the same there."""
        if frame not in DAMPING_FRAMES:
            raise ValueError(f"damping frame {frame!r} must be one of {', '.join(map(repr, DAMPING_FRAMES))}")
        if frame == self.damping_frame:
            return
        self.damping_frame = frame
        self._define_damping()
        self._needs_setup = True

    # ------------------------------------------------------------------ controls
    def set_friction(self, mu: float) -> None:
        self.friction = float(mu)
        self.lmp.commands_list(self._pair_coeffs())

    def set_walls(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Wall positions at the end of the next :meth:`run`; the walls move there at constant speed."""
        self._target = WallState(np.asarray(lo, float).copy(), np.asarray(hi, float).copy())

    def _refresh_stiffness(self) -> None:
        """Follow uniform radius changes: k_n is proportional to r (update after a 0.5 % drift)."""
        if abs(self.scale / self._coeff_scale - 1) > 5e-3:
            self.lmp.commands_list(self._pair_coeffs())
        if abs(self.scale / self._wall_scale - 1) > 2e-2:
            self._place_walls()

    def set_growth_rate(self, rate: float) -> None:
        """Relative radius growth rate d(ln r)/dt [1/s] applied continuously during the next runs."""
        self.growth_rate = float(rate)
        if rate != 0.0 and not self._grow_fix:
            self.lmp.command("fix grow all adapt 1 atom diameter v_gscale scale yes reset no mass yes")
            self._grow_fix = True
        elif rate == 0.0 and self._grow_fix:
            self.lmp.command("unfix grow")
            self._grow_fix = False
        self._needs_setup = True

    def run(self, steps: int) -> None:
        """Advance ``steps`` time steps, moving the walls linearly to the positions last given to
        :meth:`set_walls` and growing the radii at the current growth rate. The LAMMPS set-up
        (``pre yes``) runs only when coefficients, fixes or radii changed."""
        if steps <= 0:
            return
        L = self.lmp
        self._refresh_stiffness()
        target = getattr(self, "_target", None) or self.walls
        now = float(L.get_thermo("time"))
        cur = self.walls.as_vector()
        vel = (target.as_vector() - cur) / (steps * self.dt)
        L.set_internal_variable("wt0", now)
        for f, name in enumerate(("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")):
            L.set_internal_variable(f"p0_{name}", float(cur[f]))
            L.set_internal_variable(f"u_{name}", float(vel[f]))
        L.set_internal_variable("grate", self.growth_rate)
        L.set_internal_variable("tg", now)
        if self.wall_shells:
            self._set_shells(steps, vel, np.minimum(self.walls.lengths, target.lengths))
        pre = "yes" if (self._needs_setup or self.growth_rate != 0.0) else "no"
        L.command(f"run {int(steps)} pre {pre} post no")
        self._needs_setup = False
        if self.wall_shells:
            self._check_shells()
        self.walls = WallState(target.lo.copy(), target.hi.copy())
        self._target = None
        self.scale *= math.exp(self.growth_rate * steps * self.dt)
        self.time += steps * self.dt
        self.steps += steps
        if L.get_natoms() != self.n:
            raise DEMError(f"lost particles: {self.n - L.get_natoms()} of {self.n} left the simulation box")

    # ------------------------------------------------------------------ measurements
    def ids(self) -> np.ndarray:
        return self.lmp.numpy.extract_atom("id")[: self.nlocal()].astype(np.int64)

    def nlocal(self) -> int:
        return int(self.lmp.extract_global("nlocal"))

    def per_atom(self, name: str) -> np.ndarray:
        """Per-atom array sorted by id (copy), shape (n,) or (n, 3); gathered from all ranks under MPI."""
        if self.nprocs > 1:
            count = 3 if name in ("x", "v", "f", "omega", "torque") else 1
            arr = np.ctypeslib.as_array(self.lmp.gather_atoms(name, 1, count)).copy()
            return arr.reshape(-1, 3) if count == 3 else arr
        nl = self.nlocal()
        arr = np.array(self.lmp.numpy.extract_atom(name)[:nl])
        out = np.empty_like(arr)
        out[self.ids() - 1] = arr
        return out

    def radii(self) -> np.ndarray:
        return self.per_atom("radius")

    def solid_volume(self) -> float:
        if self.nprocs > 1:
            return float(sphere_volumes(self.radii()).sum())
        nl = self.nlocal()
        r = self.lmp.numpy.extract_atom("radius")[:nl]
        return float(sphere_volumes(r).sum())

    def kinetic_energy(self) -> float:
        return float(self.lmp.numpy.extract_compute("ke", self.K.STYLE_GLOBAL, self.K.TYPE_SCALAR))

    def broadcast(self, values) -> np.ndarray:
        """Rank 0's ``values`` (at most 7 floats) on every rank; the values themselves in serial.

        Rank 0 writes them into per-atom properties of one of its atoms, every other entry is 0,
        and the sums of the gathered properties are exact copies.
        """
        v = np.asarray(values, float).ravel()
        if self.nprocs == 1:
            return v
        if v.size > _BCAST_WIDTH - 1:
            raise ValueError(f"broadcast of {v.size} values: at most {_BCAST_WIDTH - 1}")
        nl = self.nlocal()
        head = np.r_[1.0, v]
        tot = np.zeros(head.size)
        for k in range(head.size):  # one gather per value (8 properties exist)
            col = self.lmp.numpy.extract_atom(f"d_mesobc{k}")
            if nl:
                col[:nl] = 0.0
                if self.rank == 0:
                    col[0] = head[k]
            tot[k] = np.ctypeslib.as_array(self.lmp.gather(f"d_mesobc{k}", 1, 1)).sum()
        if tot[0] != 1.0:
            raise DEMError("MPI rank 0 owns no particle, so it cannot broadcast: run on fewer ranks")
        return tot[1:1 + v.size].copy()

    def _types_by_id(self) -> np.ndarray:
        """Atom type (1-based) of each sphere by id, shape (n,), on every rank: types never change."""
        if self.nprocs > 1:
            return np.ctypeslib.as_array(self.lmp.gather_atoms("type", 0, 1)).astype(np.int64)
        types = np.empty(self.n, np.int64)
        types[self.ids() - 1] = self.lmp.numpy.extract_atom("type")[: self.nlocal()]
        return types

    def _wall_force_per_atom(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids, positions [m], wall force [N]) of the spheres, shapes (n,), (n, 3), (n, 3): the
        force the wall fixes added in the last step (``wfb - wfa``, exactly 0 without a wall
        force). Local atoms in serial, all atoms by id on every rank under MPI."""
        if self.nprocs > 1:
            fa, fb = (np.ctypeslib.as_array(self.lmp.gather(f"f_{k}", 1, 3)).reshape(-1, 3) for k in ("wfa", "wfb"))
            x = np.ctypeslib.as_array(self.lmp.gather_atoms("x", 1, 3)).reshape(-1, 3)
            return np.arange(1, self.n + 1, dtype=np.int64), x.copy(), fb - fa
        nl = self.nlocal()
        fa, fb = (np.asarray(self.lmp.numpy.extract_fix(k, self.K.STYLE_ATOM, self.K.TYPE_ARRAY))[:nl] for k in ("wfa", "wfb"))
        return self.ids(), np.array(self.lmp.numpy.extract_atom("x")[:nl]), fb - fa

    def _wall_contact_masks(self, x: np.ndarray, r: np.ndarray) -> list[np.ndarray]:
        """Per face (xlo .. zhi), which spheres touch it (centre closer to the plane than the
        radius, as the wall fix decides; a touching sphere's force may be exactly 0 where the
        damping limit cuts it). A frictionless plane of axis a pushes along a only, so the wall
        force's component a is that face's (a sphere cannot touch both faces of an axis)."""
        planes = self.walls.as_vector()
        out = []
        for f in range(6):
            a, side = divmod(f, 2)
            gap = x[:, a] - planes[f] if side == 0 else planes[f] - x[:, a]
            out.append(gap < r)
        return out

    def _local_radii(self) -> np.ndarray:
        return self.radii() if self.nprocs > 1 else np.array(self.lmp.numpy.extract_atom("radius")[: self.nlocal()])

    def wall_contacts_raw(self) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
        """Atom ids and, per face (0..5), an array of shape (len(ids), 8): contact flag, force on
        the particle (along the face's axis), contact point (on the wall plane), radius. Local
        atoms in serial, all atoms (by id) on every rank under MPI."""
        ids, x, w = self._wall_force_per_atom()
        r = self._local_radii()
        planes = self.walls.as_vector()
        out = []
        for f, on in enumerate(self._wall_contact_masks(x, r)):
            a = f // 2
            arr = np.zeros((ids.size, 8))
            arr[on, 0] = 1.0
            arr[on, 1 + a] = w[on, a]
            arr[on, 4:7] = x[on]
            arr[on, 4 + a] = planes[f]
            arr[on, 7] = r[on]
            out.append((f, arr))
        return ids, out

    def wall_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward normal force on each wall (xlo, xhi, ylo, yhi, zlo, zhi) [N] and the summed
        contact stiffness on each wall [N/m]."""
        ids, x, w = self._wall_force_per_atom()
        k = self._wall_k[self._wall_group[ids - 1]]
        F = np.zeros(6)
        K = np.zeros(6)
        for f, on in enumerate(self._wall_contact_masks(x, self._local_radii())):
            a, side = divmod(f, 2)
            F[f] = (1 if side == 0 else -1) * w[on, a].sum()
            K[f] = k[on].sum()
        return F, K

    def wall_stress(self) -> np.ndarray:
        """Principal wall stresses (sigma_xx, sigma_yy, sigma_zz) [Pa], compression positive:
        mean of the two opposite faces' forces over the current face area."""
        F, _ = self.wall_forces()
        Ls = self.walls.lengths
        area = np.array([Ls[1] * Ls[2], Ls[0] * Ls[2], Ls[0] * Ls[1]])
        return 0.5 * (F[0::2] + F[1::2]) / area

    def pair_contacts(self) -> dict[str, np.ndarray]:
        """Particle-particle contacts from ``compute pair/local``: ids, branch x_i - x_j, normal and
        tangential force on i. Under MPI the table is gathered on rank 0
        (:meth:`_gathered_pair_rows`); the other ranks get an empty table."""
        rows = self._gathered_pair_rows() if self.nprocs > 1 else self._local_pair_rows()
        if rows.size == 0:
            return self._empty_pair_contacts()
        A, I = rows[:, :8], rows[:, 8:10].astype(np.int64)
        return {"id_i": I[:, 0], "id_j": I[:, 1], "dist": A[:, 0], "fn_signed": A[:, 1], "fn": A[:, 2:5], "ft": A[:, 5:8]}

    def _local_pair_rows(self) -> np.ndarray:
        """(rows, 10) pair/local columns and the two atom ids of this rank's pairs."""
        n_rows = self.lmp.extract_compute("cpl", self.K.STYLE_LOCAL, self.K.SIZE_ROWS)
        if not n_rows:
            return np.zeros((0, 10))
        A = self.lmp.numpy.extract_compute("cpl", self.K.STYLE_LOCAL, self.K.TYPE_ARRAY)
        I = self.lmp.numpy.extract_compute("cpp", self.K.STYLE_LOCAL, self.K.TYPE_ARRAY)
        return np.c_[np.asarray(A, float).reshape(-1, 8), np.asarray(I, float).reshape(-1, 2)]

    def _shared_rows_dir(self) -> str | None:
        """Under MPI: a directory that every rank of this engine sees, made by rank 0 in its temp
        directory (the others find it by a name broadcast from rank 0), or None where some rank
        does not see it (ranks on other nodes, each with its own /tmp). Decided once per engine;
        collective."""
        import os
        import secrets
        import socket
        import tempfile

        if hasattr(self, "_rows_dir"):
            return self._rows_dir
        token = int(self.broadcast([float(secrets.randbits(48)) if self.rank == 0 else 0.0])[0])
        path = os.path.join(tempfile.gettempdir(), f"mesoscales_rows_{token:012x}")
        if self.rank == 0:
            remove_stale_rows_dirs(tempfile.gettempdir())
            os.makedirs(path, exist_ok=True)
            with open(os.path.join(path, "owner"), "w") as fh:
                fh.write(f"{socket.gethostname()} {os.getpid()}\n")
        _lammps.barrier()
        if self.rank > 0 and os.path.isdir(path):
            open(os.path.join(path, f"seen_{self.rank}"), "w").close()
        _lammps.barrier()
        seen = all(os.path.exists(os.path.join(path, f"seen_{r}")) for r in range(1, self.nprocs)) if self.rank == 0 else False
        shared = self.broadcast([float(seen)])[0] == 1.0
        if self.rank == 0 and not shared:
            import shutil

            shutil.rmtree(path, ignore_errors=True)
        self._rows_dir = path if shared else None
        self._rows_calls = 0
        if not shared and self.rank == 0:
            _log.info("MPI ranks share no temp directory: contact tables go through write_dump")
        return self._rows_dir

    def _gathered_pair_rows(self) -> np.ndarray:
        """(rows, 10) pair/local columns and atom ids of every rank, on rank 0 (empty elsewhere),
        in rank order: the rows of :meth:`_dumped_pair_contacts` to the last bit (tested), without
        formatting and parsing them as text (3 ms against 45 ms at N = 10,000). Each rank saves its
        own rows in binary to :meth:`_shared_rows_dir`; where the ranks share none, the dump."""
        import os

        d = self._shared_rows_dir()
        if d is None:
            return self._dumped_pair_contacts()
        rows = self._local_pair_rows()
        self._rows_calls += 1
        name = lambda r: os.path.join(d, f"rows_{r}_{self._rows_calls}.npy")  # noqa: E731
        if self.rank > 0:
            tmp = name(self.rank) + ".part.npy"
            np.save(tmp, rows)
            os.replace(tmp, name(self.rank))  # complete when it appears
        _lammps.barrier()
        if self.rank != 0:
            return np.zeros((0, 10))
        parts = [rows]
        for r in range(1, self.nprocs):
            parts.append(np.load(name(r)))
            os.unlink(name(r))
        return np.concatenate(parts)

    def _dumped_pair_contacts(self) -> np.ndarray:
        """(rows, 10) pair/local columns and the two atom ids, on rank 0 (empty elsewhere)."""
        import os
        import tempfile

        fd, path = tempfile.mkstemp(prefix="mesoscales_contacts_", suffix=".txt")  # rank 0's name is the one used
        os.close(fd)
        try:
            self.lmp.command(f"write_dump all local {path} c_cpl[*] c_cpp[*] modify format float %.17g")
            if self.rank != 0:
                return np.zeros((0, 10))
            with open(path) as fh:
                head = [next(fh) for _ in range(9)]
                n_rows = int(head[3])
                rows = np.loadtxt(fh, ndmin=2) if n_rows else np.zeros((0, 10))
            if rows.shape != (n_rows, 10):
                raise DEMError(f"contact dump {path}: {rows.shape} values for {n_rows} contacts")
            return rows
        finally:
            os.unlink(path)

    def _serial_pair_contacts(self) -> dict[str, np.ndarray]:
        """Under MPI: the pair contacts of the current state as a serial LAMMPS reports them, from
        a restart file read by a serial process (see ``_serial_contacts``); on rank 0 (empty
        elsewhere). Collective (it writes a restart file)."""
        import dataclasses
        import json
        import os
        import shutil
        import subprocess
        import sys
        import tempfile

        from ._serial_contacts import serial_environment

        d = tempfile.mkdtemp(prefix="mesoscales_serial_")  # rank 0's name is the one used
        try:
            restart = os.path.join(d, "state.restart")
            self.write_restart(restart)
            if self.rank != 0:
                return self._empty_pair_contacts()
            params = {"material": dataclasses.asdict(self.mat), "density": self.density, "edges": self.edges.tolist(),
                      "walls_lo": self.walls.lo.tolist(), "walls_hi": self.walls.hi.tolist(), "friction": self.friction,
                      "scale": self.scale, "dt": self.dt, "skin": self.skin, "wall_init": self._wall_init.tolist(),
                      "time": self.time, "steps": self.steps, "periodic": self.periodic}
            pj, out = os.path.join(d, "params.json"), os.path.join(d, "contacts.npz")
            with open(pj, "w") as fh:
                json.dump(params, fh)
            r = subprocess.run([sys.executable, "-m", "mesoscales.dem._serial_contacts", restart, pj, out],
                               env=serial_environment(), capture_output=True, text=True)
            if r.returncode != 0:
                raise DEMError(f"serial contact recomputation failed: {r.stderr.strip()[-2000:]}")
            with np.load(out) as z:
                return {k: z[k] for k in z.files}
        finally:
            shutil.rmtree(d, ignore_errors=True)

    @staticmethod
    def _empty_pair_contacts() -> dict[str, np.ndarray]:
        z = np.zeros((0, 3))
        return {"id_i": np.zeros(0, np.int64), "id_j": np.zeros(0, np.int64), "dist": np.zeros(0), "fn_signed": np.zeros(0),
                "fn": z, "ft": z}

    def contacts(self, *, exact: bool = False) -> Contacts:
        """The full contact table (particles and walls), indices 0-based by id.

        Under MPI the table is on rank 0 only (empty elsewhere); LAMMPS misreports the forces of
        pairs straddling two subdomains there, which ``exact=True`` avoids by recomputing the
        pair contacts in a serial process from a restart file (for snapshots; seconds at N = 10,000).
        """
        pc = self._serial_pair_contacts() if (exact and self.nprocs > 1) else self.pair_contacts()
        pos = self.per_atom("x")
        rad = self.radii()
        i = pc["id_i"] - 1
        j = pc["id_j"] - 1
        branch = pos[j] - pos[i]
        dist = np.linalg.norm(branch, axis=1)
        delta = rad[i] + rad[j] - dist
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = branch / dist[:, None]
        point = pos[i] + unit * (rad[i] - delta / 2)[:, None]
        parts_i = [i]
        parts_j = [j]
        fn = [pc["fn"]]
        ft = [pc["ft"]]
        br = [branch]
        pt = [point]
        ids, walls = self.wall_contacts_raw()
        for f, arr in walls:
            on = np.flatnonzero(arr[:, 0] != 0)
            if on.size == 0:
                continue
            wall = np.full(on.size, f)
            ii = ids[on] - 1
            cp = arr[on, 4:7]
            parts_i.append(ii)
            parts_j.append(-1 - wall)
            fn.append(arr[on, 1:4])
            ft.append(np.zeros((on.size, 3)))
            br.append(2 * (cp - pos[ii]))
            pt.append(cp)
        return Contacts(np.concatenate(parts_i), np.concatenate(parts_j), np.concatenate(fn), np.concatenate(ft),
                        np.concatenate(br), np.concatenate(pt))

    def close(self) -> None:
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None
        if self.rank == 0 and getattr(self, "_rows_dir", None):
            import shutil

            shutil.rmtree(self._rows_dir, ignore_errors=True)
            self._rows_dir = None

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def write_restart(self, path: str) -> None:
        self.lmp.command(f"write_restart {path}")

    def packing(self) -> Packing:
        return Packing(self.per_atom("x"), self.radii(), self.walls.box.copy())


def remove_stale_rows_dirs(tmpdir: str) -> list[str]:
    """Remove the shared contact-rows directories (``Engine._shared_rows_dir``) in ``tmpdir`` left
    by MPI runs that were killed: those whose owner (rank 0) ran on this host under a process id
    that no longer exists. Directories of other hosts, of live processes, or without an owner file
    are left alone. Returns the paths removed."""
    import glob
    import os
    import shutil
    import socket

    host, gone = socket.gethostname(), []
    for d in glob.glob(os.path.join(tmpdir, "mesoscales_rows_*")):
        try:
            with open(os.path.join(d, "owner")) as fh:
                owner_host, pid = fh.read().split()
            if owner_host != host:
                continue
            os.kill(int(pid), 0)  # raises when no such process
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
            gone.append(d)
        except (OSError, ValueError):  # no or unreadable owner file, or a process of another user
            continue
    return gone


def wall_region_command(face: int, position: float, displacement_var: str) -> str:
    """``region R<face> plane ...`` for wall ``face`` (0..5 = xlo..zhi) at ``position``, normal into
    the sample, displaced along its axis by the equal-style variable ``displacement_var``."""
    a, side = divmod(face, 2)
    point = ["0", "0", "0"]
    point[a] = f"{position:.17g}"
    normal = ["0", "0", "0"]
    normal[a] = "1" if side == 0 else "-1"
    move = ["NULL", "NULL", "NULL"]
    move[a] = f"v_{displacement_var}"
    return f"region R{WALL_NAMES[face]} plane {' '.join(point)} {' '.join(normal)} move {' '.join(move)} units box"


def affine_damping_commands(gamma: float) -> list[str]:
    """Cundall's local damping on the velocity relative to the wall box's affine deformation.

    Per axis k, the walls' planes p_lo, p_hi move at u_lo, u_hi (the internal variables of
    :meth:`Engine._define_walls`: p = p0 + u (time - t0)), so the affine velocity at x_k is
    v_a = u_lo + (u_hi - u_lo) (x_k - p_lo) / (p_hi - p_lo), exact at every step of a chunk. The
    damping force -gamma f_k s_k (s_k = +1 where f_k (v_k - v_a) >= 0, else -1: ``fix
    damping/cundall``'s sign with v - v_a for v) is added by ``fix addforce`` on each sphere's
    whole force (the last force fix); the torques are damped by ``fix damping/cundall 0 gamma``.
    With the walls at rest it is ``fix damping/cundall gamma gamma`` to round-off."""
    cmds = []
    for k in "xyz":
        plo, phi = (f"(v_p0_{k}{s}+v_u_{k}{s}*(time-v_wt0))" for s in ("lo", "hi"))
        cmds += [
            f"variable mb{k} equal (v_u_{k}hi-v_u_{k}lo)/({phi}-{plo})",
            f"variable ma{k} equal v_u_{k}lo-v_mb{k}*{plo}",
            f"variable md{k} atom -{gamma:.17g}*f{k}*(2*(f{k}*(v{k}-v_ma{k}-v_mb{k}*{k})>=0)-1)",
        ]
    return cmds + ["fix cundall all addforce v_mdx v_mdy v_mdz", f"fix cundallr all damping/cundall 0 {gamma:g}"]


def wall_fix_command(fid: str, group: str, stiffness: float, restitution: float, region: str) -> str:
    """A frictionless linear wall on ``region`` for ``group``."""
    return (f"fix {fid} {group} wall/gran/region granular hooke {stiffness:.10g} {restitution:.6g} "
            f"tangential linear_nohistory 0 0 damping coeff_restitution limit_damping region {region}")


class PeriodicEngine(Engine):
    """A LAMMPS granular system in a fully periodic cell (``boundary p p p``), without walls.

    The cell is the packing's ``box``; :attr:`walls` follows the LAMMPS box (its planes ``lo``,
    ``hi``). Stresses come from the pair virial (``compute pressure NULL virial``: the walls'
    stresses of a walled sample, without the kinetic part, compression positive), and the box is
    deformed by ``fix deform/pressure`` (:meth:`set_deform`): stress-controlled axes follow
    dL/dt = L k (sigma_t - sigma) / sigma_t, a strain-controlled axis moves its length at a
    constant velocity. Branch vectors of contacts are minimum images, so a contact across a
    periodic face is the same as one inside the cell.
    """

    periodic = True
    wall_shells = False

    def _cell(self, packing: Packing) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, str]:
        """Fully periodic: the box is the cell itself (exact digits), positions wrapped into it."""
        return "p p p", packing.box[:, 0], packing.box[:, 1], wrap(packing.positions, packing.box), ".17g"

    def _configure(self, *, skin: float, dt: float, fresh: bool) -> None:
        self._deform: str | None = None
        self.lmp.command("compute pvir all pressure NULL virial")
        super()._configure(skin=skin, dt=dt, fresh=fresh)
        # on the thermo output, so that LAMMPS tallies the virial on the last step of every run
        # (a compute read between runs is otherwise only as current as the last step that needed it)
        self.lmp.command("thermo_style custom step atoms ke c_pvir[1] c_pvir[2] c_pvir[3]")
        self.lmp.command("run 0 post no")
        self._sync_box()

    def _define_walls(self) -> None:
        if self._wall_init is None:
            self._wall_init = self.walls.as_vector()

    def _place_walls(self) -> None:
        self._wall_fixes = []
        self._wall_k = np.zeros(self.n_wall)
        self._wall_scale = self.scale
        self._define_damping()

    def _sync_box(self) -> None:
        lo, hi, *_ = self.lmp.extract_box()
        self.walls = WallState(np.array(lo, float), np.array(hi, float))

    def set_walls(self, lo: np.ndarray, hi: np.ndarray) -> None:
        raise DEMError("a periodic cell has no walls: deform it with set_deform()")

    def set_deform(self, *, stress: dict[int, float] | None = None, velocity: dict[int, float] | None = None,
                   gain: float = 100.0, max_rate: float = 20.0) -> None:
        """Deform the cell during the next runs: axes in ``stress`` are held at that stress [Pa]
        (compression positive) with gain ``gain`` [1/s] and at most ``max_rate`` [1/s]; axes in
        ``velocity`` change their length at that speed [m/s] (negative: shortening); the others
        stay fixed. ``set_deform()`` with no axis removes the deformation."""
        stress, velocity = dict(stress or {}), dict(velocity or {})
        if set(stress) & set(velocity) or not set(stress) | set(velocity) <= {0, 1, 2}:
            raise ValueError(f"axes must be 0, 1, 2 and each either stress- or velocity-controlled: {stress}, {velocity}")
        L = self.lmp
        if self._deform is not None:
            L.command("unfix deform")
            self._deform = None
        if not stress and not velocity:
            return
        parts = []
        for a in range(3):
            if a in stress:
                parts.append(f"{'xyz'[a]} pressure {float(stress[a]):.17g} {float(gain):.17g}")
            elif a in velocity:
                parts.append(f"{'xyz'[a]} vel {float(velocity[a]):.17g}")
        # stress from the pair virial only (no kinetic part), as the walls measure it
        cmd = (f"fix deform all deform/pressure 1 {' '.join(parts)} normalize/pressure yes "
               f"max/rate {float(max_rate):.17g} remap x")
        L.command(cmd)
        if stress:
            L.command("fix_modify deform press pvir")
        self._deform = cmd
        self._needs_setup = True

    def run(self, steps: int) -> None:
        """Advance ``steps`` time steps (the cell deforming as :meth:`set_deform` says); runs with
        a set-up whenever the cell deforms (``fix deform`` does not advance under ``pre no``)."""
        if steps <= 0:
            return
        if self._deform is not None:
            self._needs_setup = True
        L = self.lmp
        self._refresh_stiffness()
        now = float(L.get_thermo("time"))
        L.set_internal_variable("grate", self.growth_rate)
        L.set_internal_variable("tg", now)
        pre = "yes" if (self._needs_setup or self.growth_rate != 0.0) else "no"
        L.command(f"run {int(steps)} pre {pre} post no")
        self._needs_setup = False
        self.scale *= math.exp(self.growth_rate * steps * self.dt)
        self.time += steps * self.dt
        self.steps += steps
        self._sync_box()
        if L.get_natoms() != self.n:
            raise DEMError(f"lost particles: {self.n - L.get_natoms()} of {self.n} left the periodic cell")

    def _refresh_stiffness(self) -> None:
        if abs(self.scale / self._coeff_scale - 1) > 5e-3:
            self.lmp.commands_list(self._pair_coeffs())

    def stress_tensor(self) -> np.ndarray:
        """Pair-virial stress of the cell, shape (3, 3) [Pa], compression positive."""
        v = np.array(self.lmp.numpy.extract_compute("pvir", self.K.STYLE_GLOBAL, self.K.TYPE_VECTOR), float)
        xx, yy, zz, xy, xz, yz = v[:6]
        return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])

    def wall_stress(self) -> np.ndarray:
        """Principal stresses (sigma_xx, sigma_yy, sigma_zz) of the pair virial [Pa], compression positive."""
        return np.diag(self.stress_tensor()).copy()

    def wall_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """The stress times the face area of each cell face (xlo, xhi, ylo, ...) [N] (the wall force a
        walled sample would feel), and zero stiffness."""
        s = self.wall_stress()
        Ls = self.walls.lengths
        area = np.array([Ls[1] * Ls[2], Ls[0] * Ls[2], Ls[0] * Ls[1]])
        return np.repeat(s * area, 2), np.zeros(6)

    def wall_contacts_raw(self) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
        return np.arange(1, self.n + 1, dtype=np.int64), []

    def minimum_image(self, d: np.ndarray) -> np.ndarray:
        """Vectors ``d`` of shape (k, 3) folded to their minimum image in the current cell."""
        return minimum_image(d, self.walls.lengths)

    def contacts(self, *, exact: bool = False) -> Contacts:
        """The contact table, indices 0-based by id, minimum-image branch vectors.

        A pair across a periodic face involves a ghost atom, whose velocity LAMMPS last
        communicated at the start of the step (the half-step one), so ``compute pair/local``
        reports its viscous damping off (1e-4 of the tangential force in a servo-driven cell):
        with ``exact=True`` a set-up run (``run 0``, which leaves the contact history alone)
        first refreshes the ghosts; under MPI the table is recomputed by a serial process, as
        for a walled sample.
        """
        if exact and self.nprocs == 1:
            self.lmp.command("run 0 post no")
        pc = self._serial_pair_contacts() if (exact and self.nprocs > 1) else self.pair_contacts()
        pos = self.per_atom("x")
        rad = self.radii()
        i = pc["id_i"] - 1
        j = pc["id_j"] - 1
        branch = self.minimum_image(pos[j] - pos[i])
        dist = np.linalg.norm(branch, axis=1)
        delta = rad[i] + rad[j] - dist
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = branch / dist[:, None]
        point = pos[i] + unit * (rad[i] - delta / 2)[:, None]
        return Contacts(i, j, pc["fn"], pc["ft"], branch, point)

    def packing(self) -> Packing:
        return Packing(wrap(self.per_atom("x"), self.walls.box), self.radii(), self.walls.box.copy())
