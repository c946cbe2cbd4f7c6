"""Demonstration datasets: collect, version, load, validate and export them.

``load("NAME@v2")`` → :class:`Dataset` (see :mod:`corkit.demos.api`); ``open_catalog(root)``
lists names and versions (:mod:`corkit.demos.catalog` explains the versioning, sharing and
crash-safety design); ``corkit.demos.collect.collect(CollectConfig(...))`` records episodes from
a scripted controller, a trained policy or keyboard teleoperation; :mod:`corkit.demos.hdf5`
exports and imports the D4RL/DSRL HDF5 layout.
"""

from corkit.demos.api import Dataset, load
from corkit.demos.catalog import Catalog, open_catalog, parse_ref, resolve_root

__all__ = ["Catalog", "Dataset", "load", "open_catalog", "parse_ref", "resolve_root"]
