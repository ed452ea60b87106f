"""Tests of nnems.grid.powerflow: the exact droop power flow of the islanded microgrid."""

import numpy as np
import pandapower as pp
import pytest

from nnems.grid.network import Network, cigre_lv_microgrid, incidence, to_pandapower
from nnems.grid.powerflow import (
    DroopParams,
    DroopSolution,
    LoadModel,
    PowerFlowDidNotConverge,
    droop_mismatch_jacobian,
    droop_power_flow_at,
    droop_power_flow_batch,
    solve_droop_power_flow,
)

DROOP = DroopParams.from_physical()


@pytest.fixture(scope="module")
def net() -> Network:
    return cigre_lv_microgrid()


@pytest.fixture(scope="module")
def unequal(net: Network) -> DroopSolution:
    return solve_droop_power_flow(net, [1.0052, 1.0050, 1.0049], droop=DROOP, load_scale=1.3)


def test_droop_slopes_in_per_unit() -> None:
    assert DROOP.m_p == pytest.approx(0.005 * 100 / (2 * np.pi * 50))
    assert DROOP.m_p == pytest.approx(1.5915e-3, rel=1e-4)
    assert DROOP.n_q == pytest.approx(0.025)


def test_non_positive_droop_slope_is_rejected() -> None:
    with pytest.raises(ValueError, match="positive"):
        DroopParams(m_p=0.0, n_q=0.025)


def test_solution_mismatch_is_below_tolerance(net: Network, unequal: DroopSolution) -> None:
    mismatch, _ = droop_mismatch_jacobian(
        net, unequal.f, unequal.v, unequal.theta, unequal.f_n, droop=DROOP, load_scale=1.3
    )
    assert np.abs(mismatch).max() < 1e-10
    assert unequal.mismatch < 1e-10


def test_bus_1_is_the_angle_reference(unequal: DroopSolution) -> None:
    assert unequal.theta[0] == 0.0


def test_equal_set_points_share_load_and_losses_equally(net: Network) -> None:
    solution = solve_droop_power_flow(net, 1.0, droop=DROOP, load_scale=1.0)
    assert solution.p_inv.sum() == pytest.approx(0.3299 + solution.p_loss, abs=1e-10)
    np.testing.assert_allclose(solution.p_inv, solution.p_inv.mean(), rtol=1e-12)
    assert solution.p_loss > 0


def test_inverters_follow_their_frequency_droop(unequal: DroopSolution) -> None:
    np.testing.assert_allclose(unequal.p_inv, (unequal.f_n - unequal.f) / DROOP.m_p, rtol=1e-12)


def test_inverters_follow_their_voltage_droop(net: Network, unequal: DroopSolution) -> None:
    expected = (1.0 - unequal.v[net.dg_bus]) / DROOP.n_q
    np.testing.assert_allclose(unequal.q_inv, expected, rtol=1e-12)


def test_losses_equal_the_sum_of_i2r_over_lines(net: Network, unequal: DroopSolution) -> None:
    v_complex = unequal.v * np.exp(1j * unequal.theta)
    current = (incidence(net).T @ v_complex) / (net.r_pu + 1j * net.x_pu * unequal.f)
    assert unequal.p_loss == pytest.approx(float((np.abs(current) ** 2 * net.r_pu).sum()))


def test_raising_one_set_point_by_1e_4_moves_about_6_kw(net: Network) -> None:
    before = solve_droop_power_flow(net, 1.0, droop=DROOP, load_scale=1.0)
    after = solve_droop_power_flow(net, [1.0001, 1.0, 1.0], droop=DROOP, load_scale=1.0)
    shift_kw = after.p_inv_kw - before.p_inv_kw
    # Between the raised DG and each other one: 1e-4 / m_p = 6.28 kW (docs/model/bases.md).
    assert shift_kw[0] - shift_kw[1] == pytest.approx(6.2832, rel=1e-4)
    # The common frequency rises by about 1e-4 / 3, so the raised DG gains about 2/3 of it.
    assert shift_kw[0] == pytest.approx(2 / 3 * 6.2832, rel=0.02)
    assert shift_kw[1] < 0 and shift_kw[2] < 0


def _finite_difference_jacobian(
    net: Network, state: np.ndarray, f_n: np.ndarray, load_model: LoadModel
) -> np.ndarray:
    n_bus = net.n_bus

    def mismatch_at(x: np.ndarray) -> np.ndarray:
        theta = np.concatenate([[0.0], x[: n_bus - 1]])
        v = x[n_bus - 1 : 2 * n_bus - 1]
        mismatch, _ = droop_mismatch_jacobian(
            net, x[-1], v, theta, f_n, droop=DROOP, load_scale=1.2, load_model=load_model
        )
        return mismatch

    step = 1e-7
    columns = []
    for k in range(state.size):
        shift = np.zeros(state.size)
        shift[k] = step
        columns.append((mismatch_at(state + shift) - mismatch_at(state - shift)) / (2 * step))
    return np.column_stack(columns)


