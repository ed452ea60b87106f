"""Evaluation of no-load frequency set-points through the exact droop power flow.

A learned controller is judged by what its ``f_n`` does to the microgrid, not only by how
close it comes to the OPF's labels: 1e-4 p.u. of f_n moves about 6 kW between two DGs
(docs/model/bases.md), so an error that looks tiny against the labels can undo
the SoC balancing. For every evaluated row the set-points are sent, with the row's load,
to the exact droop power flow (:func:`nnems.grid.powerflow.droop_power_flow_batch`); the PV
power used is the row's, so the battery power follows from the lossless dc link
(docs/model/battery.md):

    P_bat_i = P_inv_i - P_pv_i    [kW],

and the SoC-balancing action is the spread ``max_i P_bat_i - min_i P_bat_i`` [kW] (zero
when all batteries charge or discharge alike, as the labels do once the SoCs are equal).

Constraint excess, per row (zero inside the limits):

- voltage band: ``max(v_min - V_min, V_max - v_max, 0)`` [p.u.];
- frequency band: ``max(f_min - f, f - f_max, 0)`` [p.u.];
- power sharing: ``max(e - e_max, 0)`` [%], with ``e = max_i |P_inv_i - P_share_i| /
  |P_share_i|`` against each DG's rated share (the OPF's constraint; ``P_avg`` for equal
  ratings); undefined, and not counted, where the mean inverter power is below
  ``sharing_min_p_avg_kw`` (every load shed).

A violation is an excess above ``eps``; counts are reported above ``eps``, ``10 eps`` and
``100 eps`` for the predictions and, through the same power flow, for the labels themselves
(the labels come from a linearised MILP, so they too can leave a band by its linearisation
error). Defaults: ``eps = 1e-6 p.u.`` for V and f (the label check's frequency tolerance,
10^4 times the power flow's mismatch tolerance) and ``1e-3 %`` for sharing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from nnems.grid.battery import Battery
from nnems.grid.microgrid import Microgrid

__all__ = [
    "EPS_MULTIPLES",
    "PhysicsLimits",
    "balancing_spread_kw",
    "compare_with_labels",
    "constraint_excess",
    "evaluate_set_points",
    "served_load_scale",
    "violation_counts",
]

EPS_MULTIPLES: tuple[int, ...] = (1, 10, 100)


@dataclass(frozen=True)
class PhysicsLimits:
    """Operating limits and the violation thresholds ``eps``.

    Parameters
    ----------
    v_min_pu, v_max_pu : float
        Voltage band [p.u.].
    f_min_pu, f_max_pu : float
        Frequency band [p.u.].
    sharing_error_max_pct : float
        Largest power-sharing error [%].
    eps_v_pu, eps_f_pu : float
        Violation thresholds of the voltage and frequency excess [p.u.].
    eps_sharing_pct : float
        Violation threshold of the sharing excess [%].
    sharing_min_p_avg_kw : float
        Below this ``|P_avg|`` [kW] the sharing error is undefined.
    """

    v_min_pu: float = 0.95
    v_max_pu: float = 1.0
    f_min_pu: float = 0.98
    f_max_pu: float = 1.02
    sharing_error_max_pct: float = 60.0
    eps_v_pu: float = 1e-6
    eps_f_pu: float = 1e-6
    eps_sharing_pct: float = 1e-3
    sharing_min_p_avg_kw: float = 0.1

    @classmethod
    def from_config(cls, opf: Mapping[str, Any], physics: Mapping[str, Any]) -> PhysicsLimits:
        """From the ``opf`` section and ``learning.physics``."""
        return cls(
            v_min_pu=opf["v_min_pu"],
            v_max_pu=opf["v_max_pu"],
            f_min_pu=opf["f_min_pu"],
            f_max_pu=opf["f_max_pu"],
            sharing_error_max_pct=opf["sharing_error_max_pct"],
            eps_v_pu=physics["eps_v_pu"],
            eps_f_pu=physics["eps_f_pu"],
            eps_sharing_pct=physics["eps_sharing_pct"],
            sharing_min_p_avg_kw=physics["sharing_min_p_avg_kw"],
        )

    def eps(self, constraint: str) -> float:
        """The threshold of ``"v"``, ``"f"`` or ``"sharing"``."""
        return {"v": self.eps_v_pu, "f": self.eps_f_pu, "sharing": self.eps_sharing_pct}[constraint]


def served_load_scale(frame: pd.DataFrame) -> np.ndarray:
    """Load scale actually served per row [-]: ``load_pu (1 - shed_kW / P_load)``.

    Without ``shed_kW`` and ``P_load`` columns every load counts as served.
    """
    scale = frame["load_pu"].to_numpy(dtype=float)
    if {"shed_kW", "P_load"} <= set(frame.columns):
        p_load = frame["P_load"].to_numpy(dtype=float)
        shed = frame["shed_kW"].to_numpy(dtype=float)
        served = np.where(p_load > 0, 1.0 - shed / np.where(p_load > 0, p_load, 1.0), 1.0)
        scale = scale * np.clip(served, 0.0, 1.0)
    return scale


def evaluate_set_points(microgrid: Microgrid, f_n: np.ndarray, frame: pd.DataFrame) -> pd.DataFrame:
    """Send set-points through the microgrid's exact droop power flow, row by row.

    Parameters
    ----------
    microgrid : Microgrid
        The network, droop, load model and ratings.
    f_n : numpy.ndarray
        Set-points, shape (n, N) [p.u.].
    frame : pandas.DataFrame
        The n operating points: ``P_pv_1..N`` [kW] (PV power used), ``load_pu`` [-] and,
        optionally, ``shed_kW`` and ``P_load`` [kW] (see :func:`served_load_scale`).

    Returns
    -------
    pandas.DataFrame
        Index of ``frame``; columns ``converged``, ``f`` [p.u.], ``V_min``, ``V_max``
        [p.u.], ``P_inv_i`` and ``P_bat_i`` [kW], ``p_bat_spread_kW`` [kW] (the spread of
        the powers scaled to a battery of the mean energy, :func:`balancing_spread_kw`),
        ``p_avg_kW`` [kW] and ``sharing_error_pct`` [%] (the largest over the DGs, against
        each rated share; NaN where undefined); NaN where the power flow failed.
    """
    n_dg = microgrid.n_dg
    f_n = np.asarray(f_n, dtype=float).reshape(len(frame), n_dg)
    result = microgrid.solve_batch(f_n, served_load_scale(frame))
    p_inv = result["p_inv"] * microgrid.s_base_kva
    p_pv = frame[[f"P_pv_{i}" for i in range(1, n_dg + 1)]].to_numpy(dtype=float)
    p_bat = p_inv - p_pv
    sharing = microgrid.sharing_error_pct(p_inv).max(axis=1)
    out = pd.DataFrame(
        {
            "converged": result["converged"],
            "f": result["f"],
            "V_min": result["v_min"],
            "V_max": result["v_max"],
        },
        index=frame.index,
    )
    for i in range(n_dg):
        out[f"P_inv_{i + 1}"] = p_inv[:, i]
    for i in range(n_dg):
        out[f"P_bat_{i + 1}"] = p_bat[:, i]
    out["p_bat_spread_kW"] = balancing_spread_kw(p_bat, microgrid.battery)
    out["p_avg_kW"] = p_inv.mean(axis=1)
    out["sharing_error_pct"] = sharing
    return out


def balancing_spread_kw(p_bat_kw: np.ndarray, battery: Battery) -> np.ndarray:
    """How unequally the batteries move: the spread over the DGs of ``P_bat_i E_mean / E_i``
    [kW] (the powers of equal batteries as they are), zero when every SoC moves alike."""
    p = np.asarray(p_bat_kw, dtype=float)
    if not battery.equal:
        p = p * (battery.energy_kwh.mean() / battery.energy_kwh)
    return p.max(axis=1) - p.min(axis=1)


def constraint_excess(physics: pd.DataFrame, limits: PhysicsLimits) -> pd.DataFrame:
    """Excess over the V band [p.u.], f band [p.u.] and sharing limit [%] per row.

    Zero inside the limits; NaN where the power flow failed or (sharing) where ``|P_avg|``
    is below ``limits.sharing_min_p_avg_kw``.
    """
    v = np.maximum.reduce(
        [
            limits.v_min_pu - physics["V_min"],
            physics["V_max"] - limits.v_max_pu,
            np.zeros(len(physics)),
        ]
    )
    f = np.maximum.reduce(
        [limits.f_min_pu - physics["f"], physics["f"] - limits.f_max_pu, np.zeros(len(physics))]
    )
    sharing = np.maximum(physics["sharing_error_pct"] - limits.sharing_error_max_pct, 0.0)
    undefined = np.abs(physics["p_avg_kW"]) < limits.sharing_min_p_avg_kw
    sharing = np.where(undefined, np.nan, sharing)
    failed = ~physics["converged"].to_numpy(dtype=bool)
    excess = pd.DataFrame({"v": v, "f": f, "sharing": sharing}, index=physics.index)
    excess.loc[failed] = np.nan
    return excess


def violation_counts(excess: pd.DataFrame, limits: PhysicsLimits) -> dict[str, int]:
    """Rows whose excess is above ``eps``, ``10 eps`` and ``100 eps``, per constraint.

    Keys ``"<constraint>_gt_<k>eps"``, e.g. ``"v_gt_1eps"``, ``"sharing_gt_100eps"``.
    """
    counts: dict[str, int] = {}
    for constraint in ("v", "f", "sharing"):
        values = excess[constraint].to_numpy(dtype=float)
        for k in EPS_MULTIPLES:
            counts[f"{constraint}_gt_{k}eps"] = int(
                np.sum(np.nan_to_num(values, nan=0.0) > k * limits.eps(constraint))
            )
    return counts


def compare_with_labels(
    predicted: pd.DataFrame, label: pd.DataFrame, limits: PhysicsLimits
) -> dict[str, Any]:
    """What predicted set-points do against what the labels do, through the same physics.

    Parameters
    ----------
    predicted, label : pandas.DataFrame
        :func:`evaluate_set_points` of the predictions and of the labels on the same rows.
    limits : PhysicsLimits

    Returns
    -------
    dict
        ``n_rows``; ``pf_failed`` (pred, label); ``p_bat_spread_kW`` (``pred_mean``,
        ``label_mean``, ``pred_max``, ``label_max``, ``abs_diff_mean`` = mean of
        ``|spread_pred - spread_label|``); ``p_bat_abs_err_kW`` (``mean`` and ``max`` of
        ``|P_bat_pred - P_bat_label|`` over rows and DGs); ``f_abs_err_pu`` (``mean``,
        ``max``); ``violations`` (``pred``, ``label``: :func:`violation_counts`);
        ``sharing_undefined`` rows; the ``eps`` used.
    """
    both = predicted["converged"].to_numpy(bool) & label["converged"].to_numpy(bool)
    bat = [c for c in predicted.columns if c.startswith("P_bat_")]
    spread_p = predicted["p_bat_spread_kW"].to_numpy()[both]
    spread_l = label["p_bat_spread_kW"].to_numpy()[both]
    err_bat = np.abs(predicted[bat].to_numpy()[both] - label[bat].to_numpy()[both])
    err_f = np.abs(predicted["f"].to_numpy()[both] - label["f"].to_numpy()[both])

    def stat(values: np.ndarray, how: str) -> float:
        return float(getattr(np, how)(values)) if values.size else float("nan")

    excess_p = constraint_excess(predicted, limits)
    excess_l = constraint_excess(label, limits)
    return {
        "n_rows": len(predicted),
        "pf_failed": {
            "pred": int((~predicted["converged"]).sum()),
            "label": int((~label["converged"]).sum()),
        },
        "p_bat_spread_kW": {
            "pred_mean": stat(spread_p, "mean"),
            "label_mean": stat(spread_l, "mean"),
            "pred_max": stat(spread_p, "max"),
            "label_max": stat(spread_l, "max"),
            "abs_diff_mean": stat(np.abs(spread_p - spread_l), "mean"),
        },
        "p_bat_abs_err_kW": {"mean": stat(err_bat, "mean"), "max": stat(err_bat, "max")},
        "f_abs_err_pu": {"mean": stat(err_f, "mean"), "max": stat(err_f, "max")},
        "violations": {
            "pred": violation_counts(excess_p, limits),
            "label": violation_counts(excess_l, limits),
        },
        "sharing_undefined": int(excess_l["sharing"].isna().sum()),
        "eps": {
            "v_pu": limits.eps_v_pu,
            "f_pu": limits.eps_f_pu,
            "sharing_pct": limits.eps_sharing_pct,
        },
    }
