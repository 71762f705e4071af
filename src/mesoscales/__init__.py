"""mesoscales: grain-detachment and grain-transport length scales of suffusion from DEM.

Analyses are plain functions on arrays with thin xarray wrappers; only :mod:`mesoscales.dem`
imports LAMMPS.
"""
__version__ = "0.1.0"

__all__ = ["__version__"]
