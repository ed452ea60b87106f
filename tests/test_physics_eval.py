"""Evaluation of set-points through the exact droop power flow (nnems.learning.physics)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from paper_microgrid import DROOP, paper_battery, paper_microgrid

from nnems.grid.microgrid import Microgrid
from nnems.grid.powerflow import DroopParams
from nnems.learning.physics import (
    PhysicsLimits,
    compare_with_labels,
    constraint_excess,
    evaluate_set_points,
    served_load_scale,
    violation_counts,
)


@pytest.fixture(scope="module")
def net() -> Microgrid:
    return paper_microgrid()


@pytest.fixture(scope="module")
def rows() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "P_pv_1": [10.0, 40.0, 0.0, 25.0],
            "P_pv_2": [12.0, 42.0, 0.0, 20.0],
            "P_pv_3": [11.0, 45.0, 0.0, 22.0],
            "load_pu": [1.0, 0.9, 1.4, 1.2],
        }
    )


@pytest.fixture(scope="module")
def labels(rows: pd.DataFrame) -> np.ndarray:
    return np.array(
        [[1.0, 1.0, 1.0], [1.004, 1.004, 1.004], [0.995, 0.995, 0.995], [1.0, 1.0001, 0.9999]]
    )


def test_labels_through_the_physics_have_zero_error_against_themselves(
    net: Microgrid, rows: pd.DataFrame, labels: np.ndarray
) -> None:
    physics = evaluate_set_points(net, labels, rows)
    summary = compare_with_labels(physics, physics, PhysicsLimits())
    assert summary["pf_failed"] == {"pred": 0, "label": 0}
    assert summary["p_bat_spread_kW"]["abs_diff_mean"] == 0.0
    assert summary["p_bat_abs_err_kW"]["max"] == 0.0
    assert summary["violations"]["pred"] == summary["violations"]["label"]


def test_battery_power_is_inverter_power_minus_pv(
    net: Microgrid, rows: pd.DataFrame, labels: np.ndarray
) -> None:
    physics = evaluate_set_points(net, labels, rows)
    for i in (1, 2, 3):
        np.testing.assert_allclose(
            physics[f"P_bat_{i}"], physics[f"P_inv_{i}"] - rows[f"P_pv_{i}"], atol=1e-12
        )
    # Equal set-points: equal inverter powers, so the spread is the PV spread.
    pv = rows[["P_pv_1", "P_pv_2", "P_pv_3"]].to_numpy()
    np.testing.assert_allclose(
        physics["p_bat_spread_kW"][:3], (pv.max(1) - pv.min(1))[:3], atol=1e-9
    )


def test_raising_one_set_point_moves_the_battery_spread_by_delta_over_m_p(
    net: Microgrid, rows: pd.DataFrame
) -> None:
    equal_pv = rows.assign(P_pv_2=rows["P_pv_1"], P_pv_3=rows["P_pv_1"])
    base = np.ones((len(rows), 3))
    delta = 1e-4
    before = evaluate_set_points(net, base, equal_pv)
    after = evaluate_set_points(net, base + [delta, 0.0, 0.0], equal_pv)
    expected_kw = delta / DROOP.m_p * net.s_base_kva  # 6.28 kW
    shift = after["p_bat_spread_kW"] - before["p_bat_spread_kW"]
    np.testing.assert_allclose(shift, expected_kw, rtol=0.02)
    summary = compare_with_labels(after, before, PhysicsLimits())
    assert summary["p_bat_spread_kW"]["abs_diff_mean"] == pytest.approx(expected_kw, rel=0.02)


def test_excess_is_zero_inside_the_limits_and_counted_per_eps_multiple() -> None:
    limits = PhysicsLimits(
        v_min_pu=0.95, v_max_pu=1.0, f_min_pu=0.98, f_max_pu=1.02, sharing_error_max_pct=60.0
    )
    physics = pd.DataFrame(
        {
            "converged": [True, True, True, True, False],
            "V_min": [0.97, 0.95 - 5e-6, 0.97, 0.97, np.nan],
            "V_max": [0.99, 0.99, 1.0 + 5e-5, 0.99, np.nan],
            "f": [1.0, 1.0, 1.0, 0.98 - 2e-4, np.nan],
            "sharing_error_pct": [10.0, 60.0 + 5e-3, 10.0, 10.0, np.nan],
            "p_avg_kW": [5.0, 5.0, 5.0, 0.01, np.nan],
        }
    )
    excess = constraint_excess(physics, limits)
    np.testing.assert_allclose(excess["v"][:4], [0.0, 5e-6, 5e-5, 0.0], atol=1e-15)
    assert np.isnan(excess.loc[4]).all()  # a failed power flow has no excess
    assert np.isnan(excess.loc[3, "sharing"])  # |P_avg| below the threshold: undefined
    counts = violation_counts(excess, limits)
    assert (counts["v_gt_1eps"], counts["v_gt_10eps"], counts["v_gt_100eps"]) == (2, 1, 0)
    assert (counts["f_gt_1eps"], counts["f_gt_10eps"], counts["f_gt_100eps"]) == (1, 1, 1)
    assert (counts["sharing_gt_1eps"], counts["sharing_gt_10eps"]) == (1, 0)


def test_served_load_scale_removes_the_shed_share() -> None:
    frame = pd.DataFrame({"load_pu": [1.0, 1.5], "P_load": [33.0, 49.5], "shed_kW": [0.0, 9.9]})
    np.testing.assert_allclose(served_load_scale(frame), [1.0, 1.5 * 0.8])


def test_sharing_error_is_against_each_dgs_rated_share(rows: pd.DataFrame) -> None:
    """A DG of half the rating carrying half the power of the others shares perfectly."""
    ratings = [100.0, 100.0, 50.0]
    droop = DroopParams.from_physical(rating_kva=ratings, rating_ref_kva=100.0)
    grid = paper_microgrid(droop=droop, rating_kva=ratings)
    physics = evaluate_set_points(grid, np.full((len(rows), 3), 1.0), rows)
    p_inv = physics[["P_inv_1", "P_inv_2", "P_inv_3"]].to_numpy()
    np.testing.assert_allclose(p_inv[:, 2], p_inv[:, 0] / 2, rtol=1e-9)
    np.testing.assert_allclose(physics["sharing_error_pct"], 0.0, atol=1e-7)
    # The same powers on equal ratings: DG 3 is 40 % below the mean.
    equal = paper_microgrid().sharing_error_pct(p_inv)
    np.testing.assert_allclose(equal.max(axis=1), 40.0, rtol=1e-9)


def test_balancing_spread_scales_powers_to_the_batteries_energy(rows: pd.DataFrame) -> None:
    """Batteries of 4000, 4500, 5000 Ah move their SoCs alike when their powers are in
    proportion to their capacity: that spread is zero, the raw power spread is not."""
    from nnems.learning.physics import balancing_spread_kw

    battery = paper_battery(capacity_ah=[4000.0, 4500.0, 5000.0])
    p_bat = np.array([[-8.0, -9.0, -10.0], [-9.0, -9.0, -9.0]])
    spread = balancing_spread_kw(p_bat, battery)
    assert spread[0] == pytest.approx(0.0, abs=1e-12)
    assert spread[1] > 1.0
    np.testing.assert_array_equal(balancing_spread_kw(p_bat, paper_battery()), [2.0, 0.0])


def test_the_fixed_point_study_names_the_columns_its_rows_lack():
    from nnems.closed_loop.fixed_point_study import fixed_point_study

    rows = pd.DataFrame({"P_pv_1": [1.0], "P_pv_2": [1.0], "P_pv_3": [1.0], "f": [1.0]})
    with pytest.raises(ValueError, match=r"lack the columns \['f_n_1', 'f_n_2', 'f_n_3', "
                       r"'load_pu', 'fn_lower', 'fn_upper'\]"):  # fmt: skip
        fixed_point_study(
            rows, lambda x: x[:3], paper_microgrid(),
            limits=PhysicsLimits(), tol_pu=1e-9, max_iter=10, fd_step_pu=1e-6,
        )  # fmt: skip
