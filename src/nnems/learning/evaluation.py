"""How a trained variant is judged: its fit, the baselines, and what its set-points do
through the exact power flow; its metrics file, model card and ablation row; the choice of
the best decentralised variant (docs/stages/learning.md).

The physics evaluation sends the test rows' predicted ``f_n`` through the microgrid's droop
power flow (:mod:`nnems.learning.physics`) and compares with what the labels do through the
same physics. The baselines (:mod:`nnems.learning.baselines`) and the labels' own physics
depend on the split only, so they are computed once per seed (:class:`SeedReference`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from nnems.grid.microgrid import Microgrid
from nnems.learning.dataset import LABEL_SOURCES
from nnems.learning.export import write_model_card
from nnems.learning.formulations import FORMULATIONS, input_units
from nnems.learning.metrics import evaluate_trained, module_predictor, regression_metrics
from nnems.learning.physics import PhysicsLimits, compare_with_labels, evaluate_set_points

if TYPE_CHECKING:
    from nnems.learning.training import TrainedModel

__all__ = [
    "SeedReference",
    "VariantEvaluation",
    "ablation_row",
    "best_decentral_card",
    "evaluate_variant",
    "fit_summary",
    "physics_columns",
    "rank_decentral",
    "split_comparison",
    "seed_reference",
    "variant_metrics",
    "write_variant_card",
]

#: Columns of the best-decentral ranking: the validation criterion, then the test score.
RANKING_COLUMNS = [
    "variant",
    "val_phys_p_bat_abs_err_mean_kW",
    "val_mse_pu2",
    "phys_p_bat_abs_err_mean_kW",
]

#: Columns of the best-decentral selection's comparison of the formulations.
SELECTION_COLUMNS = (
    "test_mse_pu2",
    "test_rmse_mHz",
    "test_r",
    "phys_p_bat_spread_pred_mean_kW",
    "phys_p_bat_spread_label_mean_kW",
    "phys_p_bat_abs_err_mean_kW",
    "viol_pred_v_gt_1eps",
    "viol_pred_f_gt_1eps",
    "viol_pred_sharing_gt_1eps",
)


def fit_summary(table: pd.DataFrame) -> dict[str, float]:
    """Means over outputs (and the worst output) of one split's metrics table."""
    return {
        "mse_pu2": float(table["mse_pu2"].mean()),
        "rmse_mHz": float(table["rmse_mHz"].mean()),
        "r": float(table["r"].mean()),
        "r_min": float(table["r"].min()),
        "max_abs_err_pu": float(table["max_abs_err_pu"].max()),
    }


@dataclass
class SeedReference:
    """What every variant of one seed is compared with: the labels' physics on the test
    rows and the baselines fitted on the training rows."""

    label_physics: pd.DataFrame
    baselines: dict[str, dict[str, Any]]
    label_physics_val: pd.DataFrame | None = None


def seed_reference(
    kept: pd.DataFrame,
    split: Mapping[str, np.ndarray],
    *,
    kind: str,
    inputs: Sequence[str],
    outputs: Sequence[str],
    baselines: Sequence[str],
    microgrid: Microgrid,
    limits: PhysicsLimits,
) -> SeedReference:
    """The labels through the physics and every baseline's fit and physics, for one split."""
    x_all = kept[list(inputs)].to_numpy(float)
    y_all = kept[list(outputs)].to_numpy(float)
    test_rows = kept.iloc[split["test"]]
    label_physics = evaluate_set_points(microgrid, y_all[split["test"]], test_rows)
    # The validation rows' labels too: the best decentralised variant is chosen there.
    label_physics_val = evaluate_set_points(microgrid, y_all[split["val"]], kept.iloc[split["val"]])
    # Imported here: scikit-learn takes about 0.7 s to import, and of the jobs that import
    # this module only the training fits baselines.
    from nnems.learning.baselines import fit_baseline

    results = {}
    for base in baselines:
        predictor = fit_baseline(base, kept, split["train"], kind, inputs)
        y_hat = predictor(x_all[split["test"]])
        results[base] = {
            "test": fit_summary(regression_metrics(y_all[split["test"]], y_hat, list(outputs))),
            "physics": compare_with_labels(
                evaluate_set_points(microgrid, y_hat, test_rows), label_physics, limits
            ),
        }
    return SeedReference(label_physics, results, label_physics_val)


@dataclass
class VariantEvaluation:
    """A trained variant's fits, per-output table, test predictions and physics."""

    fits: dict[str, dict[str, float]]
    table: pd.DataFrame
    y_test_hat: np.ndarray
    physics: dict[str, Any]
    physics_val: dict[str, Any] | None = None


