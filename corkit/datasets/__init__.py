"""Demonstration datasets: collect, version, load, validate and export them.

The notebook API::

    import corkit.datasets as cds
    ds = cds.load("reward-demos@v2")   # or "reward-demos" for the latest version
    ds.episodes          # pandas DataFrame, one row per episode (expert, seed, return, cost, …)
    ds.states()          # float32 (frames, obs_dim)
    ds.frames()          # pyarrow Table of every frame (.to_pandas() for a DataFrame)
    ds.to_torch()        # dict of tensors
    cds.list_datasets()  # every NAME@vK under the root

:class:`Dataset` is in :mod:`.api`; :mod:`.catalog` lists names and versions and explains the
versioning, sharing and crash-safety design (:mod:`.refs`, :mod:`.writer`, :mod:`.manifest`
beneath it); :mod:`.lerobot` is the LeRobot v3.0 file layout; :mod:`.collect` records episodes
from a scripted controller, a trained policy or keyboard teleoperation (:mod:`.teleop`);
:mod:`.hdf5` exports and imports the D4RL/DSRL layout. (Inside corkit this package is
``corkit.datasets``; it does not shadow Hugging Face's top-level ``datasets``.)
"""

from corkit.datasets.api import Dataset
from corkit.datasets.catalog import Catalog, load, open_catalog
from corkit.datasets.refs import parse_ref, resolve_root

__all__ = ["Catalog", "Dataset", "list_datasets", "load", "open_catalog", "parse_ref", "resolve_root"]


def list_datasets(root=None) -> list[str]:
    """Every ``NAME@vK`` under the root (default ``$CORKIT_DATASETS`` or ``./datasets``)."""
    catalog = open_catalog(root)
    return [f"{n}@v{v}" for n in catalog.names() for v in catalog.versions(n)]
