"""The tracking relay: the jobs' store operations carried out by one process, with the same
records and the same failures as a job that logs itself.

The first tests are test_tracking's, collected again here with a relay answering every job
(the autouse fixture checks that it did): what they assert of the store holds through the
relay. The tests after them are the relay's own."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import pytest
from test_tracking import (  # noqa: F401 - collected again, and their fixture, under a relay
    _parent,
    parent,
    test_a_corrupt_store_fails_each_job_naming_the_store_and_the_problem,
    test_a_corrupt_store_under_warn_runs_the_job_untracked,
    test_a_failing_job_ends_its_run_failed,
    test_a_logged_model_lands_in_the_runs_experiment_under_the_artifact_root,
    test_a_read_only_store_fails_the_job_under_error,
    test_a_read_only_store_under_warn_runs_the_job_untracked,
    test_a_rerun_after_sigkill_ends_the_stale_run_killed_and_spares_other_jobs,
    test_a_store_that_breaks_during_a_job_under_warn_stops_tracking_it,
    test_an_interrupted_job_ends_killed_and_its_pending_model_failed,
    test_child_run_carries_params_tags_and_metrics,
    test_each_logged_model_lists_its_own_metrics_only,
    test_sigterm_ends_the_run_killed_with_the_conventional_status,
)

from nnems.pipeline import tracking_relay
from nnems.pipeline.tracking import TrackingUnavailable, tracked_run
from nnems.pipeline.tracking_relay import ENV_SOCKET, RelayFailed


@pytest.fixture(autouse=True)
def relay(request, tmp_path_factory, monkeypatch):
    """A relay serving in a thread of this process; the jobs (this process and its
    subprocesses) find it through the environment. Tests named test_relay_* get none."""
    if request.node.name.startswith("test_relay_"):
        monkeypatch.delenv(ENV_SOCKET, raising=False)
        yield None
        return
    path = str(tmp_path_factory.mktemp("relay") / "r.sock")
    thread = threading.Thread(target=tracking_relay.serve, args=(path,), daemon=True)
    thread.start()
    _wait_for(path)
    monkeypatch.setenv(ENV_SOCKET, path)
    yield path
    served = tracking_relay._control(path, "stop", timeout_s=60)
    thread.join(timeout=60)
    assert served > 0, "the relay answered none of the test's store operations"


def _wait_for(path: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not os.path.exists(path):
        assert time.monotonic() < deadline, f"no relay at {path}"
        time.sleep(0.01)


# A job in a fresh interpreter: what it imports is its own.
FRESH_JOB = """
import sys
from nnems.pipeline.tracking import tracked_run

with tracked_run(parent=sys.argv[1], rule="plot_pv_fit", wildcards={"run": "paper"},
                 params={"dpi": 150}, config_hash="x") as run:
    run.log_metrics({"rmse_w": 1.5})
    run.set_tags({"figure": "fig_pv_fit.png"})