def evaluate_variant(
    trained: TrainedModel,
    kept: pd.DataFrame,
    reference: SeedReference,
    *,
    microgrid: Microgrid,
    limits: PhysicsLimits,
) -> VariantEvaluation:
    """Fits per split (and per source of the test rows), and the test rows' physics.

    The test fit is also reported for each source of rows apart (``test_month``,
    ``test_envelope`` and, for the SoC-aware formulations, ``test_envelope_soc``,
    ``test_perturbed`` and, where trained on them, ``test_envelope_soc_small``), which keeps
    the month's numbers comparable with a network trained on the month alone.
    """
    split = trained.split
    inputs, outputs = trained.inputs, trained.outputs
    x_test = kept[inputs].to_numpy(float)[split["test"]]
    y_test = kept[outputs].to_numpy(float)[split["test"]]
    table = evaluate_trained(trained, kept)
    fits = {s: fit_summary(table[table["split"] == s]) for s in ("train", "val", "test")}
    y_hat = module_predictor(trained.module)(x_test)
    source = kept["source"].to_numpy()[split["test"]]
    for part in LABEL_SOURCES:
        mask = source == part
        if mask.any():
            fits[f"test_{part}"] = fit_summary(
                regression_metrics(y_test[mask], y_hat[mask], outputs)
            )
            fits[f"test_{part}"]["rows"] = int(mask.sum())
    physics = compare_with_labels(
        evaluate_set_points(microgrid, y_hat, kept.iloc[split["test"]]),
        reference.label_physics,
        limits,
    )
    physics_val = None
    if reference.label_physics_val is not None:
        x_val = kept[inputs].to_numpy(float)[split["val"]]
        physics_val = compare_with_labels(
            evaluate_set_points(
                microgrid, module_predictor(trained.module)(x_val), kept.iloc[split["val"]]
            ),
            reference.label_physics_val,
            limits,
        )
    return VariantEvaluation(fits, table, y_hat, physics, physics_val)


def variant_metrics(
    facts: Mapping[str, Any],
    evaluation: VariantEvaluation,
    reference: SeedReference,
    export_max_abs_diff_pu: float,
) -> dict[str, Any]:
    """The variant's ``metrics.json``: facts of its training, fits, baselines, physics."""
    return {
        **facts,
        "fit": evaluation.fits,
        "per_output": evaluation.table.to_dict(orient="records"),
        "baselines": reference.baselines,
        "physics_test": evaluation.physics,
        "export_max_abs_diff_pu": export_max_abs_diff_pu,
    }


def write_variant_card(
    path: str | Path,
    *,
    name: str,
    inputs: Sequence[str],
    outputs: Sequence[str],
    facts: Mapping[str, Any],
    counts: Mapping[str, int],
    evaluation: VariantEvaluation,
) -> Path:
    """The variant's model card: interface, training facts, test metrics, physics."""
    phys = evaluation.physics
    test_table = evaluation.table[evaluation.table["split"] == "test"].drop(
        columns=["model", "split"]
    )
    return write_model_card(
        path,
        inputs=input_units(inputs),
        outputs=[(c, "p.u.") for c in outputs],
        metrics=test_table,
        title=f"NN-EMS controller {name}",
        # The interface is the card's first section; the rows are summarised below.
        **{k: v for k, v in facts.items() if k not in ("rows", "inputs", "outputs")},
        rows_total=counts["rows_total"],
        rows_excluded=(
            f"{counts['excluded_total']} (load shedding in {counts['rows_shedding']}"
            f" rows, PV curtailment in {counts['rows_curtailment']} rows; "
            "left out of training and evaluation: their droop relation involves "
            "the unserved load or unused PV, which the network does not see)"
        ),
        physics_test=(
            f"P_bat spread {phys['p_bat_spread_kW']['pred_mean']:.3g} kW mean "
            f"(labels {phys['p_bat_spread_kW']['label_mean']:.3g} kW), |P_bat - "
            f"label| {phys['p_bat_abs_err_kW']['mean']:.3g} kW mean, violations "
            f"{phys['violations']['pred']} (labels {phys['violations']['label']})"
        ),
        metrics_split="test (per output)",
    )


