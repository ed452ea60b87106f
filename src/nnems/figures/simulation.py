"""Figures of the closed-loop simulations.

- :func:`plot_case`: one of the paper's case figures ("Battery charging scenario",
  "Battery discharging scenario", the decentralised one): NN-EMS dotted against fixed
  droop solid, panels (a) irradiation and P_pv, (b) f_n, (c) P_bat, (d) f, (e) P_inv,
  (f) SoC_dif, (g) SoC_avg;
- :func:`plot_month_soc_spread`: SoC spread over the month, one line per controller;
- :func:`plot_controller_comparison` (beyond the paper): every controller on the same
  cases, the month from an unequal start, the loop gain and its certified bound;
- :func:`plot_soc_droop_gain_study` (beyond the paper): the SoC-adaptive droop's rebalancing
  time and its limits against its gain, beside every controller's from the same starts.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from nnems.pipeline.outputs import savefig_atomic

COLOURS = (
    "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
    "tab:gray", "tab:olive", "tab:cyan",
)  # fmt: skip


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
        soc = frame[[c for c in frame.columns if re.fullmatch(r"SoC_\d+", str(c))]].mean(axis=1)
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


def plot_controller_comparison(
    table: pd.DataFrame,
    starts: Mapping[str, Mapping[str, pd.DataFrame]],
    *,
    target_pct: float,
    threshold_pp: float,
    out: str | Path,
    hours: float = 72.0,
) -> None:
    """Every controller in one figure: (a) the P_bat spread cut of the 40 s cases against
    fixed droop, (b) the loop gain over the month and its certified bound over the whole box,
    then one panel per month start: the SoC spread over its first ``hours``.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`nnems.closed_loop.comparison.controller_comparison`.
    starts : mapping
        Start name -> controller -> its month from that start.
    target_pct : float
        The cases' target cut [%], drawn as a line.
    threshold_pp : float
        The spread that counts as rebalanced [pp], drawn as a line.
    out : str or pathlib.Path
        PNG file.
    hours : float
        Hours of each start shown.
    """
    from nnems.closed_loop.month import soc_spread

    rows = [["cuts", "gain"]] + [[f"start:{name}"] * 2 for name in starts]
    figure = Figure(figsize=(13.0, 4.5 * len(rows)), layout="constrained")
    grid = figure.subplot_mosaic(rows)
    names = table["controller"].tolist()
    x = np.arange(len(names))
    width = 0.27
    cuts = grid["cuts"]
    for k, (column, label) in enumerate(
        (
            ("charging_cut_pct", "charging"),
            ("discharging_cut_pct", "discharging"),
            ("discharging_after_step_cut_pct", "after the load step"),
        )
    ):
        values = table[column].to_numpy(float)
        ran = np.isfinite(values)  # a controller that did not run a case has no bar
        cuts.bar((x + (k - 1) * width)[ran], np.maximum(values[ran], -50.0), width, label=label,
                 color=COLOURS[k])  # fmt: skip
    cuts.axhline(target_pct, color="0.3", ls="--", lw=0.8, label=f"target {target_pct:g} %")
    cuts.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    cuts.set_ylim(-50, 105)
    cuts.set_ylabel("P_bat spread cut vs fixed droop [%]")
    cuts.set_title("(a) the 40 s cases (cuts below -50 % drawn at -50 %)", loc="left",
                   fontsize=10)  # fmt: skip
    cuts.legend(fontsize=7)
    gain = grid["gain"]
    measured = table["month_gain_max"].to_numpy(float)
    bound = table["certified_gain_bound"].to_numpy(float)
    # No bar where nothing was measured or certified (a controller that does not read f,
    # one without a certificate): an empty place, never a zero.
    gain.bar((x - 0.2)[np.isfinite(measured)], measured[np.isfinite(measured)], 0.4,
             label="month, measured max", color=COLOURS[0])  # fmt: skip
    gain.bar((x + 0.2)[np.isfinite(bound)], bound[np.isfinite(bound)], 0.4,
             label="whole box, certified bound of |g|", color=COLOURS[3])  # fmt: skip
    gain.axhline(1.0, color="0.3", ls="--", lw=0.8, label="1 (contraction)")
    gain.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    gain.set_yscale("symlog", linthresh=0.1)
    gain.set_ylabel("loop gain |dg/df| [-]")
    gain.set_title("(b) the loop f -> controller -> f_n -> f", loc="left", fontsize=10)
    gain.legend(fontsize=7)
    for panel, (start, frames) in enumerate(starts.items()):
        spread = grid[f"start:{start}"]
        for k, (name, frame) in enumerate(frames.items()):
            time = pd.DatetimeIndex(frame["time"])
            step_h = (time[1] - time[0]).total_seconds() / 3600.0
            elapsed = np.asarray((time - time[0]).total_seconds() / 3600.0) + step_h
            keep = elapsed <= hours
            style = "-" if name == "opf" else "--" if name.startswith("nn_") else ":"
            spread.plot(elapsed[keep], soc_spread(frame)[keep], style, lw=1.2,
                        color=COLOURS[k % len(COLOURS)], label=name)  # fmt: skip
        spread.axhline(threshold_pp, color="0.3", ls="--", lw=0.8)
        spread.set_xlabel(f"hours from the start {start}")
        spread.set_ylabel("SoC spread [pp]")
        spread.set_title(f"({chr(ord('c') + panel)}) the month from the start {start}",
                         loc="left", fontsize=10)  # fmt: skip
        spread.legend(fontsize=8, ncol=3)
        spread.grid(alpha=0.3)
    savefig_atomic(figure, out)


def plot_soc_droop_gain_study(summary: Mapping[str, object], *, out: str | Path) -> None:
    """The SoC-adaptive droop against its gain: one panel per month start with the hours
    until the spread is below the threshold, every controller of the months from that start as
    a horizontal line (solid where its months keep the limits, dotted where they do not); then
    the largest voltage above the ceiling and the steps beyond the sharing limit, every start.
    A filled marker keeps the limits, an open one does not; the grey band is the fastest gain
    within them.

    Parameters
    ----------
    summary : mapping
        :func:`nnems.closed_loop.soc_droop_gain.gain_study_summary`.
    out : str or pathlib.Path
        PNG file.
    """
    starts = summary["starts"]
    limits = summary["limits"]
    chosen = summary["fastest_gain_within_limits"]
    names = [f"start:{name}" for name in starts]
    figure = Figure(figsize=(13.0, 4.6 * (len(names) + 1) / 2 + 1.0), layout="constrained")
    grid = figure.subplot_mosaic(
        [names[i : i + 2] + ["."] * (2 - len(names[i : i + 2])) for i in range(0, len(names), 2)]
        + [["voltage", "sharing"]]
    )
    controllers = sorted({c for entry in starts.values() for c in entry["controllers"]})
    colour_of = {c: COLOURS[(k + 1) % len(COLOURS)] for k, c in enumerate(controllers)}
    markers = "osD^v<>"
    for n, (start, entry) in enumerate(starts.items()):
        rows = entry["gains"]
        k = np.array([r["k_soc_pu_per_pct"] for r in rows])
        kept = np.array([r["within_limits"] for r in rows])
        # A month that never rebalanced has no time: no marker, never a made-up one.
        hours = np.array([np.nan if r["rebalancing_h"] is None else r["rebalancing_h"]
                          for r in rows])  # fmt: skip
        v_excess = np.array([r["v_excess_max_pu"] for r in rows])
        beyond = np.array([r["sharing_beyond_limit_steps"] for r in rows], dtype=float)
        marker = markers[n % len(markers)]
        for ax, values in ((grid[f"start:{start}"], hours), (grid["voltage"], v_excess),
                           (grid["sharing"], beyond)):  # fmt: skip
            ax.plot(k, values, "-", color=COLOURS[0], lw=0.8)
            ax.plot(
                k[kept], values[kept], marker, color=COLOURS[0], label=f"SoC droop from {start}"
            )
            ax.plot(k[~kept], values[~kept], marker, color=COLOURS[0], mfc="none")
        when = grid[f"start:{start}"]
        for name, c in entry["controllers"].items():
            if c["rebalancing_h"] is None:
                continue
            when.axhline(c["rebalancing_h"], color=colour_of[name],
                         ls="-" if c["within_limits"] else ":", lw=1.0, label=name)  # fmt: skip
        when.set_yscale("log")
        when.set_ylabel("hours until the spread is below the threshold")
        when.set_title(f"({chr(ord('a') + n)}) rebalancing from the start {start}", loc="left",
                       fontsize=10)  # fmt: skip
        when.legend(fontsize=7, ncol=2)
    voltage, sharing = grid["voltage"], grid["sharing"]
    voltage.axhline(limits["v_excess_tol_pu"], color="0.3", ls="--", lw=0.8, label="tolerance")
    sharing.axhline(limits["sharing_beyond_steps_max"], color="0.3", ls="--", lw=0.8,
                    label="allowed")  # fmt: skip
    voltage.set_yscale("symlog", linthresh=1e-5)
    voltage.set_ylim(bottom=0.0)
    voltage.set_ylabel("largest V above the ceiling [p.u.]")
    voltage.set_title(f"({chr(ord('a') + len(names))}) the voltage ceiling", loc="left",
                      fontsize=10)  # fmt: skip
    sharing.set_yscale("symlog", linthresh=1.0)
    sharing.set_ylim(bottom=0.0)
    sharing.set_ylabel("steps beyond the sharing limit")
    sharing.set_title(f"({chr(ord('a') + len(names) + 1)}) the power-sharing limit", loc="left",
                      fontsize=10)  # fmt: skip
    for ax in grid.values():
        ax.set_xscale("log")
        ax.set_xlabel("SoC droop gain k [p.u. per %]")
        ax.grid(alpha=0.3)
        if chosen is not None:
            ax.axvline(chosen, color="0.5", lw=3, alpha=0.3)
    voltage.legend(fontsize=7)
    sharing.legend(fontsize=7)
    savefig_atomic(figure, out)
