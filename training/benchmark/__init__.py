"""The generalisation benchmark over random heterogeneous networks.

:mod:`training.benchmark.family` draws the scenarios (seeded, train and
held-out splits), :mod:`training.benchmark.transfer` is the decentralised
law trained on the training split, :mod:`training.benchmark.suite` scores
every row on the held-out draws (0 = k*, 1 = the exact per-agent optimum)
and writes the results folder.
"""

from training.benchmark.family import Draw, draw_scenario, draw_split
from training.benchmark.suite import BenchmarkConfig, BenchmarkResult, run_benchmark

__all__ = [
    "BenchmarkConfig",
    "BenchmarkResult",
    "Draw",
    "draw_scenario",
    "draw_split",
    "run_benchmark",
]
