"""Check that a run through a cluster executor equals a local run of the same scenario.

    python scripts/check_cluster_run.py --cluster DIR --local DIR [--steps 1 20]
        [--tracking-uri http://127.0.0.1:5000] [--artifacts DIR]

DIR is a working directory holding ``results/{run}/``. For every band count K the OPF
datasets must have the same rows and columns, equal non-numeric columns and numeric columns
equal to ``--atol`` (1e-12), except the timing column ``solve_time_s``; the summaries must be
equal (numbers to the same tolerance) except their timing fields. With ``--tracking-uri``
the MLflow server must hold the scenario's parent run and a FINISHED child run of it for
every tracked job of the local run (same rules and wildcards), with their artefacts.
Prints one line per check; exits 1 when any fails.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

TIMING_COLUMNS = {"solve_time_s"}
TIMING_KEYS = {"solve_time_s"}


def compare_datasets(cluster: Path, local: Path, atol: float) -> list[str]:
    """Differences between two OPF datasets (empty when equal)."""
    a, b = pd.read_parquet(cluster), pd.read_parquet(local)
    if list(a.columns) != list(b.columns):
        return [f"columns differ: {sorted(set(a.columns) ^ set(b.columns))}"]
    if len(a) != len(b):
        return [f"rows differ: {len(a)} != {len(b)}"]
    problems = []
    for column in a.columns:
        if column in TIMING_COLUMNS:
            continue
        x, y = a[column], b[column]
        if pd.api.types.is_numeric_dtype(x) and not pd.api.types.is_bool_dtype(x):
            x, y = x.to_numpy(dtype=float), y.to_numpy(dtype=float)
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                problems.append(f"{column}: NaN in different rows")
                continue
            diff = np.abs(x - y)[~np.isnan(x)]
            worst = float(diff.max()) if diff.size else 0.0
            if worst > atol:
                row = int(np.nanargmax(np.abs(x - y)))
                problems.append(f"{column}: max |diff| {worst:.3e} > {atol:g} (row {row})")
        elif not x.equals(y):
            row = int(np.flatnonzero((x != y).to_numpy())[0])
            problems.append(f"{column}: differs first in row {row}")
    return problems


def _without_timing(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_timing(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_without_timing(v) for v in value]
    return value


def _diff(a: Any, b: Any, atol: float, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where or '.'}: keys differ: {sorted(set(a) ^ set(b))}"]
        return [p for k in a for p in _diff(a[k], b[k], atol, f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: lengths differ"]
        return [
            p
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for p in _diff(x, y, atol, f"{where}[{i}]")
        ]
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool):
        if math.isclose(a, b, rel_tol=0.0, abs_tol=atol) or (math.isnan(a) and math.isnan(b)):
            return []
        return [f"{where}: {a!r} != {b!r}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def compare_summaries(cluster: Path, local: Path, atol: float) -> list[str]:
    """Differences between two OPF summaries, timing fields left out."""
    a = _without_timing(json.loads(cluster.read_text()))
    b = _without_timing(json.loads(local.read_text()))
    return _diff(a, b, atol)


def _local_tracked_jobs(local: Path) -> set[tuple[str, str]]:
    """(rule, wildcards) of every run in the local run's SQLite store."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{local / 'results/mlflow/mlflow.db'}")
    experiment = client.get_experiment_by_name("nnems")
    runs = client.search_runs([experiment.experiment_id])
    return {(r.data.tags["rule"], r.data.tags.get("wildcards", "{}")) for r in runs}


def check_tracking(
    uri: str, cluster: Path, local: Path, run: str, artifacts: Path | None
) -> list[str]:
    """Problems with the cluster run's MLflow runs on the server at ``uri``."""
    from mlflow.tracking import MlflowClient

    identity = json.loads((cluster / f"results/{run}/tracking/parent_run.json").read_text())
    problems = []
    if identity.get("tracking_uri") != uri or not identity.get("enabled"):
        problems.append(f"parent_run.json names {identity.get('tracking_uri')!r}, not {uri!r}")
        return problems
    client = MlflowClient(tracking_uri=uri)
    parent = client.get_run(identity["parent_run_id"])
    if parent.data.tags.get("rule") != "start_tracking":
        problems.append("the parent run is not tagged rule=start_tracking")
    children = client.search_runs(
        [identity["experiment_id"]],
        filter_string=f"tags.`mlflow.parentRunId` = '{identity['parent_run_id']}'",
        max_results=1000,
    )
    not_finished = [c.info.run_name for c in children if c.info.status != "FINISHED"]
    if not_finished:
        problems.append(f"child runs not FINISHED: {not_finished}")
    on_server = {(c.data.tags["rule"], c.data.tags.get("wildcards", "{}")) for c in children}
    on_server.add(("start_tracking", parent.data.tags.get("wildcards", "{}")))
    expected = _local_tracked_jobs(local)
    if on_server != expected:
        problems.append(
            f"tracked jobs differ from the local run: missing {sorted(expected - on_server)}, "
            f"extra {sorted(on_server - expected)}"
        )
    with_artifacts = [c for c in children if client.list_artifacts(c.info.run_id)]
    if not with_artifacts:
        problems.append("no child run has artefacts on the server")
    elif artifacts is not None:
        stored = [p for p in artifacts.rglob("*") if p.is_file()]
        if not stored:
            problems.append(f"no artefact was uploaded to the server's store {artifacts}")
    print(
        f"  MLflow {uri}: parent {identity['parent_run_id'][:8]}, {len(children)} child runs, "
        f"{len(with_artifacts)} with artefacts"
    )
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cluster", type=Path, required=True)
    parser.add_argument("--local", type=Path, required=True)
    parser.add_argument("--run", default="paper")
    parser.add_argument("--steps", type=int, nargs="+", default=[1, 20])
    parser.add_argument("--atol", type=float, default=1e-12)
    parser.add_argument("--no-summaries", action="store_true")
    parser.add_argument("--tracking-uri")
    parser.add_argument("--artifacts", type=Path, help="the server's --artifacts-destination")
    args = parser.parse_args(argv)

    failed = False

    def report(name: str, problems: list[str]) -> None:
        nonlocal failed
        failed |= bool(problems)
        print(f"{'FAIL' if problems else 'ok  '} {name}")
        for problem in problems[:20]:
            print(f"       {problem}")

    for k in args.steps:
        opf = f"results/{args.run}/opf/K{k}"
        report(
            f"K={k} dataset equal (atol {args.atol:g}, without {sorted(TIMING_COLUMNS)})",
            compare_datasets(
                args.cluster / opf / "dataset.parquet",
                args.local / opf / "dataset.parquet",
                args.atol,
            ),
        )
        envelopes = (args.cluster / opf / "envelope.parquet", args.local / opf / "envelope.parquet")
        if any(path.exists() for path in envelopes):
            missing = [str(path) for path in envelopes if not path.exists()]
            report(
                f"K={k} envelope equal (atol {args.atol:g}, without {sorted(TIMING_COLUMNS)})",
                [f"missing: {', '.join(missing)}"]
                if missing
                else compare_datasets(*envelopes, args.atol),
            )
        if not args.no_summaries:
            report(
                f"K={k} summary equal (without {sorted(TIMING_KEYS)})",
                compare_summaries(
                    args.cluster / opf / "summary.json",
                    args.local / opf / "summary.json",
                    args.atol,
                ),
            )
    if args.tracking_uri:
        report(
            "MLflow server holds the parent run and every job's child run",
            check_tracking(args.tracking_uri, args.cluster, args.local, args.run, args.artifacts),
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
