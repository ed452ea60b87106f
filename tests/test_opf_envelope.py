"""The operating-envelope labels: the sampling design, the labels, the join with the month."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from paper_microgrid import paper_microgrid

from nnems.data.pv import panel_power
from nnems.learning.dataset import combine_training_data
from nnems.opf.envelope import (
    EnvelopeSpec,
    sample_envelope,
    solve_envelope,
)
from nnems.opf.step import OpfSettings, StepSolver
from nnems.opf.summary import envelope_summary
from nnems.pipeline.config import ConfigError, validate_config

GAINS = {"low": 1.0, "high": 1.14}
C1, C2 = 0.30717, -2.19443
BAND = {"low_pu": 0.99, "high_pu": 1.01, "higher_load_lower_band": True}


def spec(
    samples=64, seed=0, load=(0.5, 2.0), irr_max=None, soc=50.0, dev=0.0, dev_min=None
) -> EnvelopeSpec:
    return EnvelopeSpec(samples, seed, load, irr_max, soc, dev, dev_min)


def points(**kwargs) -> pd.DataFrame:
    return sample_envelope(
        spec(**kwargs),
        n_dg=3,
        gains=GAINS,
        c1=C1,
        c2=C2,
        n_panels=232,
        month_irradiance_max_w_m2=1104.0,
    )


def test_points_fill_the_box_one_per_load_stratum():
    frame = points(samples=64)
    load = frame["load_pu"].to_numpy()
    assert load.min() >= 0.5 and load.max() <= 2.0
    # A Latin hypercube puts exactly one point in each of the n equal strata of every axis.
    strata = np.floor((load - 0.5) / 1.5 * 64).astype(int)
    assert sorted(strata) == list(range(64))


def test_no_dg_sees_more_than_the_months_peak_irradiance():
    frame = points(samples=256)
    irr = frame[["irr_1", "irr_2", "irr_3"]].to_numpy()
    assert irr.max() <= 1104.0 + 1e-9
    assert irr.max() > 0.9 * 1104.0  # and the box reaches up to it
    ratio = irr.max(axis=1) / np.maximum(irr.min(axis=1), 1e-9)
    assert ratio[irr.min(axis=1) > 1.0].max() <= GAINS["high"] / GAINS["low"] + 1e-9


def test_pv_power_is_the_fitted_panel_line():
    frame = points(samples=16)
    expected = np.asarray(panel_power(frame["irr_2"].to_numpy(), C1, C2)) * 0.232
    assert frame["P_pv_2"].to_numpy() == pytest.approx(expected)


def test_the_seed_fixes_the_points():
    assert points(seed=3).equals(points(seed=3))
    assert not points(seed=3).equals(points(seed=4))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"samples": -1}, "samples"),
        ({"load": (1.5, 1.0)}, "load_pu"),
        ({"irr_max": 0.0}, "irradiance_max_w_m2"),
    ],
)
def test_impossible_spec_is_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        spec(**kwargs)


@pytest.fixture(scope="module")
def labels() -> pd.DataFrame:
    frame = points(samples=12, seed=1)
    # One point above the month's peak load: it must get the lowest band.
    frame.loc[0, "load_pu"] = 1.9
    solver = StepSolver(paper_microgrid(), OpfSettings())
    return solve_envelope(solver, frame, steps=20, band=BAND, load_norm_pu=1.5)


def test_the_balanced_envelope_starts_every_point_from_equal_soc():
    soc = points(samples=32)[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    assert np.all(soc == 50.0)


def test_soc_deviations_keep_the_mean_and_reach_beyond_the_pairwise_limit():
    frame = points(samples=512, dev=8.0)
    soc = frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    assert soc.mean(axis=1) == pytest.approx(50.0, abs=1e-12)
    spread = soc.max(axis=1) - soc.min(axis=1)
    assert spread.max() <= 16.0 + 1e-12
    assert spread.max() > 10.0  # beyond the 10 pp pairwise limit, so the slack is exercised
    # The (P_pv, load) design is drawn in more dimensions, but fills the same box.
    load = frame["load_pu"].to_numpy()
    assert sorted(np.floor((load - 0.5) / 1.5 * 512).astype(int)) == list(range(512))


def test_a_negative_soc_deviation_is_rejected():
    with pytest.raises(ValueError, match="SoC deviation"):
        spec(dev=-1.0)


def _pairwise_spread(frame: pd.DataFrame) -> np.ndarray:
    soc = frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    return soc.max(axis=1) - soc.min(axis=1)


def test_uniform_deviations_leave_small_spreads_nearly_unsampled():
    # The reason for the log-scaled draw: of 4096 uniform points only a handful lie below
    # 0.1 pp, where the OPF's label responds to the deviation in proportion.
    spread = _pairwise_spread(points(samples=4096, dev=8.0))
    assert (spread < 0.1).sum() <= 2
    assert (_pairwise_spread(points(samples=4096, dev=8.0, dev_min=1e-3)) < 0.1).sum() > 1500


def test_log_scaled_deviations_sample_every_decade_and_keep_the_mean():
    frame = points(samples=4096, dev=8.0, dev_min=1e-3)
    soc = frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    assert soc.mean(axis=1) == pytest.approx(50.0, abs=1e-12)
    spread = _pairwise_spread(frame)
    assert spread.max() <= 16.0 + 1e-12
    counts = np.histogram(spread, bins=[0.0, 1e-2, 1e-1, 1.0, 16.0])[0]
    # Log-uniform scales over 3.9 decades: every decade holds a fair share, below 0.01 pp too.
    assert counts.sum() == 4096
    assert all(count > 600 for count in counts), counts
    assert spread.max() > 10.0  # and still beyond the pairwise limit
    # The (P_pv, load) design fills the same box, one point per load stratum.
    load = frame["load_pu"].to_numpy()
    assert sorted(np.floor((load - 0.5) / 1.5 * 4096).astype(int)) == list(range(4096))


def test_the_uniform_draw_is_unchanged_by_the_log_option():
    # Without soc_deviation_min_pp the envelope's points are the same as before the option
    # existed: the deviations as (2 u - 1) D over the hypercube's last n_dg dimensions.
    from scipy.stats import qmc

    frame = points(samples=64, seed=5, dev=8.0)
    unit = qmc.LatinHypercube(d=8, seed=5).random(64)
    draw = (2.0 * unit[:, 5:] - 1.0) * 8.0
    expected = 50.0 + draw - draw.mean(axis=1, keepdims=True)
    soc = frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    assert np.array_equal(soc, expected)


@pytest.mark.parametrize("dev_min", [0.0, -1.0, 8.0, 9.0])
def test_an_impossible_smallest_deviation_is_named(dev_min):
    with pytest.raises(ValueError, match="soc_deviation_min_pp"):
        spec(dev=8.0, dev_min=dev_min)


def test_imbalanced_points_are_rebalanced_and_a_spread_beyond_the_limit_is_flagged():
    frame = points(samples=6, seed=2, dev=8.0)
    soc0 = np.array([[56.0, 44.0, 50.0], [53.0, 47.0, 50.0]])
    frame = frame.iloc[:2].copy()
    frame[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]] = soc0
    frame["load_pu"] = 1.0
    solver = StepSolver(paper_microgrid(), OpfSettings())
    out = solve_envelope(solver, frame, steps=20, band=BAND, load_norm_pu=1.5)
    soc = out[["SoC_1", "SoC_2", "SoC_3"]].to_numpy()
    p_bat = out[["P_bat_1", "P_bat_2", "P_bat_3"]].to_numpy()
    # The emptiest battery charges the most and the fullest charges less. (With three DGs the
    # pairwise objective is twice the spread, whatever the middle one does.)
    assert np.all(p_bat[:, 1] < p_bat[:, 0]) and np.all(p_bat[:, 1] < p_bat[:, 2])
    assert np.all(soc.max(axis=1) - soc.min(axis=1) < soc0.max(axis=1) - soc0.min(axis=1))
    # 12 pp apart: beyond the 10 pp limit, which one step cannot close, flagged in the slack.
    assert out.loc[0, "dsoc_excess_pct"] > 1.0
    assert out.loc[1, "dsoc_excess_pct"] == pytest.approx(0.0, abs=1e-9)
    assert out[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy() == pytest.approx(soc0)


def test_every_label_is_checked_by_the_exact_power_flow(labels):
    summary = envelope_summary(labels, {"p_inv_tol_kw": 0.05, "f_tol_pu": 1e-6})
    assert summary["points"] == 12
    assert summary["label_within_tolerance_pct"] == 100.0
    assert (labels["status"] == "optimal").all()
    assert (labels["source"] == "envelope").all() and labels["time"].isna().all()


def test_labels_sit_in_the_band_of_their_load(labels):
    f_n = labels[["f_n_1", "f_n_2", "f_n_3"]].to_numpy()
    assert np.all(f_n >= labels[["fn_lower"]].to_numpy() - 1e-9)
    assert np.all(f_n <= labels[["fn_upper"]].to_numpy() + 1e-9)
    # Above the month's peak the band is the lowest one.
    assert labels.loc[0, "fn_lower"] == pytest.approx(0.99)


def test_every_point_starts_from_equal_soc_and_keeps_the_energy_balance(labels):
    # From equal SoC the balanced dispatch charges every battery alike, up to the voltage
    # ceiling's limit on shifting power between DGs.
    p_bat = labels[["P_bat_1", "P_bat_2", "P_bat_3"]].to_numpy()
    p_inv = labels[["P_inv_1", "P_inv_2", "P_inv_3"]].to_numpy()
    p_pv = labels[["P_pv_1", "P_pv_2", "P_pv_3"]].to_numpy()
    assert p_bat == pytest.approx(p_inv - p_pv, abs=1e-6)
    soc = labels[["SoC_1", "SoC_2", "SoC_3"]].to_numpy()
    assert np.abs(soc - 50.0).max() < 0.5  # one 5-minute step from 50 %


def test_the_join_keeps_the_months_columns_and_tags_the_source(labels):
    month = labels.drop(columns=["source"]).assign(time=pd.Timestamp("2020-05-01", tz="UTC"))
    joined = combine_training_data(month, labels)
    assert list(joined.columns) == list(month.columns) + ["source"]
    assert (joined["source"] == "month").sum() == len(month)
    assert (joined["source"] == "envelope").sum() == len(labels)
    with pytest.raises(ValueError, match="P_bat_1"):
        combine_training_data(month, labels.drop(columns=["P_bat_1"]))


def test_reversed_envelope_load_range_is_rejected_by_name(default_config):
    default_config["opf"]["envelope"]["load_pu"] = [2.0, 0.5]
    with pytest.raises(ConfigError, match=r"opf\.envelope\.load_pu"):
        validate_config(default_config)


def test_envelope_soc_at_a_limit_is_rejected_by_name(default_config):
    default_config["opf"]["envelope"]["soc_pct"] = default_config["battery"]["soc_min_pct"]
    with pytest.raises(ConfigError, match=r"opf\.envelope\.soc_pct"):
        validate_config(default_config)


def test_case_points_apply_the_events_and_share_a_point():
    from nnems.figures.opf import case_operating_points

    cases = {
        "a": {
            "irr_w_m2": 600.0,  # one value for every DG
            "load_scale": 1.0,
            "events": [
                {"kind": "irradiation", "t_s": 4.0, "dg": 3, "irr_w_m2": 300.0},
                {"kind": "load", "t_s": 30.0, "bus": 15, "p_kw": 5.0, "q_kvar": 3.0},
            ],
        },
        "b": {
            "irr_w_m2": [600.0, 600.0, 300.0],
            "load_scale": 1.0,
            "events": [],
        },
    }
    points = case_operating_points(cases, n_dg=3, c1=C1, c2=C2, n_panels=232, rated_load_kw=50.0)
    p_pv = float(np.mean(np.asarray(panel_power(np.array([600.0, 600.0, 300.0]), C1, C2)))) * 0.232
    assert [p["case"] for p in points] == ["a, b", "a after 30 s"]
    assert points[0]["P_pv_kW"] == pytest.approx(p_pv)
    assert points[1]["load_pu"] == pytest.approx(1.1)


def test_training_on_an_empty_envelope_is_rejected_by_name(default_config):
    default_config["opf"]["envelope"]["samples"] = 0
    with pytest.raises(ConfigError, match=r"learning\.envelope"):
        validate_config(default_config)
    default_config["learning"]["envelope"] = False
    validate_config(default_config)  # the month alone, as the paper
