"""Configuration: frozen dataclasses loaded from TOML presets in ``inputs/`` and validated on load.

Every parameter has a documented unit (SI) and an allowed range; a bad value raises
:class:`ConfigError` with a one-line message naming the parameter and the range, before any
LAMMPS instance is created.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]


E_MIN_PSD = 0.35
"""Lowest void ratio accepted as a target: random packings of spheres of size ratio <= 10 do not go
below e ~ 0.4 (solid fraction ~ 0.72), so a smaller target cannot be reached by compaction."""


BOUNDARIES = ("walls", "periodic")
RATE_CONTROLS = ("constant", "kinetic", "schedule")
DAMPING_FRAMES = ("absolute", "affine")
TOP_LEVEL = ("name", "boundary")
# the triaxial keys a sample may set for itself ([triaxial_by_sample.<name>]): how fast and with
# which time step its test runs, not what is measured (the confining stress, the strain reached
# and the snapshot and log grids stay the study's, which the analyses stack over the samples)
PER_SAMPLE_TRIAXIAL = ("strain_rate", "rate_control", "rate_schedule", "kinetic_target", "max_strain_rate",
                       "timestep_factor", "mass_scaling", "chunk_steps", "servo_gain", "servo_integral_chunks",
                       "neighbor_skin", "max_wall_rate", "periodic_gain")


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


# a sample's name is part of its file names (prepared_<name>.txt, snapshots_<name>.nc, restart/<name>/)
SAMPLE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def check_sample_name(what: str, name: object) -> None:
    """Raise :class:`ConfigError` where ``name`` cannot name a sample's files: 1-64 letters, digits,
    '_', '.' or '-', the first a letter or digit."""
    if not (isinstance(name, str) and SAMPLE_NAME.fullmatch(name)):
        raise ConfigError(f"{what} = {name!r} must be 1-64 letters, digits, '_', '.' or '-', the first a letter "
                          "or digit (it names the sample's files)")


def _grid(end: float, every: float) -> list[float]:
    """0, every, 2 every, ... up to ``end``, and ``end`` itself where the grid misses it (within 1e-9)."""
    n = int(math.floor(end / every + 1e-9))
    pts = [round(k * every, 10) for k in range(n + 1)]
    if end - pts[-1] > 1e-9:
        pts.append(round(end, 10))
    return pts


def _check_per_sample_key(name: str, key: str) -> None:
    if key not in PER_SAMPLE_TRIAXIAL:
        raise ConfigError(f"triaxial_by_sample.{name}.{key}: a sample may set only {', '.join(PER_SAMPLE_TRIAXIAL)} "
                          "(the strain, confining stress and snapshot grid are the study's)")


def _check(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False) -> None:
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (isinstance(value, (int, float)) and math.isfinite(value) and ok_lo and ok_hi):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ConfigError(f"{name} = {value!r} is out of range; allowed {lb}{lo:g}, {hi:g}{rb}")


@dataclass(frozen=True)
class SampleConfig:
    """Particle size distribution and generation.

    Radii are uniform by number in ``[r_min, size_ratio * r_min]``; ``r_mean`` is the target
    number-mean radius [m] of the prepared sample (the radius expansion ends close to it; the
    measured value is reported with every output).
    """

    n_particles: int = 10_000
    r_mean: float = 1e-3
    size_ratio: float = 10.0
    density: float = 3000.0
    seed: int = 1
    initial_solid_fraction: float = 0.12

    def validate(self) -> None:
        _check("sample.n_particles", self.n_particles, 20, 5_000_000)
        if int(self.n_particles) != self.n_particles:
            raise ConfigError(f"sample.n_particles = {self.n_particles!r} must be an integer")
        _check("sample.r_mean", self.r_mean, 0.0, 10.0, lo_open=True)
        _check("sample.size_ratio", self.size_ratio, 1.0, 100.0)
        _check("sample.density", self.density, 0.0, 1e5, lo_open=True)
        _check("sample.seed", self.seed, 0, 2**32 - 1)
        _check("sample.initial_solid_fraction", self.initial_solid_fraction, 0.01, 0.3)

    @property
    def r_min(self) -> float:
        return 2.0 * self.r_mean / (1.0 + self.size_ratio)

    @property
    def r_max(self) -> float:
        return self.size_ratio * self.r_min


@dataclass(frozen=True)
class MaterialConfig:
    """Linear Cundall-Strack contact: k_n = 2 E r1 r2 / (r1 + r2), k_t = stiffness_ratio * k_n,
    Coulomb friction ``friction_deg``; viscous normal damping given as a restitution coefficient,
    and a tangential one ``tangential_damping`` times the normal damping coefficient (LAMMPS'
    ``linear_history`` x_gamma_t: 1 couples them, 0 damps the normal direction only); Cundall
    local damping coefficient (0 disables); ``n_types`` log-spaced radius bins that carry the
    per-pair stiffness (see :mod:`mesoscales.dem.contact`); the wall stiffness 2 E r uses
    ``wall_types`` coarser groups of those bins (each wall group costs one wall fix per axis),
    each with one radius r_g: ``wall_group_radius`` "weighted" (DEM model 3) takes
    sum n_t r_t^2 / sum n_t r_t over the group's bins (n_t spheres of bin radius r_t), the mean
    radius of the group's spheres that touch a wall if a sphere's chance to touch one grows as its
    radius, so that a wall's summed contact stiffness is near the exact law's (measured on the
    prepared medium samples of 300, 2,000 and 10,000 spheres: 3-4 % below it); "centre" (DEM
    model 2) the geometric centre of the group's radius range, which made the same walls 23-24 %
    softer than the exact law (98-99 % of the wall contacts are spheres of the upper group, whose
    mean lies well above its centre). The test against YADE's triaxial test
    (tests/test_yade_reference.py) tells the two apart.

    ``rolling_friction`` > 0 adds a rolling resistance between spheres (LAMMPS' ``rolling sds``,
    Luding 2008's elastic-plastic spring on the rolling displacement): a force of stiffness
    ``rolling_stiffness_ratio * k_n`` on the rolling displacement, limited to ``rolling_friction``
    times the normal force, acting as a torque at the contact's effective radius; no rolling
    dashpot (the Cundall damping damps the rotations). Beyond the paper's law, which has none;
    0 (the default) leaves the contact law as it is."""

    young_modulus: float = 356e6
    stiffness_ratio: float = 0.42
    friction_deg: float = 35.0
    wall_friction_deg: float = 0.0
    restitution: float = 0.5
    tangential_damping: float = 1.0
    cundall_damping: float = 0.2
    n_types: int = 16
    wall_types: int = 2
    wall_group_radius: str = "weighted"
    rolling_friction: float = 0.0
    rolling_stiffness_ratio: float = 0.42

    def validate(self) -> None:
        _check("material.young_modulus", self.young_modulus, 0.0, 1e13, lo_open=True)
        _check("material.stiffness_ratio", self.stiffness_ratio, 0.0, 10.0)
        _check("material.friction_deg", self.friction_deg, 0.0, 89.0)
        _check("material.wall_friction_deg", self.wall_friction_deg, 0.0, 0.0)
        _check("material.restitution", self.restitution, 0.0, 1.0, lo_open=True)
        _check("material.tangential_damping", self.tangential_damping, 0.0, 1.0)
        _check("material.cundall_damping", self.cundall_damping, 0.0, 0.9)
        _check("material.rolling_friction", self.rolling_friction, 0.0, 1.0)
        _check("material.rolling_stiffness_ratio", self.rolling_stiffness_ratio, 0.0, 10.0, lo_open=True)
        _check("material.n_types", self.n_types, 1, 64)
        # LAMMPS holds 32 groups: all, a scratch group and two per wall group (wg, ws)
        _check("material.wall_types", self.wall_types, 1, min(self.n_types, 15))
        if self.wall_group_radius not in ("weighted", "centre"):
            raise ConfigError(f"material.wall_group_radius = {self.wall_group_radius!r} must be 'weighted' or 'centre'")
        if self.n_types % self.wall_types:
            raise ConfigError(f"material.wall_types = {self.wall_types} must divide material.n_types = {self.n_types}")


@dataclass(frozen=True)
class PreparationConfig:
    """Radius expansion to ``growth_pressure``, then friction lowered stepwise (radii re-grown to
    hold the pressure) until each target void ratio is reached within ``void_ratio_tol``."""

    growth_pressure: float = 20e3
    void_ratios: tuple[float, ...] = (0.8, 0.7, 0.6)
    names: tuple[str, ...] = ("loose", "medium", "dense")
    void_ratio_tol: float = 0.005
    friction_factor: float = 0.7
    # "fixed": every friction stage multiplies the friction by friction_factor; "secant": from the
    # second stage towards a target on, the factor that the last two stages' slope of e against
    # ln(friction) says reaches the target, within [friction_factor_min, friction_factor] (never a
    # smaller step than "fixed"; e flattens as the friction falls, so the secant undershoots)
    friction_step: str = "fixed"
    friction_factor_min: float = 0.25
    pressure_tol: float = 0.03
    unbalanced_tol: float = 0.02
    max_stage_steps: int = 400_000
    # "error": stop when a target is out of reach; "nearest": prepare it at the nearest reachable
    # state (the growth end for too-loose targets, the frictionless state for too-dense ones) and
    # flag it (preparation.nc: target_reached = 0)
    unreachable: str = "error"
    # density scaling during the radius expansion and the friction stages (as triaxial.mass_scaling;
    # the floor grows with the radii): the time step grows by this factor (1 = off)
    mass_scaling: float = 1.0
    # time step of the preparation: this factor x min_i sqrt(m_i / (2 E r_i)) (as
    # triaxial.timestep_factor, which sets only the consolidation's and the shear's)
    timestep_factor: float = 0.3

    def validate(self) -> None:
        _check("preparation.mass_scaling", self.mass_scaling, 1.0, 10.0)
        _check("preparation.timestep_factor", self.timestep_factor, 0.0, 1.0, lo_open=True)
        _check("preparation.growth_pressure", self.growth_pressure, 0.0, 1e8, lo_open=True)
        if len(self.void_ratios) != len(self.names) or not self.void_ratios:
            raise ConfigError("preparation.void_ratios and preparation.names must have the same, non-zero length")
        for k, e in enumerate(self.void_ratios):
            # the densest random packings of any PSD with size ratio <= 10 have e ~ 0.4
            _check(f"preparation.void_ratios[{k}]", e, E_MIN_PSD, 3.0)
        if list(self.void_ratios) != sorted(self.void_ratios, reverse=True):
            raise ConfigError("preparation.void_ratios must be strictly decreasing (loosest first)")
        if len(set(self.void_ratios)) != len(self.void_ratios):
            raise ConfigError("preparation.void_ratios must be strictly decreasing (loosest first)")
        if len(set(self.names)) != len(self.names):
            raise ConfigError("preparation.names must be unique")
        for k, name in enumerate(self.names):
            check_sample_name(f"preparation.names[{k}]", name)
        _check("preparation.void_ratio_tol", self.void_ratio_tol, 1e-4, 0.1)
        _check("preparation.friction_factor", self.friction_factor, 0.05, 0.95)
        if self.friction_step not in ("fixed", "secant"):
            raise ConfigError(f"preparation.friction_step = {self.friction_step!r} must be 'fixed' or 'secant'")
        _check("preparation.friction_factor_min", self.friction_factor_min, 0.01, self.friction_factor)
        if self.unreachable not in ("error", "nearest"):
            raise ConfigError(f"preparation.unreachable = {self.unreachable!r} must be 'error' or 'nearest'")
        _check("preparation.pressure_tol", self.pressure_tol, 1e-3, 0.5)
        _check("preparation.unbalanced_tol", self.unbalanced_tol, 1e-4, 0.5)
        _check("preparation.max_stage_steps", self.max_stage_steps, 1000, 1e9)


@dataclass(frozen=True)
class TriaxialConfig:
    """Isotropic consolidation to ``confining`` then drained triaxial compression along z at
    ``strain_rate`` [1/s] to ``strain`` (|eps_zz|), lateral walls servo-held at ``confining``."""

    confining: float = 1e5
    strain: float = 0.2
    strain_rate: float = 2.0
    snapshot_every: float = 0.01
    log_every: float = 0.001
    servo_gain: float = 1.0
    servo_integral_chunks: float = 5.0
    chunk_steps: int = 50
    timestep_factor: float = 0.3
    # neighbour-list skin during consolidation and shear, in units of the smallest radius (the
    # preparation keeps 0.2): lists are rebuilt when a sphere has moved half of it, and each
    # list holds the pairs within r_i + r_j + skin. It changes the cost per step, not the
    # physics (a pair is never missed: neigh_modify check yes every 1 delay 0), though like any
    # change of summation order it gives another realization of the same test
    neighbor_skin: float = 0.2
    max_wall_rate: float = 20.0
    # periodic cell (boundary = "periodic"): fix deform/pressure gain k [1/s] of the stress-held
    # axes, dL/dt = L k (sigma_t - sigma) / sigma_t (lammps_notes.md 4: 100/s held the lateral
    # stress within 0.3 % rms)
    periodic_gain: float = 100.0
    # density scaling during consolidation and shear: spheres smaller than mass_scaling x r_min
    # get the mass of a sphere of that radius, which raises the time step by the same factor
    # (1 = off; preparation.mass_scaling sets the preparation's)
    mass_scaling: float = 1.0
    # adaptive strain rate (issue 8): "constant", or "kinetic": at every log point the axial rate
    # is multiplied by (kinetic_target / K)^(1/4), K the measured kinetic / elastic energy ratio
    # (K grows about as rate^1.4 at N = 2000, so this closes about a third of the gap per log
    # point), and kept within [strain_rate, max_strain_rate]: the test runs faster where it is
    # quiet and falls back towards strain_rate where the packing rearranges. Measured: no gain
    # over a constant rate of the same mean (benchmarks/README.md); off in every preset
    # Or "schedule": the rate is strain_rate x the factor of the last [from_strain, factor] pair of
    # rate_schedule that the axial strain has reached (switched at the log points; the first pair
    # starts at 0), e.g. [[0.0, 0.5], [0.04, 1.0], [0.10, 2.0]]: slow where the stress builds up,
    # fast at the critical state. Scaling strain_rate scales the whole schedule.
    rate_control: str = "constant"
    kinetic_target: float = 1e-3
    max_strain_rate: float = 0.0  # 0: 4 x strain_rate
    rate_schedule: tuple = ()
    # the velocity Cundall's local damping opposes during consolidation and shear (walled
    # samples; issue 8): "absolute", each sphere's velocity (YADE's walled NewtonIntegrator, the
    # presets'), or "affine", its velocity relative to the homogeneous deformation the six walls
    # impose (v - v_affine(x), linear between each pair of walls), as in a periodic cell, whose
    # damping always acts on the velocities relative to the cell's deformation (fix deform
    # remap x). The preparation keeps "absolute"
    damping_frame: str = "absolute"

    @property
    def rate_bounds(self) -> tuple[float, float]:
        """(lowest, highest) axial strain rate [1/s]; equal under ``rate_control = "constant"``."""
        if self.rate_control == "constant":
            return self.strain_rate, self.strain_rate
        if self.rate_control == "schedule":
            f = [pair[1] for pair in self.rate_schedule]
            return self.strain_rate * min(f), self.strain_rate * max(f)
        return self.strain_rate, (self.max_strain_rate or 4.0 * self.strain_rate)

    def snapshot_strains(self) -> list[float]:
        """The strains |eps_zz| of the snapshots: every ``snapshot_every`` from 0, and ``strain``,
        where the test ends, if it is not one of them (0.042 every 0.01: 0, 0.01, ..., 0.04, 0.042)."""
        return _grid(self.strain, self.snapshot_every)

    def log_strains(self) -> list[float]:
        """The strains of the macroscopic records: every ``log_every`` from 0, and ``strain``."""
        return _grid(self.strain, self.log_every)

    def scheduled_rate(self, eps: float) -> float:
        """Axial strain rate [1/s] at axial strain ``eps`` under ``rate_control = "schedule"``
        (``strain_rate`` otherwise)."""
        if self.rate_control != "schedule":
            return self.strain_rate
        factor = self.rate_schedule[0][1]
        for start, f in self.rate_schedule:
            if eps >= start - 1e-12:
                factor = f
        return self.strain_rate * factor

    def shear_time(self) -> float:
        """Time [s] to ``strain`` at the nominal rate (the schedule's under "schedule"; the
        adaptive "kinetic" rate is not known in advance: ``strain_rate`` then)."""
        if self.rate_control != "schedule":
            return self.strain / self.strain_rate
        ends = [pair[0] for pair in self.rate_schedule[1:]] + [self.strain]
        return sum(max(0.0, min(b, self.strain) - a) / (self.strain_rate * f)
                   for (a, f), b in zip(self.rate_schedule, ends))

    def validate(self) -> None:
        if self.rate_control not in RATE_CONTROLS:
            raise ConfigError(f"triaxial.rate_control = {self.rate_control!r} must be one of "
                              f"{', '.join(map(repr, RATE_CONTROLS))}")
        if self.damping_frame not in DAMPING_FRAMES:
            raise ConfigError(f"triaxial.damping_frame = {self.damping_frame!r} must be one of "
                              f"{', '.join(map(repr, DAMPING_FRAMES))}")
        _check("triaxial.kinetic_target", self.kinetic_target, 0.0, 1.0, lo_open=True)
        if self.max_strain_rate != 0.0:
            _check("triaxial.max_strain_rate", self.max_strain_rate, self.strain_rate, 1e3)
        _check("triaxial.confining", self.confining, 0.0, 1e9, lo_open=True)
        _check("triaxial.strain", self.strain, 0.0, 1.0, lo_open=True, hi_open=True)
        _check("triaxial.strain_rate", self.strain_rate, 0.0, 1e3, lo_open=True)
        _check("triaxial.snapshot_every", self.snapshot_every, 1e-4, 1.0)
        _check("triaxial.log_every", self.log_every, 1e-5, self.snapshot_every)
        _check("triaxial.servo_gain", self.servo_gain, 0.0, 2.0, lo_open=True)
        _check("triaxial.servo_integral_chunks", self.servo_integral_chunks, 1.0, 1e6)
        _check("triaxial.chunk_steps", self.chunk_steps, 1, 100_000)
        _check("triaxial.timestep_factor", self.timestep_factor, 0.0, 1.0, lo_open=True)
        _check("triaxial.neighbor_skin", self.neighbor_skin, 0.01, 5.0)
        _check("triaxial.max_wall_rate", self.max_wall_rate, 0.0, 1e4, lo_open=True)
        _check("triaxial.periodic_gain", self.periodic_gain, 0.0, 1e5, lo_open=True)
        _check("triaxial.mass_scaling", self.mass_scaling, 1.0, 10.0)
        self._validate_schedule()  # after triaxial.strain, which bounds it

    def _validate_schedule(self) -> None:
        sch = self.rate_schedule
        if self.rate_control != "schedule":
            if sch:
                raise ConfigError(f"triaxial.rate_schedule is set but triaxial.rate_control = {self.rate_control!r}; "
                                  "set rate_control = \"schedule\" or rate_schedule = []")
            return
        form = "a list of [from_strain, factor] pairs, the first at strain 0, e.g. [[0.0, 0.5], [0.04, 1.0]]"
        if not sch:
            raise ConfigError(f"triaxial.rate_control = \"schedule\" needs triaxial.rate_schedule: {form}")
        for k, pair in enumerate(sch):
            if (not isinstance(pair, (list, tuple)) or len(pair) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair)):
                raise ConfigError(f"triaxial.rate_schedule[{k}] = {pair!r}: must be {form}")
            _check(f"triaxial.rate_schedule[{k}] factor", pair[1], 0.01, 100.0)
            if k == 0 and pair[0] != 0:
                raise ConfigError(f"triaxial.rate_schedule[0] starts at strain {pair[0]!r}: the first pair must start at 0")
            if k > 0:
                _check(f"triaxial.rate_schedule[{k}] from_strain", pair[0], sch[k - 1][0], self.strain, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class Config:
    """The whole study configuration."""

    sample: SampleConfig = field(default_factory=SampleConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    preparation: PreparationConfig = field(default_factory=PreparationConfig)
    triaxial: TriaxialConfig = field(default_factory=TriaxialConfig)
    name: str = "custom"
    # "walls": six frictionless servo walls (the paper's set-up, the default); "periodic": a fully
    # periodic cell without walls, stresses from the pair virial, strains from the box
    boundary: str = "walls"
    # per-sample triaxial keys (TOML: [triaxial_by_sample.<name>], keys of PER_SAMPLE_TRIAXIAL):
    # ((name, ((key, value), ...)), ...), each sample's test run with the study's [triaxial]
    # section and these keys replaced (:meth:`for_sample`), e.g. a dense sample that converges in
    # rate at a faster rate than a loose one
    triaxial_by_sample: tuple = ()

    def validate(self) -> "Config":
        if self.boundary not in BOUNDARIES:
            raise ConfigError(f"boundary = {self.boundary!r} must be one of {', '.join(map(repr, BOUNDARIES))}")
        self.sample.validate()
        self.material.validate()
        self.preparation.validate()
        self.triaxial.validate()
        for name, items in self.triaxial_by_sample:
            if name not in self.preparation.names:
                raise ConfigError(f"[triaxial_by_sample.{name}]: {name!r} is not a sample of preparation.names "
                                  f"({', '.join(self.preparation.names)})")
            for key, _ in items:
                _check_per_sample_key(name, key)
            try:
                self._triaxial_of(name).validate()
            except ConfigError as exc:
                raise ConfigError(f"[triaxial_by_sample.{name}]: {exc}") from None
        return self

    def _triaxial_of(self, name: str) -> "TriaxialConfig":
        items = dict(self.triaxial_by_sample).get(name, ())
        return dataclasses.replace(self.triaxial, **dict(items)) if items else self.triaxial

    def for_sample(self, name: str) -> "Config":
        """The config that sample ``name``'s triaxial test runs with: the [triaxial] section with
        that sample's ``triaxial_by_sample`` keys replaced, and no per-sample table (what the
        test's products store). The same config when no sample has keys of its own."""
        if not self.triaxial_by_sample:
            return self
        return dataclasses.replace(self, triaxial=self._triaxial_of(name), triaxial_by_sample=())

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        # the TOML layout: {name: {key: value}}, which from_dict reads back
        d["triaxial_by_sample"] = {name: dict(items) for name, items in self.triaxial_by_sample}
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, **sections: Any) -> "Config":
        return dataclasses.replace(self, **sections).validate()


