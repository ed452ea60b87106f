"""Time the exact droop power flow over a month of 5-minute steps (8928 solves).

Usage::

    python benchmarks/bench_powerflow.py [--profiles results/paper/profiles/profiles_5min.parquet]
                                         [--out results/benchmarks/powerflow.json]

The load profile is the ``load_pu`` column of the profiles file when it exists, otherwise a
seeded synthetic month (diurnal shape plus noise, 0.85..1.5 p.u.). The set-points follow
the load as the OPF's bands do (docs/model/opf.md): ``f_n = 1.01 - 0.02 * load / max(load)`` plus
per-DG offsets of up to +-1e-4 p.u. Warm-started sequential solves (each from the previous
step's solution, as in the month's re-solve and the quasi-static simulations) are compared
with flat starts, each with the compiled Newton iteration (the default) and with its numpy
reference (``kernel="numpy"``), in one run; the report gives their ratio and the largest
difference of the solved frequencies.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from nnems.grid.network import cigre_lv_microgrid
from nnems.grid.powerflow import DroopParams, DroopSolution, solve_droop_power_flow

N_STEPS = 8928  # 31 days x 288 five-minute steps
SEED = 20200501


def synthetic_load_pu(n_steps: int = N_STEPS, seed: int = SEED) -> np.ndarray:
    """A month of 5-minute loads: a diurnal shape with noise, spanning 0.85..1.5 [p.u.]."""
    rng = np.random.default_rng(seed)
    hours = np.arange(n_steps) * 5 / 60
    diurnal = 0.5 - 0.35 * np.cos(2 * np.pi * hours / 24) + 0.15 * np.sin(4 * np.pi * hours / 24)
    noisy = diurnal + 0.05 * rng.standard_normal(n_steps)
    unit = (noisy - noisy.min()) / (noisy.max() - noisy.min())
    return 0.85 + 0.65 * unit


def load_profile(path: Path) -> tuple[np.ndarray, str]:
    """The ``load_pu`` column of ``path`` if it exists, else the synthetic month."""
    if path.exists():
        import pandas as pd

        return pd.read_parquet(path, columns=["load_pu"])["load_pu"].to_numpy(), str(path)
    return synthetic_load_pu(), "synthetic (seeded diurnal + noise, 0.85..1.5 p.u.)"


def set_points(load_pu: np.ndarray, n_dg: int, seed: int = SEED) -> np.ndarray:
    """Load-banded no-load frequencies with small per-DG offsets [p.u.], shape (n, n_dg)."""
    rng = np.random.default_rng(seed + 1)
    common = 1.01 - 0.02 * load_pu / load_pu.max()
    return common[:, None] + rng.uniform(-1e-4, 1e-4, (load_pu.size, n_dg))


def time_solves(
    load_pu: np.ndarray, f_n: np.ndarray, *, warm: bool, kernel: str = "compiled"
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Solve every step; return per-solve times [s], iterations, the loop's wall time [s]
    and the solved frequencies [p.u.]."""
    net = cigre_lv_microgrid()
    droop = DroopParams.from_physical()
    per_solve = np.empty(load_pu.size)
    iterations = np.empty(load_pu.size, dtype=np.int64)
    frequencies = np.empty(load_pu.size)
    previous: DroopSolution | None = None
    # Warm the caches (and load the compiled code) before timing.
    solve_droop_power_flow(net, f_n[0], droop=droop, load_scale=float(load_pu[0]), kernel=kernel)
    loop_start = time.perf_counter()
    for step in range(load_pu.size):
        start = time.perf_counter()
        solution = solve_droop_power_flow(
            net,
            f_n[step],
            droop=droop,
            load_scale=float(load_pu[step]),
            x0=previous if warm else None,
            kernel=kernel,
        )
        per_solve[step] = time.perf_counter() - start
        iterations[step] = solution.iterations
        frequencies[step] = solution.f
        previous = solution
    return per_solve, iterations, time.perf_counter() - loop_start, frequencies


def summarise(
    per_solve: np.ndarray, iterations: np.ndarray, loop_s: float, _frequencies: np.ndarray
) -> dict[str, object]:
    """Timing statistics [us] and the histogram of Newton iterations."""
    values, counts = np.unique(iterations, return_counts=True)
    return {
        "n_solves": int(per_solve.size),
        "loop_total_s": loop_s,
        "loop_mean_us": loop_s / per_solve.size * 1e6,
        "mean_us": float(per_solve.mean() * 1e6),
        "median_us": float(np.median(per_solve) * 1e6),
        "p99_us": float(np.percentile(per_solve, 99) * 1e6),
        "max_us": float(per_solve.max() * 1e6),
        "iterations_histogram": {str(int(v)): int(c) for v, c in zip(values, counts, strict=True)},
        "iterations_mean": float(iterations.mean()),
    }


def run_benchmark(*, profiles: Path, out: Path) -> dict[str, object]:
    """Run the warm and cold benchmarks, write the JSON report to ``out`` and return it."""
    load_pu, source = load_profile(profiles)
    f_n = set_points(load_pu, cigre_lv_microgrid().n_dg)
    report: dict[str, object] = {
        "load_source": source,
        "n_steps": int(load_pu.size),
        "load_pu_range": [float(load_pu.min()), float(load_pu.max())],
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
        },
    }
    for start, warm in (("warm_start", True), ("cold_start", False)):
        compiled = time_solves(load_pu, f_n, warm=warm)
        reference = time_solves(load_pu, f_n, warm=warm, kernel="numpy")
        report[start] = summarise(*compiled)
        report[f"{start}_numpy"] = summarise(*reference)
        report[f"{start}_ratio_numpy_to_compiled"] = reference[2] / compiled[2]
        report[f"{start}_max_abs_f_difference_pu"] = float(np.abs(compiled[3] - reference[3]).max())
        report[f"{start}_same_iterations"] = bool(np.array_equal(compiled[1], reference[1]))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--profiles", type=Path, default=Path("results/paper/profiles/profiles_5min.parquet")
    )
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks/powerflow.json"))
    arguments = parser.parse_args()
    report = run_benchmark(profiles=arguments.profiles, out=arguments.out)
    for start in ("warm_start", "cold_start"):
        for kernel in ("", "_numpy"):
            stats = report[start + kernel]
            assert isinstance(stats, dict)
            print(
                f"{start}{kernel or '_compiled'}: mean {stats['mean_us']:.0f} us, median "
                f"{stats['median_us']:.0f} us, p99 {stats['p99_us']:.0f} us, loop "
                f"{stats['loop_total_s']:.2f} s, iterations {stats['iterations_histogram']}"
            )
        print(
            f"{start}: numpy / compiled {report[start + '_ratio_numpy_to_compiled']:.2f}, "
            f"largest |f difference| {report[start + '_max_abs_f_difference_pu']:.1e} p.u., "
            f"same iterations: {report[start + '_same_iterations']}"
        )
    print(f"written to {arguments.out}")


if __name__ == "__main__":
    main()
