"""The paper's figure "Actual vs fitted values for P_panel", with residuals."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from nnems.data.pv import PanelLineFit

__all__ = ["plot_pv_fit"]


def plot_pv_fit(
    table: pd.DataFrame,
    fit: PanelLineFit,
    cec: Mapping[str, Any] | None = None,
    *,
    out: str | Path,
) -> Path:
    """Plot the panel table, its fitted line and (optionally) the CEC model; save as PNG.

    The upper axes show the table's points, the line ``c1 * Irr + c2`` and, if given, the
    CEC single-diode maximum power (dashed); the lower axes show the residuals against the
    table. A :class:`matplotlib.figure.Figure` is used directly (Agg canvas, no pyplot
    state), and the PNG carries no software version, so the bytes are reproducible.

    Parameters
    ----------
    table : pandas.DataFrame
        Columns ``irr_W_m2`` [W/m2] and ``p_panel_W`` [W].
    fit : PanelLineFit
        The fitted line.
    cec : mapping, optional
        The result of :func:`nnems.data.pv.cec_crosscheck` (``irr_W_m2``, ``p_mp_W``).
    out : str or pathlib.Path
        The PNG file, written at 150 dpi.

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = Path(out)
    irr = table["irr_W_m2"].to_numpy(dtype=float)
    power = table["p_panel_W"].to_numpy(dtype=float)
    line = fit.c1 * irr + fit.c2

    figure = Figure(figsize=(6.0, 5.0), layout="constrained")
    upper, lower = figure.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    upper.plot(irr, power, "o", markersize=4, label="table (paper)")
    upper.plot(
        irr, line, "-", label=f"fit: {fit.c1:.4f} Irr {fit.c2:+.4f} W ($R^2$ = {fit.r2:.5f})"
    )
    lower.axhline(0.0, color="0.6", linewidth=0.8)
    lower.plot(irr, power - line, "o", markersize=3, label="table - fit")
    if cec is not None:
        cec_irr = np.asarray(cec["irr_W_m2"], dtype=float)
        cec_power = np.asarray(cec["p_mp_W"], dtype=float)
        upper.plot(cec_irr, cec_power, "--", label="CEC single-diode, 25 C (pvlib)")
        lower.plot(
            cec_irr,
            cec_power - np.interp(cec_irr, irr, power),
            "x",
            markersize=4,
            label="CEC - table",
        )
    upper.set_ylabel(r"$P_{panel}$ [W]")
    upper.set_title("Actual vs fitted values for $P_{panel}$ (SPR-305E-WHT-D)")
    upper.legend(loc="upper left", fontsize="small")
    lower.set_xlabel(r"Irradiance $Irr$ [W/m$^2$]")
    lower.set_ylabel("residual [W]")
    lower.margins(y=0.4)  # room for the legend above the residuals
    lower.legend(loc="upper right", ncol=2, fontsize="small")
    for axes in (upper, lower):
        axes.grid(True, linewidth=0.4, alpha=0.5)

    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, format="png", dpi=150, metadata={"Software": None})
    return out
