"""Tests of the reduced-order droop-inverter model and of the metrics read from its traces.

The model's equilibria are the droop power flow's; the metrics (``nnems.closed_loop.metrics``) are
checked on a hand-made trace where every number is known.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from paper_microgrid import DROOP, paper_battery, paper_microgrid

from nnems.closed_loop import dynamics
from nnems.closed_loop.controllers import FixedDroop, Measurement
from nnems.closed_loop.droop_inverter_step import MAX_DG, numpy_sum
from nnems.closed_loop.dynamics import (
    Case,
    Event,
    NetworkDidNotConverge,
    SimulationParameters,
    _AlgebraicNetwork,
    charging_case,
    discharging_case,
    simulate,
)
from nnems.closed_loop.metrics import balancing_metrics, p_bat_spread, settling_time
from nnems.data.pv import panel_power
from nnems.grid.network import Network
from nnems.grid.powerflow import LoadModel, solve_droop_power_flow

PV_KW_PER_W_M2 = 0.30717 * 232 / 1000  # slope of P_pv [kW per W/m2] above the threshold
MICROGRID = paper_microgrid()


@pytest.fixture(scope="module")
def net(network) -> Network:
    return network


def _cols(prefix: str, n_dg: int = 3) -> list[str]:
    return [f"{prefix}_{i}" for i in range(1, n_dg + 1)]


def _quiet_case(duration_s: float = 1.0, **changes: object) -> Case:
    settings: dict[str, object] = {
        "name": "quiet",
        "duration_s": duration_s,
        "irr_w_m2": (600.0, 600.0, 600.0),
        "load_scale": 1.0,
        "soc_pct": (50.0, 50.0, 50.0),
        "f_n": 1.005,
        "events": (),
        "capacity_ah": 5.0,
    }
    settings.update(changes)
    return Case(**settings)  # type: ignore[arg-type]


def _row(frame: pd.DataFrame, t_s: float) -> pd.Series:
    return frame.iloc[int(np.argmin(np.abs(frame["t"].to_numpy() - t_s)))]


def test_no_events_stays_at_the_droop_power_flow(net: Network) -> None:
    frame = simulate(_quiet_case(), FixedDroop(1.005), MICROGRID)
    exact = solve_droop_power_flow(net, 1.005, droop=DROOP)
    np.testing.assert_allclose(frame["f"], exact.f, rtol=0, atol=1e-9)
    np.testing.assert_allclose(frame[_cols("P_inv")], np.tile(exact.p_inv_kw, (len(frame), 1)),
                               rtol=0, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(frame[_cols("Q_inv")], np.tile(exact.q_inv_kvar, (len(frame), 1)),
                               rtol=0, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(frame["V_min"], exact.v_min, rtol=0, atol=1e-9)
    np.testing.assert_allclose(frame["V_max"], exact.v_max, rtol=0, atol=1e-9)


def test_constant_impedance_loads_stay_at_their_power_flow(net: Network) -> None:
    model = LoadModel(a_p=2.0, a_q=2.0)
    grid = paper_microgrid(load_model=model)
    frame = simulate(_quiet_case(0.5, load_scale=1.5), FixedDroop(1.005), grid)
    exact = solve_droop_power_flow(net, 1.005, droop=DROOP, load_scale=1.5, load_model=model)
    np.testing.assert_allclose(frame["f"], exact.f, rtol=0, atol=1e-9)
    np.testing.assert_allclose(frame[_cols("P_inv")].iloc[-1], exact.p_inv_kw, rtol=0, atol=1e-6)


def test_output_is_sampled_at_the_output_interval(net: Network) -> None:
    params = SimulationParameters(output_interval_s=0.02)
    frame = simulate(_quiet_case(0.5), FixedDroop(1.005), MICROGRID, params)
    np.testing.assert_allclose(frame["t"], np.arange(26) * 0.02, rtol=0, atol=1e-12)


def test_irradiation_step_leaves_inverter_power_unchanged(net: Network) -> None:
    case = _quiet_case(1.5, events=(Event.irradiation_step(0.5, 3, 400.0),))
    frame = simulate(case, FixedDroop(1.005), MICROGRID)
    p_inv = frame[_cols("P_inv")].to_numpy()
    np.testing.assert_allclose(p_inv, np.tile(p_inv[0], (len(frame), 1)), rtol=0, atol=1e-9)


def test_irradiation_step_moves_battery_power_by_minus_the_pv_change(net: Network) -> None:
    case = _quiet_case(1.5, events=(Event.irradiation_step(0.5, 3, 400.0),))
    frame = simulate(case, FixedDroop(1.005), MICROGRID)
    first, last = frame.iloc[0], frame.iloc[-1]
    pv_change = -200.0 * PV_KW_PER_W_M2  # after ten PV time constants
    assert last["P_pv_3"] - first["P_pv_3"] == pytest.approx(pv_change, abs=1e-3)
    assert last["P_bat_3"] - first["P_bat_3"] == pytest.approx(-pv_change, abs=1e-3)
    assert last["P_bat_1"] == pytest.approx(first["P_bat_1"], abs=1e-9)


def test_pv_power_follows_the_irradiation_with_a_first_order_lag(net: Network) -> None:
    params = SimulationParameters(tau_pv_s=0.1)
    case = _quiet_case(0.8, events=(Event.irradiation_step(0.5, 1, 300.0),))
    frame = simulate(case, FixedDroop(1.005), MICROGRID, params)
    before = float(panel_power(600.0, 0.30717, -2.19443)) * 0.232
    after = float(panel_power(300.0, 0.30717, -2.19443)) * 0.232
    expected = after + (before - after) * np.exp(-1.0)  # one time constant after the step
    assert _row(frame, 0.6)["P_pv_1"] == pytest.approx(expected, rel=1e-6)


def test_load_step_settles_at_the_power_flow_with_the_stepped_load(net: Network) -> None:
    case = _quiet_case(
        2.0, load_scale=1.66, f_n=0.9876, events=(Event.load_step(0.5, 15, 5.0, 3.0),)
    )
    frame = simulate(case, FixedDroop(0.9876), MICROGRID)
    p0 = net.p_load_rated_pu * 1.66
    q0 = net.q_load_rated_pu * 1.66
    p0[14] += 0.05
    q0[14] += 0.03
    exact = solve_droop_power_flow(net, 0.9876, droop=DROOP, p_load_pu=p0, q_load_pu=q0)
    last = frame.iloc[-1]
    assert last["f"] == pytest.approx(exact.f, abs=1e-7)
    np.testing.assert_allclose(last[_cols("P_inv")] / 100, exact.p_inv, rtol=0, atol=1e-5)
    np.testing.assert_allclose(last[_cols("Q_inv")] / 100, exact.q_inv, rtol=0, atol=1e-5)
    assert last["V_min"] == pytest.approx(exact.v_min, abs=1e-5)


def test_set_point_step_of_one_dg_converges_to_the_power_flow(net: Network) -> None:
    stepped = np.array([1.0051, 1.005, 1.005])
    case = _quiet_case(2.0, events=(Event.controller_enable(0.2),))
    frame = simulate(case, FixedDroop(stepped), MICROGRID)
    exact = solve_droop_power_flow(net, stepped, droop=DROOP)
    last = frame.iloc[-1]
    np.testing.assert_allclose(last[_cols("P_inv")] / 100, exact.p_inv, rtol=0, atol=1e-5)
    assert last["f"] == pytest.approx(exact.f, abs=1e-7)
    # The step moves about 4 kW: the check above could fail.
    assert exact.p_inv_kw[0] - frame.iloc[0]["P_inv_1"] > 3.0


@pytest.mark.parametrize(
    "load_model", [LoadModel(), LoadModel(a_p=1.3, a_q=2.0, k_pf=1.5, k_qf=-0.7)]
)
def test_compiled_network_iteration_equals_the_numpy_one(load_model: LoadModel) -> None:
    # A load step, a set-point step (the frequency moves past the refactorisation threshold)
    # and an irradiation step: every branch of the load-bus iteration is taken.
    grid = paper_microgrid(load_model=load_model)
    events = (
        Event.load_step(0.2, 15, 5.0, 3.0),
        Event.controller_enable(0.3),
        Event.irradiation_step(0.4, 2, 300.0),
    )
    case = _quiet_case(0.8, load_scale=1.4, events=events)
    controller = FixedDroop(np.array([1.0081, 1.0075, 1.0066]))
    frames = {
        kernel: simulate(case, controller, grid, SimulationParameters(network_kernel=kernel))
        for kernel in ("compiled", "numpy")
    }
    compiled, reference = frames["compiled"], frames["numpy"]
    assert list(compiled.columns) == list(reference.columns)
    # f moved by more than 1e-3 p.u.: Z_0 was refactorised on the way.
    assert abs(compiled["f"].iloc[-1] - compiled["f"].iloc[0]) > 1e-3
    numeric = compiled.select_dtypes("number").columns
    np.testing.assert_allclose(
        compiled[numeric].to_numpy(), reference[numeric].to_numpy(), rtol=1e-10, atol=1e-10
    )


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_compiled_step_refactorising_at_every_stage_equals_the_numpy_one(
    method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # With a threshold of 1e-12 p.u. every stage of a transient refactorises Z_0: the
    # compiled step stops before the stage's solve and resumes after it, at stages 1-3 too.
    monkeypatch.setattr(_AlgebraicNetwork, "refactor_df", 1e-12)
    factorised: dict[str, list[float]] = {}
    original = _AlgebraicNetwork._factorise

    def counting(self: _AlgebraicNetwork, f: float) -> None:
        factorised.setdefault(self.kernel, []).append(f)
        original(self, f)

    monkeypatch.setattr(_AlgebraicNetwork, "_factorise", counting)
    case = _quiet_case(0.05, events=(Event.load_step(0.01, 15, 5.0, 3.0),))
    frames = {
        kernel: simulate(
            case,
            FixedDroop(1.005),
            MICROGRID,
            SimulationParameters(network_kernel=kernel, method=method),  # type: ignore[arg-type]
        )
        for kernel in ("compiled", "numpy")
    }
    stages = 4 if method == "rk4" else 1
    # More refactorisations than steps with a moving f: later stages refactorised too.
    assert len(factorised["compiled"]) > 40 * stages
    # At the same places: the same count, the same frequencies to the iterations' rounding.
    assert len(factorised["compiled"]) == len(factorised["numpy"])
    np.testing.assert_allclose(factorised["compiled"], factorised["numpy"], rtol=1e-12)
    numeric = frames["numpy"].select_dtypes("number").columns
    np.testing.assert_allclose(
        frames["compiled"][numeric].to_numpy(),
        frames["numpy"][numeric].to_numpy(),
        rtol=1e-10,
        atol=1e-10,
    )


@pytest.mark.parametrize("kernel", ["compiled", "numpy"])
def test_a_load_step_beyond_the_iteration_budget_fails_in_both_kernels(kernel: str) -> None:
    # One iteration cannot follow a 5 kW step to 1e-11 p.u.: the run stops, naming it.
    case = _quiet_case(0.05, events=(Event.load_step(0.01, 15, 5.0, 3.0),))
    params = SimulationParameters(network_kernel=kernel, network_max_iter=1)  # type: ignore[arg-type]
    with pytest.raises(NetworkDidNotConverge, match="did not converge in 1 iterations"):
        simulate(case, FixedDroop(1.005), MICROGRID, params)


def test_the_compiled_step_sums_as_numpy_does() -> None:
    # The common frequency is a mean: summed in numpy's (pairwise) order, it is numpy's to
    # the last bit, for every DG count the compiled step takes.
    rng = np.random.default_rng(3)
    for n in range(1, MAX_DG + 1):
        for _ in range(20):
            values = 1.0 + 1e-3 * rng.normal(size=n)
            assert numpy_sum(values, n) == values.sum(), n


def test_the_compiled_step_refuses_more_dgs_than_it_sums_exactly(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(dynamics, "MAX_DG", 2)
    with pytest.raises(ValueError, match="at most 2 DGs, the network has 3"):
        simulate(_quiet_case(0.01), FixedDroop(1.005), MICROGRID, SimulationParameters())
    frame = simulate(
        _quiet_case(0.01),
        FixedDroop(1.005),
        MICROGRID,
        SimulationParameters(network_kernel="numpy"),
    )
    assert len(frame) == 2


@pytest.mark.parametrize("kernel", ["compiled", "numpy"])
def test_a_nan_dg_voltage_never_converges(net: Network, kernel: str) -> None:
    # A NaN iterate must raise, not pass as converged and carry NaN into the next step.
    params = SimulationParameters(network_kernel=kernel, network_max_iter=5)
    others = np.setdiff1d(np.arange(net.n_bus), net.dg_bus)
    network = _AlgebraicNetwork(net, LoadModel(), params, np.ones(others.size, dtype=complex))
    v_d = np.array([1.0, 0.995, np.nan], dtype=complex)
    with pytest.raises(NetworkDidNotConverge, match="did not converge in 5 iterations"):
        network.solve(v_d, 1.0, net.p_load_rated_pu, net.q_load_rated_pu)


def test_network_iteration_budget_must_be_positive() -> None:
    with pytest.raises(ValueError, match="network_max_iter must be an integer of at least 1"):
        SimulationParameters(network_max_iter=0)


def test_unknown_network_kernel_is_refused() -> None:
    with pytest.raises(ValueError, match="network_kernel must be 'compiled' or 'numpy'"):
        SimulationParameters(network_kernel="fortran")  # type: ignore[arg-type]


def test_soc_integrates_the_battery_power_through_a_pv_step(net: Network) -> None:
    tau, capacity_ah, v_bat = 0.1, 5.0, 550.0
    params = SimulationParameters(tau_pv_s=tau)
    lossless = paper_microgrid(battery=paper_battery(eta_charge=1.0, eta_discharge=1.0))
    case = _quiet_case(2.0, events=(Event.irradiation_step(1.0, 2, 300.0),))
    frame = simulate(case, FixedDroop(1.005), lossless, params)
    p_inv = frame.iloc[0]["P_inv_2"]  # constant under fixed droop
    pv0 = float(panel_power(600.0, 0.30717, -2.19443)) * 0.232
    pv1 = float(panel_power(300.0, 0.30717, -2.19443)) * 0.232
    # int_0^2 P_pv dt with P_pv = pv1 + (pv0 - pv1) exp(-(t - 1) / tau) after t = 1 s.
    pv_energy_kws = pv0 * 1.0 + pv1 * 1.0 + (pv0 - pv1) * tau * (1.0 - np.exp(-1.0 / tau))
    bat_energy_kws = p_inv * 2.0 - pv_energy_kws
    expected = 50.0 - bat_energy_kws / 3600.0 / (v_bat * capacity_ah / 1000.0) * 100.0
    assert frame.iloc[-1]["SoC_2"] == pytest.approx(expected, abs=1e-9)


def test_charging_efficiency_scales_the_stored_energy(net: Network) -> None:
    grid = paper_microgrid(battery=paper_battery(eta_charge=0.8, eta_discharge=1.0))
    frame = simulate(_quiet_case(1.0), FixedDroop(1.005), grid)
    p_bat = frame.iloc[0]["P_bat_1"]
    assert p_bat < 0  # 600 W/m2 and the rated load charge the batteries
    expected = 50.0 - 0.8 * p_bat * 1.0 / 3600.0 / 2.75 * 100.0
    assert frame.iloc[-1]["SoC_1"] == pytest.approx(expected, abs=1e-9)


def test_soc_dif_is_the_deviation_from_the_mean(net: Network) -> None:
    case = _quiet_case(1.0, soc_pct=(40.0, 50.0, 66.0))
    frame = simulate(case, FixedDroop(1.005), MICROGRID)
    soc = frame[_cols("SoC")].to_numpy()
    np.testing.assert_allclose(frame["SoC_avg"], soc.mean(axis=1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        frame[_cols("SoC_dif")].to_numpy(), soc - soc.mean(axis=1, keepdims=True), atol=1e-12
    )


def test_events_are_applied_in_time_order(net: Network) -> None:
    events = (Event.irradiation_step(0.6, 1, 200.0), Event.irradiation_step(0.3, 1, 400.0))
    frame = simulate(_quiet_case(1.0, events=events), FixedDroop(1.005), MICROGRID)
    assert _row(frame, 0.2)["irr_1"] == 600.0
    assert _row(frame, 0.4)["irr_1"] == 400.0
    assert _row(frame, 0.7)["irr_1"] == 200.0


def test_events_at_the_same_time_apply_in_list_order(net: Network) -> None:
    events = (Event.irradiation_step(0.3, 1, 400.0), Event.irradiation_step(0.3, 1, 100.0))
    frame = simulate(_quiet_case(0.5, events=events), FixedDroop(1.005), MICROGRID)
    assert frame.iloc[-1]["irr_1"] == 100.0


class _Recorder:
    """A controller that records when it is asked and returns a constant."""

    def __init__(self, f_n: float) -> None:
        self.f_n = f_n
        self.times: list[float] = []
        self.measurements: list[Measurement] = []

    def reset(self, n_dg: int) -> None:
        self.times = []

    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        self.times.append(t)
        self.measurements.append(measurement)
        return np.full(3, self.f_n)


def test_controller_is_consulted_only_from_the_enable_event(net: Network) -> None:
    recorder = _Recorder(1.006)
    case = _quiet_case(0.5, events=(Event.controller_enable(0.25),))
    frame = simulate(case, recorder, MICROGRID)
    assert recorder.times[0] == pytest.approx(0.25)
    assert (frame.loc[frame["t"] < 0.25 - 1e-9, "f_n_1"] == 1.005).all()
    assert (frame.loc[frame["t"] >= 0.25 - 1e-9, "f_n_1"] == 1.006).all()


def test_measurement_carries_the_pv_power_and_soc(net: Network) -> None:
    recorder = _Recorder(1.005)
    simulate(_quiet_case(0.1, soc_pct=(20.0, 30.0, 40.0)), recorder, MICROGRID)
    first = recorder.measurements[0]
    pv = float(panel_power(600.0, 0.30717, -2.19443)) * 0.232
    np.testing.assert_allclose(first.p_pv_kw, pv, rtol=1e-12)
    np.testing.assert_allclose(first.soc_pct, [20.0, 30.0, 40.0])
    np.testing.assert_allclose(first.f_n, 1.005)


class _TwoSetPoints(_Recorder):
    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        return np.full(2, self.f_n)


def test_set_points_of_the_wrong_shape_are_rejected(net: Network) -> None:
    with pytest.raises(ValueError, match="shape"):
        simulate(_quiet_case(0.1), _TwoSetPoints(1.0), MICROGRID)


def test_charging_case_follows_the_paper() -> None:
    case = charging_case()
    irr = {event.dg: event.irr_w_m2 for event in case.events if event.kind == "irradiation"}
    assert (case.f_n, case.load_scale, case.soc_pct, case.irr_w_m2) == (1.005, 1.0, 14.0, 600.0)
    assert irr == {1: 575.0, 2: 600.0, 3: 550.0}
    assert (case.enable_t_s, case.duration_s) == (6.0, 40.0)


def test_discharging_case_steps_the_load_on_bus_15_at_30_s() -> None:
    case = discharging_case()
    (load,) = [event for event in case.events if event.kind == "load"]
    assert (load.t_s, load.bus, load.p_kw, load.q_kvar) == (30.0, 15, 5.0, 3.0)
    assert case.f_n == pytest.approx(0.9876)
    assert case.load_scale == 1.66


def test_euler_scheme_keeps_the_same_steady_state(net: Network) -> None:
    stepped = np.array([1.005, 1.0049, 1.005])
    params = SimulationParameters(method="euler")
    case = _quiet_case(2.0, events=(Event.controller_enable(0.2),))
    frame = simulate(case, FixedDroop(stepped), MICROGRID, params)
    exact = solve_droop_power_flow(net, stepped, droop=DROOP)
    np.testing.assert_allclose(frame.iloc[-1][_cols("P_inv")] / 100, exact.p_inv, rtol=0, atol=1e-5)


# --- nnems.closed_loop.metrics on a hand-made trace -----------------------------------

TRACE_T = np.round(np.arange(0.0, 20.0 + 1e-9, 0.01), 9)
ENABLE = 10.0


def _spread(t: np.ndarray) -> np.ndarray:
    """4 kW before 10 s, a ramp to 1 kW over 10..12 s, then 1 kW."""
    return np.where(t < ENABLE, 4.0, np.maximum(4.0 - 1.5 * (t - ENABLE), 1.0))


def _trace(spread: np.ndarray | None = None) -> pd.DataFrame:
    t = TRACE_T
    spread = _spread(t) if spread is None else spread
    # |SoC_dif| grows at 0.01 %/s before the enable instant and at 0.002 %/s after it.
    soc_dif = np.where(t < ENABLE, 0.01 * t, 0.1 + 0.002 * (t - ENABLE))
    f = np.full(t.size, 1.001)
    f[300], f[1500] = 0.999, 1.002
    v_min = np.full(t.size, 0.98)
    v_min[700] = 0.95
    v_max = np.full(t.size, 0.99)
    v_max[900] = 1.0
    frame = pd.DataFrame(
        {
            "t": t,
            "f": f,
            "P_bat_1": -30.0 + spread / 2,
            "P_bat_2": np.full(t.size, -30.0),
            "P_bat_3": -30.0 - spread / 2,
            "SoC_dif_1": soc_dif,
            "SoC_dif_2": np.zeros(t.size),
            "SoC_dif_3": -soc_dif,
            "V_min": v_min,
            "V_max": v_max,
        }
    )
    frame.attrs["enable_t_s"] = ENABLE
    return frame


@pytest.fixture(scope="module")
def metrics() -> dict[str, float]:
    return balancing_metrics(_trace())


def test_spread_is_max_minus_min_over_dgs() -> None:
    np.testing.assert_allclose(p_bat_spread(_trace()), _spread(TRACE_T), rtol=0, atol=1e-12)


def test_spread_before_is_the_mean_over_the_second_before_enable(
    metrics: dict[str, float],
) -> None:
    assert metrics["spread_before_kw"] == pytest.approx(4.0, abs=1e-12)


def test_spread_after_is_the_mean_from_five_seconds_after_enable(
    metrics: dict[str, float],
) -> None:
    assert metrics["spread_after_kw"] == pytest.approx(1.0, abs=1e-12)


def test_reduction_is_relative_to_the_spread_before(metrics: dict[str, float]) -> None:
    assert metrics["spread_reduction_pct"] == pytest.approx(75.0, abs=1e-9)


def test_soc_dif_slopes_before_and_after(metrics: dict[str, float]) -> None:
    assert metrics["soc_dif_slope_before_pct_per_s"] == pytest.approx(0.01, rel=1e-9)
    assert metrics["soc_dif_slope_after_pct_per_s"] == pytest.approx(0.002, rel=1e-9)


def test_settling_time_enters_the_ten_percent_band_of_the_change(
    metrics: dict[str, float],
) -> None:
    # The band is 0.1 * (4 - 1) = 0.3 kW around 1 kW: the ramp reaches 1.3 kW at 1.8 s.
    assert metrics["settling_time_s"] == pytest.approx(1.8, abs=0.0101)


def test_settling_time_restarts_when_the_trace_leaves_the_band() -> None:
    spread = _spread(TRACE_T)
    spread[(TRACE_T >= 14.0) & (TRACE_T < 14.5)] = 2.0  # a relapse after having settled
    settled = settling_time(TRACE_T, spread, ENABLE, 20.0, initial=4.0, final=1.0)
    assert settled == pytest.approx(4.5)


def test_extremes_of_frequency_and_voltage(metrics: dict[str, float]) -> None:
    assert (metrics["f_min"], metrics["f_max"]) == (0.999, 1.002)
    assert (metrics["v_min"], metrics["v_max"]) == (0.95, 1.0)


def test_load_step_windows_and_the_after_window_ending_at_the_step() -> None:
    spread = _spread(TRACE_T)
    spread[TRACE_T >= 16.0] = 2.0
    spread[TRACE_T >= 18.0] = 1.5
    result = balancing_metrics(_trace(spread), load_step_t_s=16.0)
    assert result["spread_after_kw"] == pytest.approx(1.0, abs=1e-12)  # [15, 16)
    assert result["spread_before_load_step_kw"] == pytest.approx(1.0, abs=1e-12)
    assert result["spread_after_load_step_kw"] == pytest.approx(1.5, abs=1e-12)  # [18, 19)


def test_missing_enable_time_is_an_error() -> None:
    frame = _trace()
    frame.attrs.clear()
    with pytest.raises(ValueError, match="enable"):
        balancing_metrics(frame)


def test_a_case_sets_its_battery_capacity_only_where_it_names_one():
    microgrid = paper_microgrid()
    small = Case("small", 1.0, 600.0, 1.0, 50.0, 1.0, capacity_ah=(5.0, 6.0, 7.0))
    np.testing.assert_array_equal(small.microgrid_of(microgrid).battery.capacity_ah, [5, 6, 7])
    plain = Case("plain", 1.0, 600.0, 1.0, 50.0, 1.0)
    assert plain.microgrid_of(microgrid) is microgrid
