"""Experiment tracking: parent and child runs, FAILED on error, off and unreachable stores."""

from __future__ import annotations

import json
import os

import pytest
from mlflow.tracking import MlflowClient

from nnems.pipeline.job import Job
from nnems.pipeline.tracking import (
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


def test_a_sweep_scenario_is_tagged_with_its_sweep_and_whole_point(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    point = {"opf.penalties": {"shedding_per_kw": 50.0, "curtailment_per_kw": 2.0}}
    identity = start_parent_run(
        settings=settings(tmp_path),
        scenario="sw-penalties2.0_50.0",
        scenario_config=CONFIG,
        out=str(tmp_path / "parent_run.json"),
        sweep={"name": "sw", "point": point},
    )
    run = MlflowClient(identity["tracking_uri"]).get_run(identity["parent_run_id"])
    assert run.data.tags["sweep"] == "sw"
    assert json.loads(run.data.tags["sweep_point"]) == point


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


# --- logged models ------------------------------------------------------------------------


def _torchscript_model(path):
    """A small TorchScript network and an input/output example with named columns."""
    import pandas as pd
    import torch

    torch.manual_seed(0)
    torch.jit.script(torch.nn.Linear(2, 1)).save(str(path))
    inputs = pd.DataFrame({"p_pv_pu": [0.5, 0.7], "load_pu": [1.0, 1.2]}, dtype="float32")
    outputs = pd.DataFrame({"f_n_pu": [0.99, 1.0]}, dtype="float32")
    return inputs, outputs


def test_a_logged_model_lands_in_the_runs_experiment_under_the_artifact_root(
    parent, tmp_path, monkeypatch
):
    import mlflow

    monkeypatch.chdir(tmp_path)  # where MLflow's default ./mlruns would appear
    out, identity, client = parent
    frames = _torchscript_model(tmp_path / "model.pt")
    with tracked_run(
        parent=out, rule="train_models", wildcards={"run": "paper"}, params={}, config_hash="x"
    ) as run:
        uri = run.log_model(tmp_path / "model.pt", name="central_K20", signature_frames=frames)
    model = client.get_logged_model(uri.removeprefix("models:/"))
    assert model.experiment_id == identity["experiment_id"]
    assert model.experiment_id == client.get_run(run.run_id).info.experiment_id
    assert model.source_run_id == run.run_id
    assert str(model.status) == "READY"
    root = (tmp_path / "artifacts").resolve()
    assert model.artifact_location == f"{root.as_uri()}/models/{model.model_id}/artifacts"
    files = root / "models" / model.model_id / "artifacts"
    assert (files / "MLmodel").is_file()
    assert any(files.rglob("*.pth")) or any(files.rglob("data/*"))
    assert not (tmp_path / "mlruns").exists()
    # Logging a model leaves no store behind for the rest of the process (nor subprocesses).
    assert "MLFLOW_TRACKING_URI" not in os.environ
    mlflow.set_tracking_uri(identity["tracking_uri"])
    assert not client.search_logged_models(experiment_ids=["0"])  # nothing in "Default"
    mlflow.set_tracking_uri(None)


def test_each_logged_model_lists_its_own_metrics_only(parent, tmp_path, monkeypatch):
    # The order train_models logs in: every model, then each model's metrics with its id.
    # MLflow links a run's unlinked metrics to each model it logs; metrics logged first would
    # make the second model list the first one's too.
    monkeypatch.chdir(tmp_path)
    out, _, client = parent
    frames = _torchscript_model(tmp_path / "model.pt")
    with tracked_run(
        parent=out, rule="train_models", wildcards={"run": "paper"}, params={}, config_hash="x"
    ) as run:
        uris = {
            name: run.log_model(tmp_path / "model.pt", name=name, signature_frames=frames)
            for name in ("h5_s0", "h10_s0")
        }
        for name, uri in uris.items():
            mse = 0.5 if name == "h5_s0" else 0.25
            run.log_metrics({f"{name}.test.mse": mse}, model_id=uri.removeprefix("models:/"))
    for name, uri in uris.items():
        model = client.get_logged_model(uri.removeprefix("models:/"))
        assert {m.key for m in model.metrics} == {f"{name}.test.mse"}
    assert client.get_run(run.run_id).data.metrics == {
        "h5_s0.test.mse": 0.5,
        "h10_s0.test.mse": 0.25,
    }


# --- killed jobs ----------------------------------------------------------------------------

# A job that opens its tracked run through the public API, says so, and blocks until killed.
BLOCKING_JOB = """
import os, sys, time
from pathlib import Path
from nnems.pipeline.tracking import tracked_run

parent, day, ready = sys.argv[1:4]
with tracked_run(
    parent=parent,
    rule="solve_opf_days",
    wildcards={"run": "paper", "steps": "20", "first": day, "last": day},
    params={"day": day},
    config_hash="x",
) as run:
    Path(ready + ".tmp").write_text(run.run_id)
    os.replace(ready + ".tmp", ready)
    while True:
        time.sleep(0.05)
"""


def _start_blocking_job(out, day, tmp_path):
    """Start the blocking job for ``day``; return the process and its run id once open."""
    import subprocess
    import sys
    import time

    ready = tmp_path / f"ready-{day}"
    process = subprocess.Popen(
        [sys.executable, "-c", BLOCKING_JOB, str(out), day, str(ready)],
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not ready.exists():
        if process.poll() is not None:
            pytest.fail(f"the job exited early ({process.returncode}): {process.stderr.read()}")
        if time.monotonic() > deadline:
            process.kill()
            pytest.fail("the job did not open its run within 120 s")
        time.sleep(0.05)
    return process, ready.read_text()


def _job_run(out, day):
    return tracked_run(
        parent=out,
        rule="solve_opf_days",
        wildcards={"run": "paper", "steps": "20", "first": day, "last": day},
        params={"day": day},
        config_hash="x",
    )


def test_sigterm_ends_the_run_killed_with_the_conventional_status(parent, tmp_path):
    import signal

    out, _, client = parent
    process, run_id = _start_blocking_job(out, "2020-05-01", tmp_path)
    assert client.get_run(run_id).info.status == "RUNNING"
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 128 + signal.SIGTERM
    run = client.get_run(run_id)
    assert run.info.status == "KILLED"
    assert run.info.end_time is not None


def test_a_rerun_after_sigkill_ends_the_stale_run_killed_and_spares_other_jobs(parent, tmp_path):
    import signal

    out, _, client = parent
    killed, stale_id = _start_blocking_job(out, "2020-05-01", tmp_path)
    running, running_id = _start_blocking_job(out, "2020-05-02", tmp_path)
    try:
        killed.kill()  # SIGKILL: no handler runs, the run stays RUNNING
        killed.wait(timeout=60)
        assert client.get_run(stale_id).info.status == "RUNNING"
        with _job_run(out, "2020-05-01") as rerun:
            pass
        # The same job's stale run ends KILLED and is named by the run that replaces it.
        stale = client.get_run(stale_id)
        assert stale.info.status == "KILLED"
        assert stale.data.tags["replaced_by_run_id"] == rerun.run_id
        replacement = client.get_run(rerun.run_id)
        assert replacement.info.status == "FINISHED"
        assert replacement.data.tags["replaces_run_id"] == stale_id
        # The other day (same rule, other wildcards) is a job running now: left alone.
        assert client.get_run(running_id).info.status == "RUNNING"
        assert "replaces_run_id" not in client.get_run(running_id).data.tags
    finally:
        running.send_signal(signal.SIGTERM)
        running.wait(timeout=60)
    assert client.get_run(running_id).info.status == "KILLED"


def test_an_interrupted_job_ends_killed_and_its_pending_model_failed(parent):
    out, identity, client = parent
    with pytest.raises(KeyboardInterrupt):
        with tracked_run(
            parent=out, rule="train_models", wildcards={"run": "paper"}, params={}, config_hash="x"
        ) as run:
            # A model whose upload the interrupt cut short stays PENDING in MLflow.
            pending = client.create_logged_model(
                experiment_id=identity["experiment_id"], name="central", source_run_id=run.run_id
            )
            raise KeyboardInterrupt
    assert client.get_run(run.run_id).info.status == "KILLED"
    assert str(client.get_logged_model(pending.model_id).status) == "FAILED"


# --- broken stores ------------------------------------------------------------------------


def _parent(tmp_path, **changes):
    out = tmp_path / "parent_run.json"
    identity = start_parent_run(
        settings=settings(tmp_path, **changes),
        scenario="paper",
        scenario_config=CONFIG,
        out=str(out),
    )
    return out, identity


def _corrupt(database):
    database.write_bytes(b"this is no SQLite database\n" * 200)


def test_a_corrupt_store_fails_each_job_naming_the_store_and_the_problem(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, identity = _parent(tmp_path)
    _corrupt(tmp_path / "mlflow.db")
    log = tmp_path / "job.log"
    job = Job(rule="summarise_opf", wildcards={"run": "paper"}, parent=str(out), log=str(log))
    with pytest.raises(TrackingUnavailable) as raised:
        with job.tracked():
            pytest.fail("the job body must not run on a corrupt store under 'error'")
    message = str(raised.value)
    assert identity["tracking_uri"] in message
    assert "database is corrupt (file is not a database)" in message
    assert raised.value.__cause__ is None  # no chained SQLite traceback
    text = log.read_text()
    assert "database is corrupt (file is not a database)" in text
    assert "Traceback" not in text


def test_a_corrupt_store_under_warn_runs_the_job_untracked(tmp_path, monkeypatch, caplog):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, identity = _parent(tmp_path, on_unreachable="warn")
    assert json.loads(out.read_text())["on_unreachable"] == "warn"
    _corrupt(tmp_path / "mlflow.db")
    result = tmp_path / "summary.json"
    with caplog.at_level("WARNING", logger="nnems.pipeline.tracking"):
        with tracked_run(
            parent=out, rule="summarise_opf", wildcards={"run": "paper"}, params={}, config_hash="x"
        ) as run:
            result.write_text("{}")
            run.log_metrics({"x": 1.0})  # a no-op
    assert not run.active
    assert result.read_text() == "{}"
    assert "database is corrupt (file is not a database)" in caplog.text
    assert identity["tracking_uri"] in caplog.text


def test_a_store_that_breaks_during_a_job_under_warn_stops_tracking_it(
    tmp_path, monkeypatch, caplog
):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, _ = _parent(tmp_path, on_unreachable="warn")
    with caplog.at_level("WARNING", logger="nnems.pipeline.tracking"):
        with tracked_run(
            parent=out, rule="summarise_opf", wildcards={"run": "paper"}, params={}, config_hash="x"
        ) as run:
            assert run.active
            _corrupt(tmp_path / "mlflow.db")
            run.log_metrics({"x": 1.0})
            (tmp_path / "summary.json").write_text("{}")
    assert not run.active
    assert (tmp_path / "summary.json").exists()
    assert "database is corrupt" in caplog.text


def _use_read_only_store(monkeypatch, database):
    """Point MLflow at ``database`` through SQLite's read-only open, which refuses writes even
    to root, unlike a chmod. MLflow creates the parent folders of the path after
    ``sqlite:///`` as written, so ``file:/...`` becomes a folder in the working directory:
    the test's own."""
    monkeypatch.chdir(database.parent)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///file:{database}?mode=ro&uri=true")


def test_a_read_only_store_fails_the_job_under_error(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, _ = _parent(tmp_path)
    _use_read_only_store(monkeypatch, tmp_path / "mlflow.db")
    with pytest.raises(TrackingUnavailable, match=r"mode=ro.*is unusable: read-only \(attempt"):
        with tracked_run(
            parent=out, rule="summarise_opf", wildcards={"run": "paper"}, params={}, config_hash="x"
        ):
            pytest.fail("the job body must not run on a read-only store under 'error'")


def test_a_read_only_store_under_warn_runs_the_job_untracked(tmp_path, monkeypatch, caplog):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, _ = _parent(tmp_path, on_unreachable="warn")
    _use_read_only_store(monkeypatch, tmp_path / "mlflow.db")
    with caplog.at_level("WARNING", logger="nnems.pipeline.tracking"):
        with tracked_run(
            parent=out, rule="summarise_opf", wildcards={"run": "paper"}, params={}, config_hash="x"
        ) as run:
            (tmp_path / "summary.json").write_text("{}")
    assert not run.active
    assert (tmp_path / "summary.json").exists()
    assert "read-only (attempt to write a readonly database)" in caplog.text


def test_start_tracking_on_a_read_only_store_under_warn_turns_tracking_off(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    _parent(tmp_path)  # the database exists
    _use_read_only_store(monkeypatch, tmp_path / "mlflow.db")
    out = tmp_path / "second_parent.json"
    start_parent_run(
        settings=settings(tmp_path, on_unreachable="warn"),
        scenario="paper",
        scenario_config=CONFIG,
        out=str(out),
    )
    identity = json.loads(out.read_text())
    assert identity["enabled"] is False
    assert "read-only" in identity["disabled_reason"]


def test_a_store_made_read_only_with_chmod_fails_the_job(tmp_path, monkeypatch):
    import os

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, _ = _parent(tmp_path)
    database = tmp_path / "mlflow.db"
    database.chmod(0o444)
    try:
        if os.access(database, os.W_OK):
            pytest.skip(
                "running as root, whom chmod does not stop writing; "
                "the read-only URI tests cover a read-only store"
            )
        with pytest.raises(TrackingUnavailable, match=r"is unusable: read-only"):
            with tracked_run(
                parent=out,
                rule="summarise_opf",
                wildcards={"run": "paper"},
                params={},
                config_hash="x",
            ):
                pass
    finally:
        database.chmod(0o644)


# --- moving the store -----------------------------------------------------------------------

# A scenario tracked with the default, relative store locations, in its own process (MLflow
# caches stores by URI, and the relative URI must mean the new place in this test's process).
TRACKED_SCENARIO = """
import json, sys
import pandas as pd, torch
from nnems.pipeline.tracking import TrackingSettings, start_parent_run, tracked_run

settings = TrackingSettings(
    enabled=True,
    tracking_uri="sqlite:///results/mlflow/mlflow.db",
    artifact_root="results/mlflow/artifacts",
    experiment="nnems",
)
start_parent_run(
    settings=settings, scenario="paper", scenario_config={"seed": 1},
    out="results/paper/tracking/parent_run.json",
)
torch.manual_seed(0)
torch.jit.script(torch.nn.Linear(2, 1)).save("model.pt")
frames = (pd.DataFrame({"a": [0.5], "b": [1.0]}), pd.DataFrame({"y": [0.1]}))
with tracked_run(
    parent="results/paper/tracking/parent_run.json", rule="summarise_opf",
    wildcards={"run": "paper"}, params={}, config_hash="x",
) as run:
    run.log_artifact(sys.argv[1])
    model_uri = run.log_model("model.pt", name="central", signature_frames=frames)
print(json.dumps({"run_id": run.run_id, "model_uri": model_uri}))
"""


def test_a_moved_store_is_refused_then_repointed_by_one_command(repo, tmp_path, monkeypatch):
    import shutil
    import subprocess
    import sys

    import mlflow
    import mlflow.pytorch
    import torch

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    old, new = tmp_path / "clone", tmp_path / "laptop"
    old.mkdir()
    new.mkdir()
    summary = old / "summary.json"
    summary.write_bytes(b'{"p_bat_kW": 14.4}\n')
    made = subprocess.run(
        [sys.executable, "-c", TRACKED_SCENARIO, str(summary)],
        cwd=old,
        capture_output=True,
        text=True,
    )
    assert made.returncode == 0, made.stderr[-3000:]
    ids = json.loads(made.stdout.strip().splitlines()[-1])
    # Move results/ away: nothing may be read from the old place afterwards.
    shutil.copytree(old / "results", new / "results")
    shutil.rmtree(old / "results")
    monkeypatch.chdir(new)

    parent = "results/paper/tracking/parent_run.json"
    with pytest.raises(TrackingUnavailable, match=r"repoint_mlflow_store\.py"):
        with tracked_run(
            parent=parent,
            rule="summarise_opf",
            wildcards={"run": "paper"},
            params={},
            config_hash="x",
        ):
            pytest.fail("a job must not log into the old place of a moved store")

    command = [sys.executable, str(repo / "scripts/repoint_mlflow_store.py"), "results/"]
    repointed = subprocess.run(command, cwd=new, capture_output=True, text=True)
    assert repointed.returncode == 0, repointed.stderr[-3000:]

    uri = "sqlite:///results/mlflow/mlflow.db"
    client = MlflowClient(uri)
    root = (new / "results/mlflow/artifacts").resolve().as_uri()
    assert client.get_experiment_by_name("nnems").artifact_location == root
    assert client.get_run(ids["run_id"]).info.artifact_uri.startswith(root + "/")
    downloaded = client.download_artifacts(ids["run_id"], "summary.json", str(tmp_path))
    assert open(downloaded, "rb").read() == summary.read_bytes()
    model = client.get_logged_model(ids["model_uri"].removeprefix("models:/"))
    assert model.artifact_location.startswith(root + "/")
    mlflow.set_tracking_uri(uri)
    loaded = mlflow.pytorch.load_model(ids["model_uri"])
    scripted = torch.jit.load(str(old / "model.pt"))
    probe = torch.tensor([[0.5, 1.0]])
    assert torch.equal(loaded(probe), scripted(probe))
    # No trace of the old place in the database, and new jobs log into the new one.
    # (MLflow's own "Default" experiment points at ./mlruns of the old clone, not at
    # results/; nothing of the pipeline is in it.)
    leftovers = [
        line for line in sqlite3_dump(new / "results/mlflow/mlflow.db") if str(old) in line
    ]
    assert all("VALUES(0,'Default'" in line for line in leftovers), leftovers
    with tracked_run(
        parent=parent,
        rule="summarise_opf",
        wildcards={"run": "paper"},
        params={},
        config_hash="x",
    ) as run:
        run.log_artifact(summary)
    assert (new / "results/mlflow/artifacts" / run.run_id / "artifacts/summary.json").exists()


def sqlite3_dump(database):
    import sqlite3

    connection = sqlite3.connect(database)
    try:
        return list(connection.iterdump())
    finally:
        connection.close()


def test_a_parent_run_opened_with_other_settings_is_named(tmp_path, monkeypatch):
    from nnems.pipeline.tracking import parent_run_mismatch

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    now = settings(tmp_path)
    recorded = {
        "enabled": True,
        "tracking_uri": now.tracking_uri,
        "artifact_root": now.artifact_root,
        "on_unreachable": "error",
    }
    assert parent_run_mismatch(now, recorded) == []
    moved = {**recorded, "tracking_uri": "http://old-server:5000"}
    assert parent_run_mismatch(now, moved) == [
        f"tracking URI http://old-server:5000 -> {now.tracking_uri}"
    ]
    assert parent_run_mismatch(settings(tmp_path, enabled=False), recorded) == [
        "enabled True -> False"
    ]
    # A parent that tracking had to switch off (an unreachable store under "warn") is not
    # a change of enabled; the environment's URI wins over the configured one.
    off = {**recorded, "enabled": False, "disabled_reason": "unreachable"}
    assert parent_run_mismatch(now, off) == []
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://server:5000")
    assert parent_run_mismatch(now, recorded) == [
        f"tracking URI {now.tracking_uri} -> http://server:5000"
    ]


def test_the_workflow_refuses_a_stale_parent_run_before_any_job(repo, tmp_path):
    from checkout import clean_checkout, snakemake

    workdir = clean_checkout(repo, tmp_path)
    parent = workdir / "results/paper/tracking/parent_run.json"
    parent.parent.mkdir(parents=True)
    parent.write_text(
        json.dumps(
            {
                "enabled": True,
                "tracking_uri": "sqlite:///elsewhere.db",
                "on_unreachable": "error",
                "artifact_root": "results/mlflow/artifacts",
                "scenario": "paper",
            }
        )  # fmt: skip
    )
    result = snakemake(workdir, "-n", "all")
    assert result.returncode != 0
    output = result.stdout + result.stderr  # Snakemake prints a parse error on stdout
    assert "parent_run.json was opened with other settings" in output
    assert "sqlite:///elsewhere.db -> sqlite:///results/mlflow/mlflow.db" in output
