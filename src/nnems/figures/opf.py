"""The paper's OPF figures, regenerated from the datasets.

- :func:`plot_opf_month`: "The inputs and outputs of the OPF for 8928 sequential runs"
  (irradiation, P_pv, load, P_bat, f and P_inv, SoC);
- :func:`plot_droop_effect`: f against P_inv ("Droop effect lost" for K = 1, "Droop effect
  preserved" for K = 20);
- :func:`plot_fn_surface`: f_n of DG 1 over (P_pv_1, f) ("Plot of f_n vs P_pv1 and f");
- :func:`plot_envelope_coverage` (beyond the paper): where the month's and the envelope's
  labels lie in (P_pv, load), and where the closed-loop cases operate.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from nnems.data.pv import array_power_kw
from nnems.pipeline.outputs import savefig_atomic

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def _n_dg(frame: pd.DataFrame) -> int:
    return sum(1 for c in frame.columns if re.fullmatch(r"SoC_\d+", str(c)))


def _days(frame: pd.DataFrame) -> np.ndarray:
    time = pd.DatetimeIndex(frame["time"])
    return np.asarray((time - time[0]).total_seconds() / 86400.0)


def plot_opf_month(frame: pd.DataFrame, *, out: str | Path, title: str = "") -> None:
    """Six panels over the month: (a) Irr_i, (b) P_pv_i, (c) load, (d) P_bat_i, (e) f and
    P_inv_i, (f) SoC_i."""
    n_dg = _n_dg(frame)
    days = _days(frame)
    figure = Figure(figsize=(12.0, 9.0), layout="constrained")
    axes = figure.subplots(3, 2, sharex=True).ravel()
    panels = [
        ("irr", "(a) irradiation [W/m$^2$]"),
        ("P_pv", "(b) $P_{pv}$ [kW]"),
        (None, "(c) load [kW]"),
        ("P_bat", "(d) $P_{bat}$ [kW]"),
        ("P_inv", "(e) $P_{inv}$ [kW] (left), $f$ [Hz] (right)"),
        ("SoC", "(f) SoC [%]"),
    ]
    for ax, (name, label) in zip(axes, panels, strict=True):
        if name is None:
            ax.plot(days, frame["P_load"], color="black", lw=0.6)
        else:
            for i in range(n_dg):
                column = f"{name}_{i + 1}"
                if column in frame:
                    ax.plot(days, frame[column], color=COLOURS[i], lw=0.5, label=f"DG{i + 1}")
        ax.set_title(label, loc="left", fontsize=10)
        ax.grid(alpha=0.3)
    twin = axes[4].twinx()
    twin.plot(days, 50.0 * frame["f"], color="black", lw=0.4, alpha=0.6)
    twin.set_ylabel("f [Hz]")
    axes[0].legend(loc="upper right", fontsize=8, ncol=n_dg)
    for ax in axes[-2:]:
        ax.set_xlabel("day of the period")
    if title:
        figure.suptitle(title)
    savefig_atomic(figure, out)


def plot_droop_effect(frame: pd.DataFrame, *, steps: int, out: str | Path) -> None:
    """Optimal f against P_inv of every DG: the droop line survives only in spread labels."""
    n_dg = _n_dg(frame)
    figure = Figure(figsize=(6.0, 4.5), layout="constrained")
    ax = figure.subplots()
    for i in range(n_dg):
        ax.scatter(
            frame[f"P_inv_{i + 1}"],
            frame["f"],
            s=2,
            color=COLOURS[i],
            alpha=0.5,
            label=f"DG{i + 1}",
        )
    ax.set_xlabel("$P_{inv}$ [kW]")
    ax.set_ylabel("$f$ [p.u.]")
    spread = frame["f"].max() - frame["f"].min()
    correlation = np.corrcoef(
        frame[[f"P_inv_{i + 1}" for i in range(n_dg)]].mean(axis=1), frame["f"]
    )[0, 1]
    ax.set_title(
        f"K = {steps}: f spans {spread:.4f} p.u., corr(mean P_inv, f) = {correlation:.2f}",
        fontsize=10,
    )
    ax.legend(markerscale=4)
    ax.grid(alpha=0.3)
    savefig_atomic(figure, out)


def plot_fn_surface(frame: pd.DataFrame, *, steps: int, out: str | Path, dg: int = 1) -> None:
    """f_n of one DG over its PV power and the frequency (3-D scatter)."""
    figure = Figure(figsize=(6.5, 5.0), layout="constrained")
    ax = figure.add_subplot(projection="3d")
    points = ax.scatter(
        frame[f"P_pv_{dg}"],
        frame["f"],
        frame[f"f_n_{dg}"],
        c=frame[f"f_n_{dg}"],
        s=2,
        cmap="viridis",
    )
    ax.set_xlabel(f"$P_{{pv{dg}}}$ [kW]")
    ax.set_ylabel("$f$ [p.u.]")
    ax.set_zlabel(f"$f_{{n{dg}}}$ [p.u.]")
    ax.set_title(f"$f_{{n{dg}}}$ vs $P_{{pv{dg}}}$ and $f$: K = {steps}", fontsize=10)
    figure.colorbar(points, ax=ax, shrink=0.6, label="$f_n$ [p.u.]")
    savefig_atomic(figure, out)


def case_operating_points(
    cases: dict, *, n_dg: int, c1: float, c2: float, n_panels: int, rated_load_kw: float
) -> list[dict[str, float | str]]:
    """Mean P_pv per DG [kW] and load [p.u.] of each case once its irradiation steps are in,
    and again after each load step (``simulation.cases``); cases at one point share it.
    A case's ``irr_w_m2`` is one value for every DG or one per DG."""
    points: list[dict[str, float | str]] = []

    def add(name: str, p_pv_kw: float, load_pu: float) -> None:
        for point in points:
            if np.isclose(point["P_pv_kW"], p_pv_kw) and np.isclose(point["load_pu"], load_pu):
                point["case"] = f"{point['case']}, {name}"
                return
        points.append({"case": name, "P_pv_kW": p_pv_kw, "load_pu": load_pu})

    for name, spec in cases.items():
        irr = np.broadcast_to(np.asarray(spec["irr_w_m2"], dtype=float), (n_dg,)).copy()
        load = float(spec["load_scale"])
        events = sorted(spec.get("events", []), key=lambda e: e["t_s"])
        for event in events:
            if event["kind"] == "irradiation":
                irr[int(event["dg"]) - 1] = float(event["irr_w_m2"])
        p_pv = np.asarray(array_power_kw(irr, c1, c2, n_panels))
        add(name, float(p_pv.mean()), load)
        for event in events:
            if event["kind"] == "load":
                load += float(event["p_kw"]) / rated_load_kw
                add(f"{name} after {event['t_s']:g} s", float(p_pv.mean()), load)
    return points


