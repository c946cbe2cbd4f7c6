"""Policies exported for deployment: one ONNX or TorchScript file per trained policy.

``run_export(ExportConfig(run=..., format="onnx", out=...))`` writes the deterministic policy
with its observation normaliser folded in, ending in env actions, plus metadata (env id,
dims, action bounds, algorithm, source checkpoint sha256, corkit version, policy id), and
checks the file against ``corkit.training.load_policy`` before it is renamed into place.
:func:`read_metadata` reads the table back. Modules: :mod:`graph` (the torch module),
:mod:`formats` (writers, runners, metadata per format), :mod:`job` (the command's library
side). ``examples/run_exported_policy.py`` runs an exported file with onnxruntime alone.
"""

from corkit.export.job import (TOLERANCE, ExportConfig, ExportResult, known_formats, read_metadata,
                               run_export)

__all__ = ["TOLERANCE", "ExportConfig", "ExportResult", "known_formats", "read_metadata", "run_export"]
