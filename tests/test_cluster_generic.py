"""The cluster path without a cluster: Snakemake's generic cluster executor, grouped OPF days.

``profiles/cluster-generic`` submits every job through a local stand-in for a scheduler
(``submit.sh`` runs the job script in the background), with the grouping and resources of
``profiles/slurm``. A run through it must give the local run's dataset, with the OPF days
submitted as group jobs. ``scripts/slurm_integration.sh`` proves the same on a real SLURM.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess

import pandas as pd
import pytest
import yaml
from checkout import SMALL, SNAKEMAKE, clean_checkout

TARGET = "results/paper/opf/K20/dataset.parquet"


def _checker(repo):
    spec = importlib.util.spec_from_file_location("check", repo / "scripts/check_cluster_run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _start(workdir, *args, days_per_job):
    small = {**SMALL, "run": {"opf_days_per_job": days_per_job}}
    (workdir / "small.yaml").write_text(yaml.safe_dump(small))
    return subprocess.Popen(
        [SNAKEMAKE, *args, TARGET, "--configfile", "small.yaml"],
        cwd=workdir,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _submitted_jobs(workdir):
    """The properties of every job script submit.sh received."""
    scripts = sorted((workdir / ".snakemake/local-cluster").glob("*.sh"))
    properties = []
    for script in scripts:
        line = next(x for x in script.read_text().splitlines() if x.startswith("# properties"))
        properties.append(json.loads(line.split("=", 1)[1]))
    return properties


@pytest.mark.slow
def test_opf_days_as_group_jobs_through_the_generic_cluster_executor(repo, tmp_path):
    cluster, local = tmp_path / "cluster", tmp_path / "local"
    for workdir in (cluster, local):
        workdir.mkdir()
        clean_checkout(repo, workdir)
    shutil.copytree(repo / "profiles", cluster / "profiles")
    # Both at once: the cluster run spends much of its time waiting on status polls. The
    # cluster solves a job per day, the local run both days in one job: the labels must not
    # depend on how the days are split into jobs.
    runs = {
        "cluster": _start(
            cluster, "--workflow-profile", "profiles/cluster-generic", days_per_job=1
        ),
        "local": _start(local, "-c1", days_per_job=16),
    }
    logs = {}
    for name, process in runs.items():
        try:
            logs[name], _ = process.communicate(timeout=300)
        finally:
            process.kill()
        assert process.returncode == 0, f"{name} run failed:\n{logs[name][-3000:]}"

    dataset = pd.read_parquet(cluster / TARGET)
    assert len(dataset) == 2 * 288
    assert (dataset["status"] == "optimal").all()
    checker = _checker(repo)
    # The cluster solves day 2 from the plan's start and shifts it, the local job from day 1's
    # end: the same optimum, equal to rounding (a few 1e-12 kW), not bit for bit.
    assert checker.compare_datasets(cluster / TARGET, local / TARGET, atol=1e-9) == []

    # The two days went out as one group job of the profile's size, not as two jobs.
    assert "Submitted group job" in logs["cluster"]
    submitted = _submitted_jobs(cluster)
    groups = [p for p in submitted if p["type"] == "group"]
    assert len(groups) == 1
    assert groups[0]["groupid"] == "opf_days"
    assert sorted(groups[0]["output"]) == [
        "results/paper/opf/K20/days/2020-05-01_2020-05-01.parquet",
        "results/paper/opf/K20/days/2020-05-02_2020-05-02.parquet",
    ]
    assert (local / "results/paper/opf/K20/days/2020-05-01_2020-05-02.parquet").exists()
    assert groups[0]["threads"] == 2  # both days side by side, capped at the profile's cores
    assert groups[0]["resources"]["mem_mb"] == 2 * 600
    assert not [p for p in submitted if p.get("rule") == "solve_opf_days"]
