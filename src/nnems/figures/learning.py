"""Ablation figures of the learned EMS, from ``results/{run}/models/ablation.csv``.

- :func:`plot_ablation_k`: fit quality (test RMSE [mHz], R) and physics-evaluated
  balancing (mean |P_bat - P_bat_label| and P_bat spread through the exact droop power
  flow [kW]) against the band count K, one line per formulation;
- :func:`plot_ablation_hidden`: the same against the hidden size at one K.

Markers are medians over seeds; bars span the seeds' minimum and maximum. Baselines
(linear, 5-NN) are drawn dashed where the table has them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from nnems.pipeline.outputs import savefig_atomic

COLOURS = {
    "central": "tab:blue",
    "decentral": "tab:orange",
    "central-pset": "tab:green",
    "decentral-pset": "tab:red",
}
BASELINE_STYLES = {"linear": ":", "knn5": "--"}


def _stats(table: pd.DataFrame, x: str, column: str) -> pd.DataFrame:
    return table.groupby(x)[column].agg(["median", "min", "max"]).sort_index()


def _line(ax, stats: pd.DataFrame, label: str, colour: str, **kwargs) -> None:  # noqa: ANN001
    xs = stats.index.to_numpy(dtype=float)
    err = np.vstack([stats["median"] - stats["min"], stats["max"] - stats["median"]])
    ax.errorbar(
        xs,
        stats["median"],
        yerr=err,
        marker="o",
        ms=4,
        capsize=3,
        color=colour,
        label=label,
        **kwargs,
    )


def _panels(table: pd.DataFrame, x: str, xlabel: str, title: str, out: str) -> None:
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2)
    panels = [
        (axes[0, 0], "test_rmse_mHz", "test RMSE of f_n [mHz]", True),
        (axes[0, 1], "test_one_minus_r", "test 1 - R (mean over outputs) [-]", True),
        (axes[1, 0], "phys_p_bat_abs_err_mean_kW", "mean |P_bat - P_bat,label| [kW]", True),
        (axes[1, 1], "phys_p_bat_spread_pred_mean_kW", "mean P_bat spread across DGs [kW]", True),
    ]
    table = table.assign(test_one_minus_r=1.0 - table["test_r"])
    for base in BASELINE_STYLES:
        if f"{base}_test_r" in table:
            table[f"{base}_test_one_minus_r"] = 1.0 - table[f"{base}_test_r"]
    formulations = [f for f in COLOURS if f in set(table["formulation"])]
    for ax, column, ylabel, log in panels:
        for formulation in formulations:
            part = table[table["formulation"] == formulation]
            _line(ax, _stats(part, x, column), formulation, COLOURS[formulation])
        if column == "phys_p_bat_spread_pred_mean_kW":
            labels = _stats(table, x, "phys_p_bat_spread_label_mean_kW")
            ax.plot(labels.index, labels["median"], "k-", lw=1.5, label="OPF labels")
        for base, style in BASELINE_STYLES.items():
            base_col = {
                "test_rmse_mHz": f"{base}_test_rmse_mHz",
                "test_one_minus_r": f"{base}_test_one_minus_r",
                "phys_p_bat_abs_err_mean_kW": f"{base}_phys_p_bat_abs_err_mean_kW",
            }.get(column)
            if base_col is None or base_col not in table:
                continue
            for kind, colour in (("central", "tab:blue"), ("decentral", "tab:orange")):
                part = table[(table["kind"] == kind) & (table["target"] == "f_n")]
                if part.empty:
                    continue
                stats = _stats(part, x, base_col)
                ax.plot(
                    stats.index,
                    stats["median"],
                    style,
                    color=colour,
                    lw=1,
                    label=f"{base} ({kind})",
                )
        if log:
            ax.set_yscale("log")
        ticks = sorted(table[x].unique())
        if x == "K":
            ax.set_xscale("log")
            ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xticks(ticks, [str(k) for k in ticks])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2)
    axes[1, 1].legend(fontsize=7)
    fig.suptitle(title)
    savefig_atomic(fig, out)


def plot_ablation_k(table: pd.DataFrame, *, hidden: int, out: str) -> None:
    """Fit and physics metrics against K at ``hidden`` neurons; medians over seeds."""
    part = table[table["hidden"] == hidden]
    _panels(
        part,
        "K",
        "f_n band count K [-]",
        f"NN-EMS ablation over K ({hidden} hidden neurons, test split)",
        out,
    )


def plot_ablation_hidden(table: pd.DataFrame, *, steps: int, out: str) -> None:
    """Fit and physics metrics against the hidden size at K = ``steps``; medians over seeds."""
    part = table[table["K"] == steps]
    _panels(
        part,
        "hidden",
        "hidden neurons [-]",
        f"NN-EMS ablation over the hidden size (K = {steps}, test split)",
        out,
    )
