"""Where a learned controller's EMS loop settles on operating points it was not trained on.

For every row of a set of operating points (the month's test rows of the network's own split)
the loop ``f -> controller -> f_n -> exact power flow -> f`` is iterated to its fixed point
(:func:`nnems.closed_loop.loop.iterate_fixed_point`) from fixed droop: every f_n at the
centre of the row's band, ``f0`` the exact power flow's frequency there. Reported: the share
converged within the iteration budget, the iterations, the loop gain at the fixed point, the
iterations a contraction of that gain needs, and how far the fixed point lies from the label
(f, and P_bat through the physics) (docs/stages/learning.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from nnems.closed_loop.loop import iterate_fixed_point, loop_map
from nnems.grid.microgrid import Microgrid
from nnems.grid.powerflow import DroopSolution, PowerFlowDidNotConverge
from nnems.learning.physics import (
    PhysicsLimits,
    compare_with_labels,
    evaluate_set_points,
    served_load_scale,
)

__all__ = ["fixed_point_study", "row_plant"]


def row_plant(microgrid: Microgrid, load_scale: float) -> Callable[[np.ndarray], float]:
    """The plant of one operating point: ``f_n [p.u.] -> f [p.u.]`` by the exact power flow
    at the row's load, warm-started from its last solution; NaN where it fails."""
    last: list[DroopSolution | None] = [None]

    def plant(f_n: np.ndarray) -> float:
        try:
            solution = microgrid.solve(f_n, load_scale=load_scale, x0=last[0])
        except PowerFlowDidNotConverge:
            return float("nan")
        last[0] = solution
        return solution.f

    return plant


def _stat(values: np.ndarray, how: str, *args: Any) -> float | None:
    """``numpy.<how>(values, *args)`` as a float, ``None`` for no values or all NaN."""
    values = np.asarray(values, dtype=float)
    if values.size == 0 or np.all(np.isnan(values)):
        return None
    return float(getattr(np, how)(values, *args))


def fixed_point_study(
    rows: pd.DataFrame,
    controller: Callable[[np.ndarray], np.ndarray],
    microgrid: Microgrid,
    *,
    limits: PhysicsLimits,
    tol_pu: float,
    max_iter: int,
    fd_step_pu: float,
) -> dict[str, Any]:
    """Iterate the closed loop at every row and summarise where and how fast it settles.

    Parameters
    ----------
    rows : pandas.DataFrame
        Operating points of an OPF dataset: ``P_pv_i`` [kW], ``load_pu``, ``fn_lower``,
        ``fn_upper``, the labels ``f``, ``f_n_i`` [p.u.] (and ``shed_kW``, ``P_load``).
    controller : callable
        ``(N+1,)`` raw inputs ``(P_pv [kW], f [p.u.])`` -> ``(N,)`` f_n [p.u.].
    microgrid : Microgrid
        The plant.
    limits : PhysicsLimits
        For the physics at the fixed points against the labels'.
    tol_pu, max_iter, fd_step_pu
        As :func:`nnems.closed_loop.loop.iterate_fixed_point`.

    Returns
    -------
    dict
        ``n_test``, ``fraction_converged``, ``iterations``, ``loop_gain``, ``first_step_pu``,
        ``iterations_needed_at_loop_gain``, ``f_star_minus_label_pu``,
        ``f_n_star_minus_label_pu``, ``physics_at_fixed_point``, and the settings.
    """
    n_dg = microgrid.n_dg
    p_pv_cols = [f"P_pv_{i}" for i in range(1, n_dg + 1)]
    records = []
    for (_, row), scale in zip(rows.iterrows(), served_load_scale(rows), strict=True):
        plant = row_plant(microgrid, float(scale))
        centre = 0.5 * (row["fn_lower"] + row["fn_upper"])
        f0 = plant(np.full(n_dg, centre))
        p_pv = row[p_pv_cols].to_numpy(float)
        # The first step of the loop: with the gain, the iterations a contraction needs.
        step0 = abs(loop_map(controller, plant, p_pv)(f0) - f0)
        result = iterate_fixed_point(
            controller, plant, p_pv, f0, tol=tol_pu, max_iter=max_iter, fd_step=fd_step_pu
        )
        records.append(
            {
                "f0": f0,
                "first_step": step0,
                "f_star": result.f_star,
                "iterations": result.iterations,
                "converged": result.converged,
                "loop_gain": result.loop_gain,
                "f_label": row["f"],
                **{f"f_n_star_{i + 1}": v for i, v in enumerate(result.f_n_star)},
            }
        )
    table = pd.DataFrame(records, index=rows.index)
    conv = table["converged"].to_numpy(bool)
    f_n_star = table[[f"f_n_star_{i}" for i in range(1, n_dg + 1)]].to_numpy()
    labels = rows[[f"f_n_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
    star_phys = evaluate_set_points(microgrid, np.nan_to_num(f_n_star[conv], nan=1.0), rows[conv])
    label_phys = evaluate_set_points(microgrid, labels[conv], rows[conv])
    gain = table["loop_gain"].to_numpy(float)
    iters = table.loc[conv, "iterations"].to_numpy(float)
    df_star = np.abs(table.loc[conv, "f_star"] - table.loc[conv, "f_label"]).to_numpy()
    # A contraction with gain q shrinks the step by q per iteration: from the first step
    # s0 it needs log(tol / s0) / log(q) iterations to reach tol.
    step0 = table["first_step"].to_numpy(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        needed = np.where(
            (gain < 1.0) & (step0 > tol_pu), np.log(tol_pu / step0) / np.log(gain), 0.0
        )
    return {
        "first_step_pu": {"median": _stat(step0, "median"), "max": _stat(step0, "max")},
        "iterations_needed_at_loop_gain": {
            "median": _stat(needed, "nanmedian"),
            "max": _stat(needed, "nanmax"),
        },
        "n_test": len(table),
        "start": "fixed droop: every f_n at the centre of the row's band",
        "tol_pu": tol_pu,
        "max_iter": max_iter,
        "fraction_converged": float(conv.mean()),
        "iterations": {
            "mean": _stat(iters, "mean"),
            "median": _stat(iters, "median"),
            "max": _stat(iters, "max"),
        },
        "loop_gain": {
            "median": _stat(gain, "nanmedian"),
            "p99": _stat(gain, "nanquantile", 0.99),
            "max": _stat(gain, "nanmax"),
            "fraction_below_1": float(np.mean(gain < 1.0)),
        },
        "f_star_minus_label_pu": {
            "mean_abs": _stat(df_star, "mean"),
            "max_abs": _stat(df_star, "max"),
        },
        "f_n_star_minus_label_pu": {
            "max_abs": _stat(np.abs(f_n_star[conv] - labels[conv]), "max"),
        },
        "physics_at_fixed_point": compare_with_labels(star_phys, label_phys, limits),
    }
