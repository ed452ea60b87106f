"""Experiment tracking: MLflow as an index over the files the pipeline writes.

The files that rules write are the truth; MLflow indexes them. One parent run per scenario is
created by the upstream local rule ``start_tracking``, which writes its identity to
``results/{run}/tracking/parent_run.json``; every rule that produces metrics or artefacts opens
a child run of it with :func:`tracked_run`. With tracking switched off (or unreachable under
``on_unreachable: warn``) the same code runs against a no-op run and writes the same files.

The default store is an embedded SQLite database. SQLite allows one writer at a time, so every
write to a ``sqlite:`` store is serialised with a file lock beside the database: jobs compute
in parallel and only their short logging bursts queue.

Every job checks the store again when it opens its run: a corrupt, read-only, unreachable or
moved store gives :class:`TrackingUnavailable` naming the store and the problem, or, under
``tracking.on_unreachable: warn`` (recorded in the parent's identity), a warning and an
untracked job. A run ends FAILED when its job fails and KILLED on SIGTERM; a run that a
SIGKILL left RUNNING ends KILLED when the same job starts again. A store moved with
``results/`` is re-pointed by :func:`repoint_store` (``scripts/repoint_mlflow_store.py``).

What a job writes goes through :func:`store_operation`, carried out by the invocation's
tracking relay where one answers (:mod:`nnems.pipeline.tracking_relay`: one process holds the
MLflow client for all the jobs, so that none imports MLflow), in the job itself otherwise.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import logging
import os
import signal
import sqlite3
import subprocess
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

PARENT_RUN_TAG = "mlflow.parentRunId"
REPLACES_TAG = "replaces_run_id"
REPLACED_BY_TAG = "replaced_by_run_id"
MAX_PARAM_LENGTH = 6000  # MLflow's limit on a parameter value


class TrackingUnavailable(RuntimeError):
    """The tracking store cannot be reached."""


@dataclass(frozen=True)
class TrackingSettings:
    """The ``tracking`` section of the configuration."""

    enabled: bool
    tracking_uri: str
    artifact_root: str
    experiment: str
    on_unreachable: str = "error"
    # One process holds the MLflow client for the jobs of an invocation (tracking_relay).
    relay: bool = True

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> TrackingSettings:
        return cls(**section)

    @property
    def resolved_uri(self) -> str:
        """The store's URI: ``MLFLOW_TRACKING_URI`` wins over the configuration."""
        return os.environ.get("MLFLOW_TRACKING_URI") or self.tracking_uri


# --- provenance ---------------------------------------------------------------------------


def _sha256_of_files(paths: list[Path], root: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def source_hash(root: str | Path = ".") -> str:
    """Hash of the package source: Snakemake does not rerun a rule when ``src/`` changes."""
    root = Path(root)
    files = [p for p in (root / "src").rglob("*.py") if "__pycache__" not in p.parts]
    return _sha256_of_files(files, root) if files else "unknown"


def lock_hash(root: str | Path = ".") -> str:
    """Hash of ``environment.lock`` (the exact software environment)."""
    path = Path(root) / "environment.lock"
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else "unknown"


def git_commit(root: str | Path = ".") -> str:
    """The checked-out commit, suffixed ``-dirty`` when tracked files differ from it."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{commit}-dirty" if dirty else commit


def provenance_tags(
    *,
    rule: str,
    scenario: str,
    config_hash: str,
    seed: int | None,
    wildcards: Mapping[str, str] | None = None,
    root: str | Path = ".",
) -> dict[str, str]:
    """The tags every run carries: what ran, on which inputs, with which code and software."""
    return {
        "rule": rule,
        "scenario": scenario,
        "wildcards": json.dumps(dict(wildcards or {}), sort_keys=True),
        "config_hash": config_hash,
        "git_commit": git_commit(root),
        "src_hash": source_hash(root),
        "lock_hash": lock_hash(root),
        "seed": "none" if seed is None else str(seed),
    }


def is_number(value: Any) -> bool:
    """A real number MLflow can log as a metric (python or numpy), not a bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def flatten_metrics(
    data: Mapping[str, Any], prefix: str = "", *, finite_only: bool = False
) -> dict[str, float]:
    """The numbers of a nested summary as MLflow metrics ``a.b.c -> value``.

    Strings, lists and bools are left out; with ``finite_only`` NaN and infinities too.
    """
    flat: dict[str, float] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_metrics(value, f"{name}.", finite_only=finite_only))
        elif is_number(value) and (not finite_only or np.isfinite(value)):
            flat[name] = value
    return flat


