"""Experiment tracking: MLflow as an index over the files the pipeline writes.

The files that rules write are the truth; MLflow indexes them. One parent run per scenario is
created by the upstream local rule ``start_tracking``, which writes its identity to
``results/{run}/tracking/parent_run.json``; every rule that produces metrics or artefacts opens
a child run of it with :func:`tracked_run`. With tracking switched off (or unreachable under
``on_unreachable: warn``) the same code runs against a no-op run and writes the same files.

The default store is an embedded SQLite database. SQLite allows one writer at a time, so every
write to a ``sqlite:`` store is serialised with a file lock beside the database: jobs compute
in parallel and only their short logging bursts queue.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import subprocess
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

PARENT_RUN_TAG = "mlflow.parentRunId"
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


# --- the store ------------------------------------------------------------------------------


@contextlib.contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    """Serialise writers of an SQLite store; a server store needs no lock."""
    if not uri.startswith("sqlite:///"):
        yield
        return
    db_path = Path(uri.removeprefix("sqlite:///"))
    db_path.parent.mkdir(parents=True, exist_ok=True)
    with open(db_path.with_suffix(".lock"), "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _client(uri: str):  # noqa: ANN202 - mlflow is imported lazily (slow import)
    # A server that does not answer must fail fast, not after minutes of retries.
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def check_reachable(uri: str) -> None:
    """Raise :class:`TrackingUnavailable` naming the URI when the store does not answer."""
    try:
        with _store_lock(uri):
            _client(uri).search_experiments(max_results=1)
    except Exception as error:  # noqa: BLE001 - any failure of the store means unreachable
        raise TrackingUnavailable(
            f"MLflow tracking store {uri!r} is unreachable: {type(error).__name__}: {error}. "
            "Start the server, fix MLFLOW_TRACKING_URI or tracking.tracking_uri, or set "
            "tracking.on_unreachable: warn (files are still written) or tracking.enabled: false."
        ) from error


def start_parent_run(
    *, settings: TrackingSettings, scenario: str, scenario_config: Mapping[str, Any], out: str
) -> dict[str, Any]:
    """Create the scenario's parent run and write its identity to ``out`` (JSON).

    Called once per scenario by the upstream local rule, so that the check for an unreachable
    store happens before any long job starts.
    """
    from nnems.config import config_hash
    from nnems.outputs import write_json_atomic

    uri = settings.resolved_uri
    identity: dict[str, Any] = {"enabled": False, "scenario": scenario, "tracking_uri": uri}
    if settings.enabled:
        try:
            check_reachable(uri)
        except TrackingUnavailable as error:
            if settings.on_unreachable == "error":
                raise
            logger.warning("%s Tracking is off for scenario %r.", error, scenario)
            identity["disabled_reason"] = str(error)
        else:
            with _store_lock(uri):
                client = _client(uri)
                experiment = client.get_experiment_by_name(settings.experiment)
                if experiment is None:
                    # A tracking server keeps its own artefact store (--serve-artifacts); a
                    # local path would be a path on this machine, not on the server's.
                    artifact_location = None
                    served = uri.startswith(("http://", "https://"))
                    if "://" not in settings.artifact_root and not served:
                        artifact_location = Path(settings.artifact_root).resolve().as_uri()
                    experiment_id = client.create_experiment(
                        settings.experiment, artifact_location=artifact_location
                    )
                else:
                    experiment_id = experiment.experiment_id
                tags = provenance_tags(
                    rule="start_tracking",
                    scenario=scenario,
                    config_hash=config_hash(scenario_config),
                    seed=scenario_config.get("seed"),
                )
                run = client.create_run(experiment_id, run_name=scenario, tags=tags)
                client.log_batch(
                    run.info.run_id,
                    params=_params(flatten_params(scenario_config)),
                )
                # Children find their parent by tag, not by its status: end it now, so that a
                # scenario whose later jobs never run does not stay RUNNING forever.
                client.set_terminated(run.info.run_id, "FINISHED")
                identity.update(
                    enabled=True, experiment_id=experiment_id, parent_run_id=run.info.run_id
                )
    write_json_atomic(identity, out)
    return identity


def _params(flat: Mapping[str, str]) -> list:
    from mlflow.entities import Param

    return [Param(k, v) for k, v in flat.items()]


class TrackedRun:
    """A child run of the scenario's parent, or a no-op when tracking is off."""

    def __init__(self, uri: str | None, run_id: str | None) -> None:
        self.uri = uri
        self.run_id = run_id

    @property
    def active(self) -> bool:
        return self.run_id is not None

    def _write(self, method: str, *args: Any, **kwargs: Any) -> None:
        if not self.active:
            return
        with _store_lock(self.uri):
            getattr(_client(self.uri), method)(self.run_id, *args, **kwargs)

    def log_params(self, params: Mapping[str, Any]) -> None:
        flat = _params(flatten_params(params))
        for start in range(0, len(flat), 100):  # MLflow takes at most 100 params per batch
            self._write("log_batch", params=flat[start : start + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int = 0) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        batch = [Metric(k, float(v), now, step) for k, v in metrics.items() if v is not None]
        for start in range(0, len(batch), 1000):
            self._write("log_batch", metrics=batch[start : start + 1000])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        for key, value in tags.items():
            self._write("set_tag", key, str(value)[:MAX_PARAM_LENGTH])

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self._write("log_artifact", str(path), artifact_path)

    def log_artifacts(self, directory: str | Path, artifact_path: str | None = None) -> None:
        self._write("log_artifacts", str(directory), artifact_path)

    def log_model(
        self,
        torchscript_file: str | Path,
        *,
        name: str,
        signature_frames: tuple[Any, Any],
        params: Mapping[str, Any] | None = None,
    ) -> str | None:
        """Log a TorchScript model with its signature as an MLflow model of this run.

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
            Parameters attached to the logged model.

        Returns
        -------
        str or None
            The model's URI, ``None`` when tracking is off.
        """
        if not self.active:
            return None
        import warnings

        import mlflow
        import mlflow.pytorch
        import torch
        from mlflow.models import infer_signature

        signature = infer_signature(*signature_frames)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            scripted = torch.jit.load(str(torchscript_file), map_location="cpu")
        flat = flatten_params(params or {})
        quiet = logging.getLogger("mlflow.pytorch")
        level = quiet.level
        quiet.setLevel(logging.ERROR)  # the warning about pickle applies to eager models
        try:
            with _store_lock(self.uri):
                mlflow.set_tracking_uri(self.uri)
                info = mlflow.pytorch.log_model(
                    scripted,
                    name=name,
                    signature=signature,
                    pip_requirements=[f"torch=={torch.__version__.split('+')[0]}"],
                    serialization_format="pickle",
                    params=flat,
                    run_id=self.run_id,
                )
        finally:
            quiet.setLevel(level)
        return info.model_uri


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

    The run is created when the job starts (status RUNNING), receives the job's ``params``
    and provenance tags, and ends FINISHED, or FAILED when the body raises (the exception
    propagates, so the job fails too).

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
    with _store_lock(uri):
        created = _client(uri).create_run(
            identity["experiment_id"], run_name=f"{rule}[{label}]" if label else rule, tags=tags
        )
    run = TrackedRun(uri, created.info.run_id)
    run.log_params(params)
    try:
        yield run
    except BaseException:
        run._write("set_terminated", "FAILED")
        raise
    run._write("set_terminated", "FINISHED")
