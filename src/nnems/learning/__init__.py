"""The learned controller: models, Levenberg-Marquardt training, metrics, baselines, export.

Inputs ``P_pv_1..N`` [kW] and ``f`` [p.u.]; outputs ``f_n_1..N`` [p.u.]
(docs/model/learned_controller.md).

The names below are imported on first use (PEP 562), so that a job which needs one
submodule (the closed loop reads only the formulations and the exported models) does not
import the others (scikit-learn, the training stack) at its start.
"""

from __future__ import annotations

import importlib
from typing import Any

# ``levenberg_marquardt`` the function is not among them: it shares its name with its submodule,
# and once any submodule has imported ``nnems.learning.levenberg_marquardt`` the package
# attribute of that name is the module. Importing the function here would import torch (about
# 1.3 s) with every submodule, the formulations too, which Snakemake reads to build the DAG.
# It is imported from its submodule: ``from nnems.learning.levenberg_marquardt import
# levenberg_marquardt``.

# Each public name and the submodule that defines it.
_SOURCES = {
    "BASELINES": "nnems.learning.baselines",
    "M_P_PU": "nnems.learning.models",
    "OPTIMAL_STATUSES": "nnems.learning.data_split",
    "S_BASE_KVA": "nnems.learning.models",
    "Baseline": "nnems.learning.baselines",
    "Controller": "nnems.learning.export",
    "DecentralisedEMS": "nnems.learning.models",
    "LMResult": "nnems.learning.levenberg_marquardt",
    "LMStep": "nnems.learning.levenberg_marquardt",
    "NumpyMLP": "nnems.learning.folded_mlp",
    "ScaledMLP": "nnems.learning.models",
    "TrainedModel": "nnems.learning.training",
    "TrainingConfig": "nnems.learning.training",
    "evaluate_baselines": "nnems.learning.baselines",
    "evaluate_predictor": "nnems.learning.metrics",
    "evaluate_trained": "nnems.learning.metrics",
    "export_torchscript": "nnems.learning.export",
    "fit_baseline": "nnems.learning.baselines",
    "flatten_parameters": "nnems.learning.levenberg_marquardt",
    "input_columns": "nnems.learning.data_split",
    "lm_step": "nnems.learning.levenberg_marquardt",
    "load_controller": "nnems.learning.export",
    "load_flat_parameters": "nnems.learning.levenberg_marquardt",
    "mapminmax_params": "nnems.learning.models",
    "model_residuals": "nnems.learning.levenberg_marquardt",
    "module_predictor": "nnems.learning.metrics",
    "output_columns": "nnems.learning.data_split",
    "regression_metrics": "nnems.learning.metrics",
    "residual_jacobian": "nnems.learning.levenberg_marquardt",
    "two_layer_jacobian": "nnems.learning.levenberg_marquardt",
    "two_layer_normal_equations": "nnems.learning.levenberg_marquardt",
    "two_layer_residuals": "nnems.learning.levenberg_marquardt",
    "select_optimal": "nnems.learning.data_split",
    "split_indices": "nnems.learning.data_split",
    "train_model": "nnems.learning.training",
    "write_model_card": "nnems.learning.export",
}

__all__ = sorted(_SOURCES)


def __getattr__(name: str) -> Any:
    try:
        module = _SOURCES[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next lookup is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_SOURCES))
