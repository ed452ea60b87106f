"""Experiment tracking: parent and child runs, FAILED on error, off and unreachable stores."""

from __future__ import annotations

import json

import pytest
from mlflow.tracking import MlflowClient

from nnems.stages.job import Job
from nnems.tracking import (
    PARENT_RUN_TAG,
    TrackingSettings,
    TrackingUnavailable,
    flatten_metrics,
    flatten_params,
    start_parent_run,
    tracked_run,
)

CONFIG = {"seed": 7, "battery": {"capacity_ah": 4500.0}}


def settings(tmp_path, **changes) -> TrackingSettings:
    values = {
        "enabled": True,
        "tracking_uri": f"sqlite:///{tmp_path}/mlflow.db",
        "artifact_root": str(tmp_path / "artifacts"),
        "experiment": "test",
        "on_unreachable": "error",
    }
    values.update(changes)
    return TrackingSettings(**values)


@pytest.fixture
def parent(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out = tmp_path / "parent_run.json"
    identity = start_parent_run(
        settings=settings(tmp_path), scenario="paper", scenario_config=CONFIG, out=str(out)
    )
    return out, identity, MlflowClient(identity["tracking_uri"])


def test_parent_run_is_created_once_with_the_scenario_config(parent):
    out, identity, client = parent
    run = client.get_run(identity["parent_run_id"])
    assert run.info.run_name == "paper"
    assert run.data.params["battery.capacity_ah"] == "4500.0"
    assert run.data.tags["scenario"] == "paper"
    assert json.loads(out.read_text())["parent_run_id"] == identity["parent_run_id"]


def test_child_run_carries_params_tags_and_metrics(parent, tmp_path):
    out, identity, client = parent
    artefact = tmp_path / "summary.json"
    artefact.write_text("{}")
    with tracked_run(
        parent=out,
        rule="summarise_opf",
        wildcards={"run": "paper", "steps": "20"},
        params={"model": {"opf": {"f_min_pu": 0.98}}},
        config_hash="abc",
        seed=7,
    ) as run:
        run.log_metrics({"p_bat_kW.max": 14.4})
        run.log_artifact(artefact)
    child = client.get_run(run.run_id)
    assert child.info.status == "FINISHED"
    assert child.data.tags[PARENT_RUN_TAG] == identity["parent_run_id"]
    for tag in (
        "rule",
        "wildcards",
        "scenario",
        "config_hash",
        "git_commit",
        "src_hash",
        "lock_hash",
        "seed",
    ):
        assert tag in child.data.tags
    assert child.data.tags["seed"] == "7"
    assert child.data.params["model.opf.f_min_pu"] == "0.98"
    assert child.data.metrics["p_bat_kW.max"] == 14.4
    assert [f.path for f in client.list_artifacts(run.run_id)] == ["summary.json"]


def test_a_failing_job_ends_its_run_failed(parent):
    out, _, client = parent
    with pytest.raises(ZeroDivisionError):
        with tracked_run(
            parent=out, rule="boom", wildcards={"run": "paper"}, params={}, config_hash="x"
        ) as run:
            1 / 0  # noqa: B018 - the failure under test
    assert client.get_run(run.run_id).info.status == "FAILED"


def test_tracking_off_writes_a_disabled_parent_and_no_run(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out = tmp_path / "parent_run.json"
    start_parent_run(
        settings=settings(tmp_path, enabled=False),
        scenario="paper",
        scenario_config=CONFIG,
        out=str(out),
    )
    assert json.loads(out.read_text())["enabled"] is False
    job = Job(rule="fit_pv_panel", parent=str(out))
    with job.tracked() as run:
        run.log_metrics({"c1": 0.3})  # a no-op, not an error
    assert not run.active
    assert not (tmp_path / "mlflow.db").exists()


def test_unreachable_server_fails_before_any_job(tmp_path, monkeypatch):
    # Port 9 (discard) on loopback: nothing listens, the connection is refused at once.
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9")
    with pytest.raises(TrackingUnavailable, match=r"127\.0\.0\.1:9.*unreachable"):
        start_parent_run(
            settings=settings(tmp_path),
            scenario="paper",
            scenario_config=CONFIG,
            out=str(tmp_path / "parent_run.json"),
        )
    assert not (tmp_path / "parent_run.json").exists()


def test_unreachable_server_can_be_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9")
    out = tmp_path / "parent_run.json"
    start_parent_run(
        settings=settings(tmp_path, on_unreachable="warn"),
        scenario="paper",
        scenario_config=CONFIG,
        out=str(out),
    )
    identity = json.loads(out.read_text())
    assert identity["enabled"] is False
    assert "unreachable" in identity["disabled_reason"]


def test_nested_params_flatten_to_dotted_keys():
    assert flatten_params({"a": {"b": 1, "c": [1, 2]}, "d": "x"}) == {
        "a.b": "1",
        "a.c": "[1, 2]",
        "d": "x",
    }


def test_flatten_metrics_keeps_numbers_only():
    import numpy as np

    summary = {
        "a": {"b": 1.5, "c": True, "d": "text", "e": [1, 2]},
        "n": np.int64(3),
        "x": float("nan"),
    }
    assert flatten_metrics(summary).keys() == {"a.b", "n", "x"}
    assert flatten_metrics(summary, finite_only=True) == {"a.b": 1.5, "n": 3}
    assert flatten_metrics({"k": 2}, "run.") == {"run.k": 2}
