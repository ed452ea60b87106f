"""Timing helpers of the benchmarks: medians of blocks, which a noisy neighbour moves less."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def median_us(call: Callable[[], object], repeats: int, blocks: int = 7) -> float:
    """Median over ``blocks`` of the mean time per call of ``repeats`` calls [us]."""
    for _ in range(min(repeats, 1000)):  # warm caches and TorchScript's profiling runs
        call()
    per_call = []
    for _ in range(blocks):
        start = time.perf_counter()
        for _ in range(repeats):
            call()
        per_call.append((time.perf_counter() - start) / repeats * 1e6)
    return float(np.median(per_call))


def throughput(call: Callable[[], object], n: int, blocks: int = 7) -> float:
    """Samples per second of a batch call on ``n`` samples (median over blocks)."""
    call()
    times = []
    for _ in range(blocks):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return float(n / np.median(times))
