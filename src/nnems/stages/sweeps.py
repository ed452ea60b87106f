"""Compare the scenarios of one sweep: a table and a figure of their OPF months."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from nnems.outputs import atomic_path, savefig_atomic
from nnems.stages.job import Job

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
)


def _value(summary: Mapping, path: Sequence[str]) -> float:
    for key in path:
        summary = summary[key]
    return float(summary)


def sweep_table(summaries: Mapping[str, str], grid: Mapping[str, Sequence]) -> pd.DataFrame:
    """One row per scenario of the sweep: its grid point and its month's figures."""
    rows = []
    for name, path in summaries.items():
        summary = json.loads(Path(path).read_text())
        row = {"scenario": name}
        row.update({column: _value(summary, keys) for column, keys, _ in COLUMNS})
        rows.append(row)
    table = pd.DataFrame(rows)
    points = pd.DataFrame(
        [dict(zip(grid, point, strict=True)) for point in _product(grid)]
    ).astype(str)
    return pd.concat([points, table], axis=1)


def _product(grid: Mapping[str, Sequence]):
    import itertools

    return itertools.product(*grid.values())


def compare_sweep(
    *,
    summaries: Mapping[str, str],
    grid: Mapping[str, Sequence],
    name: str,
    out_table: str,
    out_figure: str,
    job: Job,
) -> None:
    """Write the sweep's comparison table (CSV) and its figure."""
    with job.tracked():
        table = sweep_table(summaries, grid)
        with atomic_path(out_table) as tmp:
            table.to_csv(tmp, index=False, float_format="%.6g")
        figure = Figure(figsize=(11.0, 3.6), layout="constrained")
        axes = figure.subplots(1, 3)
        labels = [" / ".join(str(v) for v in row) for row in table[list(grid)].to_numpy()]
        for ax, column in zip(
            axes, ("soc_spread_max_pct", "sharing_error_mean_pct", "shed_kWh"), strict=True
        ):
            ax.bar(range(len(table)), table[column], color="tab:blue")
            ax.set_xticks(range(len(table)), labels, rotation=30, ha="right", fontsize=8)
            ax.set_title(dict((c, lbl) for c, _, lbl in COLUMNS)[column], fontsize=10)
            ax.grid(axis="y", alpha=0.3)
        figure.suptitle(f"sweep {name}: " + " x ".join(grid), fontsize=10)
        savefig_atomic(figure, out_figure)