def physics_columns(phys: Mapping[str, Any]) -> dict[str, Any]:
    """The ablation table's physics columns from :func:`compare_with_labels`."""
    columns = {
        "phys_p_bat_spread_pred_mean_kW": phys["p_bat_spread_kW"]["pred_mean"],
        "phys_p_bat_spread_label_mean_kW": phys["p_bat_spread_kW"]["label_mean"],
        "phys_p_bat_spread_pred_max_kW": phys["p_bat_spread_kW"]["pred_max"],
        "phys_p_bat_spread_abs_diff_mean_kW": phys["p_bat_spread_kW"]["abs_diff_mean"],
        "phys_p_bat_abs_err_mean_kW": phys["p_bat_abs_err_kW"]["mean"],
        "phys_p_bat_abs_err_max_kW": phys["p_bat_abs_err_kW"]["max"],
        "phys_f_abs_err_mean_pu": phys["f_abs_err_pu"]["mean"],
        "phys_pf_failed": phys["pf_failed"]["pred"],
    }
    for who in ("pred", "label"):
        for key, count in phys["violations"][who].items():
            columns[f"viol_{who}_{key}"] = count
    return columns


def ablation_row(
    *,
    name: str,
    trained: TrainedModel,
    facts: Mapping[str, Any],
    counts: Mapping[str, int],
    evaluation: VariantEvaluation,
    reference: SeedReference,
) -> dict[str, Any]:
    """The variant's row of ``ablation.csv``."""
    split, fits, outputs = trained.split, evaluation.fits, trained.outputs
    test_table = evaluation.table[evaluation.table["split"] == "test"]
    row = {
        "variant": name,
        "K": facts["K"],
        "formulation": facts["formulation"],
        "kind": facts["kind"],
        "target": facts["target"],
        "hidden": facts["hidden"],
        "seed": facts["seed"],
        "n_train": split["train"].size,
        "n_val": split["val"].size,
        "n_test": split["test"].size,
        "rows_excluded": counts["excluded_total"],
        "best_epoch_max": max(trained.best_epoch),
        "train_seconds": trained.train_seconds,
        **{f"test_{k}": v for k, v in fits["test"].items()},
        **{
            f"test_{part}_{k}": v
            for part in LABEL_SOURCES
            if f"test_{part}" in fits
            for k, v in fits[f"test_{part}"].items()
        },
        "val_mse_pu2": fits["val"]["mse_pu2"],
        "val_phys_p_bat_abs_err_mean_kW": (
            evaluation.physics_val["p_bat_abs_err_kW"]["mean"]
            if evaluation.physics_val is not None
            else float("nan")
        ),
    }
    row.update({f"test_mse_{c}": v for c, v in zip(outputs, test_table["mse_pu2"], strict=True)})
    row.update({f"test_r_{c}": v for c, v in zip(outputs, test_table["r"], strict=True)})
    for base, result in reference.baselines.items():
        row[f"{base}_test_mse_pu2"] = result["test"]["mse_pu2"]
        row[f"{base}_test_rmse_mHz"] = result["test"]["rmse_mHz"]
        row[f"{base}_test_r"] = result["test"]["r"]
        row[f"{base}_phys_p_bat_abs_err_mean_kW"] = result["physics"]["p_bat_abs_err_kW"]["mean"]
    row.update(physics_columns(evaluation.physics))
    return row


def _plain(value: Any) -> Any:
    return value.item() if hasattr(value, "item") else value


