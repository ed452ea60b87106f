"""The month of OPF steps: sequential in time, parallel over days, SoC carried across days.

Each day is solved step by step from a starting SoC; the last step's SoC is the next day's
start. To solve days at once, a cheap sequential pre-pass of the aggregate energy balance
(:func:`plan_day_starts`) assumes every day's start. The days are then solved in
independent Snakemake jobs of ``run.opf_days_per_job`` consecutive days
(:func:`solve_days`): a job's first day from its assumed start, each later day from the
day before's last SoC, so that within a job the SoC is carried as in the sequential solve.
:func:`reconcile_days` walks all days in order against their true starts, comparing each
with the start it was solved from (its first row's ``SoC_prev``):

- a day whose true start equals the one it was solved from is kept;
- a day whose true start differs only by a common offset ``c`` (every battery shifted
  alike) is kept with its SoC shifted by ``c``, provided no SoC came within a margin of its
  limits, shifted or not: the step OPF's objective and constraints depend on SoC only
  through differences, except the SoC limits, so away from them its optimum is
  shift-equivariant;
- any other day is re-solved from its true start.

The result equals a purely sequential solve (:func:`solve_month_sequential`); a test
proves it. The first step of each day linearises the network model at its band's centre,
not at the previous day's last label, and HiGHS starts it without the previous day's basis,
so that a day's result depends on its start SoC only, not on the job or the days before it.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from nnems.grid.battery import Battery
from nnems.grid.microgrid import Microgrid
from nnems.opf.bands import step_bands
from nnems.opf.step import OpfInfeasible, OpfSolverFailure, StepInputs, StepSolver

logger = logging.getLogger(__name__)


class OpfDayFailed(RuntimeError):
    """A step of a day could not be solved; the message names the day, step and reason."""


def plan_day_starts(
    profiles: pd.DataFrame,
    *,
    soc_initial: Sequence[float],
    battery: Battery,
    step_hours: float,
    rated_load_kw: float,
    loss_frac: float,
) -> dict[str, list[float]]:
    """Assumed starting SoC of every day from the aggregate energy balance.

    Perfect balancing moves every SoC alike: the batteries share the total
    ``P_bat = P_load (1 + loss_frac) - sum_i P_pv_i`` in proportion to their energy
    (:meth:`nnems.grid.battery.Battery.balanced_split_kw`; equal batteries take
    ``P_bat / N_DG`` each), so one common SoC is integrated with the efficiencies and
    clipped at the limits (curtailment or shedding). Only the day-to-day common level
    matters; the reconciliation corrects its error.
    """
    soc0 = np.asarray(soc_initial, dtype=float)
    n_dg = len(soc0)
    p_pv = profiles[[f"P_pv_{i + 1}" for i in range(n_dg)]].to_numpy().sum(axis=1)
    p_bat = profiles["load_pu"].to_numpy() * rated_load_kw * (1 + loss_frac) - p_pv
    change = battery.soc_change_pct(battery.balanced_split_kw(p_bat), step_hours)[:, 0]
    offset = soc0 - soc0.mean()  # the configured initial deviations persist in the plan
    level = float(soc0.mean())
    starts: dict[str, list[float]] = {}
    days = pd.DatetimeIndex(profiles["time"]).tz_convert("UTC").strftime("%Y-%m-%d")
    for day, delta in zip(days, change, strict=True):
        if day not in starts:
            starts[day] = (level + offset).tolist()
        level = min(max(level + delta, battery.soc_min_pct), battery.soc_max_pct)
    return starts


@dataclass
class DayProblem:
    """The inputs of one day: its rows of the profiles and its f_n bands."""

    day: str
    profiles: pd.DataFrame  # rows of this day
    fn_lower: np.ndarray
    fn_upper: np.ndarray


def day_problems(
    profiles: pd.DataFrame, steps: int, band: Mapping[str, float | bool]
) -> dict[str, DayProblem]:
    """Split the horizon into days, each with the bands of its steps."""
    lower, upper = step_bands(profiles["load_pu"].to_numpy(), steps, band)
    days = pd.DatetimeIndex(profiles["time"]).tz_convert("UTC").strftime("%Y-%m-%d")
    problems = {}
    for day in dict.fromkeys(days):
        mask = np.asarray(days == day)
        problems[day] = DayProblem(
            day, profiles.loc[mask].reset_index(drop=True), lower[mask], upper[mask]
        )
    return problems


def days_between(problems: Mapping[str, DayProblem], first: str, last: str) -> list[str]:
    """The days from ``first`` to ``last`` (inclusive, ``YYYY-MM-DD``) of the horizon.

    Raises
    ------
    OpfDayFailed
        A bound that is not a day of the horizon, or ``first`` after ``last``.
    """
    for bound in (first, last):
        if bound not in problems:
            raise OpfDayFailed(
                f"day {bound} is not in the profiles ({min(problems)}..{max(problems)})"
            )
    if first > last:
        raise OpfDayFailed(f"the days {first}..{last} run backwards")
    return [day for day in problems if first <= day <= last]


def split_days(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """The solved days of jobs' frames (each one or more whole days), by UTC day, in order.

    Raises
    ------
    OpfDayFailed
        A day found in more than one frame.
    """
    days: dict[str, pd.DataFrame] = {}
    for frame in frames:
        names = pd.DatetimeIndex(frame["time"]).tz_convert("UTC").strftime("%Y-%m-%d")
        for day in dict.fromkeys(names):
            if day in days:
                raise OpfDayFailed(f"day {day} was solved in two jobs' files")
            days[day] = frame.loc[np.asarray(names == day)].reset_index(drop=True)
    return dict(sorted(days.items()))


def solve_days(
    solver: StepSolver, problems: Sequence[DayProblem], soc_start: Sequence[float]
) -> list[pd.DataFrame]:
    """Consecutive days, the first from ``soc_start``, each later one from the day before's
    last SoC (one job's days: exact given the first day's start)."""
    soc = np.asarray(soc_start, dtype=float)
    frames = []
    for problem in problems:
        frames.append(solve_day(solver, problem, soc))
        soc = frames[-1][soc_columns(frames[-1])].to_numpy()[-1]
    return frames


def solve_day(
    solver: StepSolver,
    problem: DayProblem,
    soc_start: Sequence[float],
    *,
    progress_every: int = 72,
) -> pd.DataFrame:
    """Solve a day's steps in order from ``soc_start``; one row per step.

    Raises
    ------
    OpfDayFailed
        Naming the day, the step (index and time) and what failed (the binding constraint
        families of an infeasible step, or the solver's status).
    """
    net = solver.net
    n_dg = net.n_dg
    s_base = net.s_base_kva
    frame = problem.profiles
    # Columns as arrays once: pandas indexing per step would cost more than the row itself.
    p_pv_avail = frame[[f"P_pv_{i + 1}" for i in range(n_dg)]].to_numpy() / s_base
    load_pu = frame["load_pu"].to_numpy(dtype=float)
    times = frame["time"].tolist()
    irr_columns = [f"irr_{i + 1}" for i in range(n_dg)]
    irr = (
        frame[irr_columns].to_numpy(dtype=float)
        if set(irr_columns) <= set(frame.columns)
        else np.full((len(frame), n_dg), np.nan)
    )
    soc = np.asarray(soc_start, dtype=float)
    previous = None
    solver.forget_warm_start()  # the day's labels depend on its start only, not on its job
    rows = []
    started = time.perf_counter()
    for k in range(len(frame)):
        inputs = StepInputs(
            p_pv_avail=p_pv_avail[k],
            load_pu=float(load_pu[k]),
            soc_prev=soc,
            fn_lower=float(problem.fn_lower[k]),
            fn_upper=float(problem.fn_upper[k]),
        )
        try:
            result = solver.solve(inputs, previous)
        except (OpfInfeasible, OpfSolverFailure) as error:
            raise OpfDayFailed(
                f"day {problem.day}, step {k} ({times[k]}): {type(error).__name__}: {error}"
            ) from None
        rows.append(step_row(times[k], irr[k], inputs, result, net))
        soc = result.soc
        previous = result.exact
        if progress_every and (k + 1) % progress_every == 0:
            elapsed = time.perf_counter() - started
            rate = (k + 1) / elapsed
            logger.info(
                "day %s: %d/%d steps, %.0f steps/s, ETA %.1f s",
                problem.day,
                k + 1,
                len(frame),
                rate,
                (len(frame) - k - 1) / rate,
            )
    return pd.DataFrame(rows)


def step_row(time_k, irr_k: np.ndarray, inputs: StepInputs, result, net) -> dict:
    """One dataset row: the step's inputs, its label and the label's exact re-solve."""
    n_dg, s_base = net.n_dg, net.s_base_kva
    exact = result.exact
    row = {"time": time_k}
    for i in range(n_dg):
        row[f"irr_{i + 1}"] = float(irr_k[i])
        row[f"P_pv_avail_{i + 1}"] = float(inputs.p_pv_avail[i] * s_base)
    for i in range(n_dg):
        row[f"P_pv_{i + 1}"] = float(result.p_pv[i])
    row["load_pu"] = inputs.load_pu
    row["P_load"] = float(net.p_load_rated_pu.sum() * inputs.load_pu * s_base)
    row["fn_lower"], row["fn_upper"] = inputs.fn_lower, inputs.fn_upper
    row["f"] = result.f
    for name, values in (
        ("f_n", result.f_n),
        ("P_inv", result.p_inv),
        ("Q_inv", result.q_inv),
        ("P_bat", result.p_bat),
        ("SoC", result.soc),
        # The SoC the step started from, what a controller measures when it decides.
        ("SoC_prev", inputs.soc_prev),
    ):
        for i in range(n_dg):
            row[f"{name}_{i + 1}"] = float(values[i])
    row["P_loss"] = result.p_loss
    row["V_min"], row["V_max"] = result.v_min, result.v_max
    row["curtail_kW"], row["shed_kW"] = result.curtail_kw, result.shed_kw
    row["dsoc_excess_pct"] = result.dsoc_excess_pct
    row["sharing_excess_kW"] = result.sharing_excess_kw
    row["status"] = result.status
    row["solved_as"] = result.solved_as
    row["mip_gap"] = result.mip_gap
    row["solve_time_s"] = result.solve_time_s
    row["objective"] = result.objective
    row["lin_iterations"] = result.lin_iterations
    row["lin_converged"] = result.lin_converged
    row["f_exact"] = float(exact.f)
    for i in range(n_dg):
        row[f"P_inv_exact_{i + 1}"] = float(exact.p_inv[i] * s_base)
    for i in range(n_dg):
        row[f"Q_inv_exact_{i + 1}"] = float(exact.q_inv[i] * s_base)
    row["V_min_exact"], row["V_max_exact"] = float(exact.v.min()), float(exact.v.max())
    row["P_loss_exact"] = float(exact.p_loss * s_base)
    return row


def soc_columns(frame: pd.DataFrame, prefix: str = "SoC") -> list[str]:
    """The per-DG columns ``{prefix}_1..N`` in DG order: ``SoC`` after each step (the
    default), ``SoC_prev`` before it."""
    return [c for c in frame.columns if re.fullmatch(rf"{prefix}_\d+", str(c))]


def shift_if_valid(
    frame: pd.DataFrame,
    assumed_start: np.ndarray,
    true_start: np.ndarray,
    battery: Battery,
    *,
    deviation_tol_pct: float,
    limit_margin_pct: float,
) -> pd.DataFrame | None:
    """The day shifted to its true start, or None when a shift is not the sequential result."""
    delta = np.asarray(true_start, dtype=float) - np.asarray(assumed_start, dtype=float)
    offset = float(delta.mean())
    if np.max(np.abs(delta - offset)) > deviation_tol_pct:
        return None
    columns = soc_columns(frame)
    soc = frame[columns].to_numpy()
    low, high = battery.soc_min_pct + limit_margin_pct, battery.soc_max_pct - limit_margin_pct
    for trajectory in (soc, soc + offset):
        if trajectory.min() < low or trajectory.max() > high:
            return None
    shifted = frame.copy()
    shifted[columns] = soc + offset
    previous = soc_columns(frame, "SoC_prev")
    shifted[previous] = frame[previous].to_numpy() + offset
    return shifted


@dataclass
class Reconciliation:
    """How each day of the month was obtained."""

    kept: list[str]
    shifted: list[str]
    resolved: list[str]

    def as_dict(self) -> dict[str, int | list[str]]:
        return {
            "days_kept": len(self.kept),
            "days_shifted": len(self.shifted),
            "days_resolved": len(self.resolved),
            "resolved": self.resolved,
        }


def reconcile_days(
    day_frames: Mapping[str, pd.DataFrame],
    soc_initial: Sequence[float],
    resolve: Callable[[str, np.ndarray], pd.DataFrame],
    battery: Battery,
    *,
    deviation_tol_pct: float,
    limit_margin_pct: float,
) -> tuple[pd.DataFrame, Reconciliation]:
    """Chain independently solved days into the sequential month (see the module docstring).

    Parameters
    ----------
    day_frames : mapping of day to frame, in time order
        Each day solved from the SoC of its first row's ``SoC_prev`` columns (an assumed
        start, or the day before's end within a job).
    resolve : callable
        ``resolve(day, soc_start) -> frame`` solves a day again from its true start.
    """
    true_start = np.asarray(soc_initial, dtype=float)
    report = Reconciliation([], [], [])
    chained = []
    for day, frame in day_frames.items():
        assumed = frame[soc_columns(frame, "SoC_prev")].to_numpy()[0]
        if np.max(np.abs(assumed - true_start)) <= deviation_tol_pct:
            accepted = frame
            report.kept.append(day)
        else:
            accepted = shift_if_valid(
                frame,
                assumed,
                true_start,
                battery,
                deviation_tol_pct=deviation_tol_pct,
                limit_margin_pct=limit_margin_pct,
            )
            if accepted is not None:
                report.shifted.append(day)
            else:
                logger.info(
                    "day %s: assumed start %s, true start %s: solving it again",
                    day,
                    np.round(assumed, 6),
                    np.round(true_start, 6),
                )
                accepted = resolve(day, true_start)
                report.resolved.append(day)
        chained.append(accepted)
        true_start = accepted[soc_columns(accepted)].to_numpy()[-1]
    return pd.concat(chained, ignore_index=True), report


def solve_month_sequential(
    solver: StepSolver, problems: Mapping[str, DayProblem], soc_initial: Sequence[float]
) -> pd.DataFrame:
    """The reference: every day in order, each from the previous day's last SoC."""
    soc = np.asarray(soc_initial, dtype=float)
    frames = []
    for problem in problems.values():
        frame = solve_day(solver, problem, soc, progress_every=0)
        frames.append(frame)
        soc = frame[soc_columns(frame)].to_numpy()[-1]
    return pd.concat(frames, ignore_index=True)


def assemble_month(
    day_frames: Mapping[str, pd.DataFrame],
    *,
    profiles: pd.DataFrame,
    soc_initial: Sequence[float],
    steps: int,
    band: Mapping[str, float | bool],
    days_settings: Mapping[str, float],
    microgrid: Microgrid,
    solver_config: Mapping[str, Any],
) -> tuple[pd.DataFrame, Reconciliation]:
    """The month's dataset from its days solved in parallel (:func:`reconcile_days`).

    Parameters
    ----------
    day_frames : mapping of day to frame
        Every day, solved from the start in its first row's ``SoC_prev`` (any order; a
        missing day raises).
    profiles : pandas.DataFrame
        The period's profiles (the days' problems are rebuilt from them for a re-solve).
    soc_initial : sequence of float
        The true start of the first day [%].
    steps : int
        K, the band count.
    band : mapping
        ``opf.fn_band``.
    days_settings : mapping
        ``opf.days``: ``start_deviation_tol_pct``, ``soc_limit_margin_pct`` [%].
    microgrid : Microgrid
        The microgrid of the re-solves (and its batteries' SoC limits).
    solver_config : mapping
        The configuration of :meth:`nnems.opf.step.StepSolver.from_config`, built only when
        a day must be solved again.

    Returns
    -------
    dataset : pandas.DataFrame
        Every step in time order, with the band count in column ``K``.
    report : Reconciliation
        Which days were kept, shifted and solved again.

    Raises
    ------
    OpfDayFailed
        A day of the profiles without a solution, or a re-solve that fails.
    """
    problems = day_problems(profiles, steps, band)
    missing = sorted(set(problems) - set(day_frames))
    if missing:
        raise OpfDayFailed(f"K={steps}: no solution for days {missing}")
    for day, problem in problems.items():
        # A job's file holds whole days of these profiles: a day cut short, or solved on other
        # steps, would otherwise be chained into the month as if complete.
        solved = pd.DatetimeIndex(day_frames[day]["time"])
        expected = pd.DatetimeIndex(problem.profiles["time"])
        if len(solved) != len(expected) or not (solved == expected).all():
            raise OpfDayFailed(
                f"K={steps}: day {day} was solved on {len(day_frames[day])} steps that are not "
                f"the profiles' {len(problem.profiles)} steps of that day"
            )
    solver: StepSolver | None = None

    def resolve(day: str, soc_start: np.ndarray) -> pd.DataFrame:
        nonlocal solver
        solver = solver or StepSolver.from_config(solver_config, microgrid)
        return solve_day(solver, problems[day], soc_start)

    dataset, report = reconcile_days(
        {day: day_frames[day] for day in problems},
        soc_initial,
        resolve,
        microgrid.battery,
        deviation_tol_pct=days_settings["start_deviation_tol_pct"],
        limit_margin_pct=days_settings["soc_limit_margin_pct"],
    )
    dataset.insert(1, "K", steps)
    return dataset, report
