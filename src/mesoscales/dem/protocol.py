"""The paper's protocol (design.md section 1): radius expansion to the growth pressure, friction
lowered stepwise to reach target void ratios, isotropic consolidation, drained triaxial.

All stages are chunked ``run M`` calls with a Python servo between chunks. Quasi-static control is
logged along every stage: inertial number, kinetic/elastic energy ratio and unbalanced-force ratio.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..config import Config
from ..generate import cloud, core_void_ratio, radii_uniform, uniformity_coefficient
from ..io import Packing, read_packing_text, write_netcdf
from ..snapshots import Contacts, snapshot_dataset
from .contact import normal_stiffness
from .engine import DEFAULT_SKIN_FACTOR, DEM_MODEL, DEMError, Engine, PeriodicEngine, WallState

log = logging.getLogger("mesoscales.dem")


# ---------------------------------------------------------------------------------------------
# diagnostics

def deviatoric_stress(s: np.ndarray) -> float:
    """q = sqrt(3/2 s:s) [Pa] of a stress with principal values ``s`` (ndarray of shape (3,), Pa)."""
    return float(np.sqrt(0.5 * ((s[0] - s[1]) ** 2 + (s[1] - s[2]) ** 2 + (s[2] - s[0]) ** 2)))


def unbalanced_ratio(contacts: Contacts, n: int) -> float:
    """Mean |net contact force| per particle over the mean contact force magnitude.

    The net force is summed from the contact table (Newton's third law for particle pairs), so
    numerical damping does not enter it.
    """
    f = contacts.force
    net = np.zeros((n, 3))
    np.add.at(net, contacts.i, f)
    pp = contacts.j >= 0
    np.add.at(net, contacts.j[pp], -f[pp])
    mag = np.linalg.norm(f, axis=1)
    if mag.size == 0 or mag.mean() == 0:
        return float("inf")
    return float(np.linalg.norm(net, axis=1).mean() / mag.mean())


def elastic_energy(contacts: Contacts, radii: np.ndarray, young_modulus: float, stiffness_ratio: float) -> float:
    """Sum over contacts of F_n^2 / (2 k_n) + F_t^2 / (2 k_t) [J], exact stiffness law."""
    rj = np.where(contacts.j >= 0, radii[np.maximum(contacts.j, 0)], np.inf)
    kn = normal_stiffness(radii[contacts.i], rj, young_modulus)
    fn2 = (contacts.normal_force**2).sum(1)
    ft2 = (contacts.tangential_force**2).sum(1)
    e = 0.5 * fn2 / kn
    if stiffness_ratio > 0:
        e = e + 0.5 * ft2 / (stiffness_ratio * kn)
    return float(e.sum())


def coordination(contacts: Contacts, n: int) -> tuple[float, float]:
    """(Z, Z_m): 2 Nc / N over particle-particle contacts, and the same without rattlers (< 2 contacts)."""
    pp = contacts.j >= 0
    i, j = contacts.i[pp], contacts.j[pp]
    deg = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
    z = 2.0 * i.size / n
    active = deg >= 2
    zm = float(deg[active].sum() / active.sum()) if active.any() else 0.0
    return z, zm


def _stage(cfg: Config, stage: str):
    """The config section of ``stage``: "preparation" or "triaxial" (consolidation and shear),
    which holds its density scaling and time step factor."""
    return {"preparation": cfg.preparation, "triaxial": cfg.triaxial}[stage]


def _mass_scaling(cfg: Config, stage: str) -> float:
    """The density scaling factor of ``stage``."""
    return _stage(cfg, stage).mass_scaling


def preparation_inputs(cfg: Config) -> Config:
    """The part of ``cfg`` that the preparation reads: the sample, material and preparation
    sections, the boundary, and of the triaxial section only the servo chunk (which the growth
    servo shares); the other triaxial knobs at their defaults and no per-sample ones (the preparation has its own time
    step factor, ``preparation.timestep_factor``). A preparation made with a config whose inputs
    are these is reused: changing the strain rate, the triaxial time step or the confining stress
    reruns the triaxial tests only."""
    from ..config import TriaxialConfig

    return dataclasses.replace(cfg, triaxial=TriaxialConfig(chunk_steps=cfg.triaxial.chunk_steps), triaxial_by_sample=())


def make_engine(packing: Packing, cfg: Config, *, edges: np.ndarray | None = None, friction: float | None = None,
                stage: str = "preparation") -> Engine:
    """A walled :class:`Engine` or a :class:`PeriodicEngine` for ``cfg.boundary``, with the density
    scaling and the time step factor of the preparation section or of the triaxial one (``stage``:
    "preparation" or "triaxial", the latter for consolidation and shear, with its neighbour
    skin ``triaxial.neighbor_skin``; the preparation's is 0.2 r_min)."""
    cls = PeriodicEngine if cfg.boundary == "periodic" else Engine
    s = _mass_scaling(cfg, stage)
    floor = s * float(packing.radii.min()) if s > 1 else 0.0
    skin = cfg.triaxial.neighbor_skin if stage == "triaxial" else DEFAULT_SKIN_FACTOR
    eng = cls(packing, cfg.material, cfg.sample.density, timestep_factor=_stage(cfg, stage).timestep_factor, edges=edges,
              friction=friction, mass_floor=floor, skin_factor=skin)
    if stage == "triaxial":
        _triaxial_damping(eng, cfg)
    return eng


def _triaxial_damping(eng: Engine, cfg: Config) -> Engine:
    """The triaxial stage's damping frame (``triaxial.damping_frame``) on ``eng``: every engine of
    a consolidation and shear, the ones re-read from a checkpoint included, must get it."""
    try:
        eng.set_damping_frame(cfg.triaxial.damping_frame)
    except Exception:
        eng.close()
        raise
    return eng


#: the time step factor at which ``triaxial.chunk_steps`` counts steps (the default's)
CHUNK_TIMESTEP_FACTOR = 0.3


def servo_chunk(cfg: Config, stage: str = "triaxial") -> int:
    """Steps per servo chunk at the time step of ``stage`` ("preparation" or "triaxial"):
    ``triaxial.chunk_steps`` (steps of the unscaled time step at factor ``CHUNK_TIMESTEP_FACTOR``)
    divided by the stage's density scaling and by its time step factor over that one, so that
    the servos (whose gains are per chunk) update at the same physical interval whatever the time
    step. A chunk of the same step count but a s-fold longer step lets the walls' stress servo
    oscillate (benchmarks: lateral stress error 10 % rms at s = 4, against 1.3 % at s = 1). (A
    1.5x longer step, factor 0.45, lowered q in the peak window at N = 10,000 with this chunk and
    with the one of the same step count alike: benchmarks/README.md, 'Settings on one packing'.)"""
    s = _mass_scaling(cfg, stage) * _stage(cfg, stage).timestep_factor / CHUNK_TIMESTEP_FACTOR
    return max(1, int(round(cfg.triaxial.chunk_steps / s)))


def sample_core_void_ratio(packing: Packing, cfg: Config, box_void_ratio: float) -> float:
    """Core void ratio of a walled sample (0.8 of each edge); in a periodic cell every particle
    is bulk, so it is the cell's void ratio."""
    if cfg.boundary == "periodic":
        return float(box_void_ratio)
    return core_void_ratio(packing.positions, packing.radii, packing.box)


@dataclass
class Measure:
    stress: np.ndarray
    pressure: float
    void_ratio: float
    unbalanced: float
    ke_ratio: float
    z: float
    zm: float
    contacts: Contacts


def measure(eng: Engine, cfg: Config, *, full: bool = True) -> Measure:
    stress = eng.wall_stress()
    v_box = float(np.prod(eng.walls.lengths))
    e = v_box / eng.solid_volume() - 1.0
    if not full:
        return Measure(stress, float(stress.mean()), e, float("nan"), float("nan"), float("nan"), float("nan"), None)  # type: ignore[arg-type]
    c = eng.contacts()  # under MPI: the whole table on rank 0, empty on the others
    radii = eng.radii()
    unb = unbalanced_ratio(c, eng.n)
    el = elastic_energy(c, radii, cfg.material.young_modulus, cfg.material.stiffness_ratio)
    ke = eng.kinetic_energy()
    z, zm = coordination(c, eng.n)
    unb, el, z, zm = eng.broadcast([unb, el, z, zm])  # every rank takes rank 0's decisions
    pos = eng.per_atom("x")
    out = ((pos < eng.walls.lo - radii[:, None]) | (pos > eng.walls.hi + radii[:, None])).any(1)
    if out.any() and not eng.periodic:  # (periodic cells wrap positions at re-neighbouring)
        raise DEMError(f"lost particles: {int(out.sum())} sphere centres escaped through the walls")
    return Measure(stress, float(stress.mean()), e, unb, ke / el if el > 0 else float("inf"), z, zm, c)


# ---------------------------------------------------------------------------------------------
# servos

class _AxisServo:
    """A stress servo on some of the three axes (the state :attr:`v_int` is checkpointed)."""

    def __init__(self, axes: tuple[int, ...], target: np.ndarray, *, gain: float, max_rate: float,
                 integral_chunks: float = 5.0):
        self.axes = axes
        self.target = np.asarray(target, float)
        self.gain = gain
        self.max_rate = max_rate
        self.integral_chunks = integral_chunks
        self.v_int = np.zeros(3)


class WallServo(_AxisServo):
    """Stress servo of the walls, one PI controller per axis on the wall speed.

    Each wall of axis a moves outward at v_a = v_P + v_I with
    v_P = gain * (F_a - sigma_t A_a) / (K_a M dt) (stiffness-based, PFC-like: a chunk of M steps
    closes ``gain`` of the force gap if the wall contacts alone resisted) and
    dv_I/dt = v_P / T_i with T_i = ``integral_chunks`` chunks, which removes the steady lag when
    the walls must keep moving (lateral walls of a triaxial test). F_a and K_a are the mean force
    and the summed contact stiffness of the two faces. Speeds are capped at
    ``max_rate`` * L_a / 2.
    """

    def update(self, eng: Engine, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Set the walls of the controlled axes for the next chunk of ``steps`` steps; returns the
        wall targets (lo, hi) (other axes unchanged)."""
        F, K = eng.wall_forces()
        Ls = eng.walls.lengths
        area = np.array([Ls[1] * Ls[2], Ls[0] * Ls[2], Ls[0] * Ls[1]])
        lo, hi = eng.walls.lo.copy(), eng.walls.hi.copy()
        tau = steps * eng.dt
        for a in self.axes:
            vcap = self.max_rate * Ls[a] / 2
            fm = 0.5 * (F[2 * a] + F[2 * a + 1])
            km = 0.5 * (K[2 * a] + K[2 * a + 1])
            if km > 0:
                vp = self.gain * (fm - self.target[a] * area[a]) / (km * tau)
                self.v_int[a] = float(np.clip(self.v_int[a] + vp / self.integral_chunks, -vcap, vcap))
                v = vp + self.v_int[a]
            else:  # no wall contact: close in
                v = -vcap
            du = float(np.clip(v, -vcap, vcap)) * tau
            lo[a] -= du
            hi[a] += du
        eng.set_walls(lo, hi)
        return lo.copy(), hi.copy()


class CellServo(_AxisServo):
    """Stress servo of a periodic cell: ``fix deform/pressure`` on the controlled axes, dL/dt =
    L k (sigma_c - sigma) / sigma_t with gain k = ``gain`` [1/s] (LAMMPS' own controller, every
    step), plus an integral correction of the commanded stress sigma_c = sigma_t + I updated
    between chunks, dI = (sigma_t - sigma) / ``integral_chunks``, which removes the steady lag of
    the proportional law when the cell must keep expanding (lateral axes of a triaxial test).
    The correction is capped at half the target. :attr:`v_int` holds I [Pa] (same name as the
    walls' servo state, for the checkpoints).
    """

    def update(self, eng: "PeriodicEngine", steps: int, *, velocity: dict[int, float] | None = None) -> None:
        """Set the cell deformation of the next chunk (``velocity``: length speeds [m/s] of the
        strain-controlled axes)."""
        s = eng.wall_stress()
        for a in self.axes:
            cap = 0.5 * self.target[a]
            self.v_int[a] = float(np.clip(self.v_int[a] + (self.target[a] - s[a]) / self.integral_chunks, -cap, cap))
        eng.set_deform(stress={a: self.target[a] + self.v_int[a] for a in self.axes}, velocity=velocity,
                       gain=self.gain, max_rate=self.max_rate)


def _servo(cfg: Config, axes: tuple[int, ...]):
    tc = cfg.triaxial
    cls = CellServo if cfg.boundary == "periodic" else WallServo
    gain = tc.periodic_gain if cfg.boundary == "periodic" else tc.servo_gain
    return cls(axes, np.full(3, tc.confining), gain=gain, max_rate=tc.max_wall_rate, integral_chunks=tc.servo_integral_chunks)


def adapt_rate(rate: float, kinetic_ratio: float, tc, *, eps: float = 0.0) -> float:
    """The axial strain rate [1/s] after a log point at axial strain ``eps`` with measured kinetic /
    elastic energy ratio ``kinetic_ratio`` (``triaxial.rate_control``): unchanged under "constant";
    under "schedule" the schedule's rate at ``eps``; under "kinetic"
    multiplied by (kinetic_target / ratio)^(1/4) and kept within ``tc.rate_bounds``. A ratio that
    is not finite and positive (no elastic energy, no motion) keeps the rate."""
    lo, hi = tc.rate_bounds
    if tc.rate_control == "constant":
        return rate
    if tc.rate_control == "schedule":
        return tc.scheduled_rate(eps)
    if not (math.isfinite(kinetic_ratio) and kinetic_ratio > 0):
        return float(min(max(rate, lo), hi))
    return float(min(max(rate * (tc.kinetic_target / kinetic_ratio) ** 0.25, lo), hi))


def _advance_axial(eng: Engine, servo, steps: int, vz: float) -> None:
    """Set the next chunk of a triaxial test: lateral axes servo-held, the z length shortening at
    2 ``vz`` [m/s] (each z wall moving in at ``vz``)."""
    if isinstance(servo, CellServo):
        servo.update(eng, steps, velocity={2: -2 * vz})
        return
    lo_new, hi_new = servo.update(eng, steps)
    lo_new[2] = eng.walls.lo[2] + vz * steps * eng.dt
    hi_new[2] = eng.walls.hi[2] - vz * steps * eng.dt
    eng.set_walls(lo_new, hi_new)


DILUTE_STEP = 1e-5  # relative radius growth per (unscaled) time step in a dilute cloud


def growth_servo(eng: Engine, pressure: float, target: float, young_modulus: float, steps: int, *,
                 gain: float = 0.6, dilute_step: float = DILUTE_STEP, collisional: bool = False) -> None:
    """Set the continuous radius growth rate of the next chunk to drive the mean wall pressure to ``target``.

    Near jamming the relative growth over a chunk is gain (1 - p/p_t) p_t / E, about half the
    relative overlap change that closes the pressure gap; in a dilute cloud (p < 5 % of the
    target, or a collisional state whose kinetic energy exceeds the elastic energy) the radii
    grow by ``dilute_step`` per time step.
    """
    if pressure < 0.05 * target or (collisional and pressure < target):
        ds = dilute_step * steps
    else:
        ds = float(np.clip(gain * (1 - pressure / target) * target / young_modulus, -dilute_step * steps, dilute_step * steps))
    eng.set_growth_rate(math.log1p(ds) / (steps * eng.dt))


# ---------------------------------------------------------------------------------------------
# preparation

@dataclass
class PreparedState:
    name: str
    target: float
    packing: Packing
    friction: float
    void_ratio: float
    core_void_ratio: float
    edges: np.ndarray


@dataclass
class PreparationResult:
    states: list[PreparedState]
    stages: list[dict] = field(default_factory=list)
    uniformity_coefficient: float = float("nan")
    #: the prepared states a killed run had reached, from whose checkpoint this one resumed
    resumed_after: tuple[str, ...] = ()
    #: the wall time [s] of the killed run up to that checkpoint
    wall_before: float = 0.0


def _relax_growth(eng: Engine, cfg: Config, stages: list[dict], label: str, *, stop_below: float = -1.0) -> tuple[Measure, bool]:
    """Servo radii to the growth pressure until pressure and unbalanced force are within tolerance.

    Returns the last measure and whether the stage was cut short because the void ratio fell to
    ``stop_below`` (checked every chunk) before equilibrium.
    """
    pc = cfg.preparation
    M = servo_chunk(cfg, "preparation")
    check_every = 10
    steps0 = eng.steps
    k = 0
    e_prev = float("inf")
    collisional = False
    while True:
        m = measure(eng, cfg, full=(k % check_every == 0))
        if k % check_every == 0:
            collisional = m.ke_ratio > 1.0
            ok_p = abs(m.pressure / pc.growth_pressure - 1) < pc.pressure_tol
            # converged: pressure and unbalanced force within tolerance and e no longer moving
            # (at least two checks, so that a friction change has time to act)
            if k > 0 and ok_p and m.unbalanced < pc.unbalanced_tol and abs(m.void_ratio - e_prev) < 0.2 * pc.void_ratio_tol:
                break
            e_prev = m.void_ratio
        if m.void_ratio <= stop_below:
            eng.set_growth_rate(0.0)
            return m, True
        if eng.steps - steps0 > pc.max_stage_steps:
            raise DEMError(
                f"preparation stage '{label}' did not reach equilibrium at {pc.growth_pressure:g} Pa within "
                f"preparation.max_stage_steps = {pc.max_stage_steps} (p = {m.pressure:.4g} Pa, e = {m.void_ratio:.4f}); "
                f"raise max_stage_steps or lower the tolerances")
        # the dilute growth per step scales with the step (density scaling): the same growth per
        # unit of time as unscaled, as the servo chunk (servo_chunk)
        growth_servo(eng, m.pressure, pc.growth_pressure, cfg.material.young_modulus, M, collisional=collisional,
                     dilute_step=DILUTE_STEP * pc.mass_scaling)
        eng.run(M)
        k += 1
    eng.set_growth_rate(0.0)
    stages.append({"label": label, "friction": eng.friction, "void_ratio": m.void_ratio, "pressure": m.pressure,
                   "steps": eng.steps - steps0, "unbalanced": m.unbalanced})
    log.info("stage %s: mu=%.4g e=%.4f p=%.4g Pa steps=%d", label, eng.friction, m.void_ratio, m.pressure, eng.steps - steps0)
    return m, False


def friction_step_factor(descent: list[tuple[float, float]], target: float, factor: float, pc) -> float:
    """The factor of the next friction stage towards the void ratio ``target``.

    ``descent``: (ln mu, e) of the states the stages towards this target started from, in order
    (the last is the current one). Under ``preparation.friction_step = "fixed"``, or with fewer
    than two states, or where e did not fall: ``factor``. Under ``"secant"``: the factor that the
    straight line through the last two states puts at ``target``, clipped to
    [``friction_factor_min``, ``factor``].
    """
    if pc.friction_step != "secant" or len(descent) < 2:
        return factor
    (x0, e0), (x1, e1) = descent[-2], descent[-1]
    slope = (e0 - e1) / (x0 - x1)  # de / d ln mu, > 0 while lowering the friction compacts
    if not slope > 0:
        return factor
    return float(min(factor, max(pc.friction_factor_min, math.exp(-(e1 - target) / slope))))


def initial_cloud(cfg: Config) -> Packing:
    """The seeded cloud whose radius expansion ends near ``sample.r_mean``."""
    s = cfg.sample
    radii = radii_uniform(s.n_particles, s.r_min, s.r_max, seed=s.seed)
    # start at the cloud's solid fraction, so that the expansion to phi ~ 0.55 ends near r_mean
    s0 = (s.initial_solid_fraction / 0.55) ** (1 / 3)
    return cloud(radii * s0, seed=s.seed + 1, solid_fraction=s.initial_solid_fraction)


def prepare(cfg: Config, *, progress: Callable[[str], None] | None = None,
            restart_dir: str | None = None) -> PreparationResult:
    """Make the prepared states (one per target void ratio) at the growth pressure.

    With ``restart_dir``, each prepared state but the last is a checkpoint: a LAMMPS restart file
    (positions, velocities, spins, contact history), the states so far and the stages' records.
    A preparation of the same inputs (:func:`preparation_inputs`) and DEM model that was killed
    resumes from its last checkpoint, and says so (``resumed_after``). Every run continues from
    its own restart file at each checkpoint, so a killed and resumed preparation gives the states
    of an uninterrupted one to the last digit (as the triaxial test does); without
    ``restart_dir`` the run never stops, and its states after the first differ from those at
    round-off level, which a packing amplifies (and so did the preparations before 2026-12-24,
    which had no checkpoints).

    Raises
    ------
    DEMError
        When a target cannot be reached: the growth already ends below the loosest target, or the
        frictionless packing stays above the densest one (small samples: loose wall layers).
    """
    pc = cfg.preparation
    t_start = _time.perf_counter()
    packing = initial_cloud(cfg)
    cu = uniformity_coefficient(packing.radii)
    mu0 = math.tan(math.radians(cfg.material.friction_deg))
    ident = _preparation_identity(cfg)
    ck = _load_checkpoint(restart_dir, ident, what="preparation", files_key="state_files")
    stages: list[dict] = []
    states: list[PreparedState] = []
    wall_before = 0.0
    if ck is None:
        eng = make_engine(packing, cfg, friction=mu0)
    else:
        log.info("preparation: resuming from %s (after %s)", ck["restart"], ", ".join(st["name"] for st in ck["states"]))
        eng = _engine_from_checkpoint(ck, cfg, stage="preparation")
        stages = ck["stages"]
        wall_before = ck["wall_time"]
        for st, f in zip(ck["states"], ck["state_files"]):
            states.append(PreparedState(st["name"], st["target"], read_packing_text(os.path.join(restart_dir, f)),
                                        st["friction"], st["void_ratio"], st["core_void_ratio"], np.array(st["edges"])))
        if progress:
            progress(f"preparation resumed after {', '.join(st.name for st in states)} (its checkpoint in {restart_dir})")
    try:
        if ck is None:
            m, _ = _relax_growth(eng, cfg, stages, "growth")
            if m.void_ratio < pc.void_ratios[0] - pc.void_ratio_tol and pc.unreachable == "error":
                raise DEMError(
                    f"the radius expansion at friction {cfg.material.friction_deg:g} deg already reached e = {m.void_ratio:.4f}, "
                    f"below the loosest target preparation.void_ratios[0] = {pc.void_ratios[0]:g}; lower that target "
                    f"(or set preparation.unreachable = \"nearest\")")
            mu = mu0
        else:
            m = dataclasses.replace(measure(eng, cfg, full=False), void_ratio=ck["void_ratio"])
            mu = ck["friction"]
        tol = pc.void_ratio_tol
        for name, target in list(zip(pc.names, pc.void_ratios))[len(states):]:
            factor = pc.friction_factor
            tries = 0
            descent: list[tuple[float, float]] = []  # (ln mu, e) of this target's converged stages
            while m.void_ratio > target + tol:
                if mu == 0.0 and pc.unreachable == "nearest":
                    break  # the frictionless state is the nearest one
                if mu == 0.0:
                    raise DEMError(
                        f"target void ratio {target:g} ('{name}') not reachable with sample.n_particles = {cfg.sample.n_particles}: "
                        f"frictionless compaction stopped at e = {m.void_ratio:.4f} (wall layers stay loose in small samples); "
                        f"use more particles or a larger target (or set preparation.unreachable = \"nearest\")")
                saved = (eng.packing(), eng.edges * eng.scale, mu, m)
                if mu > 0.0:
                    descent.append((math.log(mu), m.void_ratio))
                f = friction_step_factor(descent, target, factor, pc) if tries == 0 else factor
                mu_new = mu * f if mu * f > 1e-3 else 0.0
                eng.set_friction(mu_new)
                m, cut = _relax_growth(eng, cfg, stages, f"{name} mu={mu_new:.4g}", stop_below=target + 0.5 * tol)
                if cut:
                    # the target is being crossed: freeze the structure at the material friction
                    eng.set_friction(mu0)
                    m, _ = _relax_growth(eng, cfg, stages, f"{name} frozen at mu={mu0:.4g}")
                    if m.void_ratio < target - tol:
                        if tries >= 6:
                            raise DEMError(
                                f"target void ratio {target:g} ('{name}') overshot {tries} times (last e = {m.void_ratio:.4f}, "
                                f"tolerance {tol:g}); raise preparation.void_ratio_tol or preparation.friction_factor")
                        eng.close()
                        pk, edges, mu, m = saved
                        eng = make_engine(pk, cfg, edges=edges, friction=mu)
                        factor = math.sqrt(factor)
                        tries += 1
                        continue
                    # within tolerance (or still above: carry on lowering from the lowered friction)
                    if m.void_ratio <= target + tol:
                        mu = mu_new
                        break
                    eng.set_friction(mu_new)
                mu = mu_new
            pk = eng.packing()
            st = PreparedState(name, target, pk, mu, m.void_ratio, sample_core_void_ratio(pk, cfg, m.void_ratio),
                               eng.edges * eng.scale)
            states.append(st)
            eng.set_friction(mu)
            if restart_dir is not None and len(states) < len(pc.names):
                ck_now = _preparation_checkpoint(eng, restart_dir, ident, states, stages, m.void_ratio,
                                                 wall_before + _time.perf_counter() - t_start)
                # carry on from the restart file, exactly as a resumed run would (writing it
                # re-orders the atoms, and its velocities are the full step's): an interrupted
                # and resumed preparation is then that of an uninterrupted one to the last digit
                eng.close()
                eng = _engine_from_checkpoint(ck_now, cfg, stage="preparation")
            if progress:
                miss = "" if abs(st.void_ratio - target) <= tol else f" - target {target:g} out of reach, nearest state kept"
                progress(f"prepared {name}: e = {st.void_ratio:.4f} (core {st.core_void_ratio:.4f}) at mu = {mu:.4g}{miss}")
            log.info("prepared %s: e=%.4f core e=%.4f mu=%.4g", name, st.void_ratio, st.core_void_ratio, mu)
    finally:
        eng.close()
    resumed = tuple(st["name"] for st in ck["states"]) if ck is not None else ()
    return PreparationResult(states, stages, cu, resumed_after=resumed, wall_before=wall_before)


def _preparation_identity(cfg: Config) -> str:
    """Hash of what a preparation depends on: its inputs (:func:`preparation_inputs`) and the DEM model."""
    h = hashlib.sha256(preparation_inputs(cfg).to_json().encode())
    h.update(f"dem_model {DEM_MODEL}".encode())
    return h.hexdigest()


def _preparation_checkpoint(eng: Engine, restart_dir: str, ident: str, states: list[PreparedState],
                            stages: list[dict], void_ratio: float, wall_time: float) -> dict:
    """Write the checkpoint of a preparation that has reached ``states``: the engine's restart
    file (collective under MPI), the states' packings (exact, %.17g) and the JSON (rank 0).
    Returns the checkpoint (every rank)."""
    from ..io import write_packing_text

    restart = os.path.join(restart_dir, f"prepared_{states[-1].name}.restart")
    eng.write_restart(restart)
    files = [f"state_{st.name}.txt" for st in states]
    ck = {"identity": ident, "restart": restart, "state_files": files, "stages": stages, "wall_time": wall_time,
          "void_ratio": void_ratio,
          "states": [{"name": st.name, "target": st.target, "friction": st.friction, "void_ratio": st.void_ratio,
                      "core_void_ratio": st.core_void_ratio, "edges": np.asarray(st.edges).tolist()} for st in states],
          **_engine_state(eng)}
    if eng.rank == 0:
        for st, f in zip(states, files):
            write_packing_text(os.path.join(restart_dir, f), st.packing, header=f"checkpoint: prepared state '{st.name}'")
        _write_json_atomic(os.path.join(restart_dir, CHECKPOINT), ck)
    _kill_switch(f"preparation:{states[-1].name}")
    return ck


# ---------------------------------------------------------------------------------------------
# consolidation and triaxial

@dataclass
class TriaxialResult:
    snapshots: list  # list of single-snapshot xr.Dataset
    records: dict[str, np.ndarray]
    consolidated_void_ratio: float
    wall_time: float
    steps: int


def consolidate(eng: Engine, cfg: Config) -> Measure:
    """Isotropic consolidation: all six walls (or the three axes of a periodic cell)
    servo-controlled to ``triaxial.confining`` at the material friction, until each axis is within
    ``preparation.pressure_tol`` and the unbalanced force ratio within ``preparation.unbalanced_tol``."""
    tc, pc = cfg.triaxial, cfg.preparation
    M = servo_chunk(cfg)
    steps0 = eng.steps
    k = 0
    servo = _servo(cfg, (0, 1, 2))
    while True:
        full = k % 10 == 0
        m = measure(eng, cfg, full=full)
        if full and np.all(np.abs(m.stress / tc.confining - 1) < pc.pressure_tol) and m.unbalanced < pc.unbalanced_tol:
            return m
        if eng.steps - steps0 > pc.max_stage_steps:
            raise DEMError(
                f"isotropic consolidation to {tc.confining:g} Pa did not converge within preparation.max_stage_steps = "
                f"{pc.max_stage_steps} (stresses {np.round(m.stress).tolist()} Pa); the servo may be unstable: "
                f"lower triaxial.servo_gain ({tc.servo_gain:g})")
        servo.update(eng, M)
        eng.run(M)
        k += 1


CHECKPOINT = "checkpoint.json"


def _identity(packing: Packing, cfg: Config, friction: float | None, edges: np.ndarray | None) -> str:
    """Hash of what a triaxial test depends on: the input packing, the config and the options."""
    h = hashlib.sha256()
    for a in (packing.positions, packing.radii, packing.box):
        h.update(np.ascontiguousarray(a, float).tobytes())
    h.update(cfg.to_json().encode())
    h.update(f"dem_model {DEM_MODEL}".encode())  # a checkpoint of another DEM model is not resumed
    h.update(repr((friction, None if edges is None else np.asarray(edges, float).tolist())).encode())
    return h.hexdigest()


def _write_json_atomic(path: str, data: dict) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump(data, fh)
    os.replace(tmp, path)


def _load_checkpoint(restart_dir: str | None, ident: str, *, what: str = "triaxial",
                     files_key: str = "snapshot_files") -> dict | None:
    """The checkpoint of an interrupted test (or preparation: ``what``) with the same identity,
    if its files (the restart and those listed under ``files_key``) are all there."""
    if restart_dir is None:
        return None
    p = os.path.join(restart_dir, CHECKPOINT)
    try:
        with open(p) as fh:
            ck = json.load(fh)
    except (OSError, ValueError):
        return None
    thing = "test" if what == "triaxial" else what
    if ck.get("identity") != ident:
        log.warning("%s: the checkpoint %s is of another packing, config or DEM model than this "
                    "%s (its identity differs): not resumed, the %s starts afresh", what, p, thing, thing)
        return None
    files = [ck["restart"]] + [os.path.join(restart_dir, f) for f in ck.get(files_key, [])]
    missing = [f for f in files if not os.path.exists(f)]
    if missing:
        log.warning("%s: the checkpoint %s lacks %s: not resumed, the %s starts afresh", what, p, missing[0], thing)
        return None
    return ck


def _engine_state(eng: Engine) -> dict:
    """What :meth:`Engine.from_restart` needs besides the restart file, for a checkpoint."""
    return {"edges": eng.edges.tolist(), "walls_lo": eng.walls.lo.tolist(), "walls_hi": eng.walls.hi.tolist(),
            "wall_init": eng._wall_init.tolist(), "friction": eng.friction, "scale": eng.scale, "dt": eng.dt,
            "skin": eng.skin, "time": eng.time, "steps": eng.steps}


def _engine_from_checkpoint(ck: dict, cfg: Config, *, stage: str = "triaxial") -> Engine:
    cls = PeriodicEngine if cfg.boundary == "periodic" else Engine
    eng = cls.from_restart(ck["restart"], cfg.material, cfg.sample.density, edges=np.array(ck["edges"]),
                           walls=WallState(np.array(ck["walls_lo"]), np.array(ck["walls_hi"])),
                           friction=ck["friction"], scale=ck["scale"], dt=ck["dt"], skin=ck["skin"],
                           wall_init=np.array(ck["wall_init"]), time=ck["time"], steps=ck["steps"])
    return _triaxial_damping(eng, cfg) if stage == "triaxial" else eng


KILL_SWITCH = "MESOSCALES_KILL_AFTER_CHECKPOINT"


def _kill_switch(checkpoint: int | str) -> None:
    """For the resume tests: with ``$MESOSCALES_KILL_AFTER_CHECKPOINT = k`` every rank exits
    abruptly (status 3, no clean-up) right after the k-th checkpoint of a triaxial test is written
    (``preparation:<name>``: the preparation's at state <name>), as a killed run would; the ranks
    first wait for each other, so that rank 0 has finished writing."""
    if os.environ.get(KILL_SWITCH) == str(checkpoint):
        from . import _lammps

        _lammps.barrier()
        os._exit(3)


def clear_checkpoint(restart_dir: str) -> None:
    """Forget an interrupted test or preparation (its restart files stay)."""
    for f in [CHECKPOINT] + (os.listdir(restart_dir) if os.path.isdir(restart_dir) else []):
        if f == CHECKPOINT or (f.startswith("snapshot_") and f.endswith(".nc")) or (f.startswith("state_") and f.endswith(".txt")):
            try:  # every MPI rank clears, so that none can still find the checkpoint afterwards
                os.unlink(os.path.join(restart_dir, f))
            except FileNotFoundError:
                pass


def triaxial(packing: Packing, cfg: Config, *, friction: float | None = None, edges: np.ndarray | None = None,
             progress: Callable[[float], None] | None = None, restart_dir: str | None = None) -> TriaxialResult:
    """Consolidate ``packing`` isotropically, then shear it (drained triaxial along z).

    Returns the snapshots (every ``triaxial.snapshot_every`` of |eps_zz|, 0 included, and at
    ``triaxial.strain``, where the test ends: :meth:`~mesoscales.config.TriaxialConfig.snapshot_strains`)
    and the macroscopic records (every ``triaxial.log_every``, and at the end).

    With ``restart_dir``, a LAMMPS restart file and a checkpoint of the Python state (records,
    servo, snapshots so far) are written at every snapshot, and a test of the same packing and
    config that was interrupted resumes from its last checkpoint (positions, velocities, spins,
    contact history, wall positions and servo state). Every run continues from its own restart
    file at each checkpoint, so an interrupted and resumed test is identical to an uninterrupted
    one (without ``restart_dir`` the run never stops, and differs from both at roundoff level,
    which a small sample amplifies chaotically).
    """
    import xarray as xr

    tc = cfg.triaxial
    t_start = _time.perf_counter()
    mu = math.tan(math.radians(cfg.material.friction_deg)) if friction is None else friction
    ident = _identity(packing, cfg, friction, edges)
    ck = _load_checkpoint(restart_dir, ident)
    if ck is None:
        eng = make_engine(packing, cfg, edges=edges, friction=mu, stage="triaxial")
    else:
        log.info("triaxial: resuming from %s", ck["restart"])
        eng = _engine_from_checkpoint(ck, cfg)
    try:
        # the test ends at the last snapshot, tc.strain (before, the grid was rounded: 0.042 every
        # 0.01 ended at 0.04, and 0.2 every 0.03 at 0.21)
        snap_targets = tc.snapshot_strains()
        log_targets = tc.log_strains()
        M = servo_chunk(cfg)
        servo = _servo(cfg, (0, 1))
        if ck is None:
            m = consolidate(eng, cfg)
            e_cons = m.void_ratio
            L0 = eng.walls.lengths.copy()
            t0 = eng.time
            recs: dict[str, list[float]] = {k: [] for k in (
                "axial_strain", "time", "stress_xx", "stress_yy", "stress_zz", "mean_stress", "deviatoric_stress",
                "strain_xx", "strain_yy", "strain_zz", "volumetric_strain", "void_ratio", "coordination_number",
                "mechanical_coordination_number", "axial_strain_rate", "inertial_number", "kinetic_elastic_ratio", "unbalanced_force_ratio",
                "lateral_stress_error")}
            snaps = []
            snap_files: list[str] = []
            next_snap = 0
            next_log = 0
            wall_before = 0.0
        else:
            e_cons, L0, t0 = ck["consolidated_void_ratio"], np.array(ck["L0"]), ck["t0"]
            recs = ck["records"]
            snap_files = list(ck["snapshot_files"])
            snaps = [xr.load_dataset(os.path.join(restart_dir, f)) for f in snap_files]
            next_snap, next_log = ck["next_snap"], ck["next_log"]
            servo.v_int = np.array(ck["v_int"])
            wall_before = ck["wall_time"]
        rate = ck.get("rate", tc.strain_rate) if ck is not None else tc.scheduled_rate(0.0)
        d_mean = 2 * float(eng.radii().mean())
        rho = cfg.sample.density
        while True:
            eps_z = (L0[2] - eng.walls.lengths[2]) / L0[2]
            at_log = next_log < len(log_targets) and eps_z >= log_targets[next_log] - 1e-12
            at_snap = next_snap < len(snap_targets) and eps_z >= snap_targets[next_snap] - 1e-12
            if at_log or at_snap:
                m = measure(eng, cfg, full=True)
                s = m.stress
                p = float(s.mean())
                q = deviatoric_stress(s)
                eps = (eng.walls.lengths - L0) / L0
                vals = {
                    "axial_strain": eps_z, "time": eng.time - t0, "stress_xx": s[0], "stress_yy": s[1], "stress_zz": s[2],
                    "mean_stress": p, "deviatoric_stress": q, "strain_xx": eps[0], "strain_yy": eps[1], "strain_zz": eps[2],
                    "volumetric_strain": float(np.prod(1 + eps) - 1), "void_ratio": m.void_ratio, "coordination_number": m.z,
                    "mechanical_coordination_number": m.zm, "axial_strain_rate": rate,
                    "inertial_number": rate * d_mean * math.sqrt(rho / max(p, 1e-300)),
                    "kinetic_elastic_ratio": m.ke_ratio, "unbalanced_force_ratio": m.unbalanced,
                    "lateral_stress_error": float(0.5 * (s[0] + s[1]) / tc.confining - 1),
                }
                for key, v in vals.items():
                    recs[key].append(float(v))
                while next_log < len(log_targets) and eps_z >= log_targets[next_log] - 1e-12:
                    next_log += 1
                rate = adapt_rate(rate, m.ke_ratio, tc, eps=eps_z)
                if at_snap:
                    F, _ = eng.wall_forces()
                    pk = eng.packing()
                    snaps.append(snapshot_dataset(
                        position=pk.positions, velocity=eng.per_atom("v"), radius=pk.radii,
                        particle_id=np.arange(1, eng.n + 1), wall_position=eng.walls.as_vector(), wall_force=F,
                        contacts=eng.contacts(exact=True) if (eng.nprocs > 1 or eng.periodic) else m.contacts, strain=snap_targets[next_snap], axial_strain=eps_z, time=eng.time - t0,
                        box_void_ratio=m.void_ratio, core_void_ratio=sample_core_void_ratio(pk, cfg, m.void_ratio)))
                    restart = None
                    if restart_dir is not None:
                        restart = f"{restart_dir}/strain_{snap_targets[next_snap]:.4f}.restart"
                        eng.write_restart(restart)
                    next_snap += 1
                    if restart is not None and next_snap < len(snap_targets):
                        name = f"snapshot_{next_snap - 1:03d}.nc"
                        if eng.rank == 0:  # under MPI rank 0 writes, every rank keeps the same state
                            write_netcdf(snaps[-1], os.path.join(restart_dir, name))
                        snap_files.append(name)
                        ck = {
                            "identity": ident, "restart": restart, "snapshot_files": snap_files, "records": recs,
                            "next_snap": next_snap, "next_log": next_log, "L0": L0.tolist(), "t0": t0,
                            "consolidated_void_ratio": e_cons, "v_int": servo.v_int.tolist(), "rate": rate,
                            "wall_time": wall_before + _time.perf_counter() - t_start, **_engine_state(eng)}
                        if eng.rank == 0:
                            _write_json_atomic(os.path.join(restart_dir, CHECKPOINT), ck)
                        _kill_switch(next_snap)
                        # carry on from the restart file, exactly as a resumed run would: the
                        # restart stores full-step velocities, so the first step's damping forces
                        # differ from those of a run that never stopped; re-reading it here makes
                        # an interrupted-and-resumed test identical to an uninterrupted one
                        eng.close()
                        eng = _engine_from_checkpoint(ck, cfg)
                    if progress:
                        progress(eps_z)
            if next_snap >= len(snap_targets):
                break
            # steps to the next snapshot target (land on it), at most M
            vz = rate * L0[2] / 2  # each z wall moves inwards at this speed
            remaining = snap_targets[next_snap] - eps_z
            steps = int(min(M, max(1, math.ceil(remaining * L0[2] / (2 * vz * eng.dt) - 1e-9))))
            _advance_axial(eng, servo, steps, vz)
            eng.run(steps)
        rec = {k: np.asarray(v) for k, v in recs.items()}
        return TriaxialResult(snaps, rec, e_cons, wall_before + _time.perf_counter() - t_start, eng.steps)
    finally:
        eng.close()
