"""Timing shared by the benchmark scripts (run as ``python benchmarks/<script>.py``)."""

import time


def best_of(repeat, run):
    """(shortest wall time of ``repeat`` calls of ``run()``, the last call's result)."""
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    return min(times), result
