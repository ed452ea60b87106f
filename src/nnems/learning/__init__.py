"""The learned controller: models, Levenberg-Marquardt training, metrics, baselines, export.

Inputs ``P_pv_1..N`` [kW] and ``f`` [p.u.]; outputs ``f_n_1..N`` [p.u.]
(docs/model/learned_controller.md).
"""

from nnems.learning.baselines import BASELINES, Baseline, evaluate_baselines, fit_baseline
from nnems.learning.export import (
    Controller,
    export_torchscript,
    load_controller,
    write_model_card,
)
from nnems.learning.levenberg_marquardt import (
    LMResult,
    LMStep,
    flatten_parameters,
    levenberg_marquardt,
    lm_step,
    load_flat_parameters,
    model_residuals,
    residual_jacobian,
    two_layer_jacobian,
    two_layer_normal_equations,
)
from nnems.learning.metrics import (
    evaluate_predictor,
    evaluate_trained,
    module_predictor,
    regression_metrics,
)
from nnems.learning.models import (
    M_P_PU,
    S_BASE_KVA,
    DecentralisedEMS,
    NumpyMLP,
    ScaledMLP,
    mapminmax_params,
)
from nnems.learning.training import (
    OPTIMAL_STATUSES,
    TrainedModel,
    TrainingConfig,
    input_columns,
    output_columns,
    select_optimal,
    split_indices,
    train_model,
)

__all__ = [
    "BASELINES",
    "M_P_PU",
    "OPTIMAL_STATUSES",
    "S_BASE_KVA",
    "Baseline",
    "Controller",
    "DecentralisedEMS",
    "LMResult",
    "LMStep",
    "NumpyMLP",
    "ScaledMLP",
    "TrainedModel",
    "TrainingConfig",
    "evaluate_baselines",
    "evaluate_predictor",
    "evaluate_trained",
    "export_torchscript",
    "fit_baseline",
    "flatten_parameters",
    "input_columns",
    "levenberg_marquardt",
    "lm_step",
    "load_controller",
    "load_flat_parameters",
    "mapminmax_params",
    "model_residuals",
    "module_predictor",
    "output_columns",
    "regression_metrics",
    "residual_jacobian",
    "two_layer_jacobian",
    "two_layer_normal_equations",
    "select_optimal",
    "split_indices",
    "train_model",
    "write_model_card",
]
