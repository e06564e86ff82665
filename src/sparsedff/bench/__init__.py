"""Benchmarks: task suites, methods, metrics and reports (DESIGN §2, §3.6).

* :mod:`sparsedff.bench.corr` — the dense-correspondence benchmark (``sparsedff bench corr``):
  source object at one pose, targets at other poses or other instances, scored against the
  simulation's ground truth (``gt.json``, read by the evaluation only); its tasks are
  :mod:`sparsedff.bench.corr_tasks`, its method side :mod:`sparsedff.bench.corr_match`, its
  metrics :mod:`sparsedff.bench.corr_metrics` (NumPy, no simulator) and its report
  :mod:`sparsedff.bench.corr_report`;
* :mod:`sparsedff.bench.cache` — the scene, cloud, feature and φ cache that every benchmark
  renders into (``scene/`` for the method, ``eval/`` for scoring).
"""