_SECTIONS = {
    "sample": SampleConfig,
    "material": MaterialConfig,
    "preparation": PreparationConfig,
    "triaxial": TriaxialConfig,
}


def _coerce(cls: type, section: str, key: str, value: Any) -> Any:
    ftypes = {f.name: f for f in fields(cls)}
    if key not in ftypes:
        raise ConfigError(f"unknown key {section}.{key}; allowed: {', '.join(sorted(ftypes))}")
    default = getattr(cls(), key)
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{section}.{key} must be a list")
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)  # nested lists too (rate_schedule)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{section}.{key} = {value!r} must be true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{section}.{key} = {value!r} must be an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{section}.{key} = {value!r} must be a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{section}.{key} = {value!r} must be a string")
        return value
    return value


def from_dict(data: dict[str, Any], *, name: str = "custom") -> Config:
    """Build and validate a :class:`Config` from nested dictionaries (TOML layout)."""
    kwargs: dict[str, Any] = {}
    for section, value in data.items():
        if section == "name":
            name = str(value)
            continue
        if section == "boundary":
            if not isinstance(value, str):
                raise ConfigError(f"boundary = {value!r} must be a string: one of {', '.join(map(repr, BOUNDARIES))}")
            kwargs["boundary"] = value
            continue
        if section == "triaxial_by_sample":
            kwargs[section] = _per_sample(value)
            continue
        if section not in _SECTIONS:
            raise ConfigError(f"unknown section [{section}]; allowed: {', '.join([*_SECTIONS, 'triaxial_by_sample'])}")
        if not isinstance(value, dict):
            raise ConfigError(f"[{section}] must be a table")
        cls = _SECTIONS[section]
        kwargs[section] = cls(**{k: _coerce(cls, section, k, v) for k, v in value.items()})
    return Config(name=name, **kwargs).validate()


