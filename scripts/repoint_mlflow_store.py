"""Re-point the MLflow store in a moved ``results/`` at its artefacts' new place.

Usage::

    python scripts/repoint_mlflow_store.py [RESULTS] [--db DB] [--artifact-root DIR]
        [--experiment NAME ...]

MLflow's SQLite database keeps absolute artefact locations (the experiment's, every run's and
every logged model's). After ``results/`` is copied or moved (to a laptop, back from a
cluster, into another clone), run this once in the new place: it rewrites them to
``RESULTS/mlflow/artifacts`` (or ``--artifact-root``) in ``RESULTS/mlflow/mlflow.db`` (or
``--db``), so that the UI and ``MlflowClient`` open the artefacts there and new jobs add
theirs there. ``RESULTS`` defaults to ``results``. A job or ``start_tracking`` that finds a
store pointing elsewhere than ``tracking.artifact_root`` stops and names this command.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from nnems.pipeline.tracking import repoint_store


def main(argv: list[str] | None = None) -> int:
    """Re-point the store; print what changed; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", type=Path, default=Path("results"))
    parser.add_argument("--db", type=Path, help="default: RESULTS/mlflow/mlflow.db")
    parser.add_argument("--artifact-root", type=Path, help="default: RESULTS/mlflow/artifacts")
    parser.add_argument(
        "--experiment",
        action="append",
        help="re-point only this experiment (repeatable); default: every local one",
    )
    args = parser.parse_args(argv)
    result = repoint_store(
        database=args.db or args.results / "mlflow" / "mlflow.db",
        artifact_root=args.artifact_root or args.results / "mlflow" / "artifacts",
        experiments=args.experiment,
    )
    if result["old"] == result["new"]:
        print(f"{', '.join(result['experiments']) or 'no experiment'}: already at {result['new']}")
        return 0
    print(f"re-pointed {', '.join(result['experiments'])}: {result['old']} -> {result['new']}")
    for column, count in result["rows"].items():
        print(f"  {column}: {count} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
