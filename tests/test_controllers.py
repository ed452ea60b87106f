"""Tests of the set-point controllers: sampling, hold, delay, enable and the adapters."""

from __future__ import annotations

import numpy as np
import pytest
from paper_microgrid import paper_microgrid

from nnems.closed_loop.controllers import (
    Controller,
    FixedDroop,
    Measurement,
    PolicyFromCallable,
    SampledController,
    SocAdaptiveDroop,
)
from nnems.closed_loop.dynamics import Case, Event, simulate
from nnems.closed_loop.metrics import p_bat_spread


def _measurement(
    *,
    f: float = 1.0,
    p_pv_kw: tuple[float, ...] = (40.0, 41.0, 42.0),
    soc_pct: tuple[float, ...] = (50.0, 50.0, 50.0),
    f_n: float = 1.005,
) -> Measurement:
    return Measurement(
        f=f,
        f_local=np.full(3, f),
        p_pv_kw=np.array(p_pv_kw),
        p_inv_kw=np.full(3, 11.0),
        soc_pct=np.array(soc_pct),
        f_n=np.full(3, f_n),
    )


class _Clock:
    """A policy that returns the number of times it was called, and when."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, measurement: Measurement) -> np.ndarray:
        self.calls += 1
        return np.full(3, 1.0 + self.calls * 1e-4)


def _run(controller: SampledController, times: np.ndarray) -> np.ndarray:
    controller.reset(3)
    return np.array([controller.setpoints(float(t), _measurement())[0] for t in times])


TIMES = np.round(np.arange(0.0, 1.0, 0.001), 9)


def test_fixed_droop_broadcasts_one_set_point() -> None:
    controller = FixedDroop(1.002)
    controller.reset(3)
    np.testing.assert_array_equal(controller.setpoints(0.0, _measurement()), [1.002] * 3)


def test_every_controller_follows_the_protocol() -> None:
    controllers = [
        FixedDroop(1.0),
        PolicyFromCallable(lambda x: x[:3] * 0 + 1.0),
        SampledController(SocAdaptiveDroop(1.0), 0.1),
        SocAdaptiveDroop(1.0),
    ]
    assert all(isinstance(controller, Controller) for controller in controllers)


def test_sampled_controller_returns_the_fixed_set_point_before_enable() -> None:
    controller = SampledController(_Clock(), 0.1, enable_t_s=0.5, fixed_f_n=1.003)
    f_n = _run(controller, TIMES)
    np.testing.assert_array_equal(f_n[TIMES < 0.5], 1.003)
    assert f_n[TIMES >= 0.5][0] == pytest.approx(1.0001)


def test_sampled_controller_defaults_to_the_applied_set_point_before_enable() -> None:
    controller = SampledController(_Clock(), 0.1, enable_t_s=0.5)
    controller.reset(3)
    assert controller.setpoints(0.2, _measurement(f_n=0.9876))[0] == 0.9876


def test_sampled_controller_samples_every_period() -> None:
    controller = SampledController(_Clock(), 0.1, enable_t_s=0.25)
    _run(controller, TIMES)
    sample_times = [t_k for t_k, _ in controller.samples]
    np.testing.assert_allclose(sample_times, 0.25 + 0.1 * np.arange(8), atol=1e-12)


@pytest.mark.parametrize("fixed_f_n", [None, 1.003])
def test_a_sampled_controller_measures_only_where_it_reads_the_measurement(fixed_f_n) -> None:
    # The 40 s cases measure lazily (setpoints_when); the set-points must be setpoints'
    # at every call, and the measurement taken only at the samples and, without fixed
    # set-points, where the fixed ones are the measured f_n (before enable and the delay).
    times = np.round(np.arange(0.0, 0.6, 0.001), 9)
    eager = SampledController(_Clock(), 0.01, delay_s=0.02, enable_t_s=0.25, fixed_f_n=fixed_f_n)
    lazy = SampledController(_Clock(), 0.01, delay_s=0.02, enable_t_s=0.25, fixed_f_n=fixed_f_n)
    eager.reset(3)
    lazy.reset(3)
    measured_at = []

    def measure_at(t: float):
        def measure() -> Measurement:
            measured_at.append(t)
            return _measurement(f_n=0.9876)

        return measure

    for t in times:
        expected = eager.setpoints(float(t), _measurement(f_n=0.9876))
        assert np.array_equal(lazy.setpoints_when(float(t), measure_at(float(t))), expected)
    samples = [round(t_k, 9) for t_k, _ in lazy.samples]
    assert samples == [round(0.25 + 0.01 * k, 9) for k in range(35)]
    # Fixed set-points of their own need no measurement once the DG count is known.
    unfixed = [t for t in times if t < 0.25 + 0.02 - 1e-9] if fixed_f_n is None else []
    assert sorted(set(measured_at)) == sorted(set(samples) | set(unfixed))
    assert len(measured_at) == len(set(measured_at))  # at most once per call


def test_sampled_controller_holds_between_samples() -> None:
    controller = SampledController(_Clock(), 0.1, enable_t_s=0.0)
    f_n = _run(controller, TIMES)
    # Sample k (k = 0, 1, ...) returns 1 + (k + 1) 1e-4 and is held over [0.1 k, 0.1 (k + 1)).
    expected = 1.0 + (np.floor(TIMES / 0.1 + 1e-9) + 1.0) * 1e-4
    np.testing.assert_allclose(f_n, expected, rtol=0, atol=1e-15)


def test_sampled_controller_delays_each_set_point() -> None:
    controller = SampledController(_Clock(), 0.1, delay_s=0.03, enable_t_s=0.2, fixed_f_n=0.99)
    f_n = _run(controller, TIMES)
    # Nothing has arrived before 0.23 s; the sample of 0.3 s arrives at 0.33 s.
    np.testing.assert_array_equal(f_n[TIMES < 0.23], 0.99)
    at = {t: value for t, value in zip(TIMES, f_n, strict=True)}
    assert at[0.23] == pytest.approx(1.0001)
    assert at[0.329] == pytest.approx(1.0001)
    assert at[0.33] == pytest.approx(1.0002)


def test_sampled_controller_delay_longer_than_the_period_keeps_every_sample() -> None:
    controller = SampledController(_Clock(), 0.1, delay_s=0.25, enable_t_s=0.0, fixed_f_n=0.99)
    f_n = _run(controller, TIMES)
    at = {t: value for t, value in zip(TIMES, f_n, strict=True)}
    assert at[0.249] == 0.99
    assert at[0.25] == pytest.approx(1.0001)
    assert at[0.35] == pytest.approx(1.0002)


def test_central_policy_receives_pv_powers_and_frequency() -> None:
    seen: list[np.ndarray] = []

    def policy(x: np.ndarray) -> np.ndarray:
        seen.append(x)
        return np.array([1.0, 1.001, 1.002])

    f_n = PolicyFromCallable(policy, "central")(_measurement(f=1.004))
    np.testing.assert_array_equal(seen[0], [40.0, 41.0, 42.0, 1.004])
    np.testing.assert_array_equal(f_n, [1.0, 1.001, 1.002])


def test_decentral_policies_see_only_their_own_pv_power() -> None:
    policies = [lambda x, i=i: 1.0 + i * 1e-3 + 1e-5 * x[0] for i in range(3)]
    f_n = PolicyFromCallable(policies, "decentral")(_measurement())
    np.testing.assert_allclose(f_n, [1.0 + 40e-5, 1.001 + 41e-5, 1.002 + 42e-5], atol=1e-15)


def test_decentral_batch_policy_gets_one_row_per_dg() -> None:
    def batch(rows: np.ndarray) -> np.ndarray:
        assert rows.shape == (3, 2)
        return rows[:, 1] + 1e-5 * rows[:, 0]

    f_n = PolicyFromCallable(batch, "decentral")(_measurement(f=0.999))
    np.testing.assert_allclose(f_n, 0.999 + 1e-5 * np.array([40.0, 41.0, 42.0]), atol=1e-15)


def test_policy_returning_the_wrong_number_of_set_points_is_rejected() -> None:
    with pytest.raises(ValueError, match="2 set-points for 3 DGs"):
        PolicyFromCallable(lambda x: [1.0, 1.0])(_measurement())


def test_soc_adaptive_droop_raises_f_n_of_fuller_batteries() -> None:
    law = SocAdaptiveDroop(1.005, k_soc_pu_per_pct=1e-4, soc_ref_pct=50.0)
    f_n = law(_measurement(soc_pct=(40.0, 50.0, 62.0)))
    np.testing.assert_allclose(f_n, [1.004, 1.005, 1.0062], rtol=0, atol=1e-15)


def test_soc_adaptive_droop_clips_to_its_limits() -> None:
    law = SocAdaptiveDroop(1.0, k_soc_pu_per_pct=1e-3, soc_ref_pct=50.0, f_n_max=1.01)
    assert law(_measurement(soc_pct=(90.0, 50.0, 50.0)))[0] == 1.01


def test_soc_adaptive_droop_narrows_the_battery_power_spread_in_closed_loop() -> None:
    grid = paper_microgrid()
    # A small battery (0.5 Ah) makes the SoC loop act within a second (tau about 1.6 s).
    case = Case(
        name="spread",
        duration_s=3.0,
        irr_w_m2=(600.0, 600.0, 500.0),
        load_scale=1.0,
        soc_pct=(50.0, 50.0, 50.0),
        f_n=1.005,
        events=(Event.controller_enable(0.0),),
        capacity_ah=0.5,
    )
    fixed = p_bat_spread(simulate(case, FixedDroop(1.005), grid)).iloc[-1]
    adaptive = p_bat_spread(simulate(case, SocAdaptiveDroop(1.005), grid)).iloc[-1]
    assert adaptive < 0.5 * fixed
