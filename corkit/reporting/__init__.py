"""Reporting: runs (and expert datasets) → the paper's tables, learning curves, ``report.md``.

:func:`build_report` (:mod:`.report`) is the entry point; the pieces live beside it so that
each stays small: ``runs`` (reading run directories), ``tables`` (seed aggregation, best-value
marking, terminal/markdown rendering), ``format`` (cell formatting) and ``plots``
(matplotlib, imported only when a report draws curves). Statistics are in
:mod:`corkit.intervals`, atomic writes in :mod:`corkit.fsio`, expert datasets are evaluated by
:mod:`corkit.evaluate.experts`.
"""

from corkit.reporting.report import REPORT_SCHEMA, ReportConfig, build_report

__all__ = ["REPORT_SCHEMA", "ReportConfig", "build_report"]
