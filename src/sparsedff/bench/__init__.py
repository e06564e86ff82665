"""Benchmarks: task suites, methods, metrics and reports (DESIGN §2, §3.6).

* :mod:`sparsedff.bench.corr` — the dense-correspondence benchmark (``sparsedff bench corr``):
  source object at one pose, targets at other poses or other instances, scored against the
  simulation's ground truth (``gt.json``, read by the evaluation only).
"""