def plot_envelope_coverage(
    month: pd.DataFrame,
    envelope: pd.DataFrame,
    *,
    steps: int,
    case_points: list[dict[str, float | str]],
    out: str | Path,
) -> None:
    """The training data in (mean P_pv per DG, load): month rows, envelope points, the cases."""
    n_dg = _n_dg(month)
    columns = [f"P_pv_{i + 1}" for i in range(n_dg)]
    figure = Figure(figsize=(6.5, 4.8), layout="constrained")
    ax = figure.subplots()
    ax.scatter(
        envelope[columns].mean(axis=1),
        envelope["load_pu"],
        s=3,
        color="tab:blue",
        alpha=0.35,
        label=f"envelope ({len(envelope)} points)",
    )
    ax.scatter(
        month[columns].mean(axis=1),
        month["load_pu"],
        s=3,
        color="black",
        alpha=0.5,
        label=f"month ({len(month)} steps)",
    )
    markers = ("*", "P", "X", "D", "s")
    for k, point in enumerate(case_points):
        ax.scatter(
            point["P_pv_kW"],
            point["load_pu"],
            s=140,
            marker=markers[k % len(markers)],
            color="tab:red",
            edgecolor="white",
            linewidth=0.8,
            zorder=5,
            label=f"case {point['case']}",
        )
    ax.set_xlabel("mean $P_{pv}$ per DG [kW]")
    ax.set_ylabel("load [p.u. of the rated total]")
    ax.set_title(f"Where the K = {steps} labels lie, and where the cases operate", fontsize=10)
    ax.legend(fontsize=8, markerscale=1.0, loc="upper right")
    ax.grid(alpha=0.3)
    savefig_atomic(figure, out)


def plot_rebalancing(spread: pd.DataFrame, *, threshold_pp: float, out: str | Path) -> None:
    """The SoC spread of the OPF from an unequal start, one line per physics (beyond the
    paper): how fast the batteries can be rebalanced under each voltage ceiling and with
    unequal capacities.

    Parameters
    ----------
    spread : pandas.DataFrame
        ``run`` (label), ``hours`` (end of each step) [h], ``spread_pp`` [pp].
    threshold_pp : float
        The spread that counts as rebalanced [pp], drawn as a line.
    out : str or pathlib.Path
        PNG file.
    """
    figure = Figure(figsize=(9.0, 4.5), layout="constrained")
    axes = figure.subplots()
    for k, (run, rows) in enumerate(spread.groupby("run", sort=False)):
        axes.plot(rows["hours"], rows["spread_pp"], color=COLOURS[k % len(COLOURS)], lw=1.2,
                  label=str(run))  # fmt: skip
    axes.axhline(threshold_pp, color="0.4", ls="--", lw=0.8, label=f"{threshold_pp:g} pp")
    axes.set_xlabel("time from the unequal start [h]")
    axes.set_ylabel("SoC spread max - min [pp]")
    axes.set_title("The OPF rebalancing from an unequal start", loc="left", fontsize=10)
    axes.legend(fontsize=8)
    axes.grid(alpha=0.3)
    savefig_atomic(figure, out)