@pytest.mark.parametrize(
    "load_model",
    [LoadModel(), LoadModel(a_p=1.3, a_q=2.0, k_pf=1.5, k_qf=-0.7)],
    ids=["constant_power", "exponential"],
)
def test_analytic_jacobian_equals_finite_differences(net: Network, load_model: LoadModel) -> None:
    rng = np.random.default_rng(7)
    # An iterate off the solution, so that every term of the Jacobian is exercised.
    theta = np.concatenate([[0.0], rng.uniform(-0.02, 0.02, net.n_bus - 1)])
    v = rng.uniform(0.95, 1.02, net.n_bus)
    f = 0.993
    f_n = np.array([1.004, 1.003, 1.005])
    _, jacobian = droop_mismatch_jacobian(
        net, f, v, theta, f_n, droop=DROOP, load_scale=1.2, load_model=load_model
    )
    state = np.concatenate([theta[1:], v, [f]])
    numeric = _finite_difference_jacobian(net, state, f_n, load_model)
    scale = np.abs(jacobian).max()
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-6, atol=1e-6 * scale)


def test_frequency_column_includes_the_admittance_derivative(net: Network) -> None:
    # With every inverter's droop removed from the f column, what is left is d(S_network)/df,
    # which is non-zero only through y(f) = 1 / (R + j X f).
    v = np.linspace(1.0, 0.97, net.n_bus)
    theta = np.linspace(0.0, -0.01, net.n_bus)
    _, jacobian = droop_mismatch_jacobian(net, 1.0, v, theta, 1.0, droop=DROOP)
    network_part = jacobian[:, -1].copy()
    network_part[net.dg_bus] -= 1.0 / DROOP.m_p
    assert np.abs(network_part).max() > 1e-3


def _same_solution(a: DroopSolution, b: DroopSolution) -> bool:
    arrays = ("v", "theta", "p_inv", "q_inv", "p_load", "q_load", "f_n")
    scalars = ("f", "p_loss", "q_loss", "iterations", "mismatch")
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in arrays) and all(
        getattr(a, k) == getattr(b, k) for k in scalars
    )


@pytest.mark.parametrize("load_model", [LoadModel(), LoadModel(a_p=1.2, a_q=2.0, k_pf=1.5)])
@pytest.mark.parametrize("warm", [False, True])
def test_the_power_flow_at_fixed_loads_is_the_single_solve_bit_for_bit(
    net: Network, unequal: DroopSolution, load_model: LoadModel, warm: bool
) -> None:
    # The month solves many set-points from one start at one load through one prepared
    # solver; each solve must be the single solve's, and must not disturb the next one
    # (the iterate is updated in place: the start must be copied every time).
    x0 = unequal if warm else None
    at_load = droop_power_flow_at(net, droop=DROOP, load_scale=1.1, load_model=load_model, x0=x0)
    for f_n in ([1.0052, 1.0050, 1.0049], [1.0047, 1.0051, 1.0050], [1.0052, 1.0050, 1.0049]):
        single = solve_droop_power_flow(
            net, f_n, droop=DROOP, load_scale=1.1, load_model=load_model, x0=x0
        )
        assert _same_solution(at_load(f_n), single)
    if warm:
        assert np.array_equal(unequal.v, solve_droop_power_flow(
            net, [1.0052, 1.0050, 1.0049], droop=DROOP, load_scale=1.3).v)  # fmt: skip
    with pytest.raises(PowerFlowDidNotConverge, match="after 1 Newton iterations"):
        droop_power_flow_at(net, droop=DROOP, load_scale=1.5, max_iter=1)(1.0)
    with pytest.raises(ValueError, match="f_n"):
        at_load([1.0, 1.0])


def test_impossible_load_raises_with_the_operating_point(net: Network) -> None:
    with pytest.raises(PowerFlowDidNotConverge) as caught:
        solve_droop_power_flow(net, [1.001, 1.0, 0.999], droop=DROOP, load_scale=50.0)
    message = str(caught.value)
    assert "f_n = [1.001000, 1.000000, 0.999000]" in message
    assert "load scale 50" in message
    assert "last f = " in message and "iterations" in message


def test_exhausted_iteration_budget_raises(net: Network) -> None:
    with pytest.raises(PowerFlowDidNotConverge, match="after 1 Newton iterations") as caught:
        solve_droop_power_flow(net, 1.0, droop=DROOP, load_scale=1.5, max_iter=1)
    assert caught.value.mismatch > 1e-10


