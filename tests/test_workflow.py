"""The Snakemake workflow: the DAG parses and plans, config errors stop it, a small run works.

Each test copies the workflow (not the results) into a fresh directory, so that it sees what a
clean clone sees and never touches ``results/`` of the working tree.
"""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest
import yaml
from checkout import clean_checkout, snakemake

from nnems.pipeline.sweeps import estimate_jobs


def job_counts(output: str) -> dict[str, int]:
    table = output.split("Job stats:", 1)[1].split("\n\n", 1)[0]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", table, re.MULTILINE)}


def test_dry_run_plans_every_stage(repo, tmp_path):
    workdir = clean_checkout(repo, tmp_path)
    result = snakemake(workdir, "-n", "all")
    assert result.returncode == 0, result.stderr + result.stdout
    counts = job_counts(result.stdout)
    config = yaml.safe_load((repo / "config.yaml").read_text())
    n_k = len(config["opf"]["fn_band"]["steps"])
    # The month's 31 days in jobs of run.opf_days_per_job = 16: two a K.
    assert config["run"]["opf_days_per_job"] == 16
    assert counts["solve_opf_days"] == 2 * n_k
    assert counts["assemble_opf_dataset"] == n_k
    for rule in ("start_tracking", "fit_pv_panel", "build_profiles", "build_network"):
        assert counts[rule] == 1
    # The sweeps' job estimate counts every job but the shared inputs (and the target all).
    shared = counts["fit_pv_panel"] + counts["build_profiles"] + counts["build_network"]
    assert estimate_jobs(config, n_days=31) == counts["total"] - counts["all"] - shared


def test_only_the_listed_formulations_train_on_the_small_deviation_labels(repo, tmp_path):
    workdir = clean_checkout(repo, tmp_path)
    jobs = {}
    for formulation in ("central-soc", "central-load"):
        target = f"results/paper/models/ablation/{formulation}_K20.csv"
        result = snakemake(workdir, "-n", target)
        assert result.returncode == 0, result.stderr + result.stdout
        jobs[formulation] = job_counts(result.stdout)
    assert jobs["central-soc"]["solve_opf_small_deviations"] == 1
    assert "solve_opf_small_deviations" not in jobs["central-load"]
    # With no formulation listed, nothing asks for them.
    override = workdir / "none.yaml"
    override.write_text("learning:\n  small_deviation_formulations: []\n")
    result = snakemake(workdir, "-n", "all", "--configfile", str(override))
    assert result.returncode == 0, result.stderr + result.stdout
    assert "solve_opf_small_deviations" not in job_counts(result.stdout)
    assert job_counts(result.stdout)["solve_opf_imbalance"] >= 1


def _rule_inputs(workdir, target: str, rule: str) -> set[str]:
    """The rules whose outputs ``rule`` reads, from Snakemake's rule graph of ``target``."""
    result = snakemake(workdir, "--rulegraph", "--forceall", target)
    assert result.returncode == 0, result.stderr + result.stdout
    names = dict(re.findall(r'^\s*(\d+)\[label = "(\w+)"', result.stdout, re.MULTILINE))
    edges = re.findall(r"^\s*(\d+) -> (\d+)$", result.stdout, re.MULTILINE)
    return {names[a] for a, b in edges if names[b] == rule}


def test_the_loop_gain_bound_waits_only_for_what_it_reads(repo, tmp_path):
    """The certificate reads the models, the month and the envelope; the labels with imbalance
    are read by the fixed-point study (its SoC-aware variants' rows), not by the bound."""
    workdir = clean_checkout(repo, tmp_path)
    certify = _rule_inputs(workdir, "results/paper/models/loop_certificates_K20.json",
                           "certify_loop_gain")  # fmt: skip
    assert {"train_models", "assemble_opf_dataset", "solve_opf_envelope"} <= certify
    assert not certify & {"solve_opf_imbalance", "solve_opf_small_deviations"}
    study = _rule_inputs(workdir, "results/paper/models/fixed_point_K20.json", "find_fixed_point")
    assert {"solve_opf_imbalance", "solve_opf_small_deviations"} <= study


def test_invalid_config_stops_the_run_naming_the_key(repo, tmp_path):
    workdir = clean_checkout(repo, tmp_path)
    override = workdir / "bad.yaml"
    override.write_text("battery:\n  capacity_ah: -1.0\n")
    result = snakemake(workdir, "-n", "all", "--configfile", str(override))
    assert result.returncode != 0
    assert "battery.capacity_ah" in result.stdout + result.stderr


@pytest.mark.slow
def test_two_days_run_end_to_end(repo, tmp_path):
    """Inputs and the OPF stage for two days and two band counts, tracked in MLflow."""
    workdir = clean_checkout(repo, tmp_path)
    override = workdir / "small.yaml"
    override.write_text(
        yaml.safe_dump(
            {
                "period": {
                    "start": "2020-05-01T00:00:00+00:00",
                    "end": "2020-05-03T00:00:00+00:00",
                },
                "opf": {
                    "fn_band": {"steps": [1, 20]},
                    "envelope": {"samples": 32},
                    "imbalance": {
                        "days": 1,
                        "envelope": {"samples": 16},
                        "small_deviations": {"samples": 16},
                        "study": {"v_max_pu": [1.0], "capacity_ah": []},
                    },
                },
                "figures": {"opf_steps": [20]},
            }
        )
    )
    result = snakemake(workdir, "-c2", "opf", "--configfile", str(override))
    assert result.returncode == 0, result.stderr[-3000:]
    dataset = pd.read_parquet(workdir / "results/paper/opf/K20/dataset.parquet")
    assert len(dataset) == 2 * 288
    assert (dataset["status"] == "optimal").all()
    summary = json.loads((workdir / "results/paper/opf/K20/summary.json").read_text())
    assert summary["label_check"]["share_within_both"] >= 0.99
    assert (workdir / "results/paper/figures/fig_opf_month_K20.png").stat().st_size > 10_000
    envelope = json.loads((workdir / "results/paper/opf/K20/envelope_summary.json").read_text())
    assert envelope["points"] == 32
    assert envelope["label_within_tolerance_pct"] == 100.0
    # Every tracked job logged a child run of the scenario's parent.
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{workdir}/results/mlflow/mlflow.db")
    experiment = client.get_experiment_by_name("nnems")
    runs = client.search_runs([experiment.experiment_id])
    rules = {r.data.tags.get("rule") for r in runs}
    assert {
        "start_tracking",
        "fit_pv_panel",
        "build_profiles",
        "summarise_opf",
        "solve_opf_envelope",
    } <= rules
    assert all(r.info.status == "FINISHED" for r in runs)
