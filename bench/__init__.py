"""Speed benchmarks, one command each, run from the repository root: ``python -m bench.annotate`` and so on.

A package so that the benchmarks share helpers (``bench/timing.py``) by relative import, with no change to
``sys.path``; tables and how to read them are in ``docs/benchmarks.md``.
"""
