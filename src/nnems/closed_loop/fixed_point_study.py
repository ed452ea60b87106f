"""Where a learned controller's EMS loop settles on operating points it was not trained on.

For every row of a set of operating points (the month's test rows of the network's own split)
the loop ``f -> controller -> f_n -> exact power flow -> f`` is iterated to its fixed point
(:func:`nnems.closed_loop.loop.iterate_fixed_point`) from a disturbance, every other input
held at the row's values:

- ``band_centre``: every f_n at the centre of the row's band (fixed droop at the band the
  row's load selects). The band-centre tie-break puts the label's mean f_n there, so this
  start measures the drift from the label to the network's fixed point rather than a
  recovery;
- ``neighbouring_band``: every f_n at the centre of the next band up (down at the top band),
  the set-points an EMS would hold after a load step across a band boundary;
- ``fixed_<f_n>``: every f_n at each closed-loop case's fixed droop set-point.

Reported per start: the share converged within the iteration budget, the iterations, the
loop gain at the fixed point and the EMS samples a contraction of that gain needs, with and
without the communication delay (:func:`nnems.closed_loop.loop.samples_to_settle`), and how
far the fixed point lies from the label (f, and P_bat through the physics). The loop gain
is also measured at every given row's label (two power flows a row), which covers the whole
envelope cheaply (docs/stages/learning.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from nnems.closed_loop.loop import iterate_fixed_point, loop_gain, loop_map, samples_to_settle
from nnems.grid.microgrid import Microgrid
from nnems.grid.powerflow import DroopSolution, PowerFlowDidNotConverge
from nnems.learning.dataset import ENVELOPE_SOURCES
from nnems.learning.physics import (
    PhysicsLimits,
    compare_with_labels,
    evaluate_set_points,
    served_load_scale,
)

__all__ = [
    "controller_study",
    "fixed_point_study",
    "gain_at_labels",
    "row_controller",
    "row_plant",
    "start_set_points",
]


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


def row_controller(
    controller: Callable[[np.ndarray], np.ndarray],
    input_names: Sequence[str],
    row_inputs: np.ndarray,
) -> Callable[[np.ndarray], np.ndarray]:
    """The controller at one row as :func:`nnems.closed_loop.loop.loop_map` calls it:
    ``[P_pv_1..N, f] -> f_n``, every input but ``f`` (and ``P_pv_i``, which the loop passes)
    held at the row's value (``row_inputs``, the row's values of ``input_names`` in their
    order). A network without an ``f`` input ignores the loop's ``f``."""
    names = list(input_names)
    base = np.array(row_inputs, dtype=float)
    f_at = names.index("f") if "f" in names else None
    pv_at = [k for k, name in enumerate(names) if name.startswith("P_pv_")]

    def call(x: np.ndarray) -> np.ndarray:
        values = base.copy()
        values[pv_at] = x[:-1]
        if f_at is not None:
            values[f_at] = x[-1]
        return np.asarray(controller(values), dtype=np.float64)

    return call


def start_set_points(row: Mapping[str, float], start: str, n_dg: int, top_pu: float) -> np.ndarray:
    """The set-points a start holds before the loop: ``band_centre``, ``neighbouring_band``
    or ``fixed_<f_n>`` (module docstring) [p.u.]; ``row`` holds the row's band, ``fn_lower``
    and ``fn_upper`` [p.u.]; ``top_pu`` is the highest band's upper bound."""
    lower, upper = float(row["fn_lower"]), float(row["fn_upper"])
    centre, width = 0.5 * (lower + upper), upper - lower
    if start == "band_centre":
        return np.full(n_dg, centre)
    if start == "neighbouring_band":
        # The next band up; from the top band the next one down.
        shifted = centre + width if upper + width <= top_pu + 1e-12 else centre - width
        return np.full(n_dg, shifted)
    if start.startswith("fixed_"):
        return np.full(n_dg, float(start.removeprefix("fixed_")))
    raise ValueError(f"unknown fixed-point start {start!r}")


def gain_at_labels(
    rows: pd.DataFrame,
    controller: Callable[[np.ndarray], np.ndarray],
    input_names: Sequence[str],
    microgrid: Microgrid,
    *,
    fd_step_pu: float,
) -> np.ndarray:
    """The loop gain ``|g'(f)|`` at every row's label frequency [-] (two power flows a row):
    the gain near the fixed point, where a well-fitted network settles."""
    columns = _row_columns(rows, input_names, microgrid.n_dg)
    gains = np.empty(len(rows))
    for k, scale in enumerate(served_load_scale(rows)):
        plant = row_plant(microgrid, float(scale))
        at_row = row_controller(controller, input_names, columns["inputs"][k])
        g = loop_map(at_row, plant, columns["p_pv"][k])
        gains[k] = loop_gain(g, float(columns["f"][k]), fd_step_pu)
    return gains


