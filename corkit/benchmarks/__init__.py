"""Benchmarks behind ``corkit bench …``: each prints a ratio against a reference measured in
the same run (a raw engine, a naive implementation, a plain library call)."""
