"""Time the NN-EMS controller: one decision and a month of decisions in a batch.

Usage::

    python benchmarks/bench_inference.py [--model results/paper/learning/central.pt]
                                         [--out results/benchmarks/inference.json]

Without ``--model`` a 10-neuron centralised model is trained (LM) on a seeded synthetic
OPF-like frame (the droop law on a smooth power sharing), which also times the training.
A single decision is one ``(4,)`` float64 sample ``(P_pv_1..3 [kW], f [p.u.])``, timed
through the TorchScript module (tensor in, tensor out, and through the numpy wrapper of
:func:`nnems.learning.load_controller`) and through the folded numpy network
(:class:`nnems.learning.NumpyMLP`); medians over repeated blocks [us]. Batch throughput
is at 8928 samples (31 days x 288 steps) [samples/s].
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from timing import decision_timings  # benchmarks/timing.py

from nnems.learning import (
    M_P_PU,
    NumpyMLP,
    TrainingConfig,
    export_torchscript,
    load_controller,
    train_model,
)

N_BATCH = 8928  # 31 days x 288 five-minute steps
SEED = 20200501


def synthetic_frame(n: int = N_BATCH, seed: int = SEED) -> pd.DataFrame:
    """OPF-like rows: ``f_n_i = f + m_p P_inv_i / 100`` on a smooth ``P_inv(P_pv, f)`` [kW]."""
    rng = np.random.default_rng(seed)
    p_pv = rng.uniform(0.0, 80.0, (n, 3))
    f = rng.uniform(0.99, 1.01, n)
    p_inv = (
        11 + 0.25 * (p_pv - p_pv.mean(axis=1, keepdims=True)) + 2 * np.tanh((f[:, None] - 1) / 5e-3)
    )
    data: dict[str, np.ndarray | str] = {f"P_pv_{i + 1}": p_pv[:, i] for i in range(3)}
    data["f"] = f
    for i in range(3):
        data[f"f_n_{i + 1}"] = f + M_P_PU * p_inv[:, i] / 100
    data["status"] = "optimal"
    return pd.DataFrame(data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help="exported TorchScript file")
    parser.add_argument("--out", type=Path, default=None, help="JSON report")
    parser.add_argument("--repeats", type=int, default=20000)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    report: dict[str, object] = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    frame = synthetic_frame()
    if args.model is None:
        config = TrainingConfig(hidden=10, seed=0, threads=args.threads)
        trained = train_model(frame.iloc[:7000], config=config)
        report["model"] = "synthetic, central, 10 hidden, LM, 7000 rows (80/10/10)"
        report["train_seconds"] = trained.train_seconds
        report["train_epochs"] = int(trained.history["epoch"].max())
        report["train_stop_reason"] = trained.stop_reason[0]
        model_path = Path(tempfile.mkdtemp()) / "central.pt"
        export_torchscript(trained.module, model_path)
    else:
        model_path = args.model
        report["model"] = str(model_path)

    scripted = load_controller(model_path, backend="torchscript")
    numpy_mlp = NumpyMLP.from_module(scripted.scripted)
    batch = frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy(dtype=np.float64)
    sample = batch[0].copy()

    report.update(decision_timings(scripted, numpy_mlp, batch, sample, args.repeats))
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
