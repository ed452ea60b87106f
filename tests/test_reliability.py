"""Reliability of the pipeline: determinism, interruption, failures leave no finished output.

The OPF datasets carry one wall-clock column, ``solve_time_s`` (issue 3 asks for it); it is the
only thing two runs may differ in, so every comparison here drops it (and the timing fields of
the summaries) and requires everything else to be identical, bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from checkout import SMALL as SMALL_RUN
from checkout import SNAKEMAKE, clean_checkout, snakemake

pytestmark = pytest.mark.slow

# A job per day, so that a run can be killed between the days' jobs (the default puts the
# two days in one job).
SMALL = {**SMALL_RUN, "tracking": {"enabled": False}, "run": {"opf_days_per_job": 1}}
DATASET = "results/paper/opf/K20/dataset.parquet"
SUMMARY = "results/paper/opf/K20/summary.json"
TIMING_COLUMNS = ["solve_time_s"]


def small_checkout(repo: Path, where: Path, **changes) -> tuple[Path, Path]:
    where.mkdir()
    workdir = clean_checkout(repo, where)
    override = workdir / "small.yaml"
    config = {**SMALL, **changes}
    override.write_text(yaml.safe_dump(config))
    return workdir, override


def content_hash(path: Path) -> str:
    """Hash of a dataset's values with the wall-clock columns dropped."""
    frame = pd.read_parquet(path).drop(columns=TIMING_COLUMNS)
    return hashlib.sha256(pd.util.hash_pandas_object(frame, index=False).values).hexdigest()


def summary_without_timing(path: Path) -> dict:
    summary = json.loads(path.read_text())
    summary.pop("solve_time_s")
    return summary


@pytest.fixture(scope="module")
def reference_run(repo, tmp_path_factory) -> Path:
    """One uninterrupted run of the small scenario, the reference of the tests below."""
    workdir, override = small_checkout(repo, tmp_path_factory.mktemp("runs") / "reference")
    result = snakemake(workdir, "-c2", DATASET, SUMMARY, "--configfile", str(override))
    assert result.returncode == 0, result.stderr[-2000:]
    return workdir


def test_two_runs_give_identical_profiles_datasets_and_metrics(repo, tmp_path, reference_run):
    second, override = small_checkout(repo, tmp_path / "second")
    result = snakemake(second, "-c2", DATASET, SUMMARY, "--configfile", str(override))
    assert result.returncode == 0, result.stderr[-2000:]
    for name in (
        "results/paper/profiles/profiles_5min.parquet",
        "results/paper/opf/day_starts.json",
    ):
        assert (reference_run / name).read_bytes() == (second / name).read_bytes(), name
    assert content_hash(reference_run / DATASET) == content_hash(second / DATASET)
    assert summary_without_timing(reference_run / SUMMARY) == summary_without_timing(
        second / SUMMARY
    )


def test_killed_during_the_days_a_rerun_gives_the_same_dataset(repo, tmp_path, reference_run):
    workdir, override = small_checkout(repo, tmp_path / "killed")
    process = subprocess.Popen(
        [SNAKEMAKE, "-c1", DATASET, "--configfile", str(override)],
        cwd=workdir,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    days = workdir / "results/paper/opf/K20/days"
    deadline = time.monotonic() + 300
    # Kill as soon as the first day is done and the second is being solved.
    while not (days.exists() and any(days.glob("*.parquet"))):
        assert process.poll() is None, "snakemake ended before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert not (workdir / DATASET).exists()
    # No declared output is half-written: every day file present is a complete table.
    for day in days.glob("*.parquet"):
        assert len(pd.read_parquet(day)) == 288

    assert snakemake(workdir, "--unlock", "--configfile", str(override)).returncode == 0
    rerun = snakemake(workdir, "-c2", DATASET, "--rerun-incomplete", "--configfile", str(override))
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert content_hash(workdir / DATASET) == content_hash(reference_run / DATASET)


def test_a_failing_day_leaves_no_dataset(repo, tmp_path):
    # No voltage reaches V_n = 1 under a 0.97 ceiling: every day fails at its first step.
    workdir, override = small_checkout(
        repo, tmp_path / "failing", opf={**SMALL["opf"], "v_max_pu": 0.97}
    )
    result = snakemake(workdir, "-c2", DATASET, "--configfile", str(override))
    assert result.returncode != 0
    logs = " ".join(p.read_text() for p in (workdir / "results/paper/logs").rglob("*.log"))
    assert "step 0" in logs and "voltage_limits" in logs
    assert not (workdir / DATASET).exists()
    assert not list((workdir / "results/paper/opf/K20").rglob("*.parquet"))
    leftovers = [p for p in (workdir / "results").rglob(".*.tmp*")]
    assert leftovers == []