print(run.run_id, "mlflow" in sys.modules, "sqlalchemy" in sys.modules)
"""


def _run_fresh_job(parent_file) -> list[str]:
    """FRESH_JOB under ``parent_file``: its run id and whether it imported MLflow and
    SQLAlchemy."""
    return subprocess.run(
        [sys.executable, "-c", FRESH_JOB, str(parent_file)],
        capture_output=True,
        text=True,
        check=True,
        env=os.environ.copy(),
    ).stdout.split()


def test_a_job_that_reaches_the_relay_does_not_import_mlflow(parent):  # noqa: F811
    out, identity, client = parent
    run_id, imported_mlflow, imported_sqlalchemy = _run_fresh_job(out)
    assert (imported_mlflow, imported_sqlalchemy) == ("False", "False")
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["dpi"] == "150"
    assert run.data.metrics["rmse_w"] == 1.5
    assert run.data.tags["figure"] == "fig_pv_fit.png"


def test_relay_absent_the_job_logs_itself(tmp_path, monkeypatch):
    # The variable names a socket nobody listens at (a job on another host than the relay).
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv(ENV_SOCKET, str(tmp_path / "nobody.sock"))
    out, identity = _parent(tmp_path)
    with tracked_run(
        parent=out, rule="summarise_opf", wildcards={"run": "paper"}, params={}, config_hash="x"
    ) as run:
        run.log_metrics({"x": 2.0})
    from mlflow.tracking import MlflowClient

    logged = MlflowClient(identity["tracking_uri"]).get_run(run.run_id)
    assert logged.info.status == "FINISHED" and logged.data.metrics == {"x": 2.0}


def test_relay_that_takes_a_request_and_stops_fails_it_by_name(tmp_path, monkeypatch):
    # It may have carried the request out (a run created twice, say): not retried, an error
    # of the tracking that the job's on_unreachable policy handles.
    path = str(tmp_path / "dying.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(1)

    def take_and_close():
        connection, _ = server.accept()
        connection.recv(16)
        connection.close()

    thread = threading.Thread(target=take_and_close, daemon=True)
    thread.start()
    monkeypatch.setenv(ENV_SOCKET, path)
    with pytest.raises(RelayFailed, match=r"dying\.sock took log_batch and gave no answer"):
        tracking_relay.request("log_batch", {"uri": "sqlite:///x.db", "run_id": "r"})
    assert issubclass(RelayFailed, TrackingUnavailable)
    thread.join(timeout=10)
    server.close()


def test_relay_names_a_failing_operation_without_stopping(tmp_path, monkeypatch):
    path = str(tmp_path / "r.sock")
    thread = threading.Thread(target=tracking_relay.serve, args=(path,), daemon=True)
    thread.start()
    _wait_for(path)
    monkeypatch.setenv(ENV_SOCKET, path)
    with pytest.raises(RuntimeError, match="client_call failed: ValueError: not a run's write"):
        tracking_relay.request(
            "client_call",
            {"uri": "sqlite:///x.db", "run_id": "r", "method": "delete_run", "args": ()},
        )
    assert tracking_relay._control(path, "ping", timeout_s=10) == 1  # still serving
    tracking_relay._control(path, "stop", timeout_s=10)
    thread.join(timeout=10)


def test_relay_started_for_a_workflow_stops_when_asked_or_when_the_workflow_ends(
    tmp_path, monkeypatch
):
    monkeypatch.delenv(ENV_SOCKET, raising=False)
    path = tracking_relay.start(tmp_path / "relay.log")
    assert os.environ[ENV_SOCKET] == path
    assert tracking_relay.stop() == 0
    assert ENV_SOCKET not in os.environ and not os.path.exists(path)
    # The next invocation's relay appends to the log: the first one's lines stay.
    tracking_relay.start(tmp_path / "relay.log")
    assert tracking_relay.stop() == 0
    log = (tmp_path / "relay.log").read_text()
    assert log.count("listening at") == 2 and log.count("stops after 0 requests") == 2
    # A workflow killed without its onerror handler: the relay notices its parent has gone.
    workflow = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    path = tracking_relay.start(tmp_path / "relay2.log", parent_pid=workflow.pid)
    monkeypatch.delenv(ENV_SOCKET)
    workflow.send_signal(signal.SIGKILL)
    workflow.wait(timeout=10)
    deadline = time.monotonic() + 30
    while os.path.exists(path):
        assert time.monotonic() < deadline, "the relay outlived its workflow"
        time.sleep(0.1)
    assert "has gone; the relay stops" in (tmp_path / "relay2.log").read_text()


def test_relay_that_cannot_start_is_named_at_once(tmp_path, monkeypatch):
    # The Snakefile logs this as a warning, and the jobs open their own clients.
    monkeypatch.delenv(ENV_SOCKET, raising=False)
    monkeypatch.setattr(tracking_relay.sys, "executable", "/bin/false")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where start() makes its folder
    started = time.monotonic()
    with pytest.raises(RuntimeError, match=r"exited with status 1 at its start \(see .*r\.log\)"):
        tracking_relay.start(tmp_path / "r.log", timeout_s=60)
    assert time.monotonic() - started < 30  # not the whole timeout
    assert ENV_SOCKET not in os.environ
    assert not list(tmp_path.glob("nnems-relay-*"))  # its folder removed


def test_relay_opens_its_stores_before_any_job_asks_and_serves_on_past_one_that_fails(
    tmp_path, monkeypatch
):
    # The workflow's onstart names the invocation's stores: the relay opens them while the
    # first jobs start, so that their first requests do not wait for MLflow's import. A store
    # that does not open is logged and left to the jobs' requests, which name it.
    monkeypatch.delenv(ENV_SOCKET, raising=False)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out, identity = _parent(tmp_path)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "mlflow.db").write_bytes(b"this is no SQLite database\n" * 200)
    broken_uri = f"sqlite:///{broken}/mlflow.db"
    # Not created by the relay: the workflow's parent run creates a store, under its lock.
    unborn = tmp_path / "unborn" / "mlflow.db"
    unborn.parent.mkdir()
    unborn_uri = f"sqlite:///{unborn}"
    log = tmp_path / "relay.log"
    path = tracking_relay.start(log, warm_stores=[unborn_uri, identity["tracking_uri"], broken_uri])
    try:
        deadline = time.monotonic() + 120
        while "did not open" not in log.read_text():
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        text = log.read_text()
        assert f"Opened the store {identity['tracking_uri']} in" in text
        assert f"The store {broken_uri} did not open at the relay's start" in text
        assert "database is corrupt" in text
        assert f"The store {unborn_uri} does not exist yet" in text and not unborn.exists()
        # Opened on the workflow's ping alone: no job's request has been served yet.
        assert tracking_relay._control(path, "ping", timeout_s=10) == 0
        printed = _run_fresh_job(out)
        assert printed[1:] == ["False", "False"]  # logged through the relay
    finally:
        served = tracking_relay.stop()
    assert served > 0
    from mlflow.tracking import MlflowClient

    assert MlflowClient(identity["tracking_uri"]).get_run(printed[0]).info.status == "FINISHED"


def test_relay_whose_mlflow_does_not_import_at_its_start_still_serves(tmp_path, monkeypatch):
    # A broken MLflow is the first request's error, named to its job, as before the warm-up;
    # the warm-up only logs it and the relay answers on.
    monkeypatch.delenv(ENV_SOCKET, raising=False)
    fake = tmp_path / "site" / "mlflow"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('this MLflow is broken')\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(fake.parent), *sys.path]))
    log = tmp_path / "relay.log"
    path = tracking_relay.start(log, warm_stores=[f"sqlite:///{tmp_path}/mlflow.db"])
    try:
        deadline = time.monotonic() + 60
        while "did not import" not in log.read_text():
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        assert "this MLflow is broken" in log.read_text()
        assert tracking_relay._control(path, "ping", timeout_s=10) == 0
    finally:
        assert tracking_relay.stop() == 0
