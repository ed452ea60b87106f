"""The step OPF: a hand-checked step, the f_n bands, slacks, labels and infeasibility."""

from __future__ import annotations

import numpy as np
import pytest
from paper_microgrid import DROOP, paper_battery, paper_microgrid, paper_network

from nnems.grid.powerflow import DroopParams, solve_droop_power_flow
from nnems.opf.bands import fn_band
from nnems.opf.step import OpfInfeasible, OpfSettings, StepInputs, StepOpf, StepSolver

NET = paper_network()
MICROGRID = paper_microgrid()


@pytest.fixture(scope="module")
def solver() -> StepSolver:
    return StepSolver(MICROGRID, OpfSettings())


def step(p_pv_kw, load_pu=1.0, soc=(50.0, 50.0, 50.0), band=(0.995, 0.996)) -> StepInputs:
    return StepInputs(
        p_pv_avail=np.asarray(p_pv_kw, dtype=float) / NET.s_base_kva,
        load_pu=load_pu,
        soc_prev=np.asarray(soc, dtype=float),
        fn_lower=band[0],
        fn_upper=band[1],
    )


# --- f_n bands ------------------------------------------------------------------------------


def test_k20_highest_load_gets_the_lowest_band():
    lower, upper = fn_band(np.array([1.0]), 20)
    assert lower[0] == pytest.approx(0.99) and upper[0] == pytest.approx(0.991)


def test_k20_band_edges_follow_floor_of_x_k():
    # x = 0.5 -> b = 10 -> [1.01 - 11 w, 1.01 - 10 w] with w = 0.001
    lower, upper = fn_band(np.array([0.5, 0.049]), 20)
    assert lower == pytest.approx([0.999, 1.009])
    assert upper == pytest.approx([1.000, 1.010])


def test_band_direction_is_a_switch():
    lower, upper = fn_band(np.array([1.0, 0.0]), 20, higher_load_lower_band=False)
    assert lower == pytest.approx([1.009, 0.99])
    assert upper == pytest.approx([1.010, 0.991])


def test_k1_is_the_fixed_bounds():
    lower, upper = fn_band(np.linspace(0.1, 1.0, 7), 1)
    assert np.all(lower == 0.99) and np.allclose(upper, 1.01)


def test_band_rejects_load_outside_unit_interval():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        fn_band(np.array([1.2]), 5)


# --- one step --------------------------------------------------------------------------------


def test_no_pv_equal_soc_step_by_hand(solver):
    """Night, equal SoC: every battery carries a third of load plus losses, f_n at the band
    centre (the tie-break), f on the droop line, SoC down by P_bat dT / (eta V C)."""
    s, b = solver.settings, MICROGRID.battery
    result = solver.solve(step([0.0, 0.0, 0.0], load_pu=1.0, band=(0.995, 0.996)))
    exact = solve_droop_power_flow(NET, result.f_n, droop=DROOP, load_scale=1.0)
    share_kw = (NET.total_rated_load_kw + exact.p_loss_kw) / 3
    assert result.p_inv == pytest.approx([share_kw] * 3, abs=1e-4)
    assert result.p_bat == pytest.approx(result.p_inv, abs=1e-9)
    assert result.f_n == pytest.approx([0.9955] * 3, abs=1e-9)
    assert result.f == pytest.approx(0.9955 - DROOP.m_p * share_kw / 100, abs=1e-9)
    soc_drop = share_kw / b.eta_discharge * s.step_hours / b.energy_kwh[0] * 100
    assert result.soc == pytest.approx([50.0 - soc_drop] * 3, abs=1e-9)
    assert result.curtail_kw == pytest.approx(0.0, abs=1e-6)
    assert result.shed_kw == pytest.approx(0.0, abs=1e-6)


def test_unequal_pv_moves_to_the_inverters_not_the_batteries(solver):
    result = solver.solve(step([30.0, 28.0, 26.0], load_pu=1.2))
    assert np.ptp(result.p_bat) == pytest.approx(0.0, abs=1e-6)
    assert result.p_inv[0] - result.p_inv[2] == pytest.approx(4.0, abs=1e-6)
    assert np.ptp(result.soc) == pytest.approx(0.0, abs=1e-9)
    # 4 kW between two DGs needs f_n apart by m_p * 4 kW (about 6.4e-5 p.u.).
    assert result.f_n[0] - result.f_n[2] == pytest.approx(DROOP.m_p * 0.04, abs=1e-9)


