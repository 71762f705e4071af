"""The one place that names dimensions, variables, units (UDUNITS strings, ``"1"`` for pure numbers)
and long names of every product. Every writer calls :func:`validate` (through
:func:`mesoscales.io.write_dataset`); ``data_schema.md`` is generated from this module by
:func:`render_markdown` and a test checks that the committed file is current.

Conventions
-----------
* SI units throughout (LAMMPS ``units si``).
* ``strain`` is |eps_zz|, positive in compression.  Strains of the ``macro`` product are
  engineering strains (L - L0) / L0: negative in contraction; ``volumetric_strain`` is the box's
  (V - V0) / V0 (not the sum of the three, which at 20 % axial strain is off by ~3 %), < 0 in
  contraction and > 0 in dilation.  Stresses are positive in compression.
* Particle indices are 0-based rows of the packing (LAMMPS id - 1).  Wall contacts use the
  negative indices -1..-6 for the walls xlo, xhi, ylo, yhi, zlo, zhi.
* Variable-length data (contacts of each snapshot) are CF contiguous ragged arrays: the count
  variable carries ``sample_dimension``; rows are stored in C order of the count's dimensions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

WALL_NAMES = ("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")

DIMENSIONS: dict[str, str] = {
    "sample": "prepared sample (name: loose, medium, dense, ... ; coordinate of strings)",
    "strain": "nominal axial strain |eps_zz| of a snapshot [1]",
    "particle": "sphere, ordered by LAMMPS id (row = id - 1)",
    "component": "Cartesian component x, y, z",
    "contact": "contact row of the ragged contact table (all snapshots concatenated)",
    "record": "time-series record of the macroscopic response",
    "wall": "planar wall xlo, xhi, ylo, yhi, zlo, zhi",
    "stage": "preparation stage record",
    "pore": "tetrahedron of the regular triangulation",
    "constriction": "triangular facet shared by two tetrahedra (or on the hull)",
    "vertex": "vertex of a tetrahedron (4)",
    "facet_vertex": "vertex of a facet (3)",
    "side": "the two pores a constriction joins",
    "hidden": "sphere that is not a vertex of the regular triangulation",
    "bin": "histogram bin",
    "quantity": "quantity whose probability density is given",
    "chain": "force chain",
}


@dataclass(frozen=True)
class Var:
    dims: tuple[str, ...]
    units: str | None
    long_name: str


def _v(dims: str, units: str | None, long_name: str) -> Var:
    return Var(tuple(d for d in dims.split() if d), units, long_name)


# Variables are registered per product; dims given by name, a leading "*" allows any prefix of
# (sample, strain) in front (a single snapshot or a whole study).
PRODUCTS: dict[str, dict[str, Var]] = {
    "snapshots": {
        "sample": _v("sample", None, "sample name"),
        "strain": _v("strain", "1", "nominal axial strain |eps_zz| (compression positive)"),
        "component": _v("component", None, "Cartesian component"),
        "wall": _v("wall", None, "wall name"),
        "axial_strain": _v("sample strain", "1", "measured axial strain |eps_zz| of the snapshot"),
        "time": _v("sample strain", "s", "simulated time since the start of the triaxial stage"),
        "position": _v("sample strain particle component", "m", "particle centre"),
        "velocity": _v("sample strain particle component", "m s-1", "particle velocity"),
        "radius": _v("sample strain particle", "m", "particle radius"),
        "particle_id": _v("particle", "1", "LAMMPS atom id"),
        "wall_position": _v("sample strain wall", "m", "wall plane coordinate along its normal axis (periodic: the cell's planes)"),
        "wall_force": _v("sample strain wall", "N", "normal force exerted by the particles on the wall (positive pushing outwards; periodic: stress x face area)"),
        "contact_count": _v("sample strain", "1", "number of contacts of the snapshot (ragged count)"),
        "contact_i": _v("contact", "1", "0-based index of the first particle"),
        "contact_j": _v("contact", "1", "0-based index of the second particle; -1..-6 for walls xlo..zhi"),
        "contact_normal_force": _v("contact component", "N", "normal force on i exerted by j"),
        "contact_tangential_force": _v("contact component", "N", "tangential force on i exerted by j"),
        "contact_branch": _v("contact component", "m", "branch vector x_j - x_i (for a wall: to the mirror image of i)"),
        "contact_point": _v("contact component", "m", "contact point"),
        "box_void_ratio": _v("sample strain", "1", "void ratio of the whole box between the walls"),
        "core_void_ratio": _v("sample strain", "1", "void ratio of the centred core box (0.8 of each edge; the part of each sphere inside)"),
    },
    "macro": {
        "sample": _v("sample", None, "sample name"),
        "record": _v("record", "1", "record number"),
        "axial_strain": _v("sample record", "1", "axial strain |eps_zz| (compression positive)"),
        "time": _v("sample record", "s", "simulated time since the start of the triaxial stage"),
        "stress_xx": _v("sample record", "Pa", "wall stress sigma_xx (compression positive)"),
        "stress_yy": _v("sample record", "Pa", "wall stress sigma_yy (compression positive)"),
        "stress_zz": _v("sample record", "Pa", "wall stress sigma_zz (compression positive)"),
        "mean_stress": _v("sample record", "Pa", "mean stress p = tr(sigma)/3"),
        "deviatoric_stress": _v("sample record", "Pa", "deviatoric stress q = sqrt(3/2 s:s)"),
        "strain_xx": _v("sample record", "1", "engineering strain (Lx - Lx0)/Lx0"),
        "strain_yy": _v("sample record", "1", "engineering strain (Ly - Ly0)/Ly0"),
        "strain_zz": _v("sample record", "1", "engineering strain (Lz - Lz0)/Lz0"),
        "volumetric_strain": _v("sample record", "1", "volumetric strain (V - V0)/V0 of the box; contraction negative, dilation positive"),
        "void_ratio": _v("sample record", "1", "box void ratio"),
        "coordination_number": _v("sample record", "1", "mean particle-particle contacts per particle, 2 Nc / N"),
        "mechanical_coordination_number": _v("sample record", "1", "coordination number without rattlers (particles with < 2 contacts)"),
        "axial_strain_rate": _v("sample record", "s-1", "axial strain rate |d eps_zz / dt| imposed since the previous record"),
        "inertial_number": _v("sample record", "1", "inertial number I = eps_dot d_mean sqrt(rho/p)"),
        "kinetic_elastic_ratio": _v("sample record", "1", "kinetic energy / elastic energy stored in the contacts"),
        "unbalanced_force_ratio": _v("sample record", "1", "mean |net force| / mean contact force"),
        "lateral_stress_error": _v("sample record", "1", "(mean lateral stress - confining) / confining"),
    },
    "preparation": {
        "sample": _v("sample", None, "sample name"),
        "target_void_ratio": _v("sample", "1", "target void ratio of the preparation"),
        "void_ratio": _v("sample", "1", "box void ratio reached at the growth pressure"),
        "core_void_ratio": _v("sample", "1", "core void ratio reached at the growth pressure"),
        "void_ratio_consolidated": _v("sample", "1", "box void ratio after isotropic consolidation"),
        "friction_at_target": _v("sample", "1", "interparticle friction coefficient when the target was reached"),
        "target_reached": _v("sample", None, "1 if the void ratio is within preparation.void_ratio_tol of the target, "
                             "0 if the target was out of reach (preparation.unreachable = nearest)"),
        "stage_friction": _v("stage", "1", "friction coefficient of the preparation stage"),
        "stage_void_ratio": _v("stage", "1", "box void ratio at the end of the stage"),
        "stage_pressure": _v("stage", "Pa", "mean wall pressure at the end of the stage"),
        "stage_steps": _v("stage", "1", "time steps of the stage"),
        "uniformity_coefficient": _v("", "1", "c_u = D60/D10 by mass of the generated radii"),
        "r_mean": _v("", "m", "number-mean radius of the prepared sample"),
    },
}


def _match_dims(actual: tuple[str, ...], expected: tuple[str, ...]) -> bool:
    if actual == expected:
        return True
    # a single snapshot/sample: the leading sample/strain dims may be dropped
    lead = [d for d in expected if d in ("sample", "strain")]
    rest = tuple(d for d in expected if d not in ("sample", "strain"))
    for k in range(len(lead) + 1):
        for drop in _subsets(lead, k):
            if actual == tuple(d for d in expected if d not in drop):
                return True
    # realizations add a leading dimension
    if actual and actual[0] == "realization":
        return _match_dims(actual[1:], expected)
    return actual == rest


def _subsets(items: list[str], k: int):
    from itertools import combinations

    return combinations(items, k)


class SchemaError(ValueError):
    """A dataset does not match the schema of its product."""


REQUIRED_ATTRS = ("product", "mesoscales_version", "config")


def _table(product: str | None) -> dict[str, Var]:
    """The schema of ``product``; SchemaError where it is none."""
    if product not in PRODUCTS:
        _load_all()  # analysis products register when their module is imported
    if product not in PRODUCTS:
        raise SchemaError(f"unknown product {product!r}; known: {', '.join(PRODUCTS)}")
    return PRODUCTS[product]


def annotate(ds: xr.Dataset, product: str) -> xr.Dataset:
    """Attach units and long_name from the schema to every known variable of ``ds`` (in place)."""
    table = _table(product)
    for name in list(ds.variables):
        spec = table.get(str(name))
        if spec is None:
            continue
        if spec.units is not None:
            ds[name].attrs["units"] = spec.units
        ds[name].attrs["long_name"] = spec.long_name
    ds.attrs["product"] = product
    return ds


def validate(ds: xr.Dataset, product: str | None = None) -> None:
    """Raise :class:`SchemaError` unless ``ds`` matches the schema of its product.

    Checks: the product is known; required global attributes are present; every variable the
    schema knows has the expected dimensions (:func:`_match_dims`: the leading ``sample`` /
    ``strain`` may be dropped, a leading ``realization`` added) and units; every other variable
    carries a ``long_name``. Values are not checked: NaN is how the analyses write a value they
    could not compute, beside the flag or count that says why (e.g. ``autocorr``'s fit flags).
    """
    product = product or ds.attrs.get("product")
    table = _table(product)
    for a in REQUIRED_ATTRS:
        if a not in ds.attrs:
            raise SchemaError(f"{product}: missing global attribute {a!r}")
    for name, var in ds.variables.items():
        spec = table.get(str(name))
        if spec is None:
            if "long_name" not in var.attrs:
                raise SchemaError(f"{product}: variable {name!r} is not in the schema and has no long_name")
            continue
        if not _match_dims(tuple(map(str, var.dims)), spec.dims):
            raise SchemaError(f"{product}: variable {name!r} has dims {var.dims}, schema says {spec.dims}")
        if spec.units is not None and var.attrs.get("units") != spec.units:
            raise SchemaError(f"{product}: variable {name!r} has units {var.attrs.get('units')!r}, schema says {spec.units!r}")


def register(product: str, variables: dict[str, Var]) -> None:
    """Add a product (used by analysis modules at import time)."""
    PRODUCTS.setdefault(product, {}).update(variables)


def render_markdown() -> str:
    """The variable tables of ``data_schema.md`` (generated; see ``python -m mesoscales.schema``)."""
    lines = ["## Dimensions", "", "| dimension | meaning |", "|---|---|"]
    lines += [f"| `{k}` | {DIMENSIONS[k]} |" for k in sorted(DIMENSIONS)]  # sorted: independent of import order
    for product in sorted(PRODUCTS):
        table = PRODUCTS[product]
        lines += ["", f"## Product `{product}`", "", "| variable | dims | units | long_name |", "|---|---|---|---|"]
        for name, spec in table.items():
            dims = ", ".join(spec.dims) if spec.dims else "(scalar)"
            units = f"`{spec.units}`" if spec.units is not None else "-"
            lines.append(f"| `{name}` | {dims} | {units} | {spec.long_name} |")
    return "\n".join(lines) + "\n"


DOC_HEADER = """# mesoscales data schema

This file is generated by `python -m mesoscales.schema > data_schema.md` from
`src/mesoscales/schema.py`; a test checks that it is current. Every netCDF product carries the
global attributes `product`, `mesoscales_version`, `config` (the full configuration as JSON) and,
for DEM products, `lammps_version` and `dem_model` (the DEM model's version, `mesoscales.dem.engine.DEM_MODEL`:
products of another model are not reused); the analysis products of a study also carry
`input_digest`, a hash of the snapshot data and parameters they were computed from, and
`method_version`, the version of the method that made them (`METHOD_VERSION` of the analysis
module; a study rerun recomputes a product whose inputs or method changed and reuses the others). Units are UDUNITS strings (`"1"`
for pure numbers), SI throughout.

## Conventions
- `strain` (coordinate) is the nominal |eps_zz| of a snapshot, positive in compression; the
  measured value is `axial_strain`. Engineering strains of `macro` are (L - L0)/L0;
  `volumetric_strain` is the box's (V - V0)/V0 (not their sum, which is off by ~3 % at 20 %
  axial strain): negative in contraction, positive in dilation. Stresses are positive in
  compression.
