"""Non-neural baselines on the same split: linear regression and k-nearest neighbours.

They answer whether the network earns its keep: a linear map of ``(P_pv, f)`` already
captures the droop relation, and a distance-weighted 5-NN on mapminmax-scaled inputs is
a local, assumption-free interpolator. Both exist for the centralised inputs (all
``P_pv`` and ``f``) and the decentralised ones (one model per DG on ``(P_pv_i, f)``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from sklearn.base import RegressorMixin, clone
from sklearn.linear_model import LinearRegression
from sklearn.neighbors import KNeighborsRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler

from nnems.learning.formulations import local_positions
from nnems.learning.metrics import evaluate_predictor
from nnems.learning.training import TrainedModel, dg_count, input_columns, output_columns

__all__ = ["BASELINES", "Baseline", "evaluate_baselines", "fit_baseline"]


def _knn() -> RegressorMixin:
    # mapminmax-like [-1, 1] scaling, fitted on the training rows, so kW and p.u. weigh alike.
    return make_pipeline(
        MinMaxScaler(feature_range=(-1, 1)), KNeighborsRegressor(n_neighbors=5, weights="distance")
    )


BASELINES: dict[str, RegressorMixin] = {
    "linear": LinearRegression(),
    "knn5": _knn(),
}


class Baseline:
    """A fitted baseline with the controller interface (n, N+1) -> (n, N).

    Parameters
    ----------
    models : list of sklearn estimators
        One (central) or one per DG (decentral).
    kind : {"central", "decentral"}
    n_dg : int
    local : list of list of int, optional
        Decentral: per DG, the positions of its inputs in the full vector; default
        ``[i, N]`` (``P_pv_i`` and ``f``).
    """

    def __init__(
        self,
        models: list[RegressorMixin],
        kind: str,
        n_dg: int,
        local: list[list[int]] | None = None,
    ) -> None:
        self.models, self.kind, self.n_dg = models, kind, n_dg
        self.local = local if local is not None else [[i, n_dg] for i in range(n_dg)]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``f_n`` [p.u.], shape (n, N), from the full input vector, shape (n, inputs)."""
        x = np.asarray(x, dtype=np.float64)
        if self.kind == "central":
            return self.models[0].predict(x).reshape(len(x), self.n_dg)
        return np.column_stack(
            [m.predict(x[:, self.local[i]]).reshape(-1) for i, m in enumerate(self.models)]
        )


def fit_baseline(
    name: str,
    frame: pd.DataFrame,
    train: np.ndarray,
    kind: str = "central",
    inputs: Sequence[str] | None = None,
) -> Baseline:
    """Fit one baseline on the training rows.

    Parameters
    ----------
    name : {"linear", "knn5"}
    frame : pandas.DataFrame
        OPF dataset with ``P_pv_1..N``, ``f``, ``f_n_1..N``.
    train : numpy.ndarray
        ``iloc`` positions of the training rows.
    kind : {"central", "decentral"}
    inputs : sequence of str, optional
        Input columns, as the network's; default ``P_pv_1..N, f``.

    Returns
    -------
    Baseline
    """
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; known: {sorted(BASELINES)}")
    n_dg = dg_count(frame)
    inputs = list(inputs) if inputs is not None else input_columns(n_dg)
    x = frame[inputs].to_numpy(dtype=np.float64)[train]
    y = frame[output_columns(n_dg)].to_numpy(dtype=np.float64)[train]
    if kind == "central":
        return Baseline([clone(BASELINES[name]).fit(x, y)], kind, n_dg)
    if kind == "decentral":
        local = local_positions(inputs, n_dg)
        models = [clone(BASELINES[name]).fit(x[:, local[i]], y[:, i]) for i in range(n_dg)]
        return Baseline(models, kind, n_dg, local)
    raise ValueError(f"kind must be 'central' or 'decentral', got {kind!r}")


def evaluate_baselines(
    frame: pd.DataFrame,
    trained: TrainedModel,
    names: Sequence[str] = ("linear", "knn5"),
) -> pd.DataFrame:
    """Fit every baseline on a trained model's training split; metrics on all its splits.

    Parameters
    ----------
    frame : pandas.DataFrame
        The frame the model was trained on.
    trained : TrainedModel
        Supplies the split and the kind (central or decentral inputs).
    names : sequence of str

    Returns
    -------
    pandas.DataFrame
        As :func:`nnems.learning.metrics.evaluate_predictor`, ``model`` =
        ``"<name>_<kind>"``.
    """
    tables = [
        evaluate_predictor(
            fit_baseline(name, frame, trained.split["train"], trained.kind, trained.inputs),
            frame,
            trained.split,
            trained.inputs,
            trained.outputs,
            model=f"{name}_{trained.kind}",
        )
        for name in names
    ]
    return pd.concat(tables, ignore_index=True)