def test_voltage_ceiling_at_v_n_limits_the_power_shift(solver):
    """With V_max = V_n = 1 a DG pushed to take much more P than its neighbours would have
    to absorb Q (V above 1): the batteries cannot be balanced in one step. Raising the
    ceiling restores the balance, so the limit, not the solver, is what binds."""
    inputs = step([30.0, 26.0, 22.0], load_pu=1.2)
    assert np.ptp(solver.solve(inputs).p_bat) > 0.5
    relaxed = StepSolver(MICROGRID, OpfSettings(v_max_pu=1.05)).solve(inputs)
    assert np.ptp(relaxed.p_bat) == pytest.approx(0.0, abs=1e-6)


def test_label_equals_its_exact_re_solve(solver):
    result = solver.solve(step([55.0, 48.0, 60.0], load_pu=1.4))
    assert result.lin_converged
    assert abs(result.f - result.exact.f) < 1e-8
    assert np.max(np.abs(result.p_inv - result.exact.p_inv_kw)) < 1e-3
    again = solve_droop_power_flow(NET, result.f_n, droop=DROOP, load_scale=1.4)
    assert again.f == pytest.approx(result.exact.f, abs=1e-12)


@pytest.mark.parametrize(
    "pv_kw, load_pu, soc, sheds",
    [
        ([55.0, 48.0, 60.0], 1.4, (50.0, 50.0, 50.0), False),
        ([5.0, 5.0, 5.0], 1.0, (10.0, 10.0, 10.0), True),  # empty batteries: served < 1
    ],
)
def test_the_labels_voltages_and_losses_are_cvxpys_own_values(solver, pv_kw, load_pu, soc, sheds):
    """The step's V_min, V_max and P_loss come from numpy (v_bus_value, p_loss_value), not
    from cvxpy's evaluation of the expressions: the same values to the bit, also with shedding."""
    result = solver.solve(step(pv_kw, load_pu=load_pu, soc=soc))
    assert (result.shed_kw > 1.0) == sheds
    # The solver's compiled LP holds plain values; the cvxpy problem it was compiled from,
    # given those values, evaluates its expressions.
    opf = solver.relaxed
    reference = StepOpf(MICROGRID, solver.settings, integral=False)
    for name, holder in opf._terms.items():
        reference._terms[name].save_value(holder.value)
    v_bus = reference.expr["v_bus"].value
    assert np.array_equal(opf.v_bus_value(), v_bus)
    assert opf.p_loss_value() == float(reference.expr["p_loss"].value)
    assert (result.v_min, result.v_max) == (v_bus.min(), v_bus.max())
    assert result.p_loss == float(reference.expr["p_loss"].value) * NET.s_base_kva


def test_full_battery_curtails_pv_and_flags_it(solver):
    s = MICROGRID.battery
    result = solver.solve(step([70.0, 70.0, 70.0], load_pu=0.9, soc=(s.soc_max_pct,) * 3))
    assert result.curtail_kw > 100.0
    assert result.soc == pytest.approx([s.soc_max_pct] * 3, abs=1e-9)
    assert result.shed_kw == pytest.approx(0.0, abs=1e-6)


def test_empty_battery_at_night_sheds_load_and_flags_it(solver):
    s = MICROGRID.battery
    result = solver.solve(step([0.0, 0.0, 0.0], load_pu=1.0, soc=(s.soc_min_pct,) * 3))
    assert result.shed_kw == pytest.approx(NET.total_rated_load_kw, rel=1e-6)
    assert result.soc == pytest.approx([s.soc_min_pct] * 3, abs=1e-9)


def test_partly_lit_empty_battery_sheds_only_the_deficit(solver):
    s = MICROGRID.battery
    result = solver.solve(step([5.0, 5.0, 5.0], load_pu=1.0, soc=(s.soc_min_pct,) * 3))
    served_kw = NET.total_rated_load_kw - result.shed_kw
    assert served_kw + result.exact.p_loss_kw == pytest.approx(15.0, abs=1e-3)
    assert result.lin_converged


def test_unreachable_voltage_band_names_the_family():
    # No voltage reaches V_n = 1 with a ceiling of 0.97, not even with every load shed.
    settings = OpfSettings(v_min_pu=0.95, v_max_pu=0.97)
    with pytest.raises(OpfInfeasible, match="voltage_limits"):
        StepSolver(MICROGRID, settings).solve(step([20.0, 20.0, 20.0], load_pu=1.0))


