"""`make bench` (``python -m benchmarks``): every performance figure beside its anchor.

Not part of `make test`. Each section runs in its own child process (so peak RSS figures do
not mix) and reports medians of several runs; ratios compare figures measured in the same
run. See ``benchmarks/__main__.py`` for the command line and docs/performance.md.
"""