def _row_columns(rows: pd.DataFrame, input_names: Sequence[str], n_dg: int) -> dict[str, Any]:
    """The columns the per-row loops read, as arrays: a row's ``Series`` and its indexing by
    a list of names cost about as much as the row's power flows."""
    columns = {
        "inputs": rows[list(input_names)].to_numpy(dtype=float),
        "p_pv": rows[[f"P_pv_{i}" for i in range(1, n_dg + 1)]].to_numpy(dtype=float),
        "f": rows["f"].to_numpy(dtype=float),
    }
    for band in ("fn_lower", "fn_upper"):  # the starts' band; the gains need none
        if band in rows.columns:
            columns[band] = rows[band].to_numpy(dtype=float)
    return columns


def _summary(values: np.ndarray) -> dict[str, float | None]:
    return {
        "median": _stat(values, "nanmedian"),
        "p99": _stat(values, "nanquantile", 0.99),
        "max": _stat(values, "nanmax"),
    }


def fixed_point_study(
    rows: pd.DataFrame,
    controller: Callable[[np.ndarray], np.ndarray],
    microgrid: Microgrid,
    *,
    limits: PhysicsLimits,
    tol_pu: float,
    max_iter: int,
    fd_step_pu: float,
    input_names: Sequence[str] | None = None,
    starts: Sequence[str] = ("band_centre",),
    delay_samples: int = 0,
    top_pu: float | None = None,
) -> dict[str, Any]:
    """Iterate the closed loop at every row from every start and summarise where and how
    fast it settles.

    Parameters
    ----------
    rows : pandas.DataFrame
        Operating points of an OPF dataset: the controller's inputs, ``load_pu``,
        ``fn_lower``, ``fn_upper``, the labels ``f``, ``f_n_i`` [p.u.] (and ``shed_kW``,
        ``P_load``).
    controller : callable
        The controller on its full input vector (``input_names``' order) -> ``(N,)`` f_n.
    microgrid : Microgrid
        The plant.
    limits : PhysicsLimits
        For the physics at the fixed points against the labels'.
    tol_pu, max_iter, fd_step_pu
        As :func:`nnems.closed_loop.loop.iterate_fixed_point`.
    input_names : sequence of str, optional
        The controller's inputs; default the paper's ``P_pv_1..N, f``.
    starts : sequence of str
        The disturbances the loop starts from (module docstring); the first one is also
        reported at the top level of the result.
    delay_samples : int
        The EMS's communication delay in samples, for the delay-aware settling count.
    top_pu : float, optional
        The highest band's upper bound [p.u.] (``neighbouring_band`` steps down from it);
        default the highest among ``rows``.

    Returns
    -------
    dict
        For the first start at the top level, and per start under ``starts``:
        ``fraction_converged``, ``iterations``, ``loop_gain``, ``first_step_pu``,
        ``iterations_needed_at_loop_gain``, ``samples_to_settle`` (``no_delay``,
        ``with_delay``), ``f_star_minus_label_pu``, ``f_n_star_minus_label_pu``,
        ``physics_at_fixed_point``; plus ``n_test``, ``delay_samples`` and the settings.

    Raises
    ------
    ValueError
        ``rows`` lacks a column the study reads (the controller's inputs, the band, the
        labels); every missing one is named.
    """
    n_dg = microgrid.n_dg
    names = (
        list(input_names)
        if input_names is not None
        else ([f"P_pv_{i}" for i in range(1, n_dg + 1)] + ["f"])
    )
    dg_columns = [f"{kind}_{i}" for kind in ("P_pv", "f_n") for i in range(1, n_dg + 1)]
    needed = dict.fromkeys([*names, *dg_columns, "f", "load_pu", "fn_lower", "fn_upper"])
    missing = [column for column in needed if column not in rows.columns]
    if missing:
        raise ValueError(
            f"the fixed-point study's rows lack the columns {missing} (the controller's "
            "inputs, the f_n band and the labels of an OPF dataset)"
        )
    per_start = {
        start: _study_from(
            rows, controller, microgrid, names, start,
            limits=limits, tol_pu=tol_pu, max_iter=max_iter, fd_step_pu=fd_step_pu,
            delay_samples=delay_samples,
            top_pu=float(rows["fn_upper"].max()) if top_pu is None else float(top_pu),
        )
        for start in starts
    }  # fmt: skip
    first = per_start[starts[0]]
    return {
        **first,
        "n_test": len(rows),
        "inputs": names,
        "tol_pu": tol_pu,
        "max_iter": max_iter,
        "delay_samples": delay_samples,
        "starts": per_start,
    }


