"""Days solved in parallel and reconciled equal a purely sequential solve."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from paper_microgrid import paper_microgrid, paper_network

from nnems.data.profiles import build_profiles
from nnems.opf.days import (
    OpfDayFailed,
    day_problems,
    days_between,
    plan_day_starts,
    reconcile_days,
    shift_if_valid,
    soc_columns,
    solve_day,
    solve_days,
    solve_month_sequential,
    split_days,
)
from nnems.opf.highs_model import HighsStep
from nnems.opf.step import OpfSettings, StepSolver

BAND = {"low_pu": 0.99, "high_pu": 1.01, "higher_load_lower_band": True}
NET = paper_network()
MICROGRID = paper_microgrid()
BATTERY = MICROGRID.battery
SETTINGS = OpfSettings()


@pytest.fixture(scope="module")
def profiles(repo) -> pd.DataFrame:
    """Three days of the committed dark May (scenario dark_month), through the real ingestion:
    from 13 % its batteries reach the floor, from 60 % they stay clear of both limits."""
    frame, _ = build_profiles(
        irradiance_path=repo / "data/raw/irradiance_trondheim_2020-05_dark.csv",
        irradiance_format="plain",
        load_path=repo / "data/raw/load_trondheim_2020-05.csv",
        load_format="plain",
        irradiance_timezone=None,
        load_timezone=None,
        period_start="2020-05-01T00:00:00+00:00",
        period_end="2020-05-04T00:00:00+00:00",
        step_minutes=5,
        max_gap_hours=3,
        n_dg=3,
        gain_low=1.0,
        gain_high=1.14,
        seed=20200501,
        load_rescale=[0.85, 1.5],
        c1=0.30717,
        c2=-2.19443,
        n_panels=232,
    )
    return frame


@pytest.fixture(scope="module")
def solver() -> StepSolver:
    return StepSolver(MICROGRID, SETTINGS)


def parallel_then_reconciled(solver, profiles, soc_initial, days_per_job=1):
    """The month as the workflow builds it: jobs of ``days_per_job`` days, each job's first
    day from the plan's assumed start, then the reconciliation."""
    problems = day_problems(profiles, 20, BAND)
    starts = plan_day_starts(
        profiles,
        soc_initial=soc_initial,
        battery=BATTERY,
        step_hours=SETTINGS.step_hours,
        rated_load_kw=NET.total_rated_load_kw,
        loss_frac=0.004,
    )
    days = list(problems)
    frames = []
    for first in range(0, len(days), days_per_job):
        job = days[first : first + days_per_job]
        frames += solve_days(solver, [problems[day] for day in job], starts[job[0]])
    month, report = reconcile_days(
        split_days(frames),
        soc_initial,
        lambda day, soc: solve_day(solver, problems[day], soc),
        BATTERY,
        deviation_tol_pct=1e-9,
        limit_margin_pct=1.0,
    )
    return problems, month, report


@pytest.mark.parametrize(
    "soc_initial",
    [
        pytest.param([60.0, 60.0, 60.0], id="away-from-limits"),
        pytest.param([13.0, 13.0, 13.0], id="reaching-the-soc-floor"),
    ],
)
def test_parallel_days_equal_the_sequential_solve(solver, profiles, soc_initial):
    problems, month, report = parallel_then_reconciled(solver, profiles, soc_initial)
    sequential = solve_month_sequential(solver, problems, soc_initial)
    columns = soc_columns(sequential)
    assert len(month) == len(sequential) == 3 * 288
    assert np.max(np.abs(month[columns].to_numpy() - sequential[columns].to_numpy())) < 1e-6
    assert month["f_n_1"].to_numpy() == pytest.approx(sequential["f_n_1"].to_numpy(), abs=1e-9)
    # Both paths of the reconciliation are exercised: shifted days, and re-solved days at
    # the SoC floor, where a shift is not the sequential answer.
    if soc_initial[0] > 50:
        assert report.shifted and not report.resolved
    else:
        assert report.resolved


def test_a_job_of_days_carries_the_soc_and_needs_no_reconciliation_inside(solver, profiles):
    """At the SoC floor a day solved alone from the plan's start must be solved again; in a
    job of three days each day starts from the day before's end, and every day is kept."""
    soc_initial = [13.0, 13.0, 13.0]
    _, _, alone = parallel_then_reconciled(solver, profiles, soc_initial)
    assert alone.resolved == ["2020-05-03"]
    problems, month, report = parallel_then_reconciled(
        solver, profiles, soc_initial, days_per_job=3
    )
    assert report.kept == ["2020-05-01", "2020-05-02", "2020-05-03"]
    assert not report.shifted and not report.resolved
    sequential = solve_month_sequential(solver, problems, soc_initial)
    columns = soc_columns(sequential)
    assert np.max(np.abs(month[columns].to_numpy() - sequential[columns].to_numpy())) < 1e-9
    assert month["f_n_1"].to_numpy() == pytest.approx(sequential["f_n_1"].to_numpy(), abs=1e-12)


