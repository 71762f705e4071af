"""mesoscales: grain-detachment and grain-transport length scales of suffusion from DEM.

Analyses are plain functions on arrays with thin xarray wrappers; only :mod:`mesoscales.dem`
imports LAMMPS.
"""
__version__ = "0.2.0"

from .results import open_network, open_study  # noqa: E402  (also registers the ds.meso accessor)

__all__ = ["__version__", "open_study", "open_network"]
