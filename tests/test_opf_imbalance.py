"""The OPF from unequal SoCs: perturbed starts, the rebalancing time, and their configuration."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from paper_microgrid import paper_microgrid

from nnems.opf.days import day_problems
from nnems.opf.imbalance import (
    first_days,
    rebalancing_row,
    solve_from_starts,
    spread_by_deviation,
)
from nnems.opf.step import OpfSettings, StepSolver
from nnems.pipeline.config import ConfigError, validate_config

BAND = {"low_pu": 0.99, "high_pu": 1.01, "higher_load_lower_band": True}


def _profiles(hours: int = 3) -> pd.DataFrame:
    """A bright morning: 60 kW of PV per DG against 1.2 p.u. of load, so the batteries
    charge and the OPF can steer which charges most."""
    time = pd.date_range("2020-05-01T08:00", periods=hours * 12, freq="5min", tz="UTC")
    frame = pd.DataFrame({"time": time, "load_pu": 1.2})
    for i, p in enumerate((60.0, 58.0, 62.0), start=1):
        frame[f"irr_{i}"] = 800.0
        frame[f"P_pv_{i}"] = p
    return frame


def test_a_perturbed_start_is_rebalanced_and_every_row_says_where_it_started():
    solver = StepSolver(paper_microgrid(), OpfSettings())
    problems = first_days(day_problems(_profiles(), 20, BAND), 1)
    frame = solve_from_starts(solver, problems, [[56.0, 48.0, 52.0]])
    soc = frame[["SoC_1", "SoC_2", "SoC_3"]].to_numpy()
    spread = soc.max(axis=1) - soc.min(axis=1)
    assert spread[0] < 8.0 and spread[-1] < spread[0]
    assert np.all(np.diff(spread) <= 1e-9)  # the OPF never lets the balance worsen here
    # Each step starts where the last one ended.
    previous = frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    assert previous[0] == pytest.approx([56.0, 48.0, 52.0])
    assert previous[1:] == pytest.approx(soc[:-1])
    assert (frame["start"] == 0).all() and (frame["source"] == "perturbed").all()
    assert frame["shed_kW"].max() == 0.0  # batteries that can serve the load: no shedding
    row = rebalancing_row(frame, step_hours=5 / 60, threshold_pp=1.0, v_max_pu=1.0)
    assert row["spread_initial_pp"] == pytest.approx(8.0)
    assert row["shed_kWh"] == 0.0 and row["v_excess_max_pu"] <= 1e-6


def test_a_start_of_the_wrong_length_is_refused_by_name():
    solver = StepSolver(paper_microgrid(), OpfSettings())
    problems = first_days(day_problems(_profiles(1), 20, BAND), 1)
    with pytest.raises(ValueError, match="start 0 has 2 SoC values for 3 DGs"):
        solve_from_starts(solver, problems, [[50.0, 40.0]])
    with pytest.raises(ValueError, match="opf.imbalance.days is 2, but the period has 1 days"):
        first_days(day_problems(_profiles(1), 20, BAND), 2)


def test_the_rebalancing_time_on_a_hand_made_run():
    # Spread 9, 6, 3, 0.5, 0.8 pp after each 5-minute step: below 1 pp at the end of step 4.
    soc = np.array([[59.0, 50.0, 55.0], [56.0, 50.0, 53.0], [53.0, 50.0, 51.0],
                    [50.5, 50.0, 50.2], [50.8, 50.0, 50.4]])  # fmt: skip
    frame = pd.DataFrame(soc, columns=["SoC_1", "SoC_2", "SoC_3"])
    frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]] = np.vstack([[62.0, 50.0, 57.0], soc[:-1]])
    frame["shed_kW"] = [0.0, 0.0, 12.0, 0.0, 0.0]
    frame["curtail_kW"] = 0.0
    frame["dsoc_excess_pct"] = [2.0, 0.0, 0.0, 0.0, 0.0]
    frame["sharing_excess_kW"] = [0.0, 6.0, 0.0, 0.0, 0.0]
    frame["V_max_exact"] = [1.0, 1.0002, 1.0, 1.0, 1.0]
    row = rebalancing_row(frame, step_hours=5 / 60, threshold_pp=1.0, v_max_pu=1.0)
    assert row["spread_initial_pp"] == 12.0
    assert row["time_h"] == pytest.approx(4 * 5 / 60)
    assert row["spread_max_after_pp"] == pytest.approx(0.8)
    assert row["shed_kWh"] == pytest.approx(1.0) and row["shed_steps"] == 1
    assert row["dsoc_excess_steps"] == 1 and row["dsoc_excess_max_pp"] == 2.0
    assert row["sharing_excess_steps"] == 1 and row["sharing_excess_kWh"] == pytest.approx(0.5)
    assert row["v_excess_max_pu"] == pytest.approx(2e-4)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda c: c["opf"]["imbalance"].update(starts=[[80.0, 70.0]]),
         r"opf\.imbalance\.starts\[0\]: 2 SoC values for 3 DGs"),
        (lambda c: c["opf"]["imbalance"].update(starts=[[95.0, 70.0, 75.0]]),
         r"opf\.imbalance\.starts\[0\].*leaves"),
        (lambda c: c["opf"]["imbalance"].update(steps=[7]),
         r"opf\.imbalance\.steps: K \[7\] not in opf\.fn_band\.steps"),
        (lambda c: c["opf"]["imbalance"].update(days=40),
         r"opf\.imbalance\.days: more days"),
        (lambda c: c["opf"]["imbalance"]["study"].update(capacity_ah=[[4000.0]]),
         r"opf\.imbalance\.study\.capacity_ah\[0\]: 1 values for 3 DGs"),
        (lambda c: c["opf"]["imbalance"].update(steps=[]),
         r"learning\.formulations: .*central-soc.* opf\.imbalance\.steps is empty"),
        (lambda c: c["simulation"]["month"]["starts"].update(x=[80.0, 70.0]),
         r"simulation\.month\.starts\.x: 2 SoC values"),
        (lambda c: c["learning"].update(formulations=["central", "decentral"]),
         r"learning\.fixed_point\.formulations: \['central-soc', 'central-load'\] are not"),
        (lambda c: c["learning"]["paper_variant"].update(K=10),
         r"learning\.fixed_point\.formulations: .* not at the paper variant's K 10"),
        (lambda c: c["simulation"]["controllers"]["models"].update(
            nn_central_soc="central_K20_h10_s0"),
         r"models\.nn_central_soc: 'central_K20_h10_s0' is not a central-soc variant"),
        (lambda c: c["learning"].update(
            formulations=["central", "decentral", "central-load"],
            small_deviation_formulations=["central-load", "central-soc"]),
         r"small_deviation_formulations: \['central-soc'\] are not in learning\.formulations"),
        (lambda c: c["opf"]["imbalance"]["small_deviations"].update(samples=0),
         r"small_deviation_formulations: \['central-soc', 'decentral-soc'\] train "
         r".*deviations\.samples is 0"),
        (lambda c: c["opf"]["imbalance"]["small_deviations"].update(soc_deviation_min_pp=8.0),
         r"soc_deviation_min_pp \(8\.0 pp\) must be below .*soc_deviation_pp \(8\.0 pp\)"),
        (lambda c: c["learning"].update(small_deviation_formulations=["central"]),
         r"small_deviation_formulations"),
    ],
)  # fmt: skip
def test_impossible_imbalance_settings_are_named(default_config, change, match):
    change(default_config)
    with pytest.raises(ConfigError, match=match):
        validate_config(default_config)


def test_the_study_compares_other_ceilings_and_capacities_but_not_the_scenarios_own():
    from nnems.opf.imbalance import study_physics

    study = {"v_max_pu": [1.0, 1.01, 1.05], "capacity_ah": [[4000.0, 4500.0, 5000.0]]}
    variants = study_physics(study, own_v_max_pu=1.0)
    assert [label for label, _ in variants] == [
        "scenario", "V_max 1.01 p.u.", "V_max 1.05 p.u.", "capacity 4000/4500/5000 Ah",
    ]  # fmt: skip
    assert variants[0][1] == {} and variants[1][1] == {"opf": {"v_max_pu": 1.01}}
    assert variants[3][1] == {"battery": {"capacity_ah": [4000.0, 4500.0, 5000.0]}}


def test_the_power_spread_is_tabled_per_decade_of_deviation():
    # Four hand-made labels: equal SoCs, 0.005 pp, 0.05 pp and 5 pp apart.
    soc = [[50.0, 50.0, 50.0], [50.005, 50.0, 50.0], [50.05, 50.0, 50.0], [55.0, 50.0, 50.0]]
    p_bat = [[1.0, 1.0, 1.0], [2.0, 1.0, 1.5], [6.0, 1.0, 2.0], [12.0, 0.0, 1.0]]
    labels = pd.DataFrame(
        {
            **{f"SoC_prev_{i + 1}": [row[i] for row in soc] for i in range(3)},
            **{f"P_bat_{i + 1}": [row[i] for row in p_bat] for i in range(3)},
        }
    )
    table = spread_by_deviation(labels, edges_pp=(0.0, 1e-3, 1e-2, 1e-1, 1.0, float("inf")))
    assert [row["rows"] for row in table] == [1, 1, 1, 0, 1]
    medians = [row["p_bat_spread_median_kW"] for row in table]
    assert medians[3] is None
    assert medians[:3] == pytest.approx([0.0, 1.0, 5.0]) and medians[4] == pytest.approx(12.0)
    assert table[3]["p_bat_spread_q25_kW"] is None
    assert table[-1]["deviation_to_pp"] is None  # unbounded, and JSON has no inf
    # A label without a solution is refused, not left out of every interval.
    labels.loc[2, "P_bat_2"] = np.nan
    with pytest.raises(ValueError, match=r"1 labels have no finite .* \(first at row 2\)"):
        spread_by_deviation(labels)
