"""Stage 5: train, export and evaluate the NN-EMS variants; ablation, best model, fixed point.

One job per band count K and formulation trains every (hidden, seed) variant of the
ablation grid in sequence (one process start-up, one MLflow child run) and writes one
folder per variant ``results/{run}/models/{variant}/`` with ``model.pt`` (TorchScript,
raw ``P_pv_1..N`` [kW], ``f`` [p.u.] -> ``f_n_1..N`` [p.u.]), ``metrics.json`` and
``model_card.md``, plus the job's rows of the ablation table.

Variant names: ``{formulation}_K{K}_h{hidden}_s{seed}``, formulation one of
:data:`FORMULATIONS` (``central`` and ``decentral`` learn f_n, the paper's formulation;
``-pset`` learns the droop power set-point ``(f_n - f) / m_p * S_base`` [kW] and converts
back).

Rows with load shedding or PV curtailment are left out of training and evaluation by
default (``learning.exclude``): there the droop relation between ``(P_pv, f)`` and f_n
includes the unserved load or the unused PV, which are not inputs of the network. Their
number is written to every model card and metrics file.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from nnems.closed_loop.loop import iterate_fixed_point, loop_map
from nnems.grid.powerflow import PowerFlowDidNotConverge, solve_droop_power_flow
from nnems.learning import (
    TrainedModel,
    TrainingConfig,
    evaluate_trained,
    export_torchscript,
    fit_baseline,
    load_controller,
    module_predictor,
    regression_metrics,
    train_model,
    write_model_card,
)
from nnems.learning.physics import (
    PhysicsLimits,
    compare_with_labels,
    evaluate_set_points,
    served_load_scale,
)
from nnems.learning.training import dg_count, input_columns, output_columns, split_positions
from nnems.opf.envelope import combine_training_data
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import atomic_path, write_json_atomic
from nnems.pipeline.tracking import flatten_metrics
from nnems.stages.microgrid import microgrid_from_config

logger = logging.getLogger(__name__)

__all__ = [
    "FORMULATIONS",
    "assemble_ablation",
    "find_fixed_point",
    "plot_ablation_hidden_figure",
    "plot_ablation_k_figure",
    "select_best_decentral",
    "train_variants",
    "training_rows",
    "variant_name",
    "variant_split",
]

# formulation -> (kind, target) of nnems.learning.train_model
FORMULATIONS: dict[str, tuple[str, str]] = {
    "central": ("central", "f_n"),
    "decentral": ("decentral", "f_n"),
    "central-pset": ("central", "power_setpoint"),
    "decentral-pset": ("decentral", "power_setpoint"),
}


def variant_name(formulation: str, steps: int, hidden: int, seed: int) -> str:
    """``{formulation}_K{K}_h{hidden}_s{seed}``, e.g. ``decentral-pset_K20_h10_s0``."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r}; known: {sorted(FORMULATIONS)}")
    return f"{formulation}_K{steps}_h{hidden}_s{seed}"


# -- data ---------------------------------------------------------------------------------


def training_rows(
    frame: pd.DataFrame, exclude: Mapping[str, Any]
) -> tuple[pd.DataFrame, dict[str, int]]:
    """The rows a network is trained and evaluated on, and how many were left out.

    Parameters
    ----------
    frame : pandas.DataFrame
        An OPF dataset (``shed_kW``, ``curtail_kW`` [kW]).
    exclude : mapping
        ``learning.exclude``: ``shedding``, ``curtailment`` (bool), ``slack_tol_kw``.

    Returns
    -------
    kept : pandas.DataFrame
        The kept rows, index reset (split positions refer to it).
    counts : dict of str to int
        ``rows_total``, ``excluded_shedding``, ``excluded_curtailment`` (rows with the
        slack used, whether excluded or not: see ``excluded_total``), ``excluded_total``.
    """
    tol = float(exclude["slack_tol_kw"])
    shed = (
        frame["shed_kW"].to_numpy(float) > tol if "shed_kW" in frame else np.zeros(len(frame), bool)
    )
    curtail = (
        frame["curtail_kW"].to_numpy(float) > tol
        if "curtail_kW" in frame
        else np.zeros(len(frame), bool)
    )
    drop = np.zeros(len(frame), bool)
    if exclude["shedding"]:
        drop |= shed
    if exclude["curtailment"]:
        drop |= curtail
    counts = {
        "rows_total": len(frame),
        "rows_shedding": int(shed.sum()),
        "rows_curtailment": int(curtail.sum()),
        "excluded_total": int(drop.sum()),
    }
    return frame.loc[~drop].reset_index(drop=True), counts


