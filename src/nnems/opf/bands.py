"""The f_n band of each OPF step, stepped by the forecast load (docs/model/opf.md "Bands").

The paper spreads the labels by constraining the no-load frequencies to a band that moves
with the load: ``K`` equal bands over ``[low, high]``; higher load gets a lower band (its
commented-out table; the direction is a switch). ``K = 1`` is its first run, fixed bounds,
where the droop effect is lost. One map serves the month, the operating envelope and the OPF
in the loop.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = ["fn_band", "step_bands"]


def fn_band(
    load_norm: np.ndarray | float,
    steps: int,
    low_pu: float = 0.99,
    high_pu: float = 1.01,
    higher_load_lower_band: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The f_n band of each step, stepped by the forecast load (docs/model/opf.md).

    ``K = steps`` equal bands of width ``(high - low) / K``; the band index is
    ``b = min(K - 1, floor(x K))`` for the load ``x`` normalised by its maximum over the
    horizon. With ``higher_load_lower_band`` (the default, the paper's commented-out table)
    band ``b`` is ``[high - (b + 1) w, high - b w]``, otherwise ``[low + b w, low + (b + 1) w]``.

    Parameters
    ----------
    load_norm : array_like
        Forecast load over its horizon maximum, in (0, 1] [-].
    steps : int
        Number of bands K (1 gives the fixed bounds ``[low, high]``).

    Returns
    -------
    (lower, upper) : tuple of numpy.ndarray
        Band limits per step [p.u.].
    """
    if steps < 1:
        raise ValueError(f"the number of f_n bands must be at least 1, got {steps}")
    x = np.asarray(load_norm, dtype=float)
    if np.any(x < 0) or np.any(x > 1 + 1e-12) or np.any(~np.isfinite(x)):
        raise ValueError("normalised load must lie in [0, 1]")
    width = (high_pu - low_pu) / steps
    band = np.minimum(steps - 1, np.floor(x * steps)).astype(int)
    if higher_load_lower_band:
        upper = high_pu - band * width
        lower = upper - width
    else:
        lower = low_pu + band * width
        upper = lower + width
    return lower, upper


def step_bands(
    load_pu: np.ndarray,
    steps: int,
    band: Mapping[str, float | bool],
    load_norm_pu: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """f_n band of every step: load normalised by ``load_norm_pu`` (default: its horizon
    maximum), capped at 1 (a load above the norm gets the norm's band)."""
    load = np.asarray(load_pu, dtype=float)
    norm = load.max() if load_norm_pu is None else float(load_norm_pu)
    return fn_band(
        np.minimum(load / norm, 1.0),
        steps,
        low_pu=float(band["low_pu"]),
        high_pu=float(band["high_pu"]),
        higher_load_lower_band=bool(band["higher_load_lower_band"]),
    )
