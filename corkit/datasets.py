"""The notebook façade over :mod:`corkit.demos`::

    import corkit.datasets
    ds = corkit.datasets.load("reward-demos@v2")   # or "reward-demos" for the latest version
    ds.episodes          # pandas DataFrame, one row per episode (expert, seed, return, cost, …)
    ds.states()          # float32 (frames, obs_dim)
    ds.frames()          # pyarrow Table of every frame (.to_pandas() for a DataFrame)
    ds.to_torch()        # dict of tensors

(This module is ``corkit.datasets``; it does not shadow Hugging Face's top-level ``datasets``.)
"""

from corkit.demos.api import Dataset, load
from corkit.demos.catalog import open_catalog

__all__ = ["Dataset", "load", "open_catalog", "list_datasets"]


def list_datasets(root=None) -> list[str]:
    """Every ``NAME@vK`` under the root (default ``$CORKIT_DATASETS`` or ``./datasets``)."""
    catalog = open_catalog(root)
    return [f"{n}@v{v}" for n in catalog.names() for v in catalog.versions(n)]
