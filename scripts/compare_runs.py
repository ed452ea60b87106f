"""How far two runs of one scenario differ: the labels, the learned variants, the closed loop.

    python scripts/compare_runs.py BEFORE AFTER [--floor 1e-12] [--stores BEFORE_DB AFTER_DB]

BEFORE and AFTER are ``results/{run}/`` folders of the same scenario, from two commits (a
speed-up that must not change the numbers, say). Prints, without judging:

- per band count K, the largest difference of the OPF labels: set-points and frequencies
  [p.u.], bus voltages (``V_min``, ``V_max``, ``..._exact``) [p.u.], powers [kW], SoC [%];
  whether every status is equal; the reconciliation records;
- over the learned variants, the largest relative difference of their fits, physics checks and
  baselines (``metrics.json``), and how many are equal bit for bit;
- per closed-loop summary, the three largest relative differences of its numbers, values below
  ``--floor`` in magnitude on both sides left out (an unbalanced energy of 5e-14 kWh against
  6e-14 is rounding, not a change; the variants' fits, some of 1e-11, have no floor).

With ``--stores BEFORE_DB AFTER_DB`` (the runs' ``results/mlflow/mlflow.db``) it also compares
what the two MLflow stores hold for the scenario: the same child runs (by name) with the same
status, params, tags, artefacts and metrics, and the same logged models with the same params
and metrics. Provenance that names the commit or the configuration file (``git_commit``,
``src_hash``, ``config_hash``), MLflow's own ``mlflow.*`` tags and wall-clock values are left
out.

Wall-clock fields (``solve_time_s``, ``wall_s``, ``train_seconds``, ...) are never compared.
Exits 1 when the two folders do not hold the same files to compare.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

# Fields that hold wall-clock time, never compared: by exact name, since physical times
# (settling_time_s, rebalancing_time_h) end alike and must be compared.
TIMING = {"solve_time_s", "solve_time_s_total", "opf_solve_time_s", "wall_s", "train_seconds"}
# The closed-loop summaries, as patterns under results/{run}/.
SUMMARIES = (
    "sim/cases_summary.json",
    "sim/month/summary.json",
    "sim/month/start-*/summary.json",
    "models/fixed_point_K*.json",
    "models/loop_certificates_K*.json",
)


def _is_timing(key: str) -> bool:
    return key in TIMING


def numbers(value: Any, where: str = "") -> Iterator[tuple[str, float]]:
    """Every number of a JSON document with its path, timing fields left out."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not _is_timing(str(key)):
                yield from numbers(item, f"{where}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from numbers(item, f"{where}[{i}]")
    elif isinstance(value, int | float) and not isinstance(value, bool):
        yield where, float(value)


def relative_differences(
    before: Any, after: Any, floor: float
) -> tuple[list[tuple[float, str]], list[str]]:
    """Every ``|a - b| / max(|a|, |b|)`` over the numbers both documents hold, largest first.

    Returns the differences with their paths (only those that differ) and the paths found in
    one document only. Numbers below ``floor`` in magnitude on both sides, and NaN on both
    sides, are equal; NaN on one side is an infinite difference.
    """
    old, new = dict(numbers(before)), dict(numbers(after))
    found = []
    for path in old.keys() & new.keys():
        a, b = old[path], new[path]
        if (math.isnan(a) and math.isnan(b)) or max(abs(a), abs(b)) < floor or a == b:
            continue
        relative = math.inf if math.isnan(a) or math.isnan(b) else abs(a - b) / max(abs(a), abs(b))
        found.append((relative, path))
    return sorted(found, reverse=True), sorted(old.keys() ^ new.keys())


def label_differences(before: pd.DataFrame, after: pd.DataFrame) -> dict[str, Any]:
    """The largest absolute differences of one K's OPF dataset, by kind of column."""
    if list(before.columns) != list(after.columns) or len(before) != len(after):
        raise ValueError("the datasets differ in their columns or rows")
    groups = {
        "f_pu": lambda c: c.startswith("f_n_") or c in ("f", "f_exact"),
        "v_pu": lambda c: c.startswith("V_"),  # V_min, V_max and their exact re-solves
        "power_kW": lambda c: c.startswith(("P_", "Q_")) or c.endswith("_kW"),
        "soc_pct": lambda c: c.startswith("SoC"),
    }
    out: dict[str, Any] = {}
    for name, member in groups.items():
        columns = [c for c in before.columns if member(str(c)) and not _is_timing(str(c))]
        diff = np.abs(before[columns].to_numpy(float) - after[columns].to_numpy(float))
        out[name] = float(np.nanmax(diff)) if diff.size else 0.0
    out["status_equal"] = bool((before["status"] == after["status"]).all())
    return out


def compare(before: Path, after: Path, floor: float) -> list[str]:
    """The report's lines; raises FileNotFoundError when a file of ``before`` is not in
    ``after``."""
    lines = []
    for dataset in sorted(
        before.glob("opf/K*/dataset.parquet"), key=lambda p: int(p.parent.name[1:])
    ):
        k = dataset.parent.name
        diff = label_differences(
            pd.read_parquet(dataset), pd.read_parquet(after / dataset.relative_to(before))
        )
        lines.append(
            f"OPF {k}: f_n, f <= {diff['f_pu']:.2e} p.u.; V <= {diff['v_pu']:.2e} p.u.; "
            f"powers <= {diff['power_kW']:.2e} kW; "
            f"SoC <= {diff['soc_pct']:.2e} %; "
            f"statuses {'equal' if diff['status_equal'] else 'DIFFER'}"
        )
        record = dataset.parent / "reconciliation.json"
        if record.exists():
            old = json.loads(record.read_text())
            new = json.loads((after / record.relative_to(before)).read_text())
            kept = ("days_kept", "days_shifted", "days_resolved")
            lines.append(
                f"OPF {k}: kept / shifted / solved again {'/'.join(str(old[x]) for x in kept)}"
                f" -> {'/'.join(str(new[x]) for x in kept)}"
            )
    identical, worst_variant = [], (0.0, "", "")
    for metrics in sorted(before.glob("models/*/metrics.json")):
        variant = metrics.parent.name
        old = json.loads(metrics.read_text())
        new = json.loads((after / metrics.relative_to(before)).read_text())
        keys = ("fit", "physics_test", "baselines")
        found, _ = relative_differences(
            {k: old.get(k) for k in keys}, {k: new.get(k) for k in keys}, floor=0.0
        )
        if not found:
            identical.append(variant)
        elif found[0][0] > worst_variant[0]:
            worst_variant = (found[0][0], variant, found[0][1])
    n_variants = len(list(before.glob("models/*/metrics.json")))
    lines.append(
        f"learned variants: {len(identical)} of {n_variants} equal bit for bit; largest relative "
        f"difference {worst_variant[0]:.2e} ({worst_variant[1]} {worst_variant[2]})"
    )
    summaries = [
        p.relative_to(before) for pattern in SUMMARIES for p in sorted(before.glob(pattern))
    ]
    for name in summaries:
        found, unmatched = relative_differences(
            json.loads((before / name).read_text()), json.loads((after / name).read_text()), floor
        )
        largest = ", ".join(f"{relative:.2e} {where}" for relative, where in found[:3]) or "-"
        lines.append(
            f"{name}: {len(found)} numbers differ, the largest by (of their values) {largest}"
            f"{f'; in one run only: {len(unmatched)}' if unmatched else ''}"
        )
    return lines


# Tags that name the code, the configuration file or the run's own lineage: they differ
# between two commits by design (a new configuration key that changes no result, such as
# tracking.relay, changes the configuration's hash).
_PROVENANCE_TAGS = {
    "git_commit",
    "src_hash",
    "config_hash",
    "replaces_run_id",
    "replaced_by_run_id",
}


def _metric_is_timing(key: str) -> bool:
    # A flattened metric or param (solve_time_s.total, train_seconds) is timing if a part is.
    return any(_is_timing(part) for part in key.split("."))


def store_records(uri: str, scenario: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """What an MLflow store holds for ``scenario``: its child runs by name and its logged
    models by name, each as comparable plain data."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(
        experiments, filter_string=f"tags.scenario = '{scenario}'", max_results=50000
    )
    records: dict[str, Any] = {}
    for run in runs:
        tags = {
            k: v
            for k, v in run.data.tags.items()
            if not k.startswith("mlflow.") and k not in _PROVENANCE_TAGS
        }
        records[run.info.run_name] = {
            "status": run.info.status,
            "params": dict(run.data.params),
            "tags": tags,
            "metrics": {k: v for k, v in run.data.metrics.items() if not _metric_is_timing(k)},
            "artifacts": sorted(a.path for a in client.list_artifacts(run.info.run_id)),
        }
    ids = {run.info.run_id for run in runs}
    models: dict[str, Any] = {}
    for model in client.search_logged_models(experiment_ids=experiments, max_results=50000):
        if model.source_run_id not in ids:
            continue
        models[model.name] = {
            "status": str(model.status),
            "params": {k: v for k, v in model.params.items() if not _metric_is_timing(k)},
            "metrics": {
                m.key: m.value for m in model.metrics or () if not _metric_is_timing(m.key)
            },
        }
    return records, models


def compare_stores(before_uri: str, after_uri: str, scenario: str) -> list[str]:
    """The report's lines on the two stores' records of ``scenario``."""
    old_runs, old_models = store_records(before_uri, scenario)
    new_runs, new_models = store_records(after_uri, scenario)
    lines = []
    for kind, old, new in (("runs", old_runs, new_runs), ("logged models", old_models, new_models)):
        only = sorted(old.keys() ^ new.keys())
        differing = sorted(k for k in old.keys() & new.keys() if old[k] != new[k])
        named = [
            f"{k}: {'/'.join(f for f in old[k] if old[k][f] != new[k][f])}" for k in differing[:3]
        ]
        lines.append(
            f"store {kind}: {len(old)} -> {len(new)}; {len(differing)} differ"
            + (f" ({', '.join(named)}{', ...' if len(differing) > 3 else ''})" if named else "")
            + (f"; in one store only: {', '.join(only[:3])}" if only else "")
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--floor", type=float, default=1e-12)
    parser.add_argument(
        "--stores", nargs=2, type=Path, metavar=("BEFORE_DB", "AFTER_DB"),
        help="the two runs' MLflow SQLite stores (results/mlflow/mlflow.db)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        lines = compare(args.before, args.after, args.floor)
        if args.stores:
            for db in args.stores:
                if not db.is_file():
                    raise FileNotFoundError(f"no MLflow store {db}")
            uris = [f"sqlite:///{db.resolve()}" for db in args.stores]
            lines += compare_stores(*uris, scenario=args.before.resolve().name)
    except (FileNotFoundError, ValueError) as error:
        print(f"cannot compare {args.before} with {args.after}: {error}", file=sys.stderr)
        return 1
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