def test_lossless_battery_recovers_the_papers_soc_equation():
    lossless = paper_microgrid(battery=paper_battery(eta_charge=1.0, eta_discharge=1.0))
    settings = OpfSettings()
    result = StepSolver(lossless, settings).solve(step([0.0, 0.0, 0.0], load_pu=1.0))
    # The paper: SoC_k = SoC_{k-1} - P_bat dT / (V_bat C) * 100 %.
    expected = 50.0 - result.p_bat * settings.step_hours / (550.0 * 4500.0 / 1000) * 100
    assert result.soc == pytest.approx(expected, abs=1e-9)


# --- unequal DGs ------------------------------------------------------------------------------


def test_unequal_ratings_share_by_rating_within_the_limit():
    """DG 3 of half the rating: the sharing limit holds against each rated share
    S_i / sum(S) of the total, and the exact re-solve uses the rating-scaled slopes."""
    ratings = [100.0, 100.0, 50.0]
    droop = DroopParams.from_physical(rating_kva=ratings, rating_ref_kva=100.0)
    grid = paper_microgrid(droop=droop, rating_kva=ratings)
    settings = OpfSettings(sharing_error_max_pct=20.0)
    result = StepSolver(grid, settings).solve(step([40.0, 10.0, 10.0], load_pu=1.2))
    share = result.p_inv.sum() * np.array(ratings) / sum(ratings)
    error = np.abs(result.p_inv - share) / share
    assert error.max() <= 0.20 + 1e-6
    assert result.exact.p_inv_kw == pytest.approx(result.p_inv, abs=1e-3)
    # The droop line of DG 3 is twice as steep: (f_n - f) = m_p,3 P_3 with m_p,3 = 2 m_p.
    m_p = np.array(droop.m_p)
    assert result.f_n - result.f == pytest.approx(m_p * result.p_inv / 100.0, abs=1e-9)


def test_unequal_capacities_balance_the_socs_not_the_powers():
    """Batteries of 4000, 4500 and 5000 Ah from equal SoC: the OPF keeps the SoCs equal, so
    each battery's power is in proportion to its capacity."""
    capacity = np.array([4000.0, 4500.0, 5000.0])
    grid = paper_microgrid(battery=paper_battery(capacity_ah=capacity))
    result = StepSolver(grid, OpfSettings()).solve(step([25.0, 25.0, 25.0], load_pu=1.0))
    assert np.ptp(result.soc) == pytest.approx(0.0, abs=1e-7)
    assert result.p_bat / capacity == pytest.approx(np.full(3, result.p_bat[0] / 4000.0), rel=1e-5)
    assert np.ptp(result.p_bat) > 1.0  # unequal powers: equal powers would spread the SoCs


# --- soft limits ------------------------------------------------------------------------------


def test_a_step_from_beyond_the_pairwise_limit_is_solved_and_flagged(solver):
    """From a 12 pp spread (above dSoC_max = 10) a hard limit has no solution; the soft one
    narrows the spread as far as it can and flags what remains above the limit."""
    result = solver.solve(step([20.0, 20.0, 20.0], load_pu=1.0, soc=(62.0, 50.0, 56.0)))
    spread = np.ptp(result.soc)
    assert spread < 12.0
    assert result.dsoc_excess_pct == pytest.approx(spread - 10.0, abs=1e-6)
    assert result.shed_kw == pytest.approx(0.0, abs=1e-6)


def test_no_load_is_shed_while_other_batteries_can_serve_it(solver):
    """At night with DG 1's battery at its floor: its sharing gives way (flagged) and the
    other batteries serve the whole load, instead of shedding it."""
    b = MICROGRID.battery
    result = solver.solve(step([0.0, 0.0, 0.0], load_pu=1.0, soc=(b.soc_min_pct, 15.0, 15.0)))
    assert result.shed_kw == pytest.approx(0.0, abs=1e-6)
    assert result.p_bat[0] <= 1e-9  # the empty battery does not discharge
    assert result.sharing_excess_kw > 1.0


def test_the_slacks_are_unused_where_the_limits_hold(solver):
    result = solver.solve(step([30.0, 28.0, 26.0], load_pu=1.2))
    assert result.dsoc_excess_pct == pytest.approx(0.0, abs=1e-9)
    assert result.sharing_excess_kw == pytest.approx(0.0, abs=1e-9)


def test_rebalancing_time_is_the_first_step_below_the_threshold():
    from nnems.opf.summary import soc_rebalancing

    spread = np.array([10.0, 6.0, 2.0, 0.9, 1.2, 0.4])
    result = soc_rebalancing(spread, 0.5)
    assert result["time_h"] == pytest.approx(2.0)  # the end of the 4th half-hour step
    assert result["spread_max_after_pp"] == pytest.approx(1.2)
    assert soc_rebalancing(np.array([5.0, 4.0]), 0.5)["time_h"] is None
