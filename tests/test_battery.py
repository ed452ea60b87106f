"""The batteries' SoC law (nnems.grid.battery): one law for the OPF, the month and the cases."""

from __future__ import annotations

import numpy as np
import pytest
from paper_microgrid import paper_battery

from nnems.grid.battery import Battery, initial_soc_pct


def test_the_papers_battery_holds_2475_kwh():
    battery = paper_battery()
    assert battery.energy_kwh == pytest.approx([2475.0] * 3)
    assert battery.equal


def test_soc_change_uses_the_efficiencies():
    battery = Battery(capacity_ah=[2.0], v_bat_v=[500.0], p_max_kw=[10.0], eta_charge=0.9,
                      eta_discharge=0.8)  # fmt: skip
    # A 1 kWh battery over 1 h: +1 kW discharge draws 1.25 kWh (-125 %), -1 kW stores 0.9 kWh.
    change = battery.soc_change_pct(np.array([[1.0], [-1.0]]), 1.0)
    np.testing.assert_allclose(change[:, 0], [-125.0, 90.0])


def test_lossless_battery_is_the_papers_equation():
    battery = paper_battery(eta_charge=1.0, eta_discharge=1.0)
    p_bat = np.array([30.0, -12.0, 0.0])
    # SoC_k = SoC_{k-1} - P_bat dT / (V_bat C_rating) * 100 %.
    expected = -p_bat * (5 / 60) / (550.0 * 4500.0 / 1000.0) * 100.0
    np.testing.assert_allclose(battery.soc_change_pct(p_bat, 5 / 60), expected, rtol=1e-15)


def test_the_rate_form_integrates_to_the_step_form():
    battery = paper_battery(capacity_ah=[5.0, 6.0, 7.0])
    p_bat = np.array([3.0, -2.0, 0.5])
    # A constant power for 300 s: rate x 300 s equals the step law over 5 minutes.
    np.testing.assert_allclose(
        battery.soc_rate_pct_per_s(p_bat) * 300.0, battery.soc_change_pct(p_bat, 300 / 3600)
    )


def test_the_opf_coefficient_is_the_step_law_per_unit_of_cell_power():
    battery = paper_battery(capacity_ah=[4000.0, 4500.0, 5000.0])
    hours, s_base = 5 / 60, 100.0
    cells = np.array([0.3, 0.3, 0.3])  # p.u. of cell power
    np.testing.assert_allclose(
        -battery.soc_per_cell_power(hours, s_base) * cells,
        battery.soc_change_pct(cells * s_base * battery.eta_discharge, hours),
    )


def test_limits_of_one_step():
    battery = paper_battery()
    # 0.5 % above the floor of 2475 kWh in 1 h, at 0.95 discharge efficiency: 11.76 kW.
    assert battery.max_discharge_kw(np.array([10.5]), 1.0)[0] == pytest.approx(0.005 * 2475 * 0.95)
    assert battery.max_charge_kw(np.array([89.0]), 1.0)[0] == pytest.approx(0.01 * 2475 / 0.95)
    assert battery.max_discharge_kw(np.array([9.0]), 1.0)[0] == 0.0


def test_a_balanced_split_moves_every_soc_alike():
    battery = paper_battery(capacity_ah=[4000.0, 4500.0, 5000.0])
    split = battery.balanced_split_kw(np.array([27.0, -27.0]))
    np.testing.assert_allclose(split.sum(axis=1), [27.0, -27.0])
    change = battery.soc_change_pct(split, 1.0)
    np.testing.assert_allclose(change - change[:, :1], 0.0, atol=1e-12)
    # Equal batteries: exactly the paper's P / N_DG.
    assert paper_battery().balanced_split_kw(np.array([27.0]))[0].tolist() == [9.0, 9.0, 9.0]


def test_per_dg_values_broadcast_or_are_refused_by_name():
    section = {"capacity_ah": [4000.0, 4500.0], "v_bat_v": 550.0, "p_max_kw": 100.0,
               "eta_charge": 0.95, "eta_discharge": 0.95, "soc_min_pct": 10.0,
               "soc_max_pct": 90.0, "soc_initial_pct": 50.0}  # fmt: skip
    with pytest.raises(ValueError, match=r"battery\.capacity_ah needs one value or 3 values"):
        Battery.from_config(section, 3)
    assert Battery.from_config(section, 2).capacity_ah.tolist() == [4000.0, 4500.0]
    assert initial_soc_pct(section, 4).tolist() == [50.0] * 4


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"eta_charge": 0.0}, "eta_charge must lie in"),
        ({"capacity_ah": [-1.0, 1.0, 1.0]}, "capacity_ah must be positive"),
        ({"soc_min_pct": 95.0}, "SoC limits"),
    ],
)
def test_impossible_batteries_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        paper_battery(**changes)