def test_constant_impedance_load_consumes_less_below_1_pu(net: Network) -> None:
    constant = solve_droop_power_flow(net, 1.0, droop=DROOP, load_scale=1.5)
    impedance = solve_droop_power_flow(
        net, 1.0, droop=DROOP, load_scale=1.5, load_model=LoadModel(a_p=2.0)
    )
    assert impedance.v[net.p_load_rated_pu > 0].max() < 1.0
    expected = 1.5 * net.p_load_rated_pu * impedance.v**2
    np.testing.assert_allclose(impedance.p_load, expected, rtol=1e-12)
    assert impedance.p_load.sum() < constant.p_load.sum()
    # Less power drawn means a higher common frequency on the same droop lines.
    assert impedance.f > constant.f


def test_frequency_dependent_load_follows_k_pf(net: Network) -> None:
    solution = solve_droop_power_flow(
        net, 1.0, droop=DROOP, load_scale=1.5, load_model=LoadModel(k_pf=2.0)
    )
    expected = 1.5 * net.p_load_rated_pu * (1 + 2.0 * (solution.f - 1))
    np.testing.assert_allclose(solution.p_load, expected, rtol=1e-12)


def test_load_step_at_one_bus_is_served(net: Network) -> None:
    p_load = net.p_load_rated_pu.copy()
    q_load = net.q_load_rated_pu.copy()
    p_load[14] += 0.05  # 5 kW + 3 kvar on bus 15, as in the paper's discharging case
    q_load[14] += 0.03
    base = solve_droop_power_flow(net, 1.0, droop=DROOP)
    step = solve_droop_power_flow(net, 1.0, droop=DROOP, p_load_pu=p_load, q_load_pu=q_load)
    assert step.p_load_kw == pytest.approx(32.99 + 5.0)
    assert step.p_inv_kw.sum() - base.p_inv_kw.sum() == pytest.approx(
        5.0 + step.p_loss_kw - base.p_loss_kw
    )


def test_warm_start_needs_fewer_iterations_and_agrees(net: Network) -> None:
    previous = solve_droop_power_flow(net, [1.004, 1.0041, 1.0039], droop=DROOP, load_scale=1.2)
    f_n = [1.0041, 1.0042, 1.0040]
    cold = solve_droop_power_flow(net, f_n, droop=DROOP, load_scale=1.22)
    warm = solve_droop_power_flow(net, f_n, droop=DROOP, load_scale=1.22, x0=previous)
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.v, cold.v, atol=1e-12)
    assert warm.f == pytest.approx(cold.f, abs=1e-13)


def test_wrong_number_of_set_points_is_rejected(net: Network) -> None:
    with pytest.raises(ValueError, match="one per DG"):
        solve_droop_power_flow(net, [1.0, 1.0], droop=DROOP)


def test_batch_matches_single_solves(net: Network) -> None:
    f_n_rows = np.array([[1.004, 1.0041, 1.0039], [0.998, 0.998, 0.9981]])
    load_scale_rows = np.array([1.0, 1.4])
    batch = droop_power_flow_batch(net, f_n_rows, load_scale_rows, DROOP)
    single = solve_droop_power_flow(net, f_n_rows[1], droop=DROOP, load_scale=1.4)
    assert batch["converged"].all()
    np.testing.assert_allclose(batch["p_inv"][1], single.p_inv, atol=1e-9)
    assert batch["v_min"][1] == pytest.approx(single.v_min, abs=1e-12)


def test_batch_reports_a_failed_row_without_raising(net: Network) -> None:
    f_n_rows = np.full((3, 3), 1.0)
    batch = droop_power_flow_batch(net, f_n_rows, np.array([1.0, 50.0, 1.1]), DROOP)
    np.testing.assert_array_equal(batch["converged"], [True, False, True])
    assert np.isnan(batch["f"][1]) and np.isnan(batch["p_inv"][1]).all()
    assert "load scale 50" in batch["reason"][1]
    assert batch["reason"][2] == ""


