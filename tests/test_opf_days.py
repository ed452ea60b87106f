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
    plan_day_starts,
    reconcile_days,
    shift_if_valid,
    soc_columns,
    solve_day,
    solve_month_sequential,
)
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


def parallel_then_reconciled(solver, profiles, soc_initial):
    problems = day_problems(profiles, 20, BAND)
    starts = plan_day_starts(
        profiles,
        soc_initial=soc_initial,
        battery=BATTERY,
        step_hours=SETTINGS.step_hours,
        rated_load_kw=NET.total_rated_load_kw,
        loss_frac=0.004,
    )
    independent = {day: solve_day(solver, problems[day], starts[day]) for day in problems}
    month, report = reconcile_days(
        independent,
        starts,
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
