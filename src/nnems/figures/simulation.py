"""Figures of the closed-loop simulations.

- :func:`plot_case`: one of the paper's case figures ("Battery charging scenario",
  "Battery discharging scenario", the decentralised one): NN-EMS dotted against fixed
  droop solid, panels (a) irradiation and P_pv, (b) f_n, (c) P_bat, (d) f, (e) P_inv,
  (f) SoC_dif, (g) SoC_avg;
- :func:`plot_month_soc_spread`: SoC spread over the month, one line per controller.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from nnems.pipeline.outputs import savefig_atomic

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _n_dg(frame: pd.DataFrame) -> int:
    return sum(1 for c in frame.columns if c.startswith("P_bat_"))


def plot_case(
    fixed: pd.DataFrame,
    ems: pd.DataFrame,
    *,
    out: str | Path,
    ems_label: str = "NN-EMS",
    title: str = "",
) -> None:
    """The paper's case figure: ``ems`` dotted, ``fixed`` (fixed droop) solid.

    Parameters
    ----------
    fixed, ems : pandas.DataFrame
        ``nnems.closed_loop.dynamics.simulate`` frames of the same case.
    out : str or pathlib.Path
        PNG file.
    ems_label : str
        Legend name of the dotted runs.
    title : str
    """
    n_dg = _n_dg(fixed)
    figure = Figure(figsize=(12.0, 12.0), layout="constrained")
    axes = figure.subplots(4, 2, sharex=True).ravel()
    panels = [
        ("(a) irradiation [W/m$^2$] (solid) and $P_{pv}$ [kW] (dashed)", "irr"),
        ("(b) $f_n$ [Hz]", "f_n"),
        ("(c) $P_{bat}$ [kW]", "P_bat"),
        ("(d) $f$ [Hz]", "f"),
        ("(e) $P_{inv}$ [kW]", "P_inv"),
        ("(f) $SoC_{dif}$ [%]", "SoC_dif"),
        ("(g) $SoC_{avg}$ [%]", "SoC_avg"),
    ]
    for ax, (label, name) in zip(axes, panels, strict=False):
        ax.set_title(label, loc="left", fontsize=10)
        ax.grid(alpha=0.3)
        if name == "irr":
            twin = ax.twinx()
            for i in range(n_dg):
                ax.plot(fixed["t"], fixed[f"irr_{i + 1}"], color=COLOURS[i], lw=1.0)
                twin.plot(fixed["t"], fixed[f"P_pv_{i + 1}"], color=COLOURS[i], lw=0.8, ls="--")
            twin.set_ylabel("$P_{pv}$ [kW]")
            continue
        scale = 50.0 if name in ("f", "f_n") else 1.0
        if name in ("f", "SoC_avg"):
            ax.plot(fixed["t"], scale * fixed[name], color="black", lw=1.0, label="fixed droop")
            ax.plot(ems["t"], scale * ems[name], color="tab:red", lw=1.4, ls=":",
                    label=ems_label)  # fmt: skip
            continue
        for i in range(n_dg):
            column = f"{name}_{i + 1}"
            ax.plot(fixed["t"], scale * fixed[column], color=COLOURS[i], lw=1.0,
                    label=f"DG{i + 1} fixed droop")  # fmt: skip
            ax.plot(ems["t"], scale * ems[column], color=COLOURS[i], lw=1.4, ls=":",
                    label=f"DG{i + 1} {ems_label}")  # fmt: skip
    axes[2].legend(loc="best", fontsize=7, ncol=2)
    axes[3].legend(loc="best", fontsize=7)
    axes[-1].set_axis_off()
    for ax in axes[-3:-1]:
        ax.set_xlabel("t [s]")
    enable = fixed.attrs.get("enable_t_s")
    for ax in axes[:-1]:
        if enable is not None:
            ax.axvline(enable, color="grey", lw=0.6, ls="--")
    if title:
        figure.suptitle(title)
    savefig_atomic(figure, out)


def plot_month_soc_spread(
    frames: Mapping[str, pd.DataFrame], *, out: str | Path, title: str = ""
) -> None:
    """SoC spread ``max_i SoC_i - min_i SoC_i`` over the month, one line per controller.

    Parameters
    ----------
    frames : mapping of str to pandas.DataFrame
        ``nnems.closed_loop.quasi_static`` month frames by controller name.
    out : str or pathlib.Path
        PNG file.
    title : str
    """
    from nnems.closed_loop.month import soc_spread

    figure = Figure(figsize=(12.0, 7.0), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True)
    for k, (name, frame) in enumerate(frames.items()):
        time = pd.DatetimeIndex(frame["time"])
        days = np.asarray((time - time[0]).total_seconds() / 86400.0)
        colour = COLOURS[k % len(COLOURS)]
        top.plot(days, soc_spread(frame), color=colour, lw=0.8, label=name)
        soc = frame[[c for c in frame.columns if c.startswith("SoC_")]].mean(axis=1)
        bottom.plot(days, soc, color=colour, lw=0.8, label=name)
    top.set_yscale("symlog", linthresh=1e-3)
    top.set_ylabel("SoC spread [pp]")
    top.set_title("(a) SoC spread across DGs", loc="left", fontsize=10)
    bottom.set_ylabel("mean SoC [%]")
    bottom.set_xlabel("day of the month")
    bottom.set_title("(b) mean SoC", loc="left", fontsize=10)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    top.legend(loc="best", fontsize=8, ncol=3)
    if title:
        figure.suptitle(title)
    savefig_atomic(figure, out)
