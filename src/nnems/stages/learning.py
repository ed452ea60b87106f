"""Stage 5: train, export and evaluate the NN-EMS variants; ablation, best model, fixed point.

One job per band count K and formulation trains every (hidden, seed) variant of the
ablation grid in sequence (one process start-up, one MLflow child run) and writes one
folder per variant ``results/{run}/models/{variant}/`` with ``model.pt`` (TorchScript,
raw ``P_pv_1..N`` [kW], ``f`` [p.u.] -> ``f_n_1..N`` [p.u.]), ``metrics.json`` and
``model_card.md``, plus the job's rows of the ablation table. The rows, the split and the
names are :mod:`nnems.learning.dataset`'s; the judging is :mod:`nnems.learning.evaluation`'s.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from nnems.grid.microgrid import Microgrid
from nnems.learning.dataset import (
    LABEL_SOURCES,
    combine_training_data,
    training_config,
    training_rows,
    variant_name,
    variant_split,
)
from nnems.learning.evaluation import (
    ablation_row,
    best_decentral_card,
    evaluate_variant,
    rank_decentral,
    seed_reference,
    split_comparison,
    variant_metrics,
    write_variant_card,
)
from nnems.learning.export import export_torchscript, load_controller
from nnems.learning.formulations import (
    FORMULATIONS,
    add_input_columns,
    band_rule,
    battery_share_labels,
    expand_names,
)
from nnems.learning.metrics import module_predictor
from nnems.learning.physics import PhysicsLimits, compare_with_labels, evaluate_set_points
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import atomic_path, write_json_atomic
from nnems.pipeline.tracking import flatten_metrics

if TYPE_CHECKING:  # the training stack (torch) is imported by the jobs that train
    from nnems.learning.training import TrainedModel

logger = logging.getLogger(__name__)

__all__ = [
    "assemble_ablation",
    "find_fixed_point",
    "plot_ablation_hidden",
    "plot_ablation_k",
    "select_best_decentral",
    "train_models",
]


def _training_frame(
    dataset: str,
    envelope: str | None,
    exclude: Mapping[str, Any],
    imbalance: Sequence[str] = (),
) -> tuple[pd.DataFrame, dict[str, int], pd.DataFrame]:
    """The kept rows (month, envelope, then the labels with imbalance), their counts, and
    the combined frame."""
    frame = combine_training_data(
        pd.read_parquet(dataset),
        pd.read_parquet(envelope) if envelope else None,
        [pd.read_parquet(path) for path in imbalance],
    )
    kept, counts = training_rows(frame, exclude)
    for source in LABEL_SOURCES[1:]:  # the month's are rows_total less these
        rows = int((frame["source"] == source).sum())
        # Counted where trained on: the formulations without them keep their model cards.
        if rows or source != "envelope_soc_small":
            counts[f"rows_{source}"] = rows
    return kept, counts, frame


#: Columns of the label files that are measurements of the run, not of the labels: the
#: digest of the rows leaves them out, so that the same labels solved again digest the same.
RUN_TIMING_COLUMNS = ("solve_time_s",)


def rows_digest(kept: pd.DataFrame) -> str:
    """A digest of the kept training rows, every column but the solver's wall time
    (:data:`RUN_TIMING_COLUMNS`) and every row in order (SHA-256 of pandas' row hashes): what
    a variant's ``metrics.json`` records, so that a study rebuilding the rows can tell other
    rows of the same counts (another seed of the labels) from them, while a run that solved
    the same labels again records the same digest."""
    labels = kept.drop(columns=[c for c in RUN_TIMING_COLUMNS if c in kept.columns])
    hashes = pd.util.hash_pandas_object(labels, index=False).to_numpy()
    return hashlib.sha256(hashes.tobytes()).hexdigest()


def _export_checked(
    trained: TrainedModel,
    x_test: np.ndarray,
    y_test: np.ndarray,
    path: Path,
    band: Mapping[str, Any] | None,
) -> float:
    """Export TorchScript atomically; the largest |scripted - module| on the test inputs,
    ``y_test`` being the module's own predictions there. The folded numpy network the file
    carries (what the closed loop runs) is held to the same bound."""
    with atomic_path(path) as tmp:
        export_torchscript(
            trained.module, tmp, inputs=trained.inputs, outputs=trained.outputs, band=band
        )
        scripted = load_controller(tmp, backend="torchscript")
        diff = float(np.max(np.abs(scripted(x_test) - y_test)))
        folded = load_controller(tmp, backend="numpy")
        diff_folded = float(np.max(np.abs(folded(x_test) - y_test)))
    if diff > 1e-12:
        raise RuntimeError(f"{path}: TorchScript output differs from the module by {diff:.2e}")
    if diff_folded > 1e-12:
        raise RuntimeError(
            f"{path}: the folded numpy network differs from the module by {diff_folded:.2e}"
        )
    return diff


#: How far a converted battery-share label may move a battery's power from the OPF's label
#: through the exact power flow [kW]: the conversion moves only the common frequency, which
#: shifts the losses by watts; a kW means the conversion is wrong, not the losses.
LABEL_FRAME_TOL_KW = 1.0


def _label_frame_check(
    kept: pd.DataFrame, rows: np.ndarray, microgrid: Microgrid, limits: PhysicsLimits
) -> dict[str, Any]:
    """The battery-share labels (``f_n_i``) against the OPF's (``f_n_opf_i``) through the
    exact power flow on ``rows``: the battery powers should agree to about the losses'
    shift with the frequency (:func:`nnems.learning.formulations.battery_share_labels`).

    Raises
    ------
    ValueError
        A converted label moves a battery's power by more than :data:`LABEL_FRAME_TOL_KW`: the
        conversion would train the network on another dispatch than the OPF's.
    """
    n_dg = microgrid.n_dg
    frame = kept.iloc[rows]
    converted = frame[[f"f_n_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
    opf = frame[[f"f_n_opf_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
    compared = compare_with_labels(
        evaluate_set_points(microgrid, converted, frame),
        evaluate_set_points(microgrid, opf, frame),
        limits,
    )
    check = {
        "test_rows_checked": int(len(rows)),
        "p_bat_abs_diff_max_kW": compared["p_bat_abs_err_kW"]["max"],
        "p_bat_abs_diff_mean_kW": compared["p_bat_abs_err_kW"]["mean"],
        "f_shift_max_pu": compared["f_abs_err_pu"]["max"],
        "violations": compared["violations"]["pred"],
        "violations_opf_labels": compared["violations"]["label"],
        "pf_failed": compared["pf_failed"]["pred"],
    }
    if not check["p_bat_abs_diff_max_kW"] <= LABEL_FRAME_TOL_KW:
        raise ValueError(
            f"the battery-share labels move a battery's power by up to "
            f"{check['p_bat_abs_diff_max_kW']:.3g} kW against the OPF's labels "
            f"(> {LABEL_FRAME_TOL_KW} kW)"
        )
    logger.info(
        "battery-share labels against the OPF's on %d test rows: |P_bat diff| max %.3g kW, "
        "f shifted by up to %.3g p.u.",
        len(rows),
        check["p_bat_abs_diff_max_kW"],
        check["f_shift_max_pu"],
    )
    return check


def _warn_if_shares_need_the_total(microgrid: Microgrid, formulation: str) -> None:
    """Log where the battery-share structure cannot balance the SoCs by a local share: it
    shares the batteries' total by rating (the droop slopes), while equal SoCs need it shared
    by battery energy; the difference grows with the total, which no DG measures locally
    (docs/model/learned_controller.md, "The battery-share formulation")."""
    energy = microgrid.battery.energy_kwh
    rating = microgrid.rating_kva
    if not np.allclose(energy / energy.sum(), rating / rating.sum(), rtol=1e-9, atol=0.0):
        logger.warning(
            "%s shares the batteries' total power by rating (%s kVA) but their energies are "
            "%s kWh: equal SoCs need a share of the total that the local networks cannot "
            "learn, so expect the SoCs to drift apart in proportion to the batteries' total",
            formulation,
            rating.tolist(),
            energy.tolist(),
        )


def _signature_frames(trained: TrainedModel, x: np.ndarray) -> tuple[pd.DataFrame, pd.DataFrame]:
    x_frame = pd.DataFrame(x, columns=trained.inputs)
    y_frame = pd.DataFrame(module_predictor(trained.module)(x), columns=trained.outputs)
    return x_frame, y_frame


def train_models(
    *,
    dataset: str,
    envelope: str | None = None,
    imbalance: Sequence[str] = (),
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
        the month's before the exclusions and the split
        (:func:`nnems.learning.dataset.combine_training_data`).
    imbalance : sequence of str
        The labels with imbalance (``envelope_soc.parquet``, ``perturbed.parquet`` of
        :mod:`nnems.opf.imbalance`) for an SoC-aware formulation; they join likewise.
    network : str
        ``network.json`` of the scenario.
    formulation : str
        One of :data:`nnems.learning.formulations.FORMULATIONS`.
    steps : int
        K, the dataset's band count.
    learning : mapping
        The ``learning`` section (grid, optimiser, exclusions, baselines, physics eps).
    model : mapping
        The microgrid's sections and ``opf`` (limits).
    threads : int
        Torch threads (the rule's).
    out_models : sequence of str
        ``.../{variant}/model.pt`` for ``hidden x seeds`` in that order; ``metrics.json``
        and ``model_card.md`` are written beside each.
    out_table : str
        CSV with one row per variant (the job's part of ``ablation.csv``).
    """
    spec = FORMULATIONS[formulation]
    kind, target = spec.kind, spec.target
    if spec.soc_aware and not imbalance:
        raise ValueError(
            f"formulation {formulation} sees the SoC but has no labels with imbalance "
            "(opf.imbalance.steps must include this K)"
        )
    grid = [(int(h), int(s)) for h in learning["hidden"] for s in learning["seeds"]]
    if len(out_models) != len(grid):
        raise ValueError(f"{len(out_models)} model paths for a grid of {len(grid)} variants")
    from nnems.learning.training import train_model  # torch: only the jobs that train

    with job.tracked() as run:
        kept, counts, frame = _training_frame(
            dataset, envelope, learning["exclude"], imbalance if spec.soc_aware else ()
        )
        logger.info(
            "K=%d %s: %d of %d rows kept (%d envelope, %d SoC-deviation envelope, %d from "
            "perturbed starts, %d at small deviations; %d with shedding, %d with curtailment; "
            "excluded %d)",
            steps,
            formulation,
            len(kept),
            counts["rows_total"],
            counts["rows_envelope"],
            counts["rows_envelope_soc"],
            counts["rows_perturbed"],
            counts.get("rows_envelope_soc_small", 0),
            counts["rows_shedding"],
            counts["rows_curtailment"],
            counts["excluded_total"],
        )
        microgrid = Microgrid.from_config(model, network)
        inputs = expand_names(spec.inputs, microgrid.n_dg)
        digest = rows_digest(kept)
        kept = add_input_columns(kept, inputs)
        limits = PhysicsLimits.from_config(model["opf"], learning["physics"])
        # An fn_lower input is computed in the loop by the rule the labels were solved with:
        # the month's bands are normalised by its largest load (every month row, before the
        # exclusions), and the envelope's by the same.
        month_load = frame.loc[frame["source"] == "month", "load_pu"]
        if "fn_lower" in inputs and month_load.empty:
            raise ValueError(f"{formulation}: no month rows to normalise the band rule's load by")
        band = (
            band_rule(steps, model["opf"]["fn_band"], float(month_load.max()))
            if "fn_lower" in inputs
            else None
        )
        droop = microgrid.droop
        m_p = droop.m_p if droop.equal_slopes else droop.m_p_per_dg(microgrid.n_dg)
        label_frame = None  # the battery-share labels' facts, checked on the first split
        if target == "battery_share":
            from nnems.learning.models import F_REF_PU

            _warn_if_shares_need_the_total(microgrid, formulation)
            kept = battery_share_labels(
                kept, m_p=m_p, s_base_kva=microgrid.s_base_kva, f_ref=F_REF_PU
            )
        references = {}
        rows = []
        variant_metrics_to_log: list[tuple[dict[str, float], str | None]] = []
        for (hidden, seed), model_path in zip(grid, out_models, strict=True):
            name = variant_name(formulation, steps, hidden, seed)
            folder = Path(model_path).parent
            if folder.name != name:
                raise ValueError(f"output {model_path} does not belong to variant {name}")
            trained = train_model(
                kept,
                kind=kind,
                target=target,
                config=training_config(learning, hidden, seed, threads),
                m_p=m_p,
                s_base_kva=microgrid.s_base_kva,
                inputs=inputs,
            )
            split = trained.split
            if seed not in references:
                references[seed] = seed_reference(
                    kept,
                    split,
                    kind=kind,
                    inputs=trained.inputs,
                    outputs=trained.outputs,
                    baselines=learning["baselines"],
                    microgrid=microgrid,
                    limits=limits,
                )
            reference = references[seed]
            if target == "battery_share" and label_frame is None:
                label_frame = {
                    "f_ref_pu": F_REF_PU,
                    "labels": "battery_share_labels",
                    **_label_frame_check(kept, split["test"], microgrid, limits),
                }
            evaluation = evaluate_variant(
                trained, kept, reference, microgrid=microgrid, limits=limits
            )
            x_test = kept[trained.inputs].to_numpy(float)[split["test"]]
            export_diff = _export_checked(
                trained, x_test, evaluation.y_test_hat, Path(model_path), band
            )
            facts = {
                "variant": name,
                "formulation": formulation,
                "kind": kind,
                "target": target,
                "inputs": list(trained.inputs),
                "outputs": list(trained.outputs),
                "communication": spec.communication,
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
                "imbalance": list(imbalance) if spec.soc_aware else [],
                "rows": counts,
                "rows_digest": digest,
                "exclude": dict(learning["exclude"]),
                "split": {k: int(v.size) for k, v in split.items()},
                "split_fractions": list(learning["split"]),
                # The rule the loop computes fn_lower by (also in model.pt's interface).
                **({"band_rule": band} if band is not None else {}),
                # The labels converted to the battery-share frame, and how their dispatch
                # compares with the OPF's through the exact power flow.
                **({"label_frame": dict(label_frame)} if label_frame is not None else {}),
            }
            write_json_atomic(
                variant_metrics(facts, evaluation, reference, export_diff), folder / "metrics.json"
            )
            with atomic_path(folder / "model_card.md") as tmp:
                write_variant_card(
                    tmp,
                    name=name,
                    inputs=trained.inputs,
                    outputs=trained.outputs,
                    facts=facts,
                    counts=counts,
                    evaluation=evaluation,
                )
            row = ablation_row(
                name=name,
                trained=trained,
                facts=facts,
                counts=counts,
                evaluation=evaluation,
                reference=reference,
            )
            rows.append(row)
            run.log_artifact(folder / "metrics.json", artifact_path=name)
            run.log_artifact(folder / "model_card.md", artifact_path=name)
            model_uri = run.log_model(
                model_path,
                name=name,
                signature_frames=_signature_frames(trained, x_test[:5]),
                params={k: v for k, v in facts.items() if not isinstance(v, Mapping)},
            )
            # Logged after every model, each linked to its own (TrackedRun.log_model).
            variant_metrics_to_log.append((flatten_metrics(row, f"{name}."), model_uri))
            phys = evaluation.physics
            logger.info(
                "%s: test MSE %.3e p.u.^2, R %.6f, P_bat spread %.3g kW (labels %.3g kW), "
                "|P_bat err| %.3g kW",
                name,
                evaluation.fits["test"]["mse_pu2"],
                evaluation.fits["test"]["r"],
                phys["p_bat_spread_kW"]["pred_mean"],
                phys["p_bat_spread_kW"]["label_mean"],
                phys["p_bat_abs_err_kW"]["mean"],
            )
        for metrics, model_uri in variant_metrics_to_log:
            model_id = model_uri.removeprefix("models:/") if model_uri else None
            run.log_metrics(metrics, model_id=model_id)
        result = pd.DataFrame(rows)
        with atomic_path(out_table) as tmp:
            result.to_csv(tmp, index=False)
        run.log_artifact(out_table)
    return result


def assemble_ablation(*, tables: Sequence[str], out: str, job: Job) -> pd.DataFrame:
    """Concatenate the per-job tables into ``ablation.csv``, sorted by K, formulation, hidden
    size and seed."""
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
    """Keep the decentralised variant that balances best through the physics
    (:func:`nnems.learning.evaluation.rank_decentral`): a byte copy of its ``model.pt``, a
    card naming it, the selection record."""
    with job.tracked() as run:
        candidates, ranking = rank_decentral(pd.read_csv(ablation), steps)
        best = candidates.iloc[0]
        source = {Path(p).parent.name: p for p in models}[best["variant"]]
        with atomic_path(out_model) as tmp:
            shutil.copyfile(source, tmp)
        selection = {"K": ranking["K"], "chosen": ranking["chosen"], "source": source}
        selection.update({k: v for k, v in ranking.items() if k not in selection})
        write_json_atomic(selection, out_selection)
        card = best_decentral_card(
            best,
            len(candidates),
            source,
            Path(source).with_name("model_card.md").read_text(),
            steps,
        )
        with atomic_path(out_card) as tmp:
            tmp.write_text(card)
        run.set_tags({"chosen_variant": best["variant"]})
        run.log_metrics({f"best.{c}": v for c, v in selection["chosen_metrics"].items()})
        run.log_artifact(out_selection)
        run.log_artifact(out_card)
        logger.info("best decentralised variant at K=%d: %s", steps, best["variant"])
    return selection


def _check_trained_rows(
    variant: str, model_file: str, counts: Mapping[str, int], digest: str
) -> None:
    """Refuse a study whose rows are not the ones ``variant`` was trained on.

    The study rebuilds a variant's rows from the configuration and its inputs, and its test
    split's positions refer to them. The variant's ``metrics.json`` (beside ``model.pt``)
    records the rows it was trained on, their counts and their digest (:func:`rows_digest`);
    where either differs (a model from another configuration left in place, say by
    ``--touch``, or labels drawn with another seed), the positions would point at other rows.
    A ``metrics.json`` without a digest (written before it was recorded) is held to its counts.
    """
    metrics = Path(model_file).with_name("metrics.json")
    if not metrics.is_file():
        return
    facts = json.loads(metrics.read_text())
    recorded = facts.get("rows")

    def nonzero(rows: Mapping[str, int]) -> dict[str, int]:  # a zero count, as an absent one
        return {key: value for key, value in rows.items() if value}

    if recorded is not None and nonzero(recorded) != nonzero(counts):
        raise ValueError(
            f"{variant}: the rows rebuilt for the study {dict(counts)} are not the rows it was "
            f"trained on {dict(recorded)} ({metrics}); train it again with this configuration"
        )
    if facts.get("rows_digest", digest) != digest:
        raise ValueError(
            f"{variant}: the rows rebuilt for the study have the counts it was trained on but "
            f"other values (digest {digest[:12]} against {facts['rows_digest'][:12]}, "
            f"{metrics}); train it again with this configuration"
        )


def find_fixed_point(
    *,
    dataset: str,
    envelope: str | None = None,
    imbalance: Sequence[str] = (),
    small_deviations: str | None = None,
    network: str,
    model_files: Sequence[str],
    steps: int,
    variants: Sequence[str],
    learning: Mapping[str, Any],
    model: Mapping[str, Any],
    ems: Mapping[str, Any],
    cases: Mapping[str, Any],
    out: str,
    job: Job,
) -> dict[str, Any]:
    """The EMS loop of the paper variant (and of the central variants listed after it) at
    every month test row of its own split, from three disturbances, and its loop gain at every
    envelope row (:func:`nnems.closed_loop.fixed_point_study.fixed_point_study`).

    The paper variant's results stay at the top level of the JSON; the others are under
    ``variants``. ``ems`` gives the delay in samples of the delay-aware settling count;
    ``cases`` the fixed droop set-points the loop also starts from.
    """
    from nnems.closed_loop.fixed_point_study import controller_study

    with job.tracked() as run:
        microgrid = Microgrid.from_config(model, network)
        limits = PhysicsLimits.from_config(model["opf"], learning["physics"])
        fp_cfg = learning["fixed_point"]
        delay = round(float(ems["delay_s"]) / float(ems["sample_period_s"]))
        if abs(delay * float(ems["sample_period_s"]) - float(ems["delay_s"])) > 1e-9:
            raise ValueError(
                f"simulation.controllers.ems.delay_s ({ems['delay_s']} s) is not a whole number "
                f"of sample periods ({ems['sample_period_s']} s)"
            )
        fixed = sorted({float(case["f_n_pu"]) for case in cases.values()})
        starts = ["band_centre", "neighbouring_band"] + [f"fixed_{f:g}" for f in fixed]
        studies = {}
        # The rows of each set of label files, read and filtered once: the paper variant's
        # are read again for the split comparison, and variants of one formulation share them.
        frames: dict[tuple[str, ...], tuple[pd.DataFrame, dict[str, int], str]] = {}

        def rows_of(label_files: Sequence[str]) -> tuple[pd.DataFrame, dict[str, int], str]:
            key = tuple(label_files)
            if key not in frames:
                kept, counts, _ = _training_frame(dataset, envelope, learning["exclude"], key)
                frames[key] = (kept, counts, rows_digest(kept))
            return frames[key]

        for variant, model_file in zip(variants, model_files, strict=True):
            formulation = variant.split("_K")[0]
            spec = FORMULATIONS[formulation]
            # The rows this variant was trained on (its split's positions refer to them).
            rows_with_imbalance = list(imbalance) if spec.soc_aware else []
            if formulation in learning["small_deviation_formulations"]:
                if small_deviations is None:
                    raise ValueError(
                        f"{variant} trained on the labels at small deviations "
                        "(learning.small_deviation_formulations), which the study was not given"
                    )
                rows_with_imbalance.append(small_deviations)
            kept, counts, digest = rows_of(rows_with_imbalance)
            _check_trained_rows(variant, model_file, counts, digest)
            controller = load_controller(model_file, backend="numpy")
            kept = add_input_columns(kept, controller.input_names)
            seed = int(variant.rsplit("_s", 1)[1])
            study = controller_study(
                kept,
                variant_split(kept, learning["split"], seed)["test"],
                controller,
                microgrid,
                limits=limits,
                tol_pu=fp_cfg["tol_pu"],
                max_iter=fp_cfg["max_iter"],
                fd_step_pu=fp_cfg["fd_step_pu"],
                starts=starts,
                delay_samples=delay,
            )
            studies[variant] = {"variant": variant, "K": steps, "rows": counts, **study}
            logger.info(
                "%s closed loop: %.1f %% converged from the band centre, loop gain median %s "
                "max %s; envelope labels: gain max %s; samples to settle with %d delay: max %s",
                variant,
                100 * study["fraction_converged"],
                study["loop_gain"]["median"],
                study["loop_gain"]["max"],
                study["loop_gain_at_envelope_labels"]["max"],
                delay,
                max(
                    (s["samples_to_settle"]["with_delay"]["max"] or 0.0)
                    for s in study["starts"].values()
                ),
            )
        paper = studies[variants[0]]
        summary = {**paper, "variants": {v: s for v, s in studies.items() if v != variants[0]}}
        paper_rows, _, _ = rows_of(())
        summary["split_comparison"] = split_comparison(
            variants[0], model_files[0], paper_rows, learning, microgrid
        )
        write_json_atomic(summary, out)
        run.log_metrics(flatten_metrics(summary, finite_only=True))
        run.log_artifact(out)
    return summary


def plot_ablation_k(*, ablation: str, hidden: int, out: str, job: Job) -> None:
    """Fit quality and physics-evaluated balancing against K (``hidden`` neurons)."""
    from nnems.figures import learning as learning_figures

    with job.tracked() as run:
        learning_figures.plot_ablation_k(pd.read_csv(ablation), hidden=hidden, out=out)
        run.log_artifact(out)


def plot_ablation_hidden(*, ablation: str, steps: int, out: str, job: Job) -> None:
    """Fit quality and physics-evaluated balancing against the hidden size (K = ``steps``)."""
    from nnems.figures import learning as learning_figures

    with job.tracked() as run:
        learning_figures.plot_ablation_hidden(pd.read_csv(ablation), steps=steps, out=out)
        run.log_artifact(out)


def certify_loop_gain(
    *,
    dataset: str,
    envelope: str | None = None,
    network: str,
    model_files: Sequence[str],
    variants: Sequence[str],
    learning: Mapping[str, Any],
    model: Mapping[str, Any],
    soc_deviation_pp: float,
    load_pu: Sequence[float],
    out_summary: str,
    out_cells: str,
    out_figure: str,
    job: Job,
) -> dict[str, Any]:
    """A sound bound of each central network's loop gain over its whole input box, beside the
    gain sampled in it (:func:`nnems.learning.certification.certify_controller`).

    The box (:func:`~nnems.learning.certification.controller_box`): ``P_pv_i`` up to the
    month's largest available PV, ``f`` over the OPF's band, ``SoC_dev_i`` within
    ``+-soc_deviation_pp``, ``P_load`` over ``load_pu`` times the rated load. The plant's
    sensitivities are measured at 64 envelope labels (``PlantSensitivity.measure``).
    """
    from nnems.figures.certification import plot_certified_regions
    from nnems.learning.certification import (
        PlantSensitivity,
        band_box,
        certify_controller,
        controller_box,
    )

    with job.tracked() as run:
        microgrid = Microgrid.from_config(model, network)
        month = pd.read_parquet(dataset)
        frame = combine_training_data(month, pd.read_parquet(envelope) if envelope else None)
        rows, _ = training_rows(frame, learning["exclude"])
        envelope_rows = rows[rows["source"] == "envelope"]
        chosen = envelope_rows if len(envelope_rows) else rows
        sample = chosen.sample(n=min(64, len(chosen)), random_state=int(learning["seeds"][0]))
        plant = PlantSensitivity.measure(microgrid, sample, learning["fixed_point"]["fd_step_pu"])
        rated = microgrid.network.total_rated_load_kw
        box = controller_box(
            month,
            n_dg=microgrid.n_dg,
            f_band=(model["opf"]["f_min_pu"], model["opf"]["f_max_pu"]),
            soc_deviation_pp=soc_deviation_pp,
            load_kw=(float(load_pu[0]) * rated, float(load_pu[1]) * rated),
        )
        results, tables, panels = {}, [], []
        for variant, model_file in zip(variants, model_files, strict=True):
            controller = load_controller(model_file, backend="numpy")
            entry, cells = certify_controller(
                controller.numpy, controller.input_names, band_box(box, controller.band), plant
            )
            results[variant] = entry
            if cells is None:
                continue
            tables.append(cells.assign(variant=variant))
            y_column = "SoC_dev_1" if "SoC_dev_1" in controller.input_names else "P_pv_2"
            panels.append((variant, cells, "P_pv_1", y_column))
            logger.info(
                "%s: certified |g| <= %.4f; contractive over %.1f %% of the box (unique fixed "
                "point over %.1f %%); sampled max %.4f",
                variant,
                entry["gain_abs_bound"],
                100 * entry["contractive_share"],
                100 * entry["unique_share"],
                entry["sampled_gain"]["max"],
            )
        summary = {"variants": results}
        write_json_atomic(summary, out_summary)
        cells_frame = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()
        cells_frame.attrs = {}
        with atomic_path(out_cells) as tmp:
            cells_frame.to_parquet(tmp)
        plot_certified_regions(
            panels, out=out_figure, units={"P_pv_1": "kW", "P_pv_2": "kW", "SoC_dev_1": "pp"}
        )
        run.log_metrics(flatten_metrics(summary, finite_only=True))
        for artefact in (out_summary, out_figure):
            run.log_artifact(artefact)
    return summary
