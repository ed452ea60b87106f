"""Tests of nnems.stages.inputs.build_profiles: what it tracks about its inputs."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from nnems.data.profiles import ImplausibleInputError
from nnems.pipeline.job import Job
from nnems.stages.inputs import build_profiles


class RecordedRun:
    """Stands in for a tracked run; keeps what the stage logs."""

    def __init__(self) -> None:
        self.metrics: dict[str, float] = {}
        self.tags: dict[str, str] = {}

    def log_metrics(self, metrics: dict[str, float]) -> None:
        self.metrics.update(metrics)

    def set_tags(self, tags: dict[str, Any]) -> None:
        self.tags.update({key: str(value) for key, value in tags.items()})

    def log_artifact(self, path: str) -> None:
        pass


class RecordingJob(Job):
    def __init__(self) -> None:
        super().__init__(rule="build_profiles")
        self.run = RecordedRun()

    @contextlib.contextmanager
    def tracked(self) -> Iterator[RecordedRun]:  # type: ignore[override]
        yield self.run


def run_stage(repo: Path, tmp_path: Path, config: dict, load: Path) -> RecordingJob:
    pv_fit = tmp_path / "pv_fit.json"
    pv_fit.write_text(json.dumps({"c1": 0.3072, "c2": -2.1944}))
    job = RecordingJob()
    build_profiles(
        irradiance=str(repo / config["profiles"]["irradiance"]["path"]),
        load=str(load),
        pv_fit=str(pv_fit),
        period=config["period"],
        profiles=config["profiles"],
        n_panels=config["pv"]["n_panels"],
        n_dg=3,
        seed=config["seed"],
        out=str(tmp_path / "profiles.parquet"),
        job=job,
    )
    return job


def mistyped_load(repo: Path, tmp_path: Path, config: dict) -> Path:
    text = (repo / config["profiles"]["load"]["path"]).read_text()
    line = next(row for row in text.splitlines() if row.startswith("2020-05-03T14:00"))
    path = tmp_path / "load.csv"
    path.write_text(text.replace(line, "2020-05-03T14:00:00+00:00,890.864"))
    return path


def test_accepted_implausible_load_is_a_metric_and_a_tag(
    repo: Path, tmp_path: Path, default_config: dict
) -> None:
    default_config["profiles"]["plausibility"]["accept"] = ["load"]
    load = mistyped_load(repo, tmp_path, default_config)
    job = run_stage(repo, tmp_path, default_config, load)
    assert job.run.metrics["implausible_accepted"] == 1
    assert job.run.metrics["repairs"] == 0
    tag = job.run.tags["implausible_accepted"]
    assert tag.startswith(f"{load}: accepted by profiles.plausibility.accept: load 890.864")
    # What acceptance means: the rescale keeps the typo's effect, on purpose.
    profiles = pd.read_parquet(tmp_path / "profiles.parquet")
    assert profiles["load_pu"].median() == pytest.approx(0.85, abs=1e-3)


def test_shipped_inputs_give_no_acceptance_tag(
    repo: Path, tmp_path: Path, default_config: dict
) -> None:
    load = repo / default_config["profiles"]["load"]["path"]
    job = run_stage(repo, tmp_path, default_config, load)
    assert job.run.metrics["implausible_accepted"] == 0
    assert "implausible_accepted" not in job.run.tags


def test_default_config_refuses_the_mistyped_load(
    repo: Path, tmp_path: Path, default_config: dict
) -> None:
    load = mistyped_load(repo, tmp_path, default_config)
    with pytest.raises(ImplausibleInputError, match="890.864 at 2020-05-03T14:00Z"):
        run_stage(repo, tmp_path, default_config, load)
    assert not (tmp_path / "profiles.parquet").exists()
