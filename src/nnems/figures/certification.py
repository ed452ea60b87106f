"""Where the NN-EMS loop gain is certified contractive, from a :func:`certify_box` table.

:func:`plot_certified_region` draws, over two of the split inputs (e.g. ``P_pv_1`` against
``P_pv_2``), the worst sound upper bound of ``|g|`` (the loop gain, see
:mod:`nnems.learning.certification`) of the cells above each point, the maximum over the
other inputs, with the boundary where that bound crosses 1 drawn in black. Cells of an
adaptive refinement have unequal sizes, so the map is drawn on the raster of all cell
edges (:func:`certified_region_grid`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from nnems.pipeline.outputs import savefig_atomic

__all__ = ["certified_region_grid", "plot_certified_region"]

# Blues below 1, reds above, with a jump at 1: bounds cluster near 1, where a smooth
# diverging map would show both sides as nearly white.
_BELOW = colormaps["Blues"](np.linspace(0.95, 0.4, 128))
_ABOVE = colormaps["Reds"](np.linspace(0.4, 0.95, 128))
GAIN_CMAP = ListedColormap(np.vstack([_BELOW, _ABOVE]), name="certified_gain")
CONTRACTIVE_COLOUR = colormaps["Blues"](0.6)
NOT_CERTIFIED_COLOUR = colormaps["Reds"](0.6)


def _bounds(cells: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray]:
    if f"{column}_lo" not in cells or f"{column}_hi" not in cells:
        names = sorted(name.removesuffix("_lo") for name in cells.columns if name.endswith("_lo"))
        raise KeyError(f"the cell table has no input {column!r}; its inputs are {names}")
    return cells[f"{column}_lo"].to_numpy(float), cells[f"{column}_hi"].to_numpy(float)


def certified_region_grid(
    cells: pd.DataFrame, *, x_column: str, y_column: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The worst certified ``|g|`` bound over a raster of two inputs.

    Parameters
    ----------
    cells : pandas.DataFrame
        A :func:`nnems.learning.certification.certify_box` table (``{name}_lo``,
        ``{name}_hi``, ``g_abs_max``).
    x_column, y_column : str
        Two inputs the cells were split along.

    Returns
    -------
    x_edges, y_edges : numpy.ndarray
        The raster: every cell edge of the two inputs, sorted [unit of the input].
    worst : numpy.ndarray
        Shape (len(y_edges) - 1, len(x_edges) - 1): per raster rectangle, the largest
        ``g_abs_max`` of the cells that cover it (the maximum over the other inputs) [-];
        NaN where no cell covers it.

    Raises
    ------
    KeyError
        If a column is not an input of the table.
    ValueError
        If a column has zero width (it was not part of the box's extent).
    """
    x_lo, x_hi = _bounds(cells, x_column)
    y_lo, y_hi = _bounds(cells, y_column)
    x_edges = np.unique(np.concatenate([x_lo, x_hi]))
    y_edges = np.unique(np.concatenate([y_lo, y_hi]))
    for name, edges in ((x_column, x_edges), (y_column, y_edges)):
        if edges.size < 2:
            raise ValueError(f"input {name!r} has zero width in every cell: nothing to draw")
    worst = np.full((y_edges.size - 1, x_edges.size - 1), np.nan)
    ix0, ix1 = np.searchsorted(x_edges, x_lo), np.searchsorted(x_edges, x_hi)
    iy0, iy1 = np.searchsorted(y_edges, y_lo), np.searchsorted(y_edges, y_hi)
    gain = cells["g_abs_max"].to_numpy(float)
    for k in np.argsort(gain):  # ascending: a larger bound overwrites a smaller one
        worst[iy0[k] : iy1[k], ix0[k] : ix1[k]] = gain[k]
    return x_edges, y_edges, worst


def _boundary_segments(
    x_edges: np.ndarray, y_edges: np.ndarray, contractive: np.ndarray
) -> list[list[tuple[float, float]]]:
    """Raster edges between a contractive and a not-certified rectangle."""
    segments = []
    rows, cols = np.nonzero(contractive[:, 1:] != contractive[:, :-1])  # vertical edges
    segments += [
        [(x_edges[c + 1], y_edges[r]), (x_edges[c + 1], y_edges[r + 1])]
        for r, c in zip(rows, cols, strict=True)
    ]
    rows, cols = np.nonzero(contractive[1:, :] != contractive[:-1, :])  # horizontal edges
    segments += [
        [(x_edges[c], y_edges[r + 1]), (x_edges[c + 1], y_edges[r + 1])]
        for r, c in zip(rows, cols, strict=True)
    ]
    return segments


