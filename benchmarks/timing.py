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


def decision_timings(scripted, numpy_mlp, batch: np.ndarray, sample: np.ndarray, repeats: int):
    """One decision and batch throughput of an exported controller, both paths, one run.

    ``scripted`` is :func:`nnems.learning.load_controller` with the TorchScript backend (it
    also takes numpy), ``numpy_mlp`` the numpy re-implementation of the same weights.
    """
    import torch

    sample_t = torch.from_numpy(sample[None, :])
    batch_t = torch.from_numpy(batch)
    with torch.no_grad():
        reference = scripted.scripted(batch_t).numpy()
        return {
            "numpy_vs_torchscript_max_abs_diff_pu": float(
                np.abs(numpy_mlp(batch) - reference).max()
            ),
            "single_us": {
                "torchscript_tensor": median_us(lambda: scripted.scripted(sample_t), repeats),
                "torchscript_numpy_io": median_us(lambda: scripted(sample), repeats),
                "numpy": median_us(lambda: numpy_mlp.single(sample), repeats),
            },
            "batch_samples_per_s": {
                "n": len(batch),
                "torchscript": throughput(lambda: scripted.scripted(batch_t), len(batch)),
                "numpy": throughput(lambda: numpy_mlp(batch), len(batch)),
            },
        }