def _per_sample(value: Any) -> tuple:
    """``[triaxial_by_sample]`` ({name: {key: value}}; a key may also come as ``"name.key"``,
    from ``--set triaxial_by_sample.dense.strain_rate=...``) as Config.triaxial_by_sample."""
    if not isinstance(value, dict):
        raise ConfigError("[triaxial_by_sample] must be a table of tables: [triaxial_by_sample.<sample>]")
    table: dict[str, dict[str, Any]] = {}
    for name, items in value.items():
        if "." in name:  # a dotted override
            name, _, key = name.partition(".")
            items = {key: items}
        if not isinstance(items, dict):
            raise ConfigError(f"triaxial_by_sample.{name} must be a table of triaxial keys")
        table.setdefault(name, {}).update(items)
    out = []
    for name, items in sorted(table.items()):
        for key in items:
            _check_per_sample_key(name, key)
        coerced = tuple(sorted((k, _coerce(TriaxialConfig, f"triaxial_by_sample.{name}", k, v)) for k, v in items.items()))
        if coerced:
            out.append((name, coerced))
    return tuple(out)


def inputs_dir() -> Path:
    """Directory holding the TOML presets (``$MESOSCALES_INPUTS`` or the repository's ``inputs/``)."""
    env = os.environ.get("MESOSCALES_INPUTS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "inputs"


def _preset_path(path_or_preset: str | os.PathLike[str]) -> Path:
    """The TOML file of a preset name (``inputs/<name>.toml``) or of a path."""
    p = Path(path_or_preset)
    if not p.suffix:
        p = inputs_dir() / f"{path_or_preset}.toml"
        if not p.exists():
            avail = sorted(q.stem for q in inputs_dir().glob("*.toml"))
            raise ConfigError(f"unknown preset {str(path_or_preset)!r}; available: {', '.join(avail)}")
    if not p.exists():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    return p


def _read_toml(p: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The TOML layout of ``p`` with its ``extends = "<preset or path>"`` resolved: the base's
    sections, each key of ``p`` replacing the base's (a section's keys one by one); the name is
    ``p``'s own (``name`` or its file stem), never the base's."""
    with open(p, "rb") as fh:
        try:
            data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    name = data.get("name", p.stem)
    base = data.pop("extends", None)
    if base is None:
        return {**data, "name": name}
    if not isinstance(base, str):
        raise ConfigError(f"{p}: extends = {base!r} must be a preset name or a TOML file path")
    bp = _preset_path(base if Path(base).suffix == "" or Path(base).is_absolute() else p.parent / base)
    if bp.resolve() in chain + (p.resolve(),):
        raise ConfigError(f"{p}: extends = {base!r} makes a cycle of presets")
    merged = _read_toml(bp, chain + (p.resolve(),))
    for section, value in data.items():
        if isinstance(value, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **value}
        else:
            merged[section] = value
    merged["name"] = name
    return merged


def load(path_or_preset: str | os.PathLike[str], *, overrides: dict[str, Any] | None = None) -> Config:
    """Load a TOML file or a preset name from ``inputs/`` and apply ``section.key=value`` overrides.

    A file may start from another preset: ``extends = "paper"`` (a preset name, or a TOML path
    relative to the file) takes every section of that one, and the file's own keys replace it.
    """
    data = _read_toml(_preset_path(path_or_preset))
    for dotted, value in (overrides or {}).items():
        section, _, key = dotted.partition(".")
        if not key and section in (*TOP_LEVEL, "triaxial_by_sample"):  # (the latter: the whole table)
            data[section] = value
            continue
        if not key:
            raise ConfigError(f"override {dotted!r} must be section.key=value (or one of {', '.join(TOP_LEVEL)}=value)")
        data.setdefault(section, {})[key] = value
    return from_dict(data, name=data["name"])


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value`` (value in TOML syntax, bare strings allowed)."""
    key, sep, raw = text.partition("=")
    if not sep:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value
