"""Fit metrics of a controller, per output and per split.

Per output ``f_n_i``:

- ``mse_pu2``: mean squared error [p.u.^2] (the paper reports about 2e-6);
- ``rmse_mHz``: root mean squared error in millihertz, ``sqrt(mse) * 50 Hz * 1000``;
- ``r``: Pearson correlation between prediction and target [-] (the paper's "R");
- ``max_abs_err_pu``: largest absolute error [p.u.].
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    import torch

    from nnems.learning.training import TrainedModel

__all__ = [
    "F_BASE_HZ",
    "METRIC_COLUMNS",
    "evaluate_predictor",
    "evaluate_trained",
    "module_predictor",
    "regression_metrics",
]

F_BASE_HZ = 50.0  # [Hz] docs/model/bases.md
METRIC_COLUMNS = ["mse_pu2", "rmse_mHz", "r", "max_abs_err_pu"]

Predictor = Callable[[np.ndarray], np.ndarray]


def regression_metrics(
    y_true: np.ndarray, y_pred: np.ndarray, outputs: Sequence[str] | None = None
) -> pd.DataFrame:
    """Metrics of predicted against target no-load frequencies, one row per output.

    Parameters
    ----------
    y_true, y_pred : numpy.ndarray
        Shape (n, k) [p.u.].
    outputs : sequence of str, optional
        Output names; default ``f_n_1..k``.

    Returns
    -------
    pandas.DataFrame
        Index ``output``; columns ``n``, ``mse_pu2`` [p.u.^2], ``rmse_mHz`` [mHz], ``r``
        [-] (NaN when prediction or target is constant), ``max_abs_err_pu`` [p.u.].
    """
    y_true = np.asarray(y_true, dtype=np.float64).reshape(len(y_true), -1)
    y_pred = np.asarray(y_pred, dtype=np.float64).reshape(y_true.shape)
    outputs = (
        list(outputs)
        if outputs is not None
        else [f"f_n_{i}" for i in range(1, y_true.shape[1] + 1)]
    )
    err = y_pred - y_true
    mse = (err**2).mean(axis=0)
    rows = []
    for j, name in enumerate(outputs):
        a, b = y_true[:, j] - y_true[:, j].mean(), y_pred[:, j] - y_pred[:, j].mean()
        denom = np.sqrt((a @ a) * (b @ b))
        rows.append(
            {
                "output": name,
                "n": y_true.shape[0],
                "mse_pu2": mse[j],
                "rmse_mHz": np.sqrt(mse[j]) * F_BASE_HZ * 1000.0,
                "r": (a @ b) / denom if denom > 0 else np.nan,
                "max_abs_err_pu": np.abs(err[:, j]).max() if err.shape[0] else np.nan,
            }
        )
    return pd.DataFrame(rows).set_index("output")


def evaluate_predictor(
    predict: Predictor,
    frame: pd.DataFrame,
    splits: Mapping[str, np.ndarray],
    inputs: Sequence[str],
    outputs: Sequence[str],
    model: str = "model",
) -> pd.DataFrame:
    """Metrics of any predictor on each split of a frame.

    Parameters
    ----------
    predict : callable
        Raw inputs (n, len(inputs)) -> f_n (n, len(outputs)) [p.u.].
    frame : pandas.DataFrame
        The dataset.
    splits : mapping of str to numpy.ndarray
        Split name -> ``iloc`` positions.
    inputs, outputs : sequence of str
        Column names.
    model : str
        Written to the ``model`` column.

    Returns
    -------
    pandas.DataFrame
        Columns ``model``, ``split``, ``output``, ``n`` and :data:`METRIC_COLUMNS`.
    """
    x = frame[list(inputs)].to_numpy(dtype=np.float64)
    y = frame[list(outputs)].to_numpy(dtype=np.float64)
    tables = []
    for name, idx in splits.items():
        table = regression_metrics(y[idx], predict(x[idx]), outputs).reset_index()
        table.insert(0, "split", name)
        table.insert(0, "model", model)
        tables.append(table)
    return pd.concat(tables, ignore_index=True)


def module_predictor(module: torch.nn.Module) -> Predictor:
    """A numpy predictor from a torch module (float64, no gradients)."""
    import torch  # here, not at the top: the jobs that only read metrics never load torch

    def predict(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.as_tensor(x, dtype=torch.float64)).numpy()

    return predict


def evaluate_trained(trained: TrainedModel, frame: pd.DataFrame) -> pd.DataFrame:
    """Metrics of a trained model on its train, validation and test splits.

    Parameters
    ----------
    trained : TrainedModel
    frame : pandas.DataFrame
        The frame it was trained on (its split holds positions into it).

    Returns
    -------
    pandas.DataFrame
        As :func:`evaluate_predictor`, ``model`` = ``"nn_<kind>_<target>"``.
    """
    return evaluate_predictor(
        module_predictor(trained.module),
        frame,
        trained.split,
        trained.inputs,
        trained.outputs,
        model=f"nn_{trained.kind}_{trained.target}",
    )
