"""Expert state stores and CoR statistics.

``corkit.store.open(path)`` gives a read-only :class:`Store` (memory-mapped matrices, episode
index, fitted statistics, ``.cor(states)``); ``build_store`` / ``write_store`` create one from
datasets / in-memory sources; ``fit_store`` computes the CoR statistics. Modules: ``stats``
(streaming, mergeable float64 statistics), ``layout`` (files, hashes), ``sources`` (build
inputs), ``build``, ``fit``, ``store``.
"""

from corkit.store.build import BuildConfig, EpisodeFilter, build_store, write_store
from corkit.store.fit import FitConfig, FitReport, SetDiagnostics, fit_store
from corkit.store.sources import EpisodeSource, array_source, dataset_source
from corkit.store.stats import CorStats, SetStats, merge_all
from corkit.store.store import Store, open_store

open = open_store  # noqa: A001 - `corkit.store.open(path)` is the public entry point

__all__ = ["BuildConfig", "CorStats", "EpisodeFilter", "EpisodeSource", "FitConfig", "FitReport",
           "SetDiagnostics", "SetStats", "Store", "array_source", "build_store", "dataset_source",
           "fit_store", "merge_all", "open", "open_store", "write_store"]