def flatten_params(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Flatten nested parameters to MLflow's flat ``a.b.c -> str`` form."""
    flat: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, prefix=f"{name}."))
        else:
            text = json.dumps(value, default=str) if not isinstance(value, str) else value
            flat[name] = text[:MAX_PARAM_LENGTH]
    return flat


# --- the store ---------------------------------------------------------------------------

STORE_ADVICE = (
    "Fix the store (start the server, move a corrupt database aside, make a read-only store "
    "writable, re-point a moved one), fix MLFLOW_TRACKING_URI or tracking.tracking_uri, or set "
    "tracking.on_unreachable: warn (files are still written) or tracking.enabled: false."
)
REPOINT_COMMAND = "python scripts/repoint_mlflow_store.py"


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, ``None`` for any other store.

    Also for SQLite's URI form, e.g. ``sqlite:///file:/abs/mlflow.db?mode=ro&uri=true``.
    """
    if not uri.startswith("sqlite:///"):
        return None
    path = uri.removeprefix("sqlite:///").split("?", 1)[0]
    return Path(path.removeprefix("file:"))


@contextlib.contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    """Serialise writers of an SQLite store; a server store needs no lock."""
    db_path = sqlite_path(uri)
    if db_path is None:
        yield
        return
    db_path.parent.mkdir(parents=True, exist_ok=True)
    # Read access suffices for flock: an existing lock file can be locked in a read-only
    # directory, so a read-only store reports SQLite's own error, not one about the lock.
    handle = os.open(db_path.with_suffix(".lock"), os.O_RDONLY | os.O_CREAT, 0o666)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
    finally:
        os.close(handle)


def _client(uri: str):  # noqa: ANN202 - mlflow is imported lazily (slow import)
    # A server that does not answer must fail fast, not after minutes of retries.
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def _exception_chain(error: BaseException) -> Iterator[BaseException]:
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        yield current
        current = current.__cause__ or current.__context__


def describe_store_error(error: BaseException) -> str | None:
    """What is wrong with the tracking store, read from an exception MLflow raised.

    Returns
    -------
    str or None
        The problem in words with the underlying message, e.g. ``"database is corrupt (file
        is not a database)"``, ``"read-only (attempt to write a readonly database)"``,
        ``"unreachable (ConnectionError: ...)"``; ``None`` when nothing in the exception's chain
        is a failure of the store (a bug of the caller must not pass for an unusable store).
    """
    import requests

    for cause in _exception_chain(error):
        text = (str(cause).strip().splitlines() or [type(cause).__name__])[0]
        if isinstance(cause, sqlite3.Error):
            if "not a database" in text or "malformed" in text:
                return f"database is corrupt ({text})"
            if "readonly" in text or "read-only" in text:
                return f"read-only ({text})"
            if "unable to open" in text:
                return f"the database file cannot be opened ({text})"
            if "locked" in text:
                return f"database is locked ({text})"
            return f"database error ({type(cause).__name__}: {text})"
        connection_errors = (requests.ConnectionError, requests.Timeout, ConnectionError)
        if isinstance(cause, connection_errors):
            return f"unreachable ({type(cause).__name__}: {text})"
        if isinstance(cause, OSError) and cause.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            return f"read-only ({type(cause).__name__}: {cause})"
        if isinstance(cause, OSError) and cause.errno == errno.ENOSPC:
            return f"disk full ({cause})"
    return None


def _unusable(uri: str, problem: str) -> TrackingUnavailable:
    return TrackingUnavailable(
        f"MLflow tracking store {uri!r} is unusable: {problem}. {STORE_ADVICE}"
    )


@contextlib.contextmanager
def _using_store(uri: str, *, probe: bool = False) -> Iterator[None]:
    """Hold the store's write lock and turn failures of the store into a named error.

    An exception that :func:`describe_store_error` recognises becomes
    :class:`TrackingUnavailable` with the URI and the problem; with ``probe`` (a call made
    only to check the store) every exception does. Other exceptions propagate unchanged.
    """
    try:
        with _store_lock(uri):
            yield
    except TrackingUnavailable:
        raise
    except Exception as error:
        problem = describe_store_error(error)
        if problem is None and not probe:
            raise
        raise _unusable(uri, problem or f"{type(error).__name__}: {error}") from error


def check_reachable(uri: str) -> None:
    """Raise :class:`TrackingUnavailable` naming the URI and the problem when the store does
    not answer a read (unreachable server, corrupt or missing database)."""
    with _using_store(uri, probe=True):
        _client(uri).search_experiments(max_results=1)


def configured_artifact_location(artifact_root: str, uri: str) -> str | None:
    """The experiment's artefact location the configuration asks for, as a ``file:`` URI.

    ``None`` where the store decides: a tracking server keeps its own artefact store
    (``--serve-artifacts``; a local path would be a path on this machine, not on the
    server's), and a root given as a URI leaves the location to MLflow's default.
    """
    if "://" in artifact_root or uri.startswith(("http://", "https://")):
        return None
    return Path(artifact_root).resolve().as_uri()


def _check_artifact_location(experiment: Any, artifact_root: str | None, uri: str) -> None:
    """Refuse a store whose experiment keeps its artefacts elsewhere than configured.

    MLflow stores absolute artefact locations; after ``results/`` was copied or moved they
    still name the old place, where new artefacts would land (or fail to) unnoticed.
    """
    expected = configured_artifact_location(artifact_root, uri) if artifact_root else None
    if expected is None or experiment.artifact_location == expected:
        return
    database = sqlite_path(uri)
    command = (
        f"{REPOINT_COMMAND} --db {database} --artifact-root {artifact_root}"
        if database is not None
        else f"{REPOINT_COMMAND} (on the server's database)"
    )
    raise _unusable(
        uri,
        f"its experiment {experiment.name!r} keeps artefacts in {experiment.artifact_location}, "
        f"not in the configured {expected} (the store was moved or copied, or "
        f"tracking.artifact_root changed); re-point it with `{command}`",
    )


def _end_run(client: Any, run_id: str, status: str) -> None:
    """End a run with ``status``; its logged models still PENDING end FAILED."""
    from mlflow.entities import LoggedModelStatus

    experiment_id = client.get_run(run_id).info.experiment_id
    pending = client.search_logged_models(
        experiment_ids=[experiment_id],
        filter_string=f"source_run_id = '{run_id}' AND status = 'PENDING'",
    )
    for model in pending:
        client.finalize_logged_model(model.model_id, LoggedModelStatus.FAILED)
    client.set_terminated(run_id, status)


def end_stale_runs(client: Any, *, experiment_id: str, tags: Mapping[str, str]) -> list[str]:
    """End KILLED the runs of this job that a killed process left RUNNING.

    A job is its scenario, rule and wildcards (the tags ``scenario``, ``rule``,
    ``wildcards``). Snakemake never runs one job twice at once (both would write the same
    outputs), so a RUNNING run of the same job is one whose process died before it could
    end it (SIGKILL, a lost node). Runs of the same rule with other wildcards are other jobs,
    possibly running now, and are left alone.

    Returns
    -------
    list of str
        The ids of the runs ended.
    """
    identity = {key: tags[key] for key in ("scenario", "rule", "wildcards")}
    stale: list[str] = []
    token = None
    while True:
        # Only RUNNING runs are fetched (few: the jobs running now and the stale ones); the
        # tags are compared here, which needs no quoting of JSON in a filter string.
        page = client.search_runs(
            [experiment_id],
            filter_string="attributes.status = 'RUNNING'",
            max_results=1000,
            page_token=token,
        )
        stale += [
            run.info.run_id
            for run in page
            if all(run.data.tags.get(key) == value for key, value in identity.items())
        ]
        token = page.token
        if not token:
            break
    for run_id in stale:
        _end_run(client, run_id, "KILLED")
    return stale


def start_parent_run(
    *,
    settings: TrackingSettings,
    scenario: str,
    scenario_config: Mapping[str, Any],
    out: str,
    sweep: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Create the scenario's parent run and write its identity to ``out`` (JSON).

    Called once per scenario by the upstream local rule, so that the check for an unusable
    store happens before any long job starts. The identity records the store, the experiment,
    the parent run, the configured artefact root and the ``on_unreachable`` policy, which
    every job applies again when its own check of the store fails (:func:`tracked_run`).

    ``sweep`` (``nnems.pipeline.sweeps.sweep_points``: ``{"name": sweep, "point": {dotted key:
    value}}``) tags a sweep's scenario with its sweep and its whole point: a name capped for
    length no longer spells every value.
    """
    from nnems.pipeline.outputs import write_json_atomic

    uri = settings.resolved_uri
    identity: dict[str, Any] = {
        "enabled": False,
        "scenario": scenario,
        "tracking_uri": uri,
        "on_unreachable": settings.on_unreachable,
    }
    if settings.enabled:
        try:
            identity.update(
                _create_parent_run(
                    settings=settings,
                    uri=uri,
                    scenario=scenario,
                    scenario_config=scenario_config,
                    sweep=sweep,
                )
            )
        except TrackingUnavailable as error:
            if settings.on_unreachable == "error":
                # The rule's log must name the reason; the store's own traceback (SQLite,
                # HTTP) would only bury the message, which carries its cause.
                logger.error("%s", error)
                raise error from None
            logger.warning("%s Tracking is off for scenario %r.", error, scenario)
            identity["disabled_reason"] = str(error)
    write_json_atomic(identity, out)
    return identity


def parent_run_mismatch(settings: TrackingSettings, recorded: Mapping[str, Any]) -> list[str]:
    """How a scenario's recorded parent run (``tracking/parent_run.json``) differs from the
    tracking settings now; empty when it still applies.

    Snakemake reruns ``start_tracking`` only when its code changes, not when the settings do
    (its jobs read the parent run through an ``ancient`` input, and Snakemake 9 plans only
    that one job when an ``ancient`` input's producer must rerun, leaving the rest of the run
    for the next invocation: snakemake/snakemake#4166). So the workflow compares the settings
    with the recorded ones when it is parsed and refuses a mismatch by name, rather than
    logging into a store the configuration no longer names.
    """
    differences = []
    if not recorded.get("disabled_reason") and bool(recorded.get("enabled")) != settings.enabled:
        differences.append(f"enabled {recorded.get('enabled')} -> {settings.enabled}")
    if recorded.get("tracking_uri") != settings.resolved_uri:
        differences.append(
            f"tracking URI {recorded.get('tracking_uri')} -> {settings.resolved_uri}"
        )
    if recorded.get("on_unreachable") != settings.on_unreachable:
        differences.append(
            f"on_unreachable {recorded.get('on_unreachable')} -> {settings.on_unreachable}"
        )
    if (
        settings.enabled
        and recorded.get("enabled")
        and (recorded.get("artifact_root") != settings.artifact_root)
    ):
        differences.append(
            f"artifact root {recorded.get('artifact_root')} -> {settings.artifact_root}"
        )
    return differences


def _create_parent_run(
    *,
    settings: TrackingSettings,
    uri: str,
    scenario: str,
    scenario_config: Mapping[str, Any],
    sweep: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    from nnems.pipeline.config import config_hash

    check_reachable(uri)
    artifact_location = configured_artifact_location(settings.artifact_root, uri)
    with _using_store(uri):
        client = _client(uri)
        experiment = client.get_experiment_by_name(settings.experiment)
        if experiment is None:
            experiment_id = client.create_experiment(
                settings.experiment, artifact_location=artifact_location
            )
        else:
            _check_artifact_location(experiment, settings.artifact_root, uri)
            experiment_id = experiment.experiment_id
        tags = provenance_tags(
            rule="start_tracking",
            scenario=scenario,
            config_hash=config_hash(scenario_config),
            seed=scenario_config.get("seed"),
        )
        if sweep is not None:
            tags["sweep"] = str(sweep["name"])
            tags["sweep_point"] = json.dumps(sweep["point"], sort_keys=True, default=str)[
                :MAX_PARAM_LENGTH
            ]
        end_stale_runs(client, experiment_id=experiment_id, tags=tags)
        run = client.create_run(experiment_id, run_name=scenario, tags=tags)
        client.log_batch(run.info.run_id, params=_params(flatten_params(scenario_config)))
        # Children find their parent by tag, not by its status: end it now, so that a
        # scenario whose later jobs never run does not stay RUNNING forever.
        client.set_terminated(run.info.run_id, "FINISHED")
    return {
        "enabled": True,
        "experiment_id": experiment_id,
        "parent_run_id": run.info.run_id,
        # Jobs check the experiment's location against this root, resolved where they run.
        "artifact_root": settings.artifact_root if artifact_location else None,
    }


@contextlib.contextmanager
def _fluent_tracking_uri(uri: str) -> Iterator[None]:
    """MLflow's fluent API pointed at ``uri`` for the body only.

    ``mlflow.set_tracking_uri`` also exports ``MLFLOW_TRACKING_URI`` to the environment, which
    this module reads as an override of the configured store (and subprocesses inherit): left
    set, one logged model would silently redirect every later run of the process.
    """
    import mlflow

    env_before = os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(uri)
    try:
        yield
    finally:
        mlflow.set_tracking_uri(env_before)
        if env_before is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)


def _params(flat: Mapping[str, str]) -> list:
    from mlflow.entities import Param

    return [Param(k, v) for k, v in flat.items()]


# --- the store's operations -------------------------------------------------------------------
#
# Everything a job writes to the store goes through store_operation: plain data in (names,
# numbers, paths, frames), plain data out, MLflow's entities built inside. So the operations can
# run in the job itself or in the invocation's tracking relay (nnems.pipeline.tracking_relay),
# which holds one MLflow client for all the jobs: a job that reaches the relay never imports
# MLflow (about 2 s of every job's start, as much as a short job's work).


def _operation_log_batch(
    *, uri: str, run_id: str, params: list | None = None, metrics: list | None = None
) -> None:
    """``params`` as (key, value) pairs, ``metrics`` as (key, value, timestamp, step,
    model id) tuples."""
    from mlflow.entities import Metric

    with _using_store(uri):
        _client(uri).log_batch(
            run_id,
            params=_params(dict(params or ())),
            metrics=[
                Metric(k, v, timestamp, step, model_id=model_id)
                for k, v, timestamp, step, model_id in metrics or ()
            ],
        )


def _operation_client_call(*, uri: str, run_id: str, method: str, args: tuple) -> None:
    """``MlflowClient.<method>(run_id, *args)``: set_tag, log_artifact, log_artifacts."""
    if method not in ("set_tag", "log_artifact", "log_artifacts"):
        raise ValueError(f"not a run's write: MlflowClient.{method}")
    with _using_store(uri):
        getattr(_client(uri), method)(run_id, *args)


def _operation_end_run(*, uri: str, run_id: str, status: str) -> None:
    with _using_store(uri):
        _end_run(_client(uri), run_id, status)


def _operation_log_model(
    *,
    uri: str,
    run_id: str,
    torchscript_file: str,
    name: str,
    signature_frames: tuple[Any, Any],
    params: Mapping[str, Any],
) -> str:
    """:meth:`TrackedRun.log_model`'s work; returns the model's URI."""
    import warnings

    import mlflow
    import mlflow.pytorch
    import torch
    from mlflow.models import infer_signature

    signature = infer_signature(*signature_frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.load(torchscript_file, map_location="cpu")
    flat = flatten_params(params)
    quiet = logging.getLogger("mlflow.pytorch")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # the warning about pickle applies to eager models
    try:
        with _using_store(uri):
            client = _client(uri)
            run = client.get_run(run_id)
            model = client.create_logged_model(
                experiment_id=run.info.experiment_id,
                name=name,
                source_run_id=run_id,
                params={**flat, **run.data.params},
            )
            with _fluent_tracking_uri(uri):
                info = mlflow.pytorch.log_model(
                    scripted,
                    name=name,
                    signature=signature,
                    pip_requirements=[f"torch=={torch.__version__.split('+')[0]}"],
                    serialization_format="pickle",
                    model_id=model.model_id,
                    run_id=run_id,
                )
            return info.model_uri
    finally:
        quiet.setLevel(level)


def _operation_open_child_run(
    *, identity: Mapping[str, Any], uri: str, run_name: str, tags: dict[str, str]
) -> dict[str, Any]:
    """Check the store, end this job's stale runs, create its run (RUNNING); returns the
    run's id and the stale runs' ids."""
    experiment_id = identity["experiment_id"]
    with _using_store(uri, probe=True):
        experiment = _client(uri).get_experiment(experiment_id)
    if uri == identity["tracking_uri"]:  # the root is the one configured for this store
        _check_artifact_location(experiment, identity.get("artifact_root"), uri)
    with _using_store(uri):
        client = _client(uri)
        stale = end_stale_runs(client, experiment_id=experiment_id, tags=tags)
        if stale:
            tags = {**tags, REPLACES_TAG: ",".join(stale)}
        created = client.create_run(experiment_id, run_name=run_name, tags=tags)
        for run_id in stale:
            client.set_tag(run_id, REPLACED_BY_TAG, created.info.run_id)
    return {"run_id": created.info.run_id, "stale": stale}


STORE_OPERATIONS = {
    "open_child_run": _operation_open_child_run,
    "log_batch": _operation_log_batch,
    "client_call": _operation_client_call,
    "end_run": _operation_end_run,
    "log_model": _operation_log_model,
}


def store_operation(operation: str, /, **kwargs: Any) -> Any:
    """Run one of :data:`STORE_OPERATIONS`: in the invocation's tracking relay where one
    answers (``NNEMS_TRACKING_RELAY``), in this process otherwise.

    The store's failures are :class:`TrackingUnavailable` either way, with the same message.
    """
    from nnems.pipeline import tracking_relay

    answered, result = tracking_relay.request(operation, kwargs)
    if answered:
        return result
    return STORE_OPERATIONS[operation](**kwargs)


class TrackedRun:
    """A child run of the scenario's parent, or a no-op when tracking is off.

    ``on_unreachable`` applies to failures of the store while the job runs: ``"error"``
    raises :class:`TrackingUnavailable`; ``"warn"`` logs a warning and stops tracking this
    job, which still writes its files.
    """

    def __init__(self, uri: str | None, run_id: str | None, on_unreachable: str = "error") -> None:
        self.uri = uri
        self.run_id = run_id
        self.on_unreachable = on_unreachable

    @property
    def active(self) -> bool:
        return self.run_id is not None

    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        # The operations hold the store's lock and name its failures themselves.
        try:
            yield
        except TrackingUnavailable as error:
            if self.on_unreachable == "error":
                raise
            logger.warning(
                "%s Tracking of run %s stops here; the job still writes its files.",
                error,
                self.run_id,
            )
            self.run_id = None

    def _write(self, operation: str, **kwargs: Any) -> None:
        if not self.active:
            return
        with self._writing():
            store_operation(operation, uri=self.uri, run_id=self.run_id, **kwargs)

    def end(self, status: str) -> None:
        """End the run with ``status`` (FINISHED, FAILED, KILLED)."""
        self._write("end_run", status=status)

    def log_params(self, params: Mapping[str, Any]) -> None:
        flat = list(flatten_params(params).items())
        for start in range(0, len(flat), 100):  # MLflow takes at most 100 params per batch
            self._write("log_batch", params=flat[start : start + 100])

    def log_metrics(
        self, metrics: Mapping[str, float], step: int = 0, *, model_id: str | None = None
    ) -> None:
        """Log metrics to the run; with ``model_id`` (a model :meth:`log_model` logged in this
        run) they are also the logged model's metrics in MLflow's model view."""
        now = int(time.time() * 1000)
        batch = [(k, float(v), now, step, model_id) for k, v in metrics.items() if v is not None]
        for start in range(0, len(batch), 1000):
            self._write("log_batch", metrics=batch[start : start + 1000])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        for key, value in tags.items():
            self._write("client_call", method="set_tag", args=(key, str(value)[:MAX_PARAM_LENGTH]))

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        # Absolute: the relay that may carry it out works in its own directory.
        self._write(
            "client_call", method="log_artifact", args=(str(Path(path).resolve()), artifact_path)
        )

    def log_artifacts(self, directory: str | Path, artifact_path: str | None = None) -> None:
        self._write(
            "client_call",
            method="log_artifacts",
            args=(str(Path(directory).resolve()), artifact_path),
        )

    def log_model(
        self,
        torchscript_file: str | Path,
        *,
        name: str,
        signature_frames: tuple[Any, Any],
        params: Mapping[str, Any] | None = None,
    ) -> str | None:
        """Log a TorchScript model with its signature as an MLflow model of this run.

        The logged model belongs to the run's experiment and its files go under that
        experiment's artefact location (``models/<model id>/artifacts``). MLflow 3 would
        otherwise put a model in the *active* experiment, which a job never sets: experiment
        0, "Default", with its files in ``./mlruns``.

        Parameters
        ----------
        torchscript_file : path
            The exported model (the pipeline's file stays the truth; MLflow gets a copy).
        name : str
            The logged model's name (the variant).
        signature_frames : tuple of pandas.DataFrame
            An input and an output example with named columns, from which the signature
            (column names and types) is inferred.
        params : mapping, optional
            Parameters attached to the logged model (with the run's own parameters).

        Returns
        -------
        str or None
            The model's URI, ``models:/<model id>``; ``None`` when tracking is off.

        Notes
        -----
        MLflow links every metric the run holds at the model's step (0) and has not linked
        yet to the model it logs, and reads the history of every metric of the run to find
        them. A job that logs several models therefore logs them before their metrics, and
        each model's own metrics with ``log_metrics(..., model_id=...)``: otherwise each model
        would list the metrics of every variant logged before it, at a cost that grows with
        their number.
        """
        if not self.active:
            return None
        with self._writing():
            return store_operation(
                "log_model",
                uri=self.uri,
                run_id=self.run_id,
                torchscript_file=str(Path(torchscript_file).resolve()),
                name=name,
                signature_frames=signature_frames,
                params=dict(params or {}),
            )
        return None  # the store failed under on_unreachable: warn


# --- the job's run ----------------------------------------------------------------------------


class JobTerminated(SystemExit):
    """SIGTERM reached a job with an open run (``scancel``, a SLURM time limit, Snakemake).

    A :class:`SystemExit` with the conventional status 128 + 15, so that ``finally`` blocks
    run (temporary files are removed) and the process exits as a terminated one.
    """


def _raise_terminated(signum: int, frame: Any) -> None:
    # A second SIGTERM must not interrupt ending the run; SIGKILL still can.
    signal.signal(signum, signal.SIG_IGN)
    raise JobTerminated(128 + signum)


def _install_termination_handler() -> Any:
    """Make SIGTERM raise :class:`JobTerminated`; return the handler it replaces."""
    if threading.current_thread() is not threading.main_thread():
        return None  # Python delivers signals to the main thread only
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _raise_terminated)
    return signal.SIG_DFL if previous is None else previous


def _restore_termination_handler(previous: Any) -> None:
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def _open_child_run(
    *, identity: Mapping[str, Any], uri: str, run_name: str, tags: dict[str, str]
) -> TrackedRun:
    """Check the store, end this job's stale runs and create its run (RUNNING)."""
    opened = store_operation(
        "open_child_run", identity=identity, uri=uri, run_name=run_name, tags=tags
    )
    for run_id in opened["stale"]:
        logger.warning(
            "Run %s of %s was left RUNNING by a killed job; it ends KILLED, replaced by run %s.",
            run_id,
            run_name,
            opened["run_id"],
        )
    return TrackedRun(uri, opened["run_id"], identity.get("on_unreachable", "error"))


@contextlib.contextmanager
def tracked_run(
    *,
    parent: str | Path,
    rule: str,
    wildcards: Mapping[str, str],
    params: Mapping[str, Any],
    config_hash: str,
    seed: int | None = None,
) -> Iterator[TrackedRun]:
    """Open a child run of the scenario's parent run for one job.

    The store is checked first (it answers, holds the experiment, keeps the artefacts where
    configured); when it fails, the parent's ``on_unreachable`` decides: ``error`` raises
    :class:`TrackingUnavailable` naming the store and the problem, ``warn`` logs it and the
    job runs untracked. Runs of the same job (scenario, rule, wildcards) that a killed job
    left RUNNING end KILLED, and the new run's tag ``replaces_run_id`` names them.

    The run is created when the job starts (status RUNNING), receives the job's ``params``
    and provenance tags, and ends FINISHED; FAILED when the body raises (the exception
    propagates, so the job fails too); KILLED on SIGTERM or Ctrl-C. While the run is open,
    SIGTERM raises :class:`JobTerminated` in the main thread, which ends the run and exits
    with status 143; the previous SIGTERM handler is restored afterwards.

    Parameters
    ----------
    parent : path
        ``parent_run.json`` written by :func:`start_parent_run`.
    rule, wildcards : the Snakemake rule and wildcards of the job.
    params : mapping
        The rule's ``params:`` (pure data), logged as MLflow parameters.
    config_hash : str
        Hash of the scenario's configuration (a tag, not an input of the job).
    """
    identity = json.loads(Path(parent).read_text())
    if not identity.get("enabled"):
        yield TrackedRun(None, None)
        return
    uri = os.environ.get("MLFLOW_TRACKING_URI") or identity["tracking_uri"]
    tags = provenance_tags(
        rule=rule,
        scenario=identity["scenario"],
        config_hash=config_hash,
        seed=seed,
        wildcards=wildcards,
    )
    tags[PARENT_RUN_TAG] = identity["parent_run_id"]
    label = ",".join(f"{k}={v}" for k, v in sorted(wildcards.items()) if k != "run")
    run_name = f"{rule}[{label}]" if label else rule
    try:
        run = _open_child_run(identity=identity, uri=uri, run_name=run_name, tags=tags)
    except TrackingUnavailable as error:
        # Parent files written before the policy was recorded are treated as "error".
        if identity.get("on_unreachable", "error") == "error":
            raise
        logger.warning("%s %s runs untracked; its files are written as usual.", error, run_name)
        run = TrackedRun(None, None)
    if not run.active:
        yield run
        return
    previous = _install_termination_handler()
    try:
        run.log_params(params)
        yield run
    except BaseException as error:
        killed = isinstance(error, JobTerminated | KeyboardInterrupt)
        status = "KILLED" if killed else "FAILED"
        if killed:
            how = "by SIGTERM" if isinstance(error, JobTerminated) else "by an interrupt"
            logger.error("%s was terminated %s; run %s ends KILLED.", run_name, how, run.run_id)
        try:
            run.end(status)
        except Exception:  # noqa: BLE001 - the job's own exception is the one to report
            logger.exception("Run %s could not be ended %s.", run.run_id, status)
        raise
    else:
        run.end("FINISHED")
    finally:
        _restore_termination_handler(previous)


# --- moving the store -------------------------------------------------------------------------

# (table, column, whether the table has an experiment_id column) holding artefact locations.
_LOCATION_COLUMNS = (
    ("runs", "artifact_uri", True),
    ("logged_models", "artifact_location", True),
    ("model_versions", "source", False),
    ("model_versions", "storage_location", False),
)


def _is_local_location(location: str | None) -> bool:
    return bool(location) and (location.startswith("file:") or location.startswith("/"))


def repoint_store(
    *, database: str | Path, artifact_root: str | Path, experiments: list[str] | None = None
) -> dict[str, Any]:
    """Point the experiments of a moved SQLite store at the new place of their artefacts.

    MLflow keeps absolute artefact locations in the database: each experiment's
    ``artifact_location``, each run's ``artifact_uri``, each logged model's
    ``artifact_location`` (and registered model versions' sources). It resolves a relative
    location to an absolute one when the experiment is created, and the relocatable
    ``mlflow-artifacts:`` scheme needs a tracking server, so an embedded store cannot follow
    ``results/`` by itself. After ``results/`` is copied or moved (to a laptop, back from a
    cluster) this rewrites the old location, as a prefix, to ``artifact_root``, in one
    transaction under the store's lock.

    Parameters
    ----------
    database : path
        The SQLite file, e.g. ``results/mlflow/mlflow.db``.
    artifact_root : path
        Where the artefacts are now, e.g. ``results/mlflow/artifacts``; must exist.
    experiments : list of str, optional
        Names of the experiments to re-point. Default: every experiment with a local artefact
        location except MLflow's ``Default`` (id 0, in ``./mlruns`` of wherever the store was
        created, not under ``results/``).

    Returns
    -------
    dict
        ``old`` and ``new`` locations, the ``experiments`` re-pointed and the rows rewritten
        per ``table.column``.

    Raises
    ------
    FileNotFoundError
        ``database`` or ``artifact_root`` does not exist.
    ValueError
        A named experiment does not exist or keeps its artefacts elsewhere than on this
        machine's disk, or the selected experiments had different old locations (re-point them
        one at a time).
    """
    database = Path(database)
    root = Path(artifact_root)
    if not database.is_file():
        raise FileNotFoundError(f"no MLflow database at {database}")
    if not root.is_dir():
        raise FileNotFoundError(
            f"no artefact directory at {root}: copy or move it together with {database}"
        )
    new = root.resolve().as_uri()
    with _store_lock(f"sqlite:///{database}"):
        connection = sqlite3.connect(database)
        try:
            with connection:  # one transaction: all rows re-pointed, or none
                return _repoint_rows(connection, new=new, names=experiments, database=database)
        finally:
            connection.close()


def _repoint_rows(
    connection: sqlite3.Connection, *, new: str, names: list[str] | None, database: Path
) -> dict[str, Any]:
    rows = connection.execute(
        "SELECT experiment_id, name, artifact_location FROM experiments"
    ).fetchall()
    if names:
        unknown = sorted(set(names) - {name for _, name, _ in rows})
        if unknown:
            raise ValueError(f"{database} holds no experiment named {', '.join(unknown)}")
        selected = [row for row in rows if row[1] in names]
        remote = [
            f"{name} ({location})"
            for _, name, location in selected
            if not _is_local_location(location)
        ]
        if remote:
            raise ValueError(f"not on a local disk, cannot re-point: {', '.join(remote)}")
    else:
        selected = [row for row in rows if row[0] != 0 and _is_local_location(row[2])]
    olds = sorted({location for _, _, location in selected if location != new})
    if len(olds) > 1:
        raise ValueError(
            f"the experiments of {database} keep artefacts in different places "
            f"({', '.join(olds)}); re-point them one at a time with --experiment NAME"
        )
    result: dict[str, Any] = {
        "old": olds[0] if olds else new,
        "new": new,
        "experiments": [name for _, name, _ in selected],
        "rows": {},
    }
    if not olds:
        return result  # nothing to do: already pointing here
    old = olds[0]
    ids = [experiment_id for experiment_id, _, _ in selected]
    marks = ",".join("?" * len(ids))
    cursor = connection.execute(
        f"UPDATE experiments SET artifact_location = ? WHERE experiment_id IN ({marks})",
        [new, *ids],
    )
    result["rows"]["experiments.artifact_location"] = cursor.rowcount
    for table, column, by_experiment in _LOCATION_COLUMNS:
        columns = {info[1] for info in connection.execute(f"PRAGMA table_info({table})")}
        if column not in columns:
            continue  # an older or newer MLflow schema without this table or column
        # The old location itself or a path below it (not a sibling sharing the prefix).
        query = (
            f"UPDATE {table} SET {column} = ? || substr({column}, ?) "
            f"WHERE ({column} = ? OR substr({column}, 1, ?) = ?)"
        )
        values: list[Any] = [new, len(old) + 1, old, len(old) + 1, old + "/"]
        if by_experiment:
            query += f" AND experiment_id IN ({marks})"
            values += ids
        result["rows"][f"{table}.{column}"] = connection.execute(query, values).rowcount
    return result