def variant_split(kept: pd.DataFrame, split: Sequence[float], seed: int) -> dict[str, np.ndarray]:
    """The train / val / test positions :func:`nnems.learning.train_model` uses
    (:func:`nnems.learning.training.split_positions`)."""
    return split_positions(kept, split, seed)[0]


def _training_config(
    learning: Mapping[str, Any], hidden: int, seed: int, threads: int
) -> TrainingConfig:
    return TrainingConfig(
        hidden=int(hidden),
        optimiser=learning["optimiser"],
        max_epochs=int(learning["max_epochs"]),
        max_fail=int(learning["max_fail"]),
        seed=int(seed),
        split=tuple(float(x) for x in learning["split"]),
        threads=int(threads),
    )


def _physics(model: Mapping[str, Any], network: str) -> dict[str, Any]:
    net, droop, load_model = microgrid_from_config(model, network)
    return {
        "net": net,
        "droop": droop,
        "load_model": load_model,
        "tol": model["power_flow"]["tolerance_pu"],
        "max_iter": model["power_flow"]["max_iterations"],
    }


def _evaluate_physics(
    physics: Mapping[str, Any], f_n: np.ndarray, rows: pd.DataFrame
) -> pd.DataFrame:
    return evaluate_set_points(
        physics["net"],
        f_n,
        rows,
        droop=physics["droop"],
        load_model=physics["load_model"],
        tol=physics["tol"],
        max_iter=physics["max_iter"],
    )


# -- one variant ----------------------------------------------------------------------------


def _fit_summary(table: pd.DataFrame) -> dict[str, float]:
    """Means over outputs (and the worst output) of one split's metrics table."""
    return {
        "mse_pu2": float(table["mse_pu2"].mean()),
        "rmse_mHz": float(table["rmse_mHz"].mean()),
        "r": float(table["r"].mean()),
        "r_min": float(table["r"].min()),
        "max_abs_err_pu": float(table["max_abs_err_pu"].max()),
    }


def _export_checked(
    trained: TrainedModel, x_test: np.ndarray, y_test: np.ndarray, path: Path
) -> float:
    """Export TorchScript atomically; the largest |scripted - module| on the test inputs,
    ``y_test`` being the module's own predictions there."""
    with atomic_path(path) as tmp:
        export_torchscript(trained.module, tmp)
        scripted = load_controller(tmp, backend="torchscript")
        diff = float(np.max(np.abs(scripted(x_test) - y_test)))
    if diff > 1e-12:
        raise RuntimeError(f"{path}: TorchScript output differs from the module by {diff:.2e}")
    return diff


def _signature_frames(trained: TrainedModel, x: np.ndarray) -> tuple[pd.DataFrame, pd.DataFrame]:
    x_frame = pd.DataFrame(x, columns=trained.inputs)
    y_frame = pd.DataFrame(module_predictor(trained.module)(x), columns=trained.outputs)
    return x_frame, y_frame