def _study_from(
    rows: pd.DataFrame,
    controller: Callable[[np.ndarray], np.ndarray],
    microgrid: Microgrid,
    names: list[str],
    start: str,
    *,
    limits: PhysicsLimits,
    tol_pu: float,
    max_iter: int,
    fd_step_pu: float,
    delay_samples: int,
    top_pu: float,
) -> dict[str, Any]:
    n_dg = microgrid.n_dg
    columns = _row_columns(rows, names, n_dg)
    records = []
    for k, scale in enumerate(served_load_scale(rows)):
        plant = row_plant(microgrid, float(scale))
        band = {"fn_lower": columns["fn_lower"][k], "fn_upper": columns["fn_upper"][k]}
        f0 = plant(start_set_points(band, start, n_dg, top_pu))
        p_pv = columns["p_pv"][k]
        at_row = row_controller(controller, names, columns["inputs"][k])
        # The first step of the loop: with the gain, the iterations a contraction needs.
        step0 = abs(loop_map(at_row, plant, p_pv)(f0) - f0)
        result = iterate_fixed_point(
            at_row, plant, p_pv, f0, tol=tol_pu, max_iter=max_iter, fd_step=fd_step_pu
        )
        records.append(
            {
                "f0": f0,
                "first_step": step0,
                "f_star": result.f_star,
                "iterations": result.iterations,
                "converged": result.converged,
                "loop_gain": result.loop_gain,
                "f_label": columns["f"][k],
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
    error0 = np.abs(table["f0"].to_numpy(float) - table["f_star"].to_numpy(float))
    settle = {
        key: np.array(
            [samples_to_settle(q, e, tol_pu, d) for q, e in zip(gain, error0, strict=True)]
        )
        for key, d in (("no_delay", 0), ("with_delay", delay_samples))
    }
    return {
        "start": start,
        "first_step_pu": {"median": _stat(step0, "median"), "max": _stat(step0, "max")},
        "iterations_needed_at_loop_gain": {
            "median": _stat(needed, "nanmedian"),
            "max": _stat(needed, "nanmax"),
        },
        "samples_to_settle": {key: _summary(values) for key, values in settle.items()},
        "fraction_converged": float(conv.mean()),
        "iterations": {
            "mean": _stat(iters, "mean"),
            "median": _stat(iters, "median"),
            "max": _stat(iters, "max"),
        },
        "loop_gain": {
            **_summary(gain),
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


def controller_study(
    kept: pd.DataFrame,
    test_positions: np.ndarray,
    controller: Any,
    microgrid: Microgrid,
    *,
    limits: PhysicsLimits,
    tol_pu: float,
    max_iter: int,
    fd_step_pu: float,
    starts: Sequence[str],
    delay_samples: int,
) -> dict[str, Any]:
    """:func:`fixed_point_study` of an exported controller on the month rows of its test
    split, and its loop gain at every envelope row's label (``loop_gain_at_envelope_labels``:
    rows, median, max, share below one).

    Parameters
    ----------
    kept : pandas.DataFrame
        The rows the controller was trained and tested on, with its input columns.
    test_positions : numpy.ndarray
        ``iloc`` positions of its test split.
    controller : nnems.learning.export.Controller
        The loaded controller (its ``input_names`` name the inputs).
    microgrid, limits, tol_pu, max_iter, fd_step_pu, starts, delay_samples
        As :func:`fixed_point_study`.
    """
    test = kept.iloc[test_positions]
    study = fixed_point_study(
        test[test["source"] == "month"],
        controller,
        microgrid,
        limits=limits,
        tol_pu=tol_pu,
        max_iter=max_iter,
        fd_step_pu=fd_step_pu,
        input_names=controller.input_names,
        starts=starts,
        delay_samples=delay_samples,
        # The top band of all the rows, not of the test split alone.
        top_pu=float(kept["fn_upper"].max()),
    )
    # The gain near the fixed point at every envelope row (train, val and test).
    envelope_rows = kept[kept["source"].isin(ENVELOPE_SOURCES)]
    gains = gain_at_labels(
        envelope_rows, controller, controller.input_names, microgrid, fd_step_pu=fd_step_pu
    )
    study["loop_gain_at_envelope_labels"] = {
        "rows": int(len(envelope_rows)),
        "median": float(np.median(gains)) if gains.size else None,
        "max": float(np.max(gains)) if gains.size else None,
        "fraction_below_1": float(np.mean(gains < 1.0)) if gains.size else None,
    }
    return study