- Particle indices are 0-based rows of the packing (LAMMPS id - 1). Contacts with the walls use
  j = -1 .. -6 for xlo, xhi, ylo, yhi, zlo, zhi.
- Contacts of all snapshots are one CF contiguous ragged array along `contact`: `contact_count`
  (with attribute `sample_dimension = "contact"`) gives the rows of each (sample, strain) in C
  order. `mesoscales.snapshots.contact_table(ds, sample=..., strain=...)` returns one snapshot's
  table as arrays; `mesoscales.snapshots.select` returns one snapshot as a Dataset.
- Contact forces are the force on i exerted by j; `contact_branch` is x_j - x_i (for a wall, the
  vector to the mirror image of i, 2 (x_c - x_i)).
- Text variables (the `sample` names) are stored as CF character arrays with a length dimension
  (`string<n>`, UTF-8), not as variable-length strings: xarray reads them as strings along their
  own dimension. Variable-length strings crash netCDF-C/HDF5 when a file is reopened while a
  lazy handle to it is open (`mesoscales.io.netcdf_encoding`). Products written before
  2026-12-24 have them: they read the same, but hold none of them open while it is reread.

## Boundary modes
Every product carries the global attribute `boundary`: `"walls"` (six frictionless servo walls,
the paper's set-up and the default) or `"periodic"` (a fully periodic cell, `boundary =
"periodic"` in the config). In a periodic cell:
- `wall_position` holds the cell's planes and `wall_force` the stress times the face area (the
  force a wall would feel; the stress is the pair virial); `core_void_ratio` is the cell's void
  ratio (every particle is bulk); there are no wall contacts (j >= 0 only), and `contact_branch`
  is the minimum image of x_j - x_i;
- the network joins every facet to two pores (no hull), with `constriction_shift` the cell shift
  of the second pore's image and `pore_vertex_shift` those of the vertices; every pore is a
  core pore;
- the flow imposes a pressure jump `dp` across the periodic face (a mean gradient dp / L):
  `pore_pressure` is the total pressure at the pore's position in the cell, `inlet_flux` the flux
  through the face and `outlet_flux` the cell average sum q d / L (equal when mass is conserved);
- travel paths start from every pore and are unwrapped across the faces; `percolating` flags a
  path stopped at the travel cap (attribute `travel_cap`, 3 cell lengths by default);
- the autocorrelation covers the whole cell with the circular (plain FFT) estimator.

## Results directory (DEM)
| file | product | content |
|---|---|---|
| `preparation.nc` | preparation | targets, void ratios reached (box and core), friction at target, stage log, c_u |
| `prepared_<sample>.txt` | text packing | prepared packing at the growth pressure |
| `snapshots_<sample>.nc` | snapshots | particles and contacts every `triaxial.snapshot_every` of strain, and at `triaxial.strain` (where the test ends) |
| `macro_<sample>.nc` | macro | stress, strain, void ratio, coordination, quasi-static indicators vs strain |
| `restart/<sample>/strain_*.restart` | LAMMPS restart | state at every snapshot |

`mesoscales.dem.study.open_snapshots(DIR)` and `open_macro(DIR)` combine the per-sample files
along `sample`.

## Plain-text interchange formats
### Packing (`x y z r`)
One sphere per row, four numbers `x y z r` in metres, separated by whitespace or commas; `#`
starts a comment. An optional comment line `# box xlo xhi ylo yhi zlo zhi` gives the six wall
planes. Rows with a non-positive radius, a NaN/inf, a centre outside the box, or a file with
fewer than 4 spheres are rejected with a one-line error naming the line; nothing is written.
`mesoscales triaxial`, `network`, `chains` and `autocorr` read this format (or a snapshot `.nc`).

### Contacts (`i j fx fy fz [cx cy cz]`)
One contact per row: `i`, `j` 0-based rows of the packing, `f` the force on i exerted by j [N],
optional contact point `c` [m] (default: on the line of centres inside the overlap, at distance
r_i - delta/2 from i). `j = -1 .. -6` are the walls xlo, xhi, ylo, yhi, zlo, zhi (contact point
then required). Each contact once: a pair (or a sphere and a wall) on two rows, e.g. a contact's
i-j and j-i rows, is refused. Malformed rows, unknown indices, non-finite forces and such
doubled pairs give a one-line error naming the line.

"""


def render_document() -> str:
    """The whole ``data_schema.md``."""
    _load_all()
    return DOC_HEADER + render_markdown()


def as_index(values: np.ndarray) -> np.ndarray:
    """``values`` as the schema's index type (int64), e.g. an edge list's ``i``, ``j`` columns."""
    return np.asarray(values, dtype=np.int64)


# Analysis products register themselves on import; importing them here keeps the document complete.
def _load_all() -> None:
    import importlib

    for mod in ("network", "chains", "autocorr", "flow", "paths"):
        importlib.import_module(f"mesoscales.{mod}")


if __name__ == "__main__":  # pragma: no cover
    # run as a script this file is __main__, a different module object from mesoscales.schema
    # (into which the analysis modules register): render from the package's module
    from mesoscales.schema import render_document as _render

    print(_render(), end="")
