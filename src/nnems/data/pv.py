"""PV panel model: the paper's linear fit of panel power to irradiance.

The paper fits ``P_panel = c1 * Irr + c2`` to a 41-point table of a 305 W SunPower
SPR-305E-WHT-D (MATLAB ``polyfit``, first order) and sets ``P_panel = 0`` where
``Irr = 0`` because ``c2 < 0``. pvlib ships the CEC single-diode parameters of the same
module, which gives an independent check of the table (:func:`cec_crosscheck`).
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd

from nnems.data.readers import InputDataError, read_text_lines

__all__ = [
    "CEC_MODULE",
    "PanelLineFit",
    "cec_crosscheck",
    "fit_panel_line",
    "array_power_kw",
    "panel_power",
    "pv_fit_summary",
    "read_panel_table",
]

CEC_MODULE = "SunPower_SPR_305E_WHT_D"
CEC_TEMP_CELL_C = 25.0  # [C] the table's points match STC cell temperature

ArrayLike = TypeVar("ArrayLike", float, np.ndarray, pd.Series, pd.DataFrame)


@dataclass(frozen=True)
class PanelLineFit:
    """First-order fit ``P_panel = c1 * Irr + c2`` of a panel table.

    Attributes
    ----------
    c1 : float
        Slope [W per W/m2].
    c2 : float
        Intercept [W].
    r2 : float
        Coefficient of determination over the table's points [-].
    max_abs_err_W : float
        Largest absolute residual of the line over the table's points [W].
    """

    c1: float
    c2: float
    r2: float
    max_abs_err_W: float


def read_panel_table(path: str | Path) -> pd.DataFrame:
    """Read a panel table CSV with columns ``irradiance [W/m2],p_panel [W]``.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file.

    Returns
    -------
    pandas.DataFrame
        Columns ``irr_W_m2`` [W/m2] and ``p_panel_W`` [W], one row per table point.

    Raises
    ------
    InputDataError
        Not exactly two columns, a non-numeric or missing value, irradiance not strictly
        increasing, or a negative value; the message names file and line.
    """
    path = Path(path)
    # Decoded like the profiles (cp1252 exports, byte-order marks; binary refused, named).
    lines = read_text_lines(path)
    try:
        raw = pd.read_csv(io.StringIO("\n".join(lines) + "\n"), dtype=str, keep_default_na=False)
    except (pd.errors.EmptyDataError, pd.errors.ParserError) as exc:
        raise InputDataError(f"{path}: cannot read as CSV: {exc}") from None
    if raw.shape[1] != 2:
        raise InputDataError(
            f"{path}, line 1: expected 2 columns (irradiance, power), found {raw.shape[1]}"
        )
    if raw.empty:
        raise InputDataError(f"{path}: no data lines after the header")
    raw.columns = ["irr_W_m2", "p_panel_W"]
    table = raw.apply(pd.to_numeric, errors="coerce").astype(float)
    lines = raw.index.to_numpy() + 2  # line 1 is the header
    for column in table.columns:
        bad = ~np.isfinite(table[column].to_numpy())
        if bad.any():
            first = int(np.argmax(bad))
            raise InputDataError(
                f"{path}, line {lines[first]}: {raw[column].iloc[first]!r} is not a number"
            )
        negative = table[column].to_numpy() < 0.0
        if negative.any():
            first = int(np.argmax(negative))
            raise InputDataError(f"{path}, line {lines[first]}: {column} is negative")
    not_increasing = np.diff(table["irr_W_m2"].to_numpy()) <= 0.0
    if not_increasing.any():
        first = int(np.argmax(not_increasing)) + 1
        raise InputDataError(f"{path}, line {lines[first]}: irradiance is not strictly increasing")
    return table


def fit_panel_line(table: pd.DataFrame) -> PanelLineFit:
    """Least-squares line through all table points (the paper's ``polyfit(Irr, P, 1)``).

    Parameters
    ----------
    table : pandas.DataFrame
        Columns ``irr_W_m2`` [W/m2] and ``p_panel_W`` [W].

    Returns
    -------
    PanelLineFit
        Slope, intercept and goodness of fit.
    """
    irr = table["irr_W_m2"].to_numpy(dtype=float)
    power = table["p_panel_W"].to_numpy(dtype=float)
    c1, c2 = np.polyfit(irr, power, 1)
    residual = power - (c1 * irr + c2)
    r2 = 1.0 - np.sum(residual**2) / np.sum((power - power.mean()) ** 2)
    return PanelLineFit(
        c1=float(c1), c2=float(c2), r2=float(r2), max_abs_err_W=float(np.max(np.abs(residual)))
    )


def panel_power(irr: ArrayLike, c1: float, c2: float) -> ArrayLike:
    """Panel output of the linear model, ``c1 * Irr + c2``, zero at night, never negative.

    Parameters
    ----------
    irr : numeric
        Irradiance [W/m2]; a pandas object keeps its index (and columns).
    c1 : float
        Slope [W per W/m2].
    c2 : float
        Intercept [W].

    Returns
    -------
    numeric
        Panel power [W], same shape and type as ``irr``. 0 where ``irr <= 0`` (the paper's
        rule for a negative ``c2``) and where the line is negative; NaN stays NaN.
    """
    values = np.asarray(irr, dtype=float)
    line = c1 * values + c2
    # NaN <= 0 is False, so NaN irradiance propagates instead of becoming 0 W.
    power = np.where(values <= 0.0, 0.0, np.maximum(line, 0.0))
    if isinstance(irr, pd.Series):
        return pd.Series(power, index=irr.index, name=irr.name)
    if isinstance(irr, pd.DataFrame):
        return pd.DataFrame(power, index=irr.index, columns=irr.columns)
    if np.ndim(irr) == 0:
        return float(power)
    return power


def array_power_kw(irr: ArrayLike, c1: float, c2: float, n_panels: int) -> ArrayLike:
    """A DG's PV array output: :func:`panel_power` of ``n_panels`` panels [kW].

    Parameters
    ----------
    irr : numeric
        Irradiance on the array [W/m2]; a pandas object keeps its index.
    c1, c2 : float
        The panel line [W per W/m2], [W].
    n_panels : int
        Panels per DG.
    """
    return panel_power(irr, c1, c2) * (n_panels / 1000.0)


def cec_crosscheck(
    table: pd.DataFrame, module: str = CEC_MODULE, temp_cell_c: float = CEC_TEMP_CELL_C
) -> dict[str, Any]:
    """Compare the table with pvlib's CEC single-diode model of the same module.

    ``calcparams_cec`` at 25 C cell temperature for each table irradiance, then the
    maximum power point of ``singlediode``.

    Parameters
    ----------
    table : pandas.DataFrame
        Columns ``irr_W_m2`` [W/m2] and ``p_panel_W`` [W].
    module : str
        Key of the module in pvlib's ``CECMod`` database.
    temp_cell_c : float
        Cell temperature of the comparison (the table is at STC, 25 C) [C].

    Returns
    -------
    dict
        ``module``; ``temp_cell_C`` [C]; ``irr_W_m2`` and ``p_mp_W`` [W] per point (lists);
        over points with irradiance > 0: ``max_abs_dev_W`` [W] and where, ``at_irr_W_m2``
        [W/m2]; ``max_rel_dev`` [-] (relative to the table) and where,
        ``rel_at_irr_W_m2`` [W/m2]. Deviations are CEC minus table.

    Raises
    ------
    KeyError
        ``module`` not in the database; the message lists similar keys.
    """
    import pvlib  # the cross-check alone needs it: pvlib takes about 0.5 s to import

    database = pvlib.pvsystem.retrieve_sam("CECMod")
    if module not in database.columns:
        stem = module.split("_")[1] if "_" in module else module
        similar = [key for key in database.columns if stem in key]
        raise KeyError(f"{module!r} not in pvlib's CECMod database; similar: {similar}")
    params = database[module]
    irr = table["irr_W_m2"].to_numpy(dtype=float)
    lit = irr > 0.0
    p_mp = np.zeros_like(irr)
    photocurrent, saturation, r_s, r_sh, n_ns_vth = pvlib.pvsystem.calcparams_cec(
        irr[lit],
        temp_cell_c,
        params["alpha_sc"],
        params["a_ref"],
        params["I_L_ref"],
        params["I_o_ref"],
        params["R_sh_ref"],
        params["R_s"],
        params["Adjust"],
    )
    p_mp[lit] = np.asarray(
        pvlib.pvsystem.singlediode(photocurrent, saturation, r_s, r_sh, n_ns_vth)["p_mp"]
    )
    table_p = table["p_panel_W"].to_numpy(dtype=float)
    deviation = p_mp[lit] - table_p[lit]
    relative = deviation / table_p[lit]
    i_abs = int(np.argmax(np.abs(deviation)))
    i_rel = int(np.argmax(np.abs(relative)))
    return {
        "module": module,
        "temp_cell_C": temp_cell_c,
        "irr_W_m2": irr.tolist(),
        "p_mp_W": p_mp.tolist(),
        "max_abs_dev_W": float(deviation[i_abs]),
        "at_irr_W_m2": float(irr[lit][i_abs]),
        "max_rel_dev": float(relative[i_rel]),
        "rel_at_irr_W_m2": float(irr[lit][i_rel]),
    }


def pv_fit_summary(
    table: pd.DataFrame, module: str = CEC_MODULE, temp_cell_c: float = CEC_TEMP_CELL_C
) -> dict[str, Any]:
    """Fit coefficients, goodness of fit and the CEC cross-check, as plain data.

    Parameters
    ----------
    table : pandas.DataFrame
        Columns ``irr_W_m2`` [W/m2] and ``p_panel_W`` [W].

    Returns
    -------
    dict
        ``c1`` [W per W/m2], ``c2`` [W], ``r2`` [-], ``max_abs_err_W`` [W] and
        ``cec_crosscheck`` with ``max_abs_dev_W`` [W], ``max_rel_dev`` [-],
        ``at_irr_W_m2`` [W/m2] (of the largest absolute deviation) and
        ``rel_at_irr_W_m2`` [W/m2] (of the largest relative one).
    """
    cec = cec_crosscheck(table, module=module, temp_cell_c=temp_cell_c)
    return {
        **asdict(fit_panel_line(table)),
        "cec_crosscheck": {
            key: cec[key]
            for key in ("max_abs_dev_W", "max_rel_dev", "at_irr_W_m2", "rel_at_irr_W_m2")
        },
    }
