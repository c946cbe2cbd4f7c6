"""Reporting: statistics, run loading, aggregated tables and learning-curve plots.

``corkit.report`` is the entry point; the pieces live here so that each stays small:
``stats`` (t quantiles, summaries; no heavy imports), ``runs`` (reading run directories),
``tables`` (seed aggregation, best-value marking, terminal/markdown rendering), ``plots``
(matplotlib, imported only when a report draws curves) and ``files`` (atomic writes, one-line
errors for unwritable output paths).
"""
