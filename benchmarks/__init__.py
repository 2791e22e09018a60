"""Benchmark and recording scripts. Each runs as a script (``python benchmarks/<name>.py``); the
tests import the few functions they share as ``benchmarks.<name>`` (pytest's ``pythonpath``
holds the repository root), so no test edits ``sys.path``."""