def train_variants(
    *,
    dataset: str,
    envelope: str | None = None,
    network: str,
    formulation: str,
    steps: int,
    learning: Mapping[str, Any],
    model: Mapping[str, Any],
    threads: int,
    out_models: Sequence[str],
    out_table: str,
    job: Job,
) -> pd.DataFrame:
    """Train, export and evaluate every (hidden, seed) variant of one K and formulation.

    Parameters
    ----------
    dataset : str
        ``results/{run}/opf/K{K}/dataset.parquet``.
    envelope : str, optional
        ``results/{run}/opf/K{K}/envelope.parquet`` (``learning.envelope``): its rows join
        the month's before the exclusions and the split (:mod:`nnems.opf.envelope`).
    network : str
        ``network.json`` of the scenario.
    formulation : str
        One of :data:`FORMULATIONS`.
    steps : int
        K, the dataset's band count.
    learning : mapping
        The ``learning`` section (grid, optimiser, exclusions, baselines, physics eps).
    model : mapping
        Sections ``bases``, ``network``, ``droop``, ``power_flow``, ``opf`` (limits).
    threads : int
        Torch threads (the rule's).
    out_models : sequence of str
        ``.../{variant}/model.pt`` for ``hidden x seeds`` in that order; ``metrics.json``
        and ``model_card.md`` are written beside each.
    out_table : str
        CSV with one row per variant (the job's part of ``ablation.csv``).
    job : Job

    Returns
    -------
    pandas.DataFrame
        The table written to ``out_table``.
    """
    kind, target = FORMULATIONS[formulation]
    grid = [(int(h), int(s)) for h in learning["hidden"] for s in learning["seeds"]]
    if len(out_models) != len(grid):
        raise ValueError(f"{len(out_models)} model paths for a grid of {len(grid)} variants")
    with job.tracked() as run:
        frame = combine_training_data(
            pd.read_parquet(dataset), pd.read_parquet(envelope) if envelope else None
        )
        kept, counts = training_rows(frame, learning["exclude"])
        counts["rows_envelope"] = int((frame["source"] == "envelope").sum())
        logger.info(
            "K=%d %s: %d of %d rows kept (%d of them envelope points; %d with shedding, %d "
            "with curtailment; excluded %d)",
            steps,
            formulation,
            len(kept),
            counts["rows_total"],
            counts["rows_envelope"],
            counts["rows_shedding"],
            counts["rows_curtailment"],
            counts["excluded_total"],
        )
        source = kept["source"].to_numpy()
        physics = _physics(model, network)
        limits = PhysicsLimits.from_config(model["opf"], learning["physics"])
        inputs, outputs = input_columns(dg_count(kept)), output_columns(dg_count(kept))
        x_all = kept[inputs].to_numpy(float)
        y_all = kept[outputs].to_numpy(float)
        per_seed: dict[int, dict[str, Any]] = {}
        rows = []
        for (hidden, seed), model_path in zip(grid, out_models, strict=True):
            name = variant_name(formulation, steps, hidden, seed)
            folder = Path(model_path).parent
            if folder.name != name:
                raise ValueError(f"output {model_path} does not belong to variant {name}")
            trained = train_model(
                kept,
                kind=kind,
                target=target,
                config=_training_config(learning, hidden, seed, threads),
                m_p=physics["droop"].m_p,
                s_base_kva=physics["net"].s_base_kva,
            )
            split = trained.split
            if seed not in per_seed:
                test_rows = kept.iloc[split["test"]]
                label_phys = _evaluate_physics(physics, y_all[split["test"]], test_rows)
                baselines = {}
                for base in learning["baselines"]:
                    predictor = fit_baseline(base, kept, split["train"], kind)
                    y_hat = predictor(x_all[split["test"]])
                    baselines[base] = {
                        "test": _fit_summary(
                            regression_metrics(y_all[split["test"]], y_hat, outputs)
                        ),
                        "physics": compare_with_labels(
                            _evaluate_physics(physics, y_hat, test_rows), label_phys, limits
                        ),
                    }
                per_seed[seed] = {"label_phys": label_phys, "baselines": baselines}
            cached = per_seed[seed]
            test_rows = kept.iloc[split["test"]]
            table = evaluate_trained(trained, kept)
            fits = {s: _fit_summary(table[table["split"] == s]) for s in ("train", "val", "test")}
            y_hat = module_predictor(trained.module)(x_all[split["test"]])
            # The test fit per source: the month's rows keep issue 4's numbers comparable.
            for part in ("month", "envelope"):
                mask = source[split["test"]] == part
                if mask.any():
                    fits[f"test_{part}"] = _fit_summary(
                        regression_metrics(y_all[split["test"]][mask], y_hat[mask], outputs)
                    )
                    fits[f"test_{part}"]["rows"] = int(mask.sum())
            phys = compare_with_labels(
                _evaluate_physics(physics, y_hat, test_rows), cached["label_phys"], limits
            )
            export_diff = _export_checked(trained, x_all[split["test"]], y_hat, Path(model_path))
            facts = {
                "variant": name,
                "formulation": formulation,
                "kind": kind,
                "target": target,
                "K": steps,
                "hidden": hidden,
                "seed": seed,
                "optimiser": trained.config.optimiser,
                "max_epochs": trained.config.max_epochs,
                "max_fail": trained.config.max_fail,
                "best_epoch": list(trained.best_epoch),
                "stop_reason": list(trained.stop_reason),
                "train_seconds": trained.train_seconds,
                "data": dataset,
                "envelope": envelope,
                "rows": counts,
                "exclude": dict(learning["exclude"]),
                "split": {k: int(v.size) for k, v in split.items()},
                "split_fractions": list(learning["split"]),
            }
            metrics = {
                **facts,
                "fit": fits,
                "per_output": table.to_dict(orient="records"),
                "baselines": cached["baselines"],
                "physics_test": phys,
                "export_max_abs_diff_pu": export_diff,
            }
            write_json_atomic(metrics, folder / "metrics.json")
            test_table = table[table["split"] == "test"].drop(columns=["model", "split"])
            with atomic_path(folder / "model_card.md") as tmp:
                write_model_card(
                    tmp,
                    inputs=[(c, "kW" if c.startswith("P_pv") else "p.u.") for c in inputs],
                    outputs=[(c, "p.u.") for c in outputs],
                    metrics=test_table,
                    title=f"NN-EMS controller {name}",
                    **{k: v for k, v in facts.items() if k != "rows"},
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
            row = {
                "variant": name,
                "K": steps,
                "formulation": formulation,
                "kind": kind,
                "target": target,
                "hidden": hidden,
                "seed": seed,
                "n_train": split["train"].size,
                "n_val": split["val"].size,
                "n_test": split["test"].size,
                "rows_excluded": counts["excluded_total"],
                "best_epoch_max": max(trained.best_epoch),
                "train_seconds": trained.train_seconds,
                **{f"test_{k}": v for k, v in fits["test"].items()},
                **{
                    f"test_{part}_{k}": v
                    for part in ("month", "envelope")
                    if f"test_{part}" in fits
                    for k, v in fits[f"test_{part}"].items()
                },
                "val_mse_pu2": fits["val"]["mse_pu2"],
            }
            row.update(
                {f"test_mse_{c}": v for c, v in zip(outputs, test_table["mse_pu2"], strict=True)}
            )
            row.update({f"test_r_{c}": v for c, v in zip(outputs, test_table["r"], strict=True)})
            for base, result in cached["baselines"].items():
                row[f"{base}_test_mse_pu2"] = result["test"]["mse_pu2"]
                row[f"{base}_test_rmse_mHz"] = result["test"]["rmse_mHz"]
                row[f"{base}_test_r"] = result["test"]["r"]
                row[f"{base}_phys_p_bat_abs_err_mean_kW"] = result["physics"]["p_bat_abs_err_kW"][
                    "mean"
                ]
            row.update(_physics_columns(phys))
            rows.append(row)
            run.log_metrics(flatten_metrics(row, f"{name}."))
            run.log_artifact(folder / "metrics.json", artifact_path=name)
            run.log_artifact(folder / "model_card.md", artifact_path=name)
            run.log_model(
                model_path,
                name=name,
                signature_frames=_signature_frames(trained, x_all[split["test"][:5]]),
                params={k: v for k, v in facts.items() if not isinstance(v, Mapping)},
            )
            logger.info(
                "%s: test MSE %.3e p.u.^2, R %.6f, P_bat spread %.3g kW (labels %.3g kW), "
                "|P_bat err| %.3g kW",
                name,
                fits["test"]["mse_pu2"],
                fits["test"]["r"],
                phys["p_bat_spread_kW"]["pred_mean"],
                phys["p_bat_spread_kW"]["label_mean"],
                phys["p_bat_abs_err_kW"]["mean"],
            )
        result = pd.DataFrame(rows)
        with atomic_path(out_table) as tmp:
            result.to_csv(tmp, index=False)
        run.log_artifact(out_table)
    return result


def _physics_columns(phys: Mapping[str, Any]) -> dict[str, Any]:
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


# -- the ablation table and the best decentralised model -----------------------------------


def assemble_ablation(*, tables: Sequence[str], out: str, job: Job) -> pd.DataFrame:
    """Concatenate the per-job tables into ``ablation.csv``.

    Sorted by K, formulation, hidden size and seed.
    """
    with job.tracked() as run:
        table = pd.concat([pd.read_csv(path) for path in tables], ignore_index=True)
        table = table.sort_values(["K", "formulation", "hidden", "seed"]).reset_index(drop=True)
        with atomic_path(out) as tmp:
            table.to_csv(tmp, index=False)
        summary = (
            table.groupby(["K", "formulation", "hidden"])[
                ["test_mse_pu2", "test_r", "phys_p_bat_abs_err_mean_kW"]
            ]
            .median()
            .reset_index()
        )
        run.log_metrics(
            {
                f"{r.formulation}_K{r.K}_h{r.hidden}.median_{m}": getattr(r, m)
                for r in summary.itertuples()
                for m in ("test_mse_pu2", "test_r", "phys_p_bat_abs_err_mean_kW")
            }
        )
        run.log_artifact(out)
        logger.info("ablation: %d variants", len(table))
    return table


def select_best_decentral(
    *,
    ablation: str,
    models: Sequence[str],
    steps: int,
    out_model: str,
    out_card: str,
    out_selection: str,
    job: Job,
) -> dict[str, Any]:
    """Keep the decentralised variant that balances best through the physics.

    The criterion is the mean ``|P_bat - P_bat_label|`` [kW] on the test split through the
    exact power flow (``phys_p_bat_abs_err_mean_kW``), ties broken by test MSE. The chosen
    ``model.pt`` is copied (bytes) to ``out_model`` with a card naming the variant; the
    selection file also compares the formulations (median over hidden sizes and seeds)
    with the centralised model, the paper's decentralised hypothesis.
    """
    with job.tracked() as run:
        table = pd.read_csv(ablation)
        at_k = table[table["K"] == steps]
        candidates = at_k[at_k["kind"] == "decentral"].sort_values(
            ["phys_p_bat_abs_err_mean_kW", "test_mse_pu2"]
        )
        if candidates.empty:
            raise ValueError(f"no decentralised variant at K={steps} in {ablation}")
        best = candidates.iloc[0]
        by_path = {Path(p).parent.name: p for p in models}
        source = by_path[best["variant"]]
        with atomic_path(out_model) as tmp:
            shutil.copyfile(source, tmp)
        columns = [
            "test_mse_pu2",
            "test_rmse_mHz",
            "test_r",
            "phys_p_bat_spread_pred_mean_kW",
            "phys_p_bat_spread_label_mean_kW",
            "phys_p_bat_abs_err_mean_kW",
            "viol_pred_v_gt_1eps",
            "viol_pred_f_gt_1eps",
            "viol_pred_sharing_gt_1eps",
        ]
        formulations = at_k.groupby("formulation")[columns].median()
        selection = {
            "K": steps,
            "chosen": best["variant"],
            "source": source,
            "criterion": "phys_p_bat_abs_err_mean_kW (test split, exact power flow), then test MSE",
            "chosen_metrics": {c: _plain(best[c]) for c in columns},
            "formulations_median": {
                f: {c: _plain(v) for c, v in row.items()} for f, row in formulations.iterrows()
            },
            "ranking": candidates[["variant", "phys_p_bat_abs_err_mean_kW", "test_mse_pu2"]]
            .head(10)
            .to_dict(orient="records"),
        }
        write_json_atomic(selection, out_selection)
        source_card = Path(source).with_name("model_card.md").read_text()
        with atomic_path(out_card) as tmp:
            tmp.write_text(
                f"# Best decentralised NN-EMS (K = {steps}): `{best['variant']}`\n\n"
                f"Chosen among {len(candidates)} decentralised variants by the mean "
                "|P_bat - P_bat_label| through the exact droop power flow on the test split "
                f"({best['phys_p_bat_abs_err_mean_kW']:.4g} kW), ties by test MSE. "
                f"`model.pt` is a byte copy of `{source}`.\n\n" + source_card.split("\n", 1)[1]
            )
        run.set_tags({"chosen_variant": best["variant"]})
        run.log_metrics({f"best.{c}": v for c, v in selection["chosen_metrics"].items()})
        run.log_artifact(out_selection)
        run.log_artifact(out_card)
        logger.info("best decentralised variant at K=%d: %s", steps, best["variant"])
    return selection


def _stat(values: np.ndarray, how: str, *args: Any) -> float | None:
    """``numpy.<how>(values, *args)`` as a float, ``None`` for no values or all NaN."""
    values = np.asarray(values, dtype=float)
    if values.size == 0 or np.all(np.isnan(values)):
        return None
    return float(getattr(np, how)(values, *args))


def _plain(value: Any) -> Any:
    return value.item() if hasattr(value, "item") else value


# -- the closed-loop fixed point -------------------------------------------------------------


def find_fixed_point(
    *,
    dataset: str,
    envelope: str | None = None,
    network: str,
    model_file: str,
    steps: int,
    variant: str,
    learning: Mapping[str, Any],
    model: Mapping[str, Any],
    out: str,
    job: Job,
) -> dict[str, Any]:
    """Iterate ``f -> NN -> f_n -> exact power flow -> f`` at every month test row.

    The test rows are those of the network's own split, drawn over the rows it was trained
    on (the month's and, with ``envelope``, the envelope's: :func:`train_variants`); the
    month's among them are iterated. Each row starts from fixed droop: every f_n at the
    centre of the row's band ``(fn_lower + fn_upper) / 2``, ``f0`` the exact power flow's
    frequency there. The
    plant is the exact droop power flow at the row's load (warm-started from its last
    solution); the controller is the exported model (numpy path). Reported: the fraction
    converged within ``learning.fixed_point.max_iter``, the iterations, the loop gain
    ``|d f_next / d f|`` at the fixed point, and how far the fixed point lies from the
    label (f and P_bat through the physics).
    """
    with job.tracked() as run:
        frame = combine_training_data(
            pd.read_parquet(dataset), pd.read_parquet(envelope) if envelope else None
        )
        kept, counts = training_rows(frame, learning["exclude"])
        seed = int(variant.rsplit("_s", 1)[1])
        test = kept.iloc[variant_split(kept, learning["split"], seed)["test"]]
        test = test[test["source"] == "month"]
        controller = load_controller(model_file, backend="numpy")
        phys = _physics(model, network)
        net, droop, load_model = phys["net"], phys["droop"], phys["load_model"]
        fp_cfg = learning["fixed_point"]
        n_dg = net.n_dg
        p_pv_cols = [f"P_pv_{i}" for i in range(1, n_dg + 1)]
        scales = served_load_scale(test)
        records = []
        for (_, row), scale in zip(test.iterrows(), scales, strict=True):
            state: dict[str, Any] = {"x0": None}

            def plant(f_n: np.ndarray, scale: float = scale, state: dict = state) -> float:
                try:
                    sol = solve_droop_power_flow(
                        net,
                        f_n,
                        droop=droop,
                        load_scale=scale,
                        load_model=load_model,
                        x0=state["x0"],
                        tol=phys["tol"],
                        max_iter=phys["max_iter"],
                    )
                except PowerFlowDidNotConverge:
                    return float("nan")
                state["x0"] = sol
                return sol.f

            centre = 0.5 * (row["fn_lower"] + row["fn_upper"])
            f0 = plant(np.full(n_dg, centre))
            p_pv = row[p_pv_cols].to_numpy(float)
            # The first step of the loop: with the gain, the iterations a contraction needs.
            step0 = abs(loop_map(controller, plant, p_pv)(f0) - f0)
            result = iterate_fixed_point(
                controller,
                plant,
                p_pv,
                f0,
                tol=fp_cfg["tol_pu"],
                max_iter=fp_cfg["max_iter"],
                fd_step=fp_cfg["fd_step_pu"],
            )
            records.append(
                {
                    "f0": f0,
                    "first_step": step0,
                    "f_star": result.f_star,
                    "iterations": result.iterations,
                    "converged": result.converged,
                    "loop_gain": result.loop_gain,
                    "f_label": row["f"],
                    **{f"f_n_star_{i + 1}": v for i, v in enumerate(result.f_n_star)},
                }
            )
        table = pd.DataFrame(records, index=test.index)
        conv = table["converged"].to_numpy(bool)
        f_n_star = table[[f"f_n_star_{i}" for i in range(1, n_dg + 1)]].to_numpy()
        labels = test[[f"f_n_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
        limits = PhysicsLimits.from_config(model["opf"], learning["physics"])
        star_phys = _evaluate_physics(phys, np.nan_to_num(f_n_star[conv], nan=1.0), test[conv])
        label_phys = _evaluate_physics(phys, labels[conv], test[conv])
        gain = table["loop_gain"].to_numpy(float)
        iters = table.loc[conv, "iterations"].to_numpy(float)
        df_star = np.abs(table.loc[conv, "f_star"] - table.loc[conv, "f_label"]).to_numpy()
        # A contraction with gain q shrinks the step by q per iteration: from the first step
        # s0 it needs log(tol / s0) / log(q) iterations to reach tol.
        step0 = table["first_step"].to_numpy(float)
        with np.errstate(divide="ignore", invalid="ignore"):
            needed = np.where(
                (gain < 1.0) & (step0 > fp_cfg["tol_pu"]),
                np.log(fp_cfg["tol_pu"] / step0) / np.log(gain),
                0.0,
            )
        summary = {
            "variant": variant,
            "K": steps,
            "rows": counts,
            "first_step_pu": {"median": _stat(step0, "median"), "max": _stat(step0, "max")},
            "iterations_needed_at_loop_gain": {
                "median": _stat(needed, "nanmedian"),
                "max": _stat(needed, "nanmax"),
            },
            "n_test": len(table),
            "start": "fixed droop: every f_n at the centre of the row's band",
            "tol_pu": fp_cfg["tol_pu"],
            "max_iter": fp_cfg["max_iter"],
            "fraction_converged": float(conv.mean()),
            "iterations": {
                "mean": _stat(iters, "mean"),
                "median": _stat(iters, "median"),
                "max": _stat(iters, "max"),
            },
            "loop_gain": {
                "median": _stat(gain, "nanmedian"),
                "p99": _stat(gain, "nanquantile", 0.99),
                "max": _stat(gain, "nanmax"),
                "fraction_below_1": float(np.mean(gain < 1.0)),
            },
            "f_star_minus_label_pu": {
                "mean_abs": _stat(df_star, "mean"),
                "max_abs": _stat(df_star, "max"),
            },
            "f_n_star_minus_label_pu": {
                "max_abs": _stat(np.abs(f_n_star[conv] - labels[conv]), "max"),
            },
            "physics_at_fixed_point": compare_with_labels(star_phys, label_phys, limits),
        }
        write_json_atomic(summary, out)
        run.log_metrics(flatten_metrics(summary))
        run.log_artifact(out)
        logger.info(
            "%s closed loop: %.1f %% converged, iterations median %s, loop gain median %s max %s",
            variant,
            100 * summary["fraction_converged"],
            summary["iterations"]["median"],
            summary["loop_gain"]["median"],
            summary["loop_gain"]["max"],
        )
    return summary


# -- figures ----------------------------------------------------------------------------------


def plot_ablation_k_figure(*, ablation: str, hidden: int, out: str, job: Job) -> None:
    """Fit quality and physics-evaluated balancing against K (``hidden`` neurons)."""
    from nnems.figures.learning import plot_ablation_k

    with job.tracked() as run:
        plot_ablation_k(pd.read_csv(ablation), hidden=hidden, out=out)
        run.log_artifact(out)


def plot_ablation_hidden_figure(*, ablation: str, steps: int, out: str, job: Job) -> None:
    """Fit quality and physics-evaluated balancing against the hidden size (K = ``steps``)."""
    from nnems.figures.learning import plot_ablation_hidden

    with job.tracked() as run:
        plot_ablation_hidden(pd.read_csv(ablation), steps=steps, out=out)
        run.log_artifact(out)