@pytest.mark.parametrize("slopes", ["equal", "per DG"])
def test_the_compiled_batch_is_the_row_by_row_batch_bit_for_bit(net: Network, slopes: str) -> None:
    # Many rows in a random order (the learning stage's test rows), with failures: from the
    # warm start alone (a budget of 3 steps after a far row), from both starts (an impossible
    # load), and rows after them, which start from the last success.
    droop = DROOP if slopes == "equal" else DroopParams.from_physical(
        rating_kva=np.array([100.0, 80.0, 120.0]), rating_ref_kva=100.0
    )  # fmt: skip
    rng = np.random.default_rng(3)
    n = 60
    f_n_rows = 1.0 + rng.uniform(-0.01, 0.01, (n, 1)) + rng.uniform(-2e-4, 2e-4, (n, 3))
    load_scale_rows = rng.uniform(0.05, 1.6, n)
    load_scale_rows[[7, 8, 30]] = [50.0, 60.0, 45.0]
    for max_iter in (20, 3):
        compiled = droop_power_flow_batch(
            net, f_n_rows, load_scale_rows, droop, max_iter=max_iter,
            load_model=LoadModel(a_q=2.0, k_qf=1.0),
        )  # fmt: skip
        by_row = droop_power_flow_batch(
            net, f_n_rows, load_scale_rows, droop, max_iter=max_iter,
            load_model=LoadModel(a_q=2.0, k_qf=1.0), compiled_loop=False,
        )  # fmt: skip
        for key in ("f", "p_inv", "q_inv", "v_min", "v_max", "p_loss", "iterations", "converged"):
            assert np.array_equal(compiled[key], by_row[key], equal_nan=key != "converged"), key
        assert compiled["reason"].tolist() == by_row["reason"].tolist()
        assert 3 <= (~compiled["converged"]).sum() < n  # failures, and rows after them


def test_warm_start_from_another_network_is_rejected(net: Network, unequal: DroopSolution) -> None:
    foreign = DroopSolution(**{**unequal.__dict__, "v": unequal.v[:5], "theta": unequal.theta[:5]})
    with pytest.raises(ValueError, match="x0 has 5 bus voltages"):
        solve_droop_power_flow(net, 1.0, droop=DROOP, x0=foreign)


# --- Validation against pandapower's AC power flow --------------------------------------------


def _pandapower_at(
    pp_net: pp.pandapowerNet,
    net: Network,
    x_ohm_50hz: np.ndarray,
    solution: DroopSolution,
    load_scale: float,
) -> pp.pandapowerNet:
    """Set the frequency, loads and sources of ``pp_net`` to the solved operating point."""
    s_base_mva = net.s_base_kva / 1000.0
    pp_net.line["x_ohm_per_km"] = x_ohm_50hz * solution.f
    pp_net.load["p_mw"] = net.p_load_rated_pu[pp_net.load.bus] * load_scale * s_base_mva
    pp_net.load["q_mvar"] = net.q_load_rated_pu[pp_net.load.bus] * load_scale * s_base_mva
    pp_net.ext_grid.loc[0, ["vm_pu", "va_degree"]] = [
        solution.v[net.dg_bus[0]],
        np.degrees(solution.theta[net.dg_bus[0]]),
    ]
    pp_net.sgen["p_mw"] = solution.p_inv[1:] * s_base_mva
    pp_net.sgen["q_mvar"] = solution.q_inv[1:] * s_base_mva
    pp.runpp(
        pp_net,
        algorithm="nr",
        init="flat",
        tolerance_mva=1e-12,
        calculate_voltage_angles=True,
        numba=False,
    )
    return pp_net


def test_droop_power_flow_agrees_with_pandapower(net: Network) -> None:
    rng = np.random.default_rng(20200501)
    n_points = 50
    pp_net = to_pandapower(net, 1.0)
    x_ohm_50hz = pp_net.line["x_ohm_per_km"].to_numpy().copy()
    # DG1 is the slack at its solved voltage; DG2 and DG3 inject their solved P and Q.
    pp.create_ext_grid(pp_net, bus=int(net.dg_bus[0]), vm_pu=1.0, va_degree=0.0)
    for bus in net.dg_bus[1:]:
        pp.create_sgen(pp_net, bus=int(bus), p_mw=0.0, q_mvar=0.0)

    worst_v, worst_p_kw, worst_q_kvar = 0.0, 0.0, 0.0
    for _ in range(n_points):
        f_n = rng.uniform(0.99, 1.01) + rng.uniform(-2e-4, 2e-4, net.n_dg)
        load_scale = float(rng.uniform(0.5, 1.7))
        solution = solve_droop_power_flow(net, f_n, droop=DROOP, load_scale=load_scale)
        result = _pandapower_at(pp_net, net, x_ohm_50hz, solution, load_scale)
        worst_v = max(worst_v, float(np.abs(result.res_bus.vm_pu.to_numpy() - solution.v).max()))
        worst_p_kw = max(
            worst_p_kw, abs(result.res_ext_grid.p_mw.iloc[0] * 1000 - solution.p_inv_kw[0])
        )
        worst_q_kvar = max(
            worst_q_kvar, abs(result.res_ext_grid.q_mvar.iloc[0] * 1000 - solution.q_inv_kvar[0])
        )
    assert worst_v < 1e-6
    assert worst_p_kw < 1e-3
    assert worst_q_kvar < 1e-3
