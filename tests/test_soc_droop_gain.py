"""The SoC-adaptive droop's gain study (``nnems.closed_loop.soc_droop_gain``) and its stage."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from nnems.closed_loop.comparison import WITHIN_LIMITS_ROW, controller_comparison
from nnems.closed_loop.month import month_metrics_under_opf_limits, soc_spread
from nnems.closed_loop.registry import MonthContext, build_month_driver
from nnems.closed_loop.soc_droop_gain import (
    ControlLimits,
    fastest_gain_within_limits,
    gain_study_summary,
    gain_study_table,
)
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.job import untracked
from nnems.stages.simulation import study_soc_droop_gain

LIMITS = ControlLimits(v_excess_tol_pu=5e-4, sharing_beyond_steps_max=0)


def _metrics(hours, v_excess, beyond, failed=0) -> dict:
    return {
        "power_flow_failed_steps": failed,
        "rebalancing": {"time_h": hours},
        "soc_spread_pct": {"max": 10.0},
        "limits": {
            "v_excess_max_pu": v_excess,
            "sharing_beyond_limit_steps": beyond,
            "sharing_excess_max_pct": 0.0,
        },
    }


def test_a_month_keeps_the_limits_up_to_the_tolerance_and_no_further() -> None:
    assert LIMITS.kept(_metrics(10.0, 5e-4, 0))
    assert not LIMITS.kept(_metrics(10.0, 5.01e-4, 0))
    assert not LIMITS.kept(_metrics(10.0, 0.0, 1))
    assert ControlLimits(5e-4, 2).kept(_metrics(10.0, 0.0, 2))
    assert not LIMITS.kept(_metrics(10.0, 0.0, 0, failed=1))  # a step with no power flow
    with pytest.raises(ValueError, match="not counted"):
        LIMITS.kept(_metrics(10.0, 0.0, None))
    with pytest.raises(ValueError, match="v_excess_tol_pu"):
        ControlLimits(-1e-4, 0)


def _row(k, hours, kept) -> dict:
    return {"k_soc_pu_per_pct": k, "rebalancing_h": hours, "within_limits": kept}


def test_the_fastest_gain_keeps_the_limits_from_every_start() -> None:
    per_start = {
        # 1e-4 is fastest but breaks the limits from "a"; 3e-5 breaks them from "b" only.
        "a": [_row(1e-4, 9.0, False), _row(3e-5, 30.0, True), _row(1e-5, 90.0, True)],
        "b": [_row(1e-4, 9.0, True), _row(3e-5, 20.0, False), _row(1e-5, 60.0, True)],
    }
    assert fastest_gain_within_limits(per_start) == 1e-5
    # The slowest start decides, and a month that never rebalanced is slower than any.
    per_start = {
        "a": [_row(1e-5, 40.0, True), _row(1e-6, None, True)],
        "b": [_row(1e-5, 80.0, True), _row(1e-6, 70.0, True)],
    }
    assert fastest_gain_within_limits(per_start) == 1e-5
    assert fastest_gain_within_limits({"a": [_row(1e-4, 9.0, False)]}) is None
    with pytest.raises(ValueError, match="studied at gains"):
        fastest_gain_within_limits({"a": [_row(1e-4, 9.0, True)], "b": [_row(1e-5, 9.0, True)]})


def test_the_summary_judges_every_controller_by_the_same_limits() -> None:
    per_start = {"imbalanced": {1e-4: _metrics(8.75, 6.5e-3, 72), 1e-5: _metrics(60.0, 1e-4, 0),
                                # Within both limits, but with steps that have no power flow.
                                2e-5: _metrics(40.0, 1e-4, 0, failed=3)}}  # fmt: skip
    months = {"imbalanced": {"controllers": {
        "opf": _metrics(35.8, 1.2e-6, 0), "nn_central_soc": _metrics(30.0, 4.9e-4, 0),
        "soc_adaptive_droop": _metrics(8.75, 6.5e-3, 72),
    }}}  # fmt: skip
    summary = gain_study_summary(per_start, months, LIMITS)
    assert summary["fastest_gain_within_limits"] == 1e-5
    entry = summary["starts"]["imbalanced"]
    assert entry["chosen"]["rebalancing_h"] == 60.0
    assert [r["k_soc_pu_per_pct"] for r in entry["gains"]] == [1e-4, 2e-5, 1e-5]
    assert not entry["gains"][1]["within_limits"]
    assert entry["controllers"]["nn_central_soc"]["within_limits"]
    assert not entry["controllers"]["soc_adaptive_droop"]["within_limits"]
    table = gain_study_table(summary)
    assert table.loc[table["chosen"], "rebalancing_h"].tolist() == [60.0]
    with pytest.raises(ValueError, match="not the months' starts"):
        gain_study_summary({"other": per_start["imbalanced"]}, months, LIMITS)

    # The comparison: a row for the droop at that gain, each controller's verdict per start.
    comparison = controller_comparison({"cases": {}}, {"controllers": {}}, months,
                                       gain_study=summary).set_index("controller")  # fmt: skip
    assert comparison.loc[WITHIN_LIMITS_ROW, "imbalanced_rebalancing_h"] == 60.0
    assert comparison.loc[WITHIN_LIMITS_ROW, "imbalanced_vs_opf"] == pytest.approx(60.0 / 35.8)
    assert comparison.loc["nn_central_soc", "imbalanced_within_limits"] == 1.0
    assert comparison.loc["soc_adaptive_droop", "imbalanced_within_limits"] == 0.0
    assert np.isnan(comparison.loc[WITHIN_LIMITS_ROW, "charging_cut_pct"])  # it ran no case


def test_the_study_drives_the_configured_droop_at_each_gain(
    tmp_path, repo, paper_config, network_file
) -> None:
    sim = yaml.safe_load((repo / "config.yaml").read_text())["simulation"]
    time = pd.date_range("2020-05-01", periods=24, freq="5min", tz="UTC")
    profiles = pd.DataFrame({"time": time, "load_pu": 1.0, "P_pv_1": 20.0, "P_pv_2": 20.0,
                             "P_pv_3": 20.0})  # fmt: skip
    profiles.to_parquet(tmp_path / "profiles.parquet")
    month = {k: v for k, v in sim["month"].items() if k != "starts"}
    month["start_soc_pct"] = [55.0, 45.0, 50.0]
    configured = sim["controllers"]["soc_adaptive_droop"]["k_soc_pu_per_pct"]
    # The configured controller's month, driven directly: the study's month at its gain.
    microgrid = Microgrid.from_config(paper_config, str(network_file))
    drive = build_month_driver("soc_adaptive_droop", MonthContext(
        microgrid=microgrid, controllers=sim["controllers"], month=month, model_file=None,
        config=paper_config, soc_initial=np.array([55.0, 45.0, 50.0]),
    ))  # fmt: skip
    frame = drive(profiles)
    # As the reference (the OPF's place): the configured gain is its equal, the other is not.
    frame.to_parquet(tmp_path / "reference.parquet")
    result = study_soc_droop_gain(
        start="centred", profiles=str(tmp_path / "profiles.parquet"),
        reference=str(tmp_path / "reference.parquet"), month=month,
        controllers=sim["controllers"], gains=[configured, 1e-6],
        model=paper_config, network=str(network_file), out=str(tmp_path / "study.json"),
        job=untracked("study_soc_droop_gain"),
    )  # fmt: skip
    assert json.loads((tmp_path / "study.json").read_text()) == json.loads(json.dumps(result))
    fast, slow = (g["metrics"] for g in result["gains"])
    assert fast["regret"]["soc_spread_max_excess_pp"] == 0.0
    assert slow["regret"]["soc_spread_max_excess_pp"] > 0.5
    reference = month_metrics_under_opf_limits(
        frame, battery=microgrid.battery, rating_kva=microgrid.rating_kva, opf=paper_config["opf"]
    )
    assert fast["soc_spread_pct"] == reference["soc_spread_pct"]
    assert fast["limits"] == reference["limits"]
    assert fast["power_flow_failed_steps"] == slow["power_flow_failed_steps"] == 0
    # Equal PV: the fuller battery discharges more, so the spread falls, faster at a larger
    # gain; with tau = 3.9 h at 1e-4 p.u./%, two hours take it from 10 to about 6 pp.
    assert soc_spread(frame)[-1] == pytest.approx(fast["soc_spread_pct"]["final"])
    assert fast["soc_spread_pct"]["final"] < slow["soc_spread_pct"]["final"] < 10.0
    assert 4.0 < fast["soc_spread_pct"]["final"] < 8.0
