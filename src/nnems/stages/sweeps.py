"""Compare the scenarios of one sweep: a table and a figure of their OPF months, per K."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from matplotlib.figure import Figure

from nnems.pipeline.job import Job
from nnems.pipeline.outputs import atomic_path, savefig_atomic

# (column, summary path, label): the month's figures that a sweep moves.
COLUMNS = (
    ("p_bat_min_kW", ("p_bat_kW", "min"), "P_bat min [kW]"),
    ("p_bat_max_kW", ("p_bat_kW", "max"), "P_bat max [kW]"),
    ("sharing_error_mean_pct", ("sharing_error_pct", "mean"), "sharing error mean [%]"),
    ("sharing_error_max_pct", ("sharing_error_pct", "max"), "sharing error max [%]"),
    ("soc_spread_max_pct", ("soc_spread_pct", "max"), "SoC spread max [%]"),
    ("soc_spread_mean_pct", ("soc_spread_pct", "mean"), "SoC spread mean [%]"),
    ("shed_kWh", ("shedding", "energy_kWh"), "load shed [kWh]"),
    ("curtailed_kWh", ("curtailment", "energy_kWh"), "PV curtailed [kWh]"),
    ("rebalancing_time_h", ("soc_rebalancing", "time_h"), "time to a spread < 1 pp [h]"),
)


def _value(summary: Mapping, path: Sequence[str]) -> float:
    """The summary's number at ``path``; NaN where it is None (a time never reached)."""
    for key in path:
        summary = summary[key]
    return float("nan") if summary is None else float(summary)


def point_text(value: Any) -> str:
    """A grid value as table text: JSON for a mapping or a list (keys kept), else ``str``."""
    if isinstance(value, Mapping | list | tuple):
        return json.dumps(value, default=str)
    return str(value)


def sweep_table(rows: Sequence[Mapping[str, Any]], summaries: Sequence[str]) -> pd.DataFrame:
    """One row per scenario and band count K: its grid point, K and its month's figures.

    Parameters
    ----------
    rows : sequence of mapping
        ``{"scenario": name, "K": band count [-], "point": {dotted key: value}}``, as
        :func:`nnems.pipeline.sweeps.comparison_rows` builds them.
    summaries : sequence of str
        The OPF summary (``results/{scenario}/opf/K{K}/summary.json``) of each row, in order.
    """
    if len(rows) != len(summaries):
        raise ValueError(f"{len(rows)} comparison rows but {len(summaries)} summaries")
    records = []
    for row, path in zip(rows, summaries, strict=True):
        summary = json.loads(Path(path).read_text())
        # The summary states its K: a row paired with another K's file must not pass unseen.
        if summary.get("K") != int(row["K"]):
            raise ValueError(f"{path}: summary of K = {summary.get('K')}, expected K = {row['K']}")
        record = {key: point_text(value) for key, value in row["point"].items()}
        record.update(scenario=row["scenario"], K=int(row["K"]))
        record.update({column: _value(summary, keys) for column, keys, _ in COLUMNS})
        records.append(record)
    return pd.DataFrame(records)


def compare_sweep(
    *,
    rows: Sequence[Mapping[str, Any]],
    summaries: Sequence[str],
    name: str,
    out_table: str,
    out_figure: str,
    job: Job,
) -> None:
    """Write the sweep's comparison table (CSV, one row per scenario and K) and its figure."""
    with job.tracked():
        table = sweep_table(rows, summaries)
        keys = list(rows[0]["point"]) if rows else []
        with atomic_path(out_table) as tmp:
            table.to_csv(tmp, index=False, float_format="%.6g")
        figure = Figure(figsize=(11.0, 3.6), layout="constrained")
        axes = figure.subplots(1, 3)
        labels = [
            " / ".join([*(str(v) for v in point), f"K{steps}"])
            for point, steps in zip(table[keys].to_numpy(), table["K"], strict=True)
        ]
        for ax, column in zip(
            axes, ("soc_spread_max_pct", "sharing_error_mean_pct", "shed_kWh"), strict=True
        ):
            ax.bar(range(len(table)), table[column], color="tab:blue")
            ax.set_xticks(range(len(table)), labels, rotation=30, ha="right", fontsize=8)
            ax.set_title(dict((c, lbl) for c, _, lbl in COLUMNS)[column], fontsize=10)
            ax.grid(axis="y", alpha=0.3)
        figure.suptitle(f"sweep {name}: " + " x ".join([*keys, "K"]), fontsize=10)
        savefig_atomic(figure, out_figure)