def test_shift_is_refused_when_the_deviations_differ(solver, profiles):
    problem = day_problems(profiles, 20, BAND)["2020-05-01"]
    frame = solve_day(solver, problem, [60.0, 60.0, 60.0], progress_every=0)
    assumed = np.array([60.0, 60.0, 60.0])
    common = shift_if_valid(
        frame, assumed, assumed + 0.5, BATTERY, deviation_tol_pct=1e-9, limit_margin_pct=1.0
    )
    assert common is not None
    assert common["SoC_2"].to_numpy() == pytest.approx(frame["SoC_2"].to_numpy() + 0.5)
    unequal = shift_if_valid(
        frame,
        assumed,
        assumed + np.array([0.5, 0.5, 0.6]),
        BATTERY,
        deviation_tol_pct=1e-9,
        limit_margin_pct=1.0,
    )
    assert unequal is None


def test_a_failing_step_names_day_and_step(profiles):
    bad = StepSolver(MICROGRID, OpfSettings(v_min_pu=0.95, v_max_pu=0.97))
    problem = day_problems(profiles, 20, BAND)["2020-05-02"]
    with pytest.raises(OpfDayFailed, match=r"day 2020-05-02, step 0 .*voltage_limits"):
        solve_day(bad, problem, [60.0, 60.0, 60.0])


def test_a_day_solved_after_another_equals_the_day_solved_alone(profiles, monkeypatch):
    """A job of several days reuses one solver: its warm HiGHS basis must not reach into the
    next day (where a step's optimum is not unique the basis selects among the optima), so
    that the labels do not depend on how the days are split into jobs."""
    problems = day_problems(profiles, 20, BAND)
    shared = StepSolver(MICROGRID, SETTINGS)
    assert SETTINGS.backend == "highs"
    solve_day(shared, problems["2020-05-01"], [60.0, 60.0, 60.0], progress_every=0)
    warm_runs = []
    run = HighsStep._run

    def recording_run(self, offset):
        warm_runs.append(self._basis is not None)
        return run(self, offset)

    monkeypatch.setattr(HighsStep, "_run", recording_run)
    after = solve_day(shared, problems["2020-05-02"], [55.0, 55.0, 55.0], progress_every=0)
    assert warm_runs[0] is False  # the day's first run is cold, as in a new job
    assert all(warm_runs[1:])  # and its later steps keep the warm start
    alone = solve_day(StepSolver(MICROGRID, SETTINGS), problems["2020-05-02"], [55.0, 55.0, 55.0])
    labels = [c for c in alone.columns if c.startswith(("f_n_", "P_inv_", "SoC_"))]
    pd.testing.assert_frame_equal(after[labels], alone[labels], check_exact=True)


def test_the_days_of_jobs_files_are_split_by_day_and_a_day_twice_is_refused(solver, profiles):
    problems = day_problems(profiles, 20, BAND)
    assert days_between(problems, "2020-05-02", "2020-05-03") == ["2020-05-02", "2020-05-03"]
    with pytest.raises(OpfDayFailed, match=r"day 2020-06-01 is not in the profiles"):
        days_between(problems, "2020-05-02", "2020-06-01")
    with pytest.raises(OpfDayFailed, match=r"2020-05-03\.\.2020-05-01 run backwards"):
        days_between(problems, "2020-05-03", "2020-05-01")
    frames = {d: solve_day(solver, problems[d], [60.0] * 3, progress_every=0) for d in problems}
    # Jobs of two days and of one day, in any order.
    two = pd.concat([frames["2020-05-02"], frames["2020-05-03"]], ignore_index=True)
    days = split_days([two, frames["2020-05-01"]])
    assert list(days) == ["2020-05-01", "2020-05-02", "2020-05-03"]
    for day, frame in frames.items():
        pd.testing.assert_frame_equal(days[day], frame)
    with pytest.raises(OpfDayFailed, match=r"day 2020-05-02 was solved in two jobs' files"):
        split_days([two, frames["2020-05-02"]])