def plot_certified_region(
    cells: pd.DataFrame,
    *,
    x_column: str,
    y_column: str,
    out: str | Path,
    units: Mapping[str, str] | None = None,
    title: str | None = None,
) -> Path:
    """Map the worst certified ``|g|`` bound over two inputs; save as PNG.

    Blue where the sound bound is below 1 (every cell above the point is certified
    contractive), red where it is not; the black staircase is the boundary at 1. The
    title gives the share of the box's volume certified contractive.

    Parameters
    ----------
    cells : pandas.DataFrame
        A :func:`nnems.learning.certification.certify_box` table.
    x_column, y_column : str
        Two split inputs, e.g. ``"P_pv_1"`` and ``"P_pv_2"``.
    out : str or pathlib.Path
        The PNG file, written atomically at 150 dpi.
    units : mapping of str to str, optional
        Units for the axis labels, e.g. ``{"P_pv_1": "kW"}``.
    title : str, optional
        Default: the inputs drawn and the certified share.

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = Path(out)
    figure = Figure(figsize=(6.5, 5.2), layout="constrained")
    _draw_region(figure, figure.subplots(), cells, x_column, y_column, dict(units or {}), title)
    _legend(figure)
    savefig_atomic(figure, out)
    return out


def plot_certified_regions(
    panels: Sequence[tuple[str, pd.DataFrame, str, str]],
    *,
    out: str | Path,
    units: Mapping[str, str] | None = None,
) -> Path:
    """:func:`plot_certified_region` for several networks side by side, one panel each.

    Parameters
    ----------
    panels : sequence of (title, cells, x_column, y_column)
        One :func:`~nnems.learning.certification.certify_box` table per panel and the two
        inputs it is drawn over.
    out : str or pathlib.Path
        The PNG file.
    units : mapping of str to str, optional
        Units for the axis labels.

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = Path(out)
    if not panels:
        raise ValueError("no certificate to draw")
    figure = Figure(figsize=(6.0 * len(panels), 5.4), layout="constrained")
    axes = np.atleast_1d(figure.subplots(1, len(panels)))
    for ax, (title, cells, x_column, y_column) in zip(axes, panels, strict=True):
        _draw_region(figure, ax, cells, x_column, y_column, dict(units or {}), None, title)
    _legend(figure)
    savefig_atomic(figure, out)
    return out


def _legend(figure: Figure) -> None:
    figure.legend(  # below the axes, so that it hides no cell
        handles=[
            Patch(color=CONTRACTIVE_COLOUR, label="certified contractive (sound bound < 1)"),
            Patch(color=NOT_CERTIFIED_COLOUR, label="not certified (sound bound >= 1)"),
            Line2D([], [], color="k", lw=1.5, label="bound = 1"),
        ],
        loc="outside lower center",
        ncol=3,
        fontsize="small",
    )


def _draw_region(
    figure: Figure,
    ax: Any,
    cells: pd.DataFrame,
    x_column: str,
    y_column: str,
    units: Mapping[str, str],
    title: str | None,
    name: str | None = None,
) -> None:
    """One panel: the worst certified bound over (x, y), the boundary at 1, the share."""
    x_edges, y_edges, worst = certified_region_grid(cells, x_column=x_column, y_column=y_column)
    contractive = worst < 1.0
    finite = worst[np.isfinite(worst)]
    # Centred on 1, so that the colour changes exactly at the bound that matters.
    norm = TwoSlopeNorm(
        vcenter=1.0, vmin=min(float(finite.min()), 0.999), vmax=max(float(finite.max()), 1.001)
    )
    volume = cells["volume_fraction"].to_numpy(float)
    share = float(volume[cells["contractive"].to_numpy(bool)].sum() / volume.sum())
    mesh = ax.pcolormesh(x_edges, y_edges, worst, cmap=GAIN_CMAP, norm=norm)
    ax.add_collection(
        LineCollection(_boundary_segments(x_edges, y_edges, contractive), colors="k", lw=1.5)
    )
    figure.colorbar(mesh, ax=ax, label="worst certified upper bound of |g| [-]")
    ax.set_xlim(x_edges[0], x_edges[-1])
    ax.set_ylim(y_edges[0], y_edges[-1])
    ax.set_xlabel(f"{x_column} [{units[x_column]}]" if x_column in units else x_column)
    ax.set_ylabel(f"{y_column} [{units[y_column]}]" if y_column in units else y_column)
    default = (
        f"{name}: worst over the other inputs\ncertified contractive: {share:.1%} of the box"
        if name
        else f"Loop gain over {x_column}, {y_column} (worst over the other inputs)\n"
        f"certified contractive (sound bound < 1): {share:.1%} of the box by volume"
    )
    ax.set_title(title or default, fontsize="medium")