def rank_decentral(table: pd.DataFrame, steps: int) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The paper's decentralised variants at K = ``steps`` ranked by their balancing through
    the physics on the validation split, and the selection's record.

    The criterion is the mean ``|P_bat - P_bat_label|`` [kW] on the validation split through
    the exact power flow (``val_phys_p_bat_abs_err_mean_kW``), ties broken by validation
    MSE: the test split, on which the chosen variant is then reported, plays no part in the
    choice. The candidates are the decentralised formulations without SoC inputs
    (``decentral``, ``decentral-pset``); the SoC-aware ones (``decentral-soc``,
    ``decentral-soc-fn``) are controllers of their own. The
    record also compares the formulations (median over hidden sizes and seeds) with the
    centralised model, the paper's decentralised hypothesis.

    Raises
    ------
    ValueError
        No decentralised variant at that K.
    """
    at_k = table[table["K"] == steps]
    soc_aware = at_k["formulation"].map(lambda name: FORMULATIONS[name].soc_aware)
    paper_structure = (at_k["kind"] == "decentral") & ~soc_aware.astype(bool)
    candidates = at_k[paper_structure].sort_values(
        ["val_phys_p_bat_abs_err_mean_kW", "val_mse_pu2"]
    )
    if candidates.empty:
        raise ValueError(f"no decentralised variant at K={steps} in the ablation")
    best = candidates.iloc[0]
    columns = list(SELECTION_COLUMNS)
    formulations = at_k.groupby("formulation")[columns].median()
    selection = {
        "K": steps,
        "chosen": best["variant"],
        "criterion": "val_phys_p_bat_abs_err_mean_kW (validation split, exact power flow), "
        "then validation MSE",
        "chosen_metrics": {c: _plain(best[c]) for c in columns},
        "formulations_median": {
            f: {c: _plain(v) for c, v in row.items()} for f, row in formulations.iterrows()
        },
        "ranking": candidates[
            [
                "variant",
                "val_phys_p_bat_abs_err_mean_kW",
                "val_mse_pu2",
                "phys_p_bat_abs_err_mean_kW",
            ]
        ]
        .head(10)
        .to_dict(orient="records"),
    }
    return candidates, selection


def best_decentral_card(
    best: pd.Series, n_candidates: int, source: str, source_card: str, steps: int
) -> str:
    """The best decentralised model's card: why it was chosen, then the variant's own card."""
    return (
        f"# Best decentralised NN-EMS (K = {steps}): `{best['variant']}`\n\n"
        f"Chosen among {n_candidates} decentralised variants by the mean "
        "|P_bat - P_bat_label| through the exact droop power flow on the validation split "
        f"({best['val_phys_p_bat_abs_err_mean_kW']:.4g} kW), ties by validation MSE; on the "
        f"test split it is {best['phys_p_bat_abs_err_mean_kW']:.4g} kW. "
        f"`model.pt` is a byte copy of `{source}`.\n\n" + source_card.split("\n", 1)[1]
    )


def split_comparison(
    variant: str,
    model_file: str,
    kept: pd.DataFrame,
    learning: Mapping[str, Any],
    microgrid: Microgrid,
) -> dict[str, Any]:
    """A variant's month test score under its random split (the paper's, the default)
    beside the same network trained on a day-blocked split.

    The random split leaves most month test rows five minutes from a training row (the
    profiles are hourly, interpolated), so its test MSE is largely an interpolation score;
    whole test days are not. Below three days there is no day-blocked split; the entry says
    so (``skipped``).

    Parameters
    ----------
    variant : str
        ``{formulation}_K{K}_h{hidden}_s{seed}``.
    model_file : str
        Its exported model (trained on the random split).
    kept : pandas.DataFrame
        The rows it was trained on (:func:`nnems.learning.dataset.training_rows`).
    learning : mapping
        The ``learning`` section.
    microgrid : Microgrid
        Droop slopes and power base of the set-point target.

    Returns
    -------
    dict
        Per scheme (``random``, ``day_blocked``): ``test_month_rows``, ``test_days``,
        ``test_month_mse_pu2``, ``test_month_rmse_mHz``, ``test_month_r_min``.
    """
    from dataclasses import replace

    from nnems.learning.dataset import training_config, variant_split
    from nnems.learning.export import load_controller
    from nnems.learning.formulations import FORMULATIONS, add_input_columns, expand_names
    from nnems.learning.training import train_model

    spec = FORMULATIONS[variant.split("_K")[0]]
    hidden = int(variant.split("_h")[1].split("_s")[0])
    seed = int(variant.rsplit("_s", 1)[1])
    inputs = expand_names(spec.inputs, microgrid.n_dg)
    kept = add_input_columns(kept, inputs)
    outputs = [f"f_n_{i}" for i in range(1, microgrid.n_dg + 1)]
    month = (kept["source"] == "month").to_numpy()
    result: dict[str, Any] = {}
    for scheme in ("random", "day_blocked"):
        if scheme == "random":
            predictor = load_controller(model_file, backend="numpy")
            split = variant_split(kept, learning["split"], seed)
        else:
            days = pd.DatetimeIndex(kept["time"].dropna()).strftime("%Y-%m-%d").unique()
            if days.size < 3:
                # Too short a period to hold whole days out: said, not guessed.
                result[scheme] = {"skipped": f"needs at least 3 days, the rows span {days.size}"}
                continue
            droop = microgrid.droop
            trained = train_model(
                kept,
                kind=spec.kind,
                target=spec.target,
                config=replace(training_config(learning, hidden, seed, 1), split_scheme=scheme),
                m_p=droop.m_p if droop.equal_slopes else droop.m_p_per_dg(microgrid.n_dg),
                s_base_kva=microgrid.s_base_kva,
                inputs=inputs,
            )
            predictor, split = module_predictor(trained.module), trained.split
        test = split["test"][month[split["test"]]]
        x = kept[inputs].to_numpy(float)[test]
        y = kept[outputs].to_numpy(float)[test]
        table = regression_metrics(y, predictor(x), outputs)
        days = pd.DatetimeIndex(kept["time"].iloc[test]).strftime("%Y-%m-%d")
        result[scheme] = {
            "test_month_rows": int(test.size),
            "test_days": int(len(set(days))),
            "test_month_mse_pu2": float(table["mse_pu2"].mean()),
            "test_month_rmse_mHz": float(table["rmse_mHz"].mean()),
            "test_month_r_min": float(table["r"].min()),
        }
    return result
