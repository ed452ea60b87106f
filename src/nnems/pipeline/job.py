"""The context of one pipeline job: its log, its tracked run, its provenance."""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nnems.pipeline.tracking import TrackedRun, TrackingUnavailable, tracked_run

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(log_file: str | Path | None, level: int = logging.INFO) -> None:
    """Log to the job's log file and to the console (stderr), replacing earlier handlers."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_file is not None:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_file, mode="w"))
    for handler in handlers:
        handler.setFormatter(logging.Formatter(LOG_FORMAT))
        root.addHandler(handler)
    root.setLevel(level)
    # Third-party chatter (alembic migrations, urllib3 retries) is not progress of ours.
    for noisy in ("alembic", "urllib3", "matplotlib", "mlflow", "git"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


@dataclass
class Job:
    """What a stage function needs to know about the Snakemake job that runs it.

    ``parent`` is the scenario's ``parent_run.json``; ``None`` runs untracked (tests, or a
    stage called from a notebook).
    """

    rule: str
    wildcards: dict[str, str] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    log: str | None = None
    parent: str | None = None
    config_hash: str = "unknown"
    seed: int | None = None

    @classmethod
    def from_snakemake(cls, snakemake: Any) -> Job:
        """Build from the ``snakemake`` object a script receives.

        The configuration hash is read from ``snakemake.config``: it is a tag, metadata that
        does not change the job's output, so it must not be a ``params:`` entry (a changed
        param reruns the job).
        """
        from nnems.pipeline.config import config_hash, scenario_config

        wildcards = {k: str(v) for k, v in snakemake.wildcards.items()}
        scenario = wildcards.get("run")
        resolved = scenario_config(snakemake.config, scenario) if scenario else snakemake.config
        inputs = dict(snakemake.input.items())
        return cls(
            rule=snakemake.rule,
            wildcards=wildcards,
            params=dict(snakemake.params.items()),
            log=snakemake.log[0] if len(snakemake.log) else None,
            parent=inputs.get("tracking"),
            config_hash=config_hash(resolved),
            seed=resolved.get("seed"),
        )

    @contextlib.contextmanager
    def tracked(self) -> Iterator[TrackedRun]:
        """Configure logging and open the job's child run (a no-op run when untracked).

        A tracking store that fails (:class:`~nnems.pipeline.tracking.TrackingUnavailable`, under
        ``tracking.on_unreachable: error``) is logged as one line naming the store and the
        problem, and raised without the store's chained traceback.
        """
        configure_logging(self.log)
        try:
            if self.parent is None:
                yield TrackedRun(None, None)
                return
            with tracked_run(
                parent=self.parent,
                rule=self.rule,
                wildcards=self.wildcards,
                params=self.params,
                config_hash=self.config_hash,
                seed=self.seed,
            ) as run:
                yield run
        except TrackingUnavailable as error:
            # The message names the store and the problem; the store's own traceback (SQLite,
            # HTTP) would only bury it.
            logging.getLogger(__name__).error("%s failed: %s", self.rule, error)
            raise error from None
        except Exception:
            # Snakemake points the user at the job's log: the reason must be in it.
            logging.getLogger(__name__).exception("%s failed", self.rule)
            raise


def untracked(rule: str, params: Mapping[str, Any] | None = None) -> Job:
    """A job with no Snakemake and no tracking (tests, interactive use)."""
    return Job(rule=rule, params=dict(params or {}))
