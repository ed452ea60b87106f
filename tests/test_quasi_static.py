"""The month in closed loop (``nnems.closed_loop.quasi_static``) on small synthetic profiles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from paper_microgrid import DROOP, paper_battery, paper_microgrid

from nnems.closed_loop.controllers import FixedDroop, Measurement, PolicyFromCallable
from nnems.closed_loop.month import month_metrics, soc_spread
from nnems.closed_loop.quasi_static import (
    LoopSettings,
    MonthPlant,
    closed_loop_month,
    resample_profiles,
)
from nnems.grid.microgrid import PowerFlowSettings
from nnems.grid.network import Network
from nnems.grid.powerflow import solve_droop_power_flow

MICROGRID = paper_microgrid()


def _plant() -> MonthPlant:
    return MonthPlant(MICROGRID)


def _profiles(n: int = 4, p_pv=(40.0, 38.0, 36.0), load: float = 1.0) -> pd.DataFrame:
    time = pd.date_range("2020-05-01", periods=n, freq="5min", tz="UTC")
    frame = pd.DataFrame({"time": time, "load_pu": np.full(n, load)})
    for i, value in enumerate(p_pv, start=1):
        frame[f"P_pv_{i}"] = value
    return frame


def _cols(prefix: str) -> list[str]:
    return [f"{prefix}_{i}" for i in (1, 2, 3)]


def test_the_plant_at_a_step_load_solves_and_retries_as_its_solve() -> None:
    # Within a step the month solves every set-point from the last step's solution; the
    # per-step solver must give the very solutions and the same count, retries included.
    previous = _plant().solve(np.full(3, 1.005), 1.2)
    one, step = _plant(), _plant()
    at_step = step.at_load(1.25, previous)
    for f_n in ([1.0052, 1.0050, 1.0049], [1.0046, 1.0051, 1.005]):
        expected = one.solve(np.array(f_n), 1.25, x0=previous)
        got = at_step(np.array(f_n))
        assert got.f == expected.f and np.array_equal(got.v, expected.v)
        assert np.array_equal(got.p_inv, expected.p_inv) and got.iterations == expected.iterations
    assert step.solves == one.solves == 2
    assert step.last is None  # a step's solves leave the plant's own warm start alone
    # A start from which Newton fails within three steps (voltages at half their values),
    # while a flat start converges: both retry from the flat start, and count it.
    bad = replace(previous, v=previous.v * 0.5)
    tight = MonthPlant(replace(MICROGRID, power_flow=PowerFlowSettings(max_iter=3)))
    expected = tight.solve(np.full(3, 1.004), 1.2, x0=bad)
    assert tight.solves == 2
    tight.solves = 0
    got = tight.at_load(1.2, bad)(np.full(3, 1.004))
    assert got.f == expected.f and np.array_equal(got.v, expected.v) and tight.solves == 2


def test_resample_profiles_interpolates_linearly() -> None:
    frame = _profiles(2)
    frame.loc[1, "load_pu"] = 1.5
    out = resample_profiles(frame, 1)
    assert len(out) == 6
    np.testing.assert_allclose(out["load_pu"], [1.0, 1.1, 1.2, 1.3, 1.4, 1.5])


def test_fixed_droop_month_is_the_droop_power_flow(network: Network) -> None:
    battery = paper_battery()
    frame = closed_loop_month(
        _profiles(), FixedDroop(1.0), _plant(), battery, [50.0, 50.0, 50.0],
        loop=LoopSettings(loop_gain=False),
    )  # fmt: skip
    exact = solve_droop_power_flow(network, 1.0, droop=DROOP, load_scale=1.0)
    np.testing.assert_allclose(frame["f"], exact.f, atol=1e-12)
    np.testing.assert_allclose(frame[_cols("P_inv")].iloc[0], exact.p_inv_kw, atol=1e-9)
    p_bat = exact.p_inv_kw - np.array([40.0, 38.0, 36.0])
    np.testing.assert_allclose(frame[_cols("P_bat")].iloc[0], p_bat, atol=1e-9)
    # SoC after k steps: 50 % minus k times one step's change (charging: eta_charge).
    step = battery.soc_change_pct(p_bat, 5.0 / 60.0)
    np.testing.assert_allclose(frame[_cols("SoC")].iloc[2], 50.0 + 3 * step, atol=1e-9)
    assert frame["loop_converged"].all() and (frame["loop_iterations"] == 1).all()


def test_full_battery_curtails_pv_and_keeps_the_ac_point(network: Network) -> None:
    battery = paper_battery(soc_max_pct=90.0)
    frame = closed_loop_month(
        _profiles(2), FixedDroop(1.0), _plant(), battery, [89.9999, 50.0, 50.0],
        loop=LoopSettings(loop_gain=False),
    )  # fmt: skip
    exact = solve_droop_power_flow(network, 1.0, droop=DROOP, load_scale=1.0)
    np.testing.assert_allclose(frame[_cols("P_inv")].iloc[1], exact.p_inv_kw, atol=1e-9)
    assert frame["SoC_1"].iloc[-1] == pytest.approx(90.0)
    assert frame["curtail_kW"].iloc[1] == pytest.approx(40.0 - exact.p_inv_kw[0], rel=1e-9)
    assert frame["P_bat_1"].iloc[1] == pytest.approx(0.0, abs=1e-9)
    assert frame["shed_kW"].sum() == 0.0


def test_empty_battery_sheds_load_until_it_holds(network: Network) -> None:
    battery = paper_battery(soc_min_pct=10.0)
    dt_h = 5.0 / 60.0
    frame = closed_loop_month(
        _profiles(2, p_pv=(0.0, 0.0, 0.0), load=1.2), FixedDroop(1.0), _plant(),
        battery, [10.0005, 60.0, 60.0], loop=LoopSettings(loop_gain=False),
    )  # fmt: skip
    first = frame.iloc[0]
    assert first["served"] < 1.0 and first["shed_kW"] > 0.0
    allowed = battery.max_discharge_kw(np.array([10.0005]), dt_h)[0]
    assert first["P_inv_1"] <= allowed + 1e-6
    assert frame["SoC_1"].min() >= 10.0 - 1e-12


def test_fixed_point_equals_the_iterated_samples(network: Network) -> None:
    # f_n = a f + (1 - a) c + offsets: loop gain a (the plant passes f_n's mean through).
    a, c = 0.6, 1.002
    offsets = np.array([1e-4, 0.0, -1e-4])

    def law(x: np.ndarray) -> np.ndarray:
        return a * x[-1] + (1.0 - a) * c + offsets

    settings = LoopSettings(sample_period_s=1.0, tol_pu=1e-12, loop_gain=True)
    frame = closed_loop_month(
        _profiles(2), PolicyFromCallable(law), _plant(), paper_battery(),
        [50.0, 50.0, 50.0], loop=settings,
    )  # fmt: skip
    # The direct iteration of the samples from the fixed-droop start.
    f = solve_droop_power_flow(network, 1.0, droop=DROOP).f
    for _ in range(200):
        f = solve_droop_power_flow(network, law(np.array([0, 0, 0, f])), droop=DROOP).f
    assert frame["f"].iloc[0] == pytest.approx(f, abs=1e-11)
    assert frame["loop_gain"].iloc[0] == pytest.approx(a, rel=1e-3)
    assert frame["loop_converged"].all()


def test_an_expanding_loop_is_flagged(network: Network) -> None:
    def law(x: np.ndarray) -> np.ndarray:
        return np.full(3, 1.5 * x[-1] - 0.5 * 1.0)  # gain 1.5 around f = 1 - m_p P / 3

    settings = LoopSettings(sample_period_s=60.0, max_iter=3)
    frame = closed_loop_month(
        _profiles(2), PolicyFromCallable(law), _plant(), paper_battery(),
        [50.0, 50.0, 50.0], loop=settings,
    )  # fmt: skip
    assert not frame["loop_converged"].any()
    assert frame["loop_gain"].iloc[0] == pytest.approx(1.5, rel=1e-3)


def test_month_metrics_on_a_hand_made_trace() -> None:
    time = pd.date_range("2020-05-01", periods=4, freq="5min", tz="UTC")
    frame = pd.DataFrame({"time": time, "f": 1.0, "V_min": 0.97, "V_max": 1.0})
    for i, soc in enumerate(([50, 50, 50, 10], [50, 51, 52, 10], [50, 50, 53, 10]), start=1):
        frame[f"SoC_{i}"] = soc
        frame[f"P_inv_{i}"] = 10.0
        frame[f"P_bat_{i}"] = -1.0
    frame["curtail_kW"] = [0.0, 0.0, 1.2, 0.0]
    frame["shed_kW"] = [0.0, 0.0, 0.0, 6.0]
    frame["unbalanced_kW"] = 0.0
    frame["loop_converged"] = True
    frame["loop_iterations"] = 1
    frame["loop_gain"] = [0.5, 0.9, 1.1, np.nan]
    frame.attrs["step_hours"] = 5.0 / 60.0
    reference = frame.copy()
    for i in (1, 2, 3):
        reference[f"SoC_{i}"] = 50.0
    reference["shed_kW"] = 0.0
    np.testing.assert_allclose(soc_spread(frame), [0, 1, 3, 0])
    m = month_metrics(frame, battery=paper_battery(), f_band=(0.98, 1.02),
                      v_band=(0.95, 1.0), penalties=(1.0, 100.0), reference=reference)  # fmt: skip
    assert m["soc_spread_pct"] == pytest.approx({"max": 3, "mean": 1, "p99": 2.94, "final": 0})
    assert m["curtailed_kWh"] == pytest.approx(0.1)
    assert m["shed_kWh"] == pytest.approx(0.5)
    assert m["time_at_soc_limits"]["share_any_at_min"] == pytest.approx(0.25)
    assert m["loop"]["gain_max"] == pytest.approx(1.1)
    assert m["loop"]["share_gain_below_1"] == pytest.approx(2 / 3)
    assert m["regret"]["soc_spread_mean_pp"] == pytest.approx(1.0)
    assert m["regret"]["soc_spread_max_excess_pp"] == pytest.approx(3.0)
    assert m["regret"]["share_within_1pp"] == pytest.approx(0.75)
    # objective regret per step: pairwise |dSoC| (0, 2, 6, 0) + 600 shed (curtail in both).
    assert m["regret"]["objective_mean"] == pytest.approx((2 + 6 + 600) / 4)
    assert m["violations"]["f_steps"] == 0 and m["violations"]["v_steps"] == 0


def test_measurement_carries_the_load() -> None:
    m = Measurement(1.0, np.ones(3), np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3))
    assert m.load_pu is None


def test_settling_with_delay_counts_d_plus_one_samples_per_contraction() -> None:
    from nnems.closed_loop.loop import samples_to_settle

    # e_k = 0.5^k: 1e-3 -> 1e-9 takes ceil(log(1e-6)/log(0.5)) = 20 samples without delay.
    assert samples_to_settle(0.5, 1e-3, 1e-9) == 20.0
    # With a delay of 2 every factor 0.5 takes 3 samples (the first two at the held
    # set-points): 3 * 20.
    assert samples_to_settle(0.5, 1e-3, 1e-9, delay=2) == 60.0
    assert samples_to_settle(-0.5, 1e-3, 1e-9, delay=2) == 60.0
    assert samples_to_settle(0.5, 1e-10, 1e-9, delay=2) == 1.0
    assert np.isnan(samples_to_settle(1.0, 1e-3, 1e-9, delay=2))


def test_the_delayed_iteration_is_the_delayed_recurrence() -> None:
    from nnems.closed_loop.loop import iterate_delayed

    # A linear loop f -> f_n = a f + b -> plant f = mean(f_n): f_{k+1} = a f_{k-d} + b.
    a, b, f0, d = 0.8, 0.2, 0.9, 2
    held = np.full(3, 0.95)
    applied, f, failed = iterate_delayed(
        lambda f_n: float(np.mean(f_n)), lambda f: np.full(3, a * f + b), f0, held, 7, d
    )
    fs = [f0]
    pending = [held, held]
    for _ in range(7):
        pending.append(np.full(3, a * fs[-1] + b))
        fs.append(float(np.mean(pending.pop(0))))
    assert f == pytest.approx(fs[-1], abs=1e-15) and not failed
    assert applied == pytest.approx(np.full(3, fs[-1]))
    # The first d samples run at the held set-points.
    assert fs[1] == pytest.approx(0.95) and fs[2] == pytest.approx(0.95)
    # A plant without a solution stops the loop at the last good set-points.
    calls = []

    def plant(f_n: np.ndarray) -> float:
        calls.append(1)
        return float("nan") if len(calls) == 3 else float(np.mean(f_n))

    applied, f, failed = iterate_delayed(plant, lambda f: np.full(3, a * f + b), f0, held, 5, 0)
    assert failed and len(calls) == 3
    assert f == pytest.approx(a * (a * f0 + b) + b)


def test_the_month_reports_settling_with_the_delay(network: Network) -> None:
    a, c = 0.6, 1.002

    def law(x: np.ndarray) -> np.ndarray:
        return np.full(3, a * x[-1] + (1.0 - a) * c)

    frames = {
        d: closed_loop_month(
            _profiles(2),
            PolicyFromCallable(law),
            _plant(),
            paper_battery(),
            [50.0] * 3,
            loop=LoopSettings(sample_period_s=1.0, tol_pu=1e-12, delay_samples=d),
        )  # fmt: skip
        for d in (0, 2)
    }
    # The same fixed point; every factor of the gain takes three samples with the delay.
    assert frames[2]["f"].to_numpy() == pytest.approx(frames[0]["f"].to_numpy(), abs=1e-12)
    n0, n2 = frames[0]["loop_samples"].iloc[0], frames[2]["loop_samples"].iloc[0]
    assert n2 == 3 * n0


def test_an_unsettled_delayed_loop_iterates_its_samples(network: Network) -> None:
    # Gain 0.99 and 5 samples a step: the fixed point is not reached; the samples are run
    # with the delay, the first two at the held fixed-droop set-points.
    def law(x: np.ndarray) -> np.ndarray:
        return np.full(3, 0.99 * x[-1] + 0.01 * 1.004)

    frame = closed_loop_month(
        _profiles(2), PolicyFromCallable(law), _plant(), paper_battery(), [50.0] * 3,
        loop=LoopSettings(sample_period_s=60.0, tol_pu=1e-12, delay_samples=2),
        f_n_initial=1.0,
    )  # fmt: skip
    f = solve_droop_power_flow(network, 1.0, droop=DROOP).f
    pending = [np.full(3, 1.0)] * 2
    for _ in range(5):
        pending.append(law(np.array([0, 0, 0, f])))
        f = solve_droop_power_flow(network, pending.pop(0), droop=DROOP).f
    assert not frame["loop_converged"].iloc[0]
    assert frame["f"].iloc[0] == pytest.approx(f, abs=1e-11)


def test_month_rebalancing_and_limits_against_the_reference() -> None:
    # The OPF's spread 6, 3, 0.5, 0.4, 0.3 pp: below 1 pp after step 3. The controller's
    # 6, 4, 2, 0.9, 0.8: after step 4, 4/3 of the OPF's time, then at most 0.5 pp from it.
    time = pd.date_range("2020-05-01", periods=5, freq="5min", tz="UTC")

    def month(spread, v_max, p_inv) -> pd.DataFrame:
        frame = pd.DataFrame({"time": time, "f": 1.0, "V_min": 0.97, "V_max": v_max})
        frame["SoC_1"] = 50.0 + np.asarray(spread)
        frame["SoC_2"] = 50.0
        frame["SoC_3"] = 50.0 + 0.5 * np.asarray(spread)
        for i in (1, 2, 3):
            frame[f"P_inv_{i}"] = p_inv[i - 1]
            frame[f"P_bat_{i}"] = 0.0
        frame["curtail_kW"] = frame["shed_kW"] = frame["unbalanced_kW"] = 0.0
        frame["loop_converged"], frame["loop_iterations"], frame["loop_gain"] = True, 1, 0.5
        frame.attrs["step_hours"] = 5.0 / 60.0
        return frame

    reference = month([6, 3, 0.5, 0.4, 0.3], 1.0, (10.0, 10.0, 10.0))
    # DG 1 carries 17 kW against a mean of 10: 70 % sharing error, beyond epsilon = 60 %.
    frame = month([6, 4, 2, 0.9, 0.8], [1.0, 1.0003, 1.0, 1.0, 1.0], (17.0, 6.5, 6.5))
    m = month_metrics(
        frame, battery=paper_battery(), f_band=(0.98, 1.02), v_band=(0.95, 1.0),
        penalties=(1.0, 100.0), reference=reference, sharing_max_pct=60.0,
    )  # fmt: skip
    assert m["rebalancing"]["time_h"] == pytest.approx(4 * 5 / 60)
    assert m["rebalancing_vs_reference"]["reference_time_h"] == pytest.approx(3 * 5 / 60)
    assert m["rebalancing_vs_reference"]["time_ratio"] == pytest.approx(4 / 3)
    assert m["rebalancing_vs_reference"]["max_abs_diff_after_pp"] == pytest.approx(0.5)
    # From step 4 on (both below 1 pp): 0.9 - 0.4 and 0.8 - 0.3, both above the OPF's.
    assert m["rebalancing_vs_reference"]["max_excess_after_pp"] == pytest.approx(0.5)
    better = month_metrics(
        month([6, 4, 0.4, 0.1, 0.0], 1.0, (10.0, 10.0, 10.0)), battery=paper_battery(),
        f_band=(0.98, 1.02), v_band=(0.95, 1.0), penalties=(1.0, 100.0), reference=reference,
    )  # fmt: skip
    # Better balanced than the OPF at every step once both are below 1 pp (from step 3: 0.4,
    # 0.1, 0 against 0.5, 0.4, 0.3): |diff| up to 0.3, the excess at most -0.1.
    assert better["rebalancing_vs_reference"]["max_abs_diff_after_pp"] == pytest.approx(0.3)
    assert better["rebalancing_vs_reference"]["max_excess_after_pp"] == pytest.approx(-0.1)
    assert m["limits"]["v_excess_max_pu"] == pytest.approx(3e-4)
    assert m["limits"]["sharing_beyond_limit_steps"] == 5
    assert m["limits"]["sharing_excess_max_pct"] == pytest.approx(10.0)


def test_the_comparison_has_one_row_per_controller_and_empty_cells_where_none_ran() -> None:
    from nnems.closed_loop.comparison import comparison_markdown, controller_comparison

    cases = {
        "cases": {
            "charging": {"fixed_droop": {"reduction_vs_fixed_pct": 0.0, "settling_time_s": 0.0},
                         "nn_central": {"reduction_vs_fixed_pct": 96.1, "settling_time_s": 1.2}},
            "discharging": {"nn_central": {"reduction_vs_fixed_pct": 87.8,
                                           "reduction_vs_fixed_after_load_step_pct": 80.0}},
            "charging_imbalanced": {"nn_central_soc": {"soc_dif_slope_after_pct_per_s": -0.05}},
        }
    }  # fmt: skip
    month = {"controllers": {"nn_central": {"soc_spread_pct": {"max": 0.3},
                                            "loop": {"gain_max": 0.99}}}}  # fmt: skip
    starts = {
        "imbalanced": {
            "controllers": {
                "nn_central_soc": {
                    "rebalancing": {"time_h": 20.0},
                    "rebalancing_vs_reference": {"time_ratio": 1.1, "max_abs_diff_after_pp": 0.2},
                }
            }
        }
    }
    table = controller_comparison(
        cases, month, starts, certificates={"nn_central": {"gain_abs_bound": 1.07}}
    )
    assert table["controller"].tolist() == ["fixed_droop", "nn_central", "nn_central_soc"]
    row = table.set_index("controller")
    assert row.loc["nn_central", "discharging_after_step_cut_pct"] == 80.0
    assert row.loc["nn_central", "certified_gain_bound"] == 1.07
    assert row.loc["nn_central_soc", "imbalanced_vs_opf"] == 1.1
    assert row.loc["nn_central_soc", "imbalanced_rebalancing_h"] == 20.0
    assert row.loc["nn_central_soc", "imbalanced_soc_dif_slope_pct_per_s"] == -0.05
    assert np.isnan(row.loc["fixed_droop", "month_spread_max_pp"])  # it did not run: empty
    text = comparison_markdown(table)
    assert "| nn_central_soc |" in text and "| nan" not in text


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_the_settling_count_is_what_the_delayed_loop_takes(delay) -> None:
    from nnems.closed_loop.loop import iterate_delayed, samples_to_settle

    # f_{k+1} = g f_{k-d} + (1 - g) f*, from set-points held at f0 (a linear plant f = f_n).
    g, f_star, f0, tol = 0.5, 1.0, 1.001, 1e-6
    for samples in range(1, 200):
        _, f, _ = iterate_delayed(
            lambda f_n: float(f_n[0]), lambda f: np.array([g * f + (1 - g) * f_star]),
            f0, np.array([f0]), samples, delay,
        )  # fmt: skip
        if abs(f - f_star) <= tol:
            break
    assert samples_to_settle(g, abs(f0 - f_star), tol, delay) == samples


def test_a_step_counts_once_beyond_the_sharing_limit_however_many_dgs_exceed_it() -> None:
    time = pd.date_range("2020-05-01", periods=2, freq="5min", tz="UTC")
    frame = pd.DataFrame({"time": time, "f": 1.0, "V_min": 0.97, "V_max": 1.0})
    # Step 0: errors 150 / 50 / 100 % (two DGs beyond 60 %); step 1 balanced.
    for i, p in enumerate(((25.0, 10.0), (5.0, 10.0), (0.0, 10.0)), start=1):
        frame[f"P_inv_{i}"] = p
        frame[f"SoC_{i}"] = 50.0
        frame[f"P_bat_{i}"] = 0.0
    frame["curtail_kW"] = frame["shed_kW"] = frame["unbalanced_kW"] = 0.0
    frame["loop_converged"], frame["loop_iterations"], frame["loop_gain"] = True, 1, np.nan
    m = month_metrics(frame, battery=paper_battery(), f_band=(0.98, 1.02), v_band=(0.95, 1.0),
                      penalties=(1.0, 100.0), sharing_max_pct=60.0)  # fmt: skip
    assert m["limits"]["sharing_beyond_limit_steps"] == 1
    assert m["limits"]["sharing_excess_max_pct"] == pytest.approx(90.0)
