"""The ``knn`` CoR kernel: Δ_X from the K nearest states of each set, through a faiss index.

Definition (z = evaluation-space vectors, see :mod:`corkit.store.kernels`; N_K(s, X) = the K
states of set X nearest to s)::

    Δ_X(s) = sqrt( (1/K) Σ_{x ∈ N_K(s, X)} ||z(s) − z(x)||² ),
    CoR(s) = t_A / (t_A + t_B),   t_X = (1 + Δ_X/α)^(−(α+1)/2)        (the paper's kernel ratio)

With K = |S_X| the neighbours are the whole set and Δ_X is the paper's RMS distance exactly.
Small K replaces "distance to the set's centroid, inflated by its spread" (the closed form
mean ||s − x||² = ||s − μ||² + msd) by "distance to the nearest states the expert visited".

Search. One faiss index per set, holding z(x) of every state in row order:

* ``flat`` — ``IndexFlatL2``: exact (the default);
* ``hnsw`` — ``IndexHNSWFlat`` (M = 32, efConstruction = 200; efSearch = max(64, 2K));
* ``ivf``  — ``IndexIVFFlat`` (nlist = 4·sqrt(n), capped at n/39 so k-means has 39 points per
  list; nprobe = 16; k-means on up to 64·nlist states at a regular stride).

faiss returns *which* states are nearest; their squared distances are then recomputed from the
store's own matrix (a gather of K rows per state; differences of the raw float32 states, so no
cancellation, then scaled and summed), so Δ is exact to float32 rounding for the neighbours
found: the flat index gives the exact kNN value, an approximate one errs only where it misses a
neighbour (a row for which it finds fewer than K is searched exactly). Its recall@K (the share
of the exact K neighbours it finds) is measured by ``fit`` against a flat index on the same
vectors, with the other set's states as queries (never in the index, as an agent's are not).

Files. ``fit`` serialises each index (the bytes of ``faiss.write_index``), hashes them and writes
them atomically (:mod:`corkit.fsio`: temporary file, fsync, rename) as
``knn-<set>-<sha256[:16]>.faiss``; ``stats.json`` records name, size and sha256. Training loads
them read-only (flat codes memory-mapped) after checking the hash.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from corkit import fsio
from corkit.cor import cor_from_deltas, default_threads
from corkit.errors import CorkitError
from corkit.store.kernels import BatchKernel, Space, checked_file, refit_hint

HNSW_M = 32
HNSW_EF_CONSTRUCTION = 200   # 40 (faiss's default) measured recall 0.85 on far queries; 200: >= 0.995
IVF_NPROBE = 16
IVF_POINTS_PER_LIST = 39     # faiss's own minimum for k-means
IVF_TRAIN_PER_LIST = 64      # k-means sample per list (faiss's own cap is 256)
_BUILD_CHUNK = 65536


def _faiss():
    try:
        import faiss
    except ImportError as exc:  # pragma: no cover - faiss-cpu is a dependency
        raise CorkitError(f"--kernel knn needs faiss-cpu ({exc}); pip install faiss-cpu") from None
    return faiss


def ivf_nlist(n: int) -> int:
    return max(1, min(int(round(4 * math.sqrt(n))), n // IVF_POINTS_PER_LIST))


def default_search(index: str, k: int, nprobe: int | None, ef_search: int | None) -> dict[str, int]:
    """Search-time parameters of an index kind (what ``fit`` records and training applies)."""
    if index == "hnsw":
        return {"ef_search": ef_search or max(64, 2 * k)}
    if index == "ivf":
        return {"nprobe": nprobe or IVF_NPROBE}
    return {}


def build_index(matrix: Any, space: Space, kind: str, rows: np.ndarray | None = None) -> Any:
    """A faiss index over z of ``matrix[rows]`` (all rows when None), added chunk by chunk, on
    :func:`corkit.cor.default_threads` threads (flat and IVF files are then reproducible; an HNSW
    graph built on more than one thread is not, bit for bit)."""
    faiss = _faiss()
    faiss.omp_set_num_threads(default_threads())
    n = matrix.shape[0] if rows is None else rows.size
    dim = matrix.shape[1]
    take = (lambda lo, hi: matrix[lo:hi]) if rows is None else (lambda lo, hi: matrix[rows[lo:hi]])
    if kind == "flat":
        index = faiss.IndexFlatL2(dim)
    elif kind == "hnsw":
        index = faiss.IndexHNSWFlat(dim, HNSW_M)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
    elif kind == "ivf":
        nlist = ivf_nlist(n)
        index = faiss.IndexIVFFlat(faiss.IndexFlatL2(dim), dim, nlist)
        m = min(n, IVF_TRAIN_PER_LIST * nlist)
        pick = np.linspace(0, n - 1, m).round().astype(np.int64)
        sample = matrix[pick] if rows is None else matrix[rows[pick]]
        index.train(space.apply(np.asarray(sample)))
    else:
        raise CorkitError(f"unknown --index {kind!r}")
    for lo in range(0, n, _BUILD_CHUNK):
        index.add(space.apply(np.asarray(take(lo, min(n, lo + _BUILD_CHUNK)))))
    return index


def apply_search_params(index: Any, params: dict[str, int]) -> None:
    faiss = _faiss()
    if "ef_search" in params:
        faiss.downcast_index(index).hnsw.efSearch = int(params["ef_search"])
    if "nprobe" in params:
        ivf = faiss.extract_index_ivf(index)
        ivf.nprobe = min(int(params["nprobe"]), ivf.nlist)


def write_index(index: Any, directory: Path, set_name: str) -> dict[str, Any]:
    """Write ``index`` into ``directory`` under its content-addressed name, atomically
    (:func:`corkit.fsio.write_bytes`: temp file, fsync, rename); returns {name, bytes, sha256}."""
    faiss = _faiss()
    data = faiss.serialize_index(index).tobytes()   # the bytes faiss.write_index would write
    sha = hashlib.sha256(data).hexdigest()
    name = f"knn-{set_name}-{sha[:16]}.faiss"
    fsio.write_bytes(Path(directory) / name, data)
    return {"name": name, "bytes": len(data), "sha256": sha}


def read_index(directory: Path, record: dict[str, Any], kind: str) -> Any:
    """Load an index read-only after checking its size and sha256 against ``record``."""
    faiss = _faiss()
    path = checked_file(directory, record, "kNN index", "knn")
    fix = refit_hint(directory, "knn")
    flags = faiss.IO_FLAG_MMAP_IFC if kind in ("flat", "hnsw") else 0
    try:
        return faiss.read_index(str(path), flags | faiss.IO_FLAG_READ_ONLY)
    except RuntimeError as exc:
        raise CorkitError(f"store {directory}: kNN index {path.name} is unreadable "
                          f"({str(exc).splitlines()[0][:120]}); {fix}") from None


def search(index: Any, z: np.ndarray, k: int, threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """faiss search: (squared distances, ids), both (n, k)."""
    faiss = _faiss()
    faiss.omp_set_num_threads(int(threads or default_threads()))
    return index.search(np.ascontiguousarray(z, dtype=np.float32), k)


def recall_at_k(approx_ids: np.ndarray, exact_ids: np.ndarray) -> float:
    """Mean over queries of |approx ∩ exact| / K (ids of −1 — not found — never match)."""
    k = exact_ids.shape[1]
    hits = [len(set(a[a >= 0].tolist()) & set(e.tolist())) for a, e in zip(approx_ids, exact_ids)]
    return float(np.mean(hits) / k) if hits else 1.0


def measure_recall(index: Any, matrix: Any, space: Space, queries: np.ndarray, k: int,
                   rows: np.ndarray | None = None) -> float:
    """recall@K of ``index`` against an exact flat index over the same vectors."""
    exact = build_index(matrix, space, "flat", rows)
    z = space.apply(np.asarray(queries))
    _, ids_exact = search(exact, z, k)
    _, ids = search(index, z, k)
    return recall_at_k(ids, ids_exact)


class KnnKernel(BatchKernel):
    """CoR from the K nearest states of each set (see the module doc). ``matrices[set]`` are the
    states the index ``indexes[set]`` holds, in its row order (a store memmap or a subset)."""

    name = "knn"

    def __init__(self, indexes: dict[str, Any], matrices: dict[str, Any], space: Space, k: int,
                 alpha: float, threads: int | None = None) -> None:
        super().__init__(space.center.shape[0])
        for set_name in ("reward", "safe"):
            if indexes[set_name].ntotal != matrices[set_name].shape[0]:
                raise CorkitError(f"the {set_name} kNN index holds {indexes[set_name].ntotal} "
                                  f"states, the set {matrices[set_name].shape[0]}; rerun `corkit fit`")
            if k > matrices[set_name].shape[0]:
                raise CorkitError(f"K = {k} is above the size of the {set_name} set "
                                  f"({matrices[set_name].shape[0]} states)")
        self.indexes, self.matrices, self.space = indexes, matrices, space
        self.k, self.alpha = int(k), float(alpha)
        self.threads = int(threads) if threads else default_threads()
        # rows per chunk: keep the gathered neighbours (rows·K·dim float32) near 16 MiB
        self.chunk_rows = max(1, min(4096, (1 << 22) // max(1, self.k * self.dim)))

    def deltas(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Δ_A, Δ_B (float64) of a finite float32 chunk of raw states."""
        z = self.space.apply(x)
        w = self.space._w32
        out = []
        for set_name in ("reward", "safe"):
            _, ids = search(self.indexes[set_name], z, self.k, self.threads)
            missing = np.flatnonzero((ids < 0).any(axis=1))
            for i in missing:  # an approximate index that found fewer than K: exact, for that row
                ids[i] = self._exact_ids(set_name, x[i])
            # differences of raw float32 states (no cancellation), scaled, summed per neighbour
            diff = np.asarray(self.matrices[set_name][ids.ravel()]).reshape(len(x), self.k, -1)
            diff -= x[:, None, :]
            diff *= w
            d2 = np.einsum("ijk,ijk->ij", diff, diff)
            out.append(np.sqrt(d2.mean(axis=1, dtype=np.float64)))
        return out[0], out[1]

    def _exact_ids(self, set_name: str, s: np.ndarray) -> np.ndarray:
        X = self.matrices[set_name]
        d2 = np.empty(X.shape[0])
        for lo in range(0, X.shape[0], 65536):
            dev = (np.asarray(X[lo:lo + 65536], np.float64) - s) * self.space.scale
            d2[lo:lo + 65536] = (dev * dev).sum(axis=1)
        return np.argpartition(d2, self.k - 1)[:self.k] if self.k < len(d2) else np.arange(len(d2))

    def _numpy_chunk(self, x: np.ndarray) -> np.ndarray:
        da, db = self.deltas(x)
        return cor_from_deltas(da, db, self.alpha).astype(np.float32)
