"""The benchmarks' timer: the median wall time of a call."""

import statistics
import time


def median_seconds(call, repeats: int) -> float:
    """Median wall time of `repeats` calls of `call()` (s)."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return statistics.median(times)
