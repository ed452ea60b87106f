"""Check a finished scenario run: every stage's files, its labels against the exact power flow,
and its tracked runs.

    python scripts/check_scenario_run.py kerber_landnetz [--results results]

Exit status 1, naming each failed check, when:

- a K's OPF summary has a label outside the label check's tolerances (the month's labels are
  re-solved by the exact droop power flow and must agree, as the paper scenario's do), a step
  not solved to optimality, or a linearisation that did not converge;
- an envelope's labels are not all within the tolerances, or the labels with imbalance (the
  perturbed starts, the SoC-deviation envelope) are not;
- the ablation lacks a variant, the cases' or a month's summary (every start) is missing, a
  controller's month has a step whose power flow failed, the loop certificates or the
  comparison of the controllers are missing, or (where the months have other starts) the SoC
  droop's gain study is missing or one of its months has a step whose power flow failed;
- an exported model with a band input (``fn_lower``) computes, by the band rule it carries,
  another band than the labels it was trained on were solved with (every row of the month,
  the envelope and the labels with imbalance of its K);
- the MLflow store holds a run of the scenario that is not FINISHED.

.ci/run calls it after the second feeder's end-to-end run (config/run_kerber.yaml on two days).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def _load(path: Path, failures: list[str]) -> dict | None:
    if not path.is_file():
        failures.append(f"missing: {path}")
        return None
    return json.loads(path.read_text())


def check(run: str, results: Path) -> list[str]:
    """The failed checks of scenario ``run`` under ``results`` (empty: all passed)."""
    base = results / run
    failures: list[str] = []
    summaries = sorted(base.glob("opf/K*/summary.json"))
    if not summaries:
        failures.append(f"no OPF summary under {base}/opf")
    for path in summaries:
        summary = json.loads(path.read_text())
        label = summary["label_check"]
        if label["share_within_both"] < 1.0:
            failures.append(
                f"{path}: {100 * (1 - label['share_within_both']):.3f} % of the labels outside "
                f"{label['p_inv_tol_kW']} kW / {label['f_tol_pu']} p.u. of the exact power flow "
                f"(largest {label['p_inv_abs_err_kW']['max']:.3g} kW, "
                f"{label['f_abs_err_pu']['max']:.3g} p.u.)"
            )
        if summary["steps_not_optimal"]:
            failures.append(f"{path}: {summary['steps_not_optimal']} steps not optimal")
        if summary["linearisation"]["not_converged"]:
            failures.append(
                f"{path}: the linearisation did not converge at "
                f"{summary['linearisation']['not_converged']} steps"
            )
    for path in sorted(base.glob("opf/K*/envelope_summary.json")):
        envelope = json.loads(path.read_text())
        if envelope["label_within_tolerance_pct"] < 100.0:
            failures.append(
                f"{path}: {100 - envelope['label_within_tolerance_pct']:.3f} % of the envelope's "
                "labels outside the tolerances"
            )
    for path in sorted(base.glob("opf/K*/imbalance_summary.json")):
        imbalance = json.loads(path.read_text())
        parts = {"perturbed": imbalance["perturbed"]["labels"]}
        if imbalance["envelope_soc"]["labels"].get("points"):
            parts["envelope_soc"] = imbalance["envelope_soc"]["labels"]
        for name, labels in parts.items():
            if labels["label_within_tolerance_pct"] < 100.0:
                failures.append(
                    f"{path}: {100 - labels['label_within_tolerance_pct']:.3f} % of the {name} "
                    "labels outside the tolerances"
                )
    for path in sorted(base.glob("opf/K*/small_deviation_summary.json")):
        labels = json.loads(path.read_text())["labels"]
        if labels["label_within_tolerance_pct"] < 100.0:
            failures.append(
                f"{path}: {100 - labels['label_within_tolerance_pct']:.3f} % of the labels at "
                "small deviations outside the tolerances"
            )
    for name in ("models/loop_certificates_K*.json", "sim/controller_comparison.csv"):
        if not list(base.glob(name)):
            failures.append(f"missing: {base / name}")
    if list(base.glob("sim/month/start-*")):
        study = _load(base / "sim/soc_droop_gain_study.json", failures)
        for start, entry in (study or {}).get("starts", {}).items():
            for row in entry["gains"]:
                if row["power_flow_failed_steps"]:
                    failures.append(
                        f"SoC droop gain study from {start}: the power flow failed at "
                        f"{row['power_flow_failed_steps']} steps at k = {row['k_soc_pu_per_pct']:g}"
                    )
    ablation = base / "models/ablation.csv"
    if ablation.is_file():
        table = pd.read_csv(ablation)
        if table["phys_pf_failed"].sum():
            failures.append(
                f"{ablation}: the power flow failed for {table['phys_pf_failed'].sum()} rows"
            )
    else:
        failures.append(f"missing: {ablation}")
    failures += _band_rule_failures(base)
    _load(base / "sim/cases_summary.json", failures)
    folders = [base / "sim/month", *sorted((base / "sim/month").glob("start-*"))]
    for folder in folders:
        month = _load(folder / "summary.json", failures)
        if month is None:
            continue
        for name in month["controllers"]:
            frame = pd.read_parquet(folder / f"{name}.parquet")
            if "pf_failed" in frame and frame["pf_failed"].fillna(False).astype(bool).any():
                failures.append(f"{folder.name} {name}: the power flow failed at some steps")
    failures += _tracking_failures(run, results)
    return failures


def _band_rule_failures(base: Path) -> list[str]:
    """Every model with an fn_lower input against the bands its K's labels were solved with:
    the closed loop computes the input by the model's rule, so the two must agree exactly."""
    from nnems.learning.export import load_controller
    from nnems.learning.formulations import band_lower_pu

    failures = []
    # Every variant of a formulation carries the same rule: each rule is checked against each
    # label file once (json of the rule as the key), and each file is read once.
    labels_of: dict[Path, pd.DataFrame] = {}
    wrong_of: dict[tuple[Path, str], int] = {}
    for model_file in sorted(base.glob("models/*/model.pt")):
        controller = load_controller(model_file)
        if controller.band is None:
            continue
        rule = controller.band
        k = int(rule["steps"])
        for name in ("dataset", "envelope", "envelope_soc", "envelope_soc_small", "perturbed"):
            labels_file = base / f"opf/K{k}/{name}.parquet"
            if not labels_file.is_file():
                continue
            if labels_file not in labels_of:
                labels_of[labels_file] = pd.read_parquet(
                    labels_file, columns=["load_pu", "fn_lower"]
                )
            labels = labels_of[labels_file]
            key = (labels_file, json.dumps(dict(rule), sort_keys=True))
            if key not in wrong_of:
                computed = np.array([band_lower_pu(load, rule) for load in labels["load_pu"]])
                wrong_of[key] = int((computed != labels["fn_lower"].to_numpy()).sum())
            wrong = wrong_of[key]
            if wrong:
                failures.append(
                    f"{model_file}: its band rule gives another fn_lower than the labels in "
                    f"{wrong} of {len(labels)} rows of {labels_file}"
                )
    return failures


def _tracking_failures(run: str, results: Path) -> list[str]:
    parent = results / run / "tracking/parent_run.json"
    if not parent.is_file():
        return [f"missing: {parent}"]
    identity = json.loads(parent.read_text())
    if not identity.get("enabled"):
        return []
    from mlflow.tracking import MlflowClient

    client = MlflowClient(identity["tracking_uri"])
    runs = client.search_runs(
        [identity["experiment_id"]], filter_string=f"tags.scenario = '{run}'", max_results=5000
    )
    bad = [r for r in runs if r.info.status != "FINISHED"]
    failures = [
        f"MLflow run {r.info.run_name} ({r.info.run_id}) is {r.info.status}" for r in bad[:10]
    ]
    if not runs:
        failures.append(f"no MLflow run of scenario {run}")
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--results", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    failures = check(args.run, args.results)
    for failure in failures:
        print(f"FAILED: {failure}", file=sys.stderr)
    if not failures:
        print(f"{args.run}: every check passed")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
