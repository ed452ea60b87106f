"""The OPF from unequal states of charge: labels with imbalance, and how fast it rebalances.

The month's labels start from equal SoC and stay balanced, so a network trained on them
never sees the OPF restore a balance that was lost. This module builds what it needs
(``opf.imbalance``, docs/model/opf.md, "From an unequal start"):

- :func:`solve_from_starts`: the month's first days, sequentially, from each of a list of
  unequal starting SoCs (the month "from perturbed starts"); every row is a label like the
  month's, with ``start`` naming its start;
- :func:`rebalancing_table`: per run, how long the OPF takes to bring the SoC spread below a
  threshold, and what it spent on the way (load shed, PV curtailed, the pairwise-SoC and
  sharing slacks, the highest voltage of the exact power flow).

The SoC-deviation envelope (each DG's SoC minus the mean as sampled dimensions) is
:class:`nnems.opf.envelope.EnvelopeSpec` with ``soc_deviation_pp > 0``; the labels at small
deviations are the same with ``soc_deviation_min_pp`` (log-scaled deviations), and
:func:`spread_by_deviation` shows how their battery powers answer the deviation.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from nnems.opf.days import DayProblem, OpfDayFailed, soc_columns, solve_day
from nnems.opf.step import StepSolver
from nnems.opf.summary import soc_rebalancing

__all__ = [
    "ImbalanceSpec",
    "first_days",
    "imbalance_summary",
    "rebalancing_row",
    "rebalancing_study",
    "rebalancing_table",
    "solve_from_starts",
    "spread_by_deviation",
    "study_physics",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImbalanceSpec:
    """``opf.imbalance``: which K get labels with imbalance, from which starts, how long.

    Attributes
    ----------
    steps : tuple of int
        Band counts K whose imbalance labels are built (the SoC-aware formulations train at
        these K only).
    starts : tuple of tuple of float
        Starting SoC per DG of each perturbed run [%].
    days : int
        Days of the month solved from each start (rebalancing happens within them; the rest
        of the month is the balanced month's).
    threshold_pp : float
        SoC spread that counts as rebalanced [percentage points].
    """

    steps: tuple[int, ...]
    starts: tuple[tuple[float, ...], ...]
    days: int
    threshold_pp: float

    @classmethod
    def from_config(cls, imbalance: Mapping[str, Any]) -> ImbalanceSpec:
        return cls(
            steps=tuple(int(k) for k in imbalance["steps"]),
            starts=tuple(tuple(float(s) for s in start) for start in imbalance["starts"]),
            days=int(imbalance["days"]),
            threshold_pp=float(imbalance["rebalancing_threshold_pp"]),
        )


def first_days(problems: Mapping[str, DayProblem], days: int) -> dict[str, DayProblem]:
    """The first ``days`` days of the horizon, in order.

    Raises
    ------
    ValueError
        The horizon has fewer days.
    """
    if days > len(problems):
        raise ValueError(f"opf.imbalance.days is {days}, but the period has {len(problems)} days")
    return dict(list(problems.items())[:days])


def solve_from_starts(
    solver: StepSolver,
    problems: Mapping[str, DayProblem],
    starts: Sequence[Sequence[float]],
    *,
    label: str = "perturbed",
) -> pd.DataFrame:
    """Solve the given days in order from each start; the rows of all runs, stacked.

    Parameters
    ----------
    solver : StepSolver
        The month's step OPF.
    problems : mapping of day to DayProblem
        The days to solve, in order (:func:`first_days`).
    starts : sequence of sequence of float
        Starting SoC per DG of each run [%].
    label : str
        The rows' ``source``.

    Returns
    -------
    pandas.DataFrame
        The month dataset's columns plus ``start`` (index into ``starts``) and ``source``.

    Raises
    ------
    OpfDayFailed
        Naming the start, the day and the step.
    """
    frames = []
    n_dg = solver.net.n_dg
    for index, start in enumerate(starts):
        soc = np.asarray(start, dtype=float)
        if soc.shape != (n_dg,):
            raise ValueError(f"start {index} has {soc.size} SoC values for {n_dg} DGs: {start}")
        for problem in problems.values():
            try:
                frame = solve_day(solver, problem, soc, progress_every=0)
            except OpfDayFailed as error:
                raise OpfDayFailed(f"from start {index} {list(start)} %: {error}") from None
            frame.insert(1, "start", index)
            frames.append(frame)
            soc = frame[soc_columns(frame)].to_numpy()[-1]
        logger.info(
            "%s run from %s %%: %d days, final SoC %s %%",
            label,
            np.round(np.asarray(start), 3).tolist(),
            len(problems),
            np.round(soc, 3).tolist(),
        )
    out = pd.concat(frames, ignore_index=True)
    out["source"] = label
    return out


def rebalancing_row(
    frame: pd.DataFrame, *, step_hours: float, threshold_pp: float, v_max_pu: float
) -> dict[str, Any]:
    """How one run rebalances and what it spends.

    Parameters
    ----------
    frame : pandas.DataFrame
        One run's rows (one ``start``), in time order.
    step_hours : float
        Step length [h].
    threshold_pp : float
        Spread that counts as rebalanced [pp].
    v_max_pu : float
        The run's voltage ceiling [p.u.], to report the exact power flow's excess.

    Returns
    -------
    dict
        ``spread_initial_pp`` (before the first step), the fields of
        :func:`nnems.opf.summary.soc_rebalancing` (``time_h`` None if never rebalanced),
        ``shed_kWh``, ``shed_steps``, ``curtail_kWh``, ``dsoc_excess_steps``,
        ``dsoc_excess_max_pp``, ``sharing_excess_steps``, ``sharing_excess_kWh``,
        ``v_max_exact_pu`` and ``v_excess_max_pu`` (above ``v_max_pu``, 0 if none).
    """
    soc = frame[soc_columns(frame)].to_numpy(float)
    soc_start = frame[soc_columns(frame, "SoC_prev")].to_numpy(float)[0]
    spread = soc.max(axis=1) - soc.min(axis=1)
    shed = frame["shed_kW"].to_numpy(float)
    curtail = frame["curtail_kW"].to_numpy(float)
    dsoc = frame["dsoc_excess_pct"].to_numpy(float)
    sharing = frame["sharing_excess_kW"].to_numpy(float)
    v_top = float(frame["V_max_exact"].max())
    return {
        "spread_initial_pp": float(soc_start.max() - soc_start.min()),
        **soc_rebalancing(spread, step_hours, threshold_pp),
        "shed_kWh": float(shed.sum() * step_hours),
        "shed_steps": int((shed > 1e-6).sum()),
        "curtail_kWh": float(curtail.sum() * step_hours),
        "dsoc_excess_steps": int((dsoc > 1e-9).sum()),
        "dsoc_excess_max_pp": float(dsoc.max()) if dsoc.size else 0.0,
        "sharing_excess_steps": int((sharing > 1e-6).sum()),
        "sharing_excess_kWh": float(sharing.sum() * step_hours),
        "v_max_exact_pu": v_top,
        "v_excess_max_pu": max(0.0, v_top - v_max_pu),
        "soc_final_pct": soc[-1].tolist(),
    }


def rebalancing_table(
    frame: pd.DataFrame, *, step_hours: float, threshold_pp: float, v_max_pu: float
) -> list[dict[str, Any]]:
    """:func:`rebalancing_row` of every run (``start``) of :func:`solve_from_starts`."""
    return [
        {
            "start": int(start),
            **rebalancing_row(
                rows, step_hours=step_hours, threshold_pp=threshold_pp, v_max_pu=v_max_pu
            ),
        }  # fmt: skip
        for start, rows in frame.groupby("start", sort=True)
    ]


def study_physics(
    study: Mapping[str, Any], own_v_max_pu: float
) -> list[tuple[str, dict[str, dict[str, Any]]]]:
    """The physics the rebalancing study compares, as (label, overrides of the model's
    sections): the scenario's own (no overrides), every other voltage ceiling of
    ``study["v_max_pu"]``, every capacity set of ``study["capacity_ah"]``."""
    variants: list[tuple[str, dict[str, dict[str, Any]]]] = [("scenario", {})]
    for v_max in study["v_max_pu"]:
        if abs(float(v_max) - own_v_max_pu) > 1e-12:
            variants.append((f"V_max {v_max:g} p.u.", {"opf": {"v_max_pu": float(v_max)}}))
    for capacities in study["capacity_ah"]:
        label = "capacity " + "/".join(f"{c:g}" for c in capacities) + " Ah"
        variants.append((label, {"battery": {"capacity_ah": list(capacities)}}))
    return variants


def rebalancing_study(
    model: Mapping[str, Any],
    network_file: str,
    problems: Mapping[str, DayProblem],
    spec: ImbalanceSpec,
    own_runs: pd.DataFrame,
    *,
    study: Mapping[str, Any],
    step_hours: float,
) -> tuple[list[dict[str, Any]], pd.DataFrame]:
    """Every start of ``spec`` under every physics of :func:`study_physics`.

    Parameters
    ----------
    model : mapping
        The microgrid's sections and ``opf`` (``nnems.grid.microgrid.Microgrid.from_config``,
        ``nnems.opf.step.StepSolver.from_config``).
    network_file : str
        The scenario's ``network.json``.
    problems : mapping of day to DayProblem
        The days to solve (:func:`first_days`).
    spec : ImbalanceSpec
        The starts and the threshold.
    own_runs : pandas.DataFrame
        The perturbed runs of the scenario's own physics (:func:`solve_from_starts`), reused
        rather than solved again.
    study : mapping
        ``opf.imbalance.study``.
    step_hours : float
        Step length [h].

    Returns
    -------
    rows : list of dict
        Per physics and start: ``run``, ``physics``, ``start``, ``v_max_pu``, ``capacity_ah``
        and :func:`rebalancing_row`.
    spread : pandas.DataFrame
        ``run``, ``hours`` (end of each step) [h], ``spread_pp`` [pp].
    """
    import copy

    from nnems.grid.microgrid import Microgrid

    rows, spreads = [], []
    for label, overrides in study_physics(study, float(model["opf"]["v_max_pu"])):
        varied = copy.deepcopy(dict(model))
        for section, values in overrides.items():
            varied[section] = {**varied[section], **values}
        if overrides:
            solver = StepSolver.from_config(varied, Microgrid.from_config(varied, network_file))
            runs = solve_from_starts(solver, problems, spec.starts, label="study")
        else:
            runs = own_runs
        table = rebalancing_table(
            runs,
            step_hours=step_hours,
            threshold_pp=spec.threshold_pp,
            v_max_pu=float(varied["opf"]["v_max_pu"]),
        )
        for index, (start, row) in enumerate(zip(spec.starts, table, strict=True)):
            frame = runs[runs["start"] == index]
            row = dict(row)
            if row.pop("start") != index:
                raise ValueError(f"{label}: the runs do not hold start {index} ({list(start)})")
            name = f"{label}, from {'/'.join(f'{s:g}' for s in start)} %"
            rows.append(
                {
                    "run": name,
                    "physics": label,
                    "start": list(start),
                    "v_max_pu": float(varied["opf"]["v_max_pu"]),
                    "capacity_ah": varied["battery"]["capacity_ah"],
                    **row,
                }
            )
            values = frame[soc_columns(frame)].to_numpy(float)
            spreads.append(
                pd.DataFrame(
                    {
                        "run": name,
                        "hours": step_hours * np.arange(1, len(frame) + 1),
                        "spread_pp": values.max(axis=1) - values.min(axis=1),
                    }
                )
            )
            logger.info(
                "%s: below %.1f pp after %s h, V max %.5f p.u., sharing slack %d steps",
                name,
                spec.threshold_pp,
                "never" if row["time_h"] is None else f"{row['time_h']:.2f}",
                row["v_max_exact_pu"],
                row["sharing_excess_steps"],
            )
    return rows, pd.concat(spreads, ignore_index=True)


def imbalance_summary(
    perturbed: pd.DataFrame,
    envelope: pd.DataFrame,
    spec: ImbalanceSpec,
    envelope_spec: Any,
    *,
    label_check: Mapping[str, float],
    step_hours: float,
    v_max_pu: float,
) -> dict[str, Any]:
    """The labels with imbalance judged: the label check of both sets, the rebalancing of
    every perturbed run (:func:`rebalancing_table`), and how often the SoC-deviation envelope
    used the pairwise slack."""
    from nnems.opf.summary import envelope_summary

    return {
        "perturbed": {
            "days": spec.days,
            "starts": [list(s) for s in spec.starts],
            "labels": envelope_summary(perturbed, label_check),
            "rebalancing": rebalancing_table(
                perturbed, step_hours=step_hours, threshold_pp=spec.threshold_pp, v_max_pu=v_max_pu
            ),
        },
        "envelope_soc": {
            "soc_deviation_pp": envelope_spec.soc_deviation_pp,
            "labels": envelope_summary(envelope, label_check) if len(envelope) else {"points": 0},
            "dsoc_excess_rows": int((envelope["dsoc_excess_pct"] > 1e-9).sum()),
        },
    }


#: Edges of the pairwise SoC deviation [pp] by which :func:`spread_by_deviation` groups.
DEVIATION_EDGES_PP = (0.0, 1e-3, 1e-2, 1e-1, 1.0, float("inf"))


def spread_by_deviation(
    labels: pd.DataFrame, edges_pp: Sequence[float] = DEVIATION_EDGES_PP
) -> list[dict[str, Any]]:
    """How far the labels spread the batteries' powers against the SoC deviation they start
    from.

    Per interval ``[low, high)`` of the starting spread ``max_i SoC_prev_i - min_i SoC_prev_i``
    [pp] (``deviation_to_pp`` None for an unbounded last one): the rows, and the quartiles of
    the labels' ``max_i P_bat_i - min_i P_bat_i`` [kW] (None where the interval holds no
    row). A step OPF closes what deviation it can within its step, so the power spread grows
    in proportion to the deviation until the sharing and voltage limits saturate it; this
    table shows where.
    """
    n_dg = sum(1 for c in labels.columns if re.fullmatch(r"SoC_prev_\d+", c))
    if n_dg == 0:
        raise ValueError("the labels have no SoC_prev_i columns: no deviation to table them by")
    soc = labels[[f"SoC_prev_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
    p_bat = labels[[f"P_bat_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
    unusable = ~(np.isfinite(soc).all(axis=1) & np.isfinite(p_bat).all(axis=1))
    if unusable.any():
        raise ValueError(
            f"{int(unusable.sum())} labels have no finite SoC_prev_i or P_bat_i (first at row "
            f"{int(np.flatnonzero(unusable)[0])}); every label of the table must be solved"
        )
    deviation = soc.max(axis=1) - soc.min(axis=1)
    spread = p_bat.max(axis=1) - p_bat.min(axis=1)
    rows = []
    for low, high in zip(edges_pp[:-1], edges_pp[1:], strict=True):
        inside = spread[(deviation >= low) & (deviation < high)]
        quartiles = np.quantile(inside, [0.25, 0.5, 0.75]) if inside.size else [None] * 3
        rows.append(
            {
                "deviation_from_pp": float(low),
                "deviation_to_pp": None if np.isinf(high) else float(high),  # JSON has no inf
                "rows": int(inside.size),
                **{
                    f"p_bat_spread_{name}_kW": None if q is None else float(q)
                    for name, q in zip(("q25", "median", "q75"), quartiles, strict=True)
                },
            }
        )
    return rows
