"""Tests of the closed-loop stage functions (``nnems.stages.simulation``), without results/."""

from __future__ import annotations

import json
from types import SimpleNamespace

import jsonschema
import numpy as np
import pandas as pd
import pytest
import yaml

from nnems.closed_loop.controllers import (
    FixedDroop,
    LocalFromJoint,
    Measurement,
    OpfInTheLoop,
    SampledController,
    SocAdaptiveDroop,
)
from nnems.closed_loop.dynamics import charging_case, discharging_case
from nnems.grid.network import cigre_lv_microgrid, network_to_dict
from nnems.pipeline.job import untracked
from nnems.stages.simulation import (
    build_case,
    build_case_controller,
    case_metrics,
    simulate_case_job,
    summarise_cases,
)


@pytest.fixture(scope="module")
def sim_config(repo) -> dict:
    return yaml.safe_load((repo / "config.yaml").read_text())["simulation"]


def test_the_config_section_matches_its_schema(repo, sim_config) -> None:
    schema = yaml.safe_load((repo / "workflow/schemas/config.schema.yaml").read_text())
    section = schema["properties"]["simulation"]
    jsonschema.validate(sim_config, section)
    bad = json.loads(json.dumps(sim_config))
    bad["month"]["unknown"] = 1
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, section)


@pytest.mark.parametrize(("name", "factory"), [("charging", charging_case),
                                              ("discharging", discharging_case)])  # fmt: skip
def test_configured_cases_are_the_papers(sim_config, name, factory) -> None:
    assert build_case(name, sim_config["cases"][name]) == factory()


def test_controllers_by_name(sim_config) -> None:
    case = charging_case()
    cfg = sim_config["controllers"]
    assert isinstance(build_case_controller("fixed_droop", case, cfg), FixedDroop)
    soc = build_case_controller("soc_adaptive_droop", case, cfg)
    assert isinstance(soc, SocAdaptiveDroop) and soc.soc_ref_pct == pytest.approx(14.0)
    with pytest.raises(ValueError, match="model file"):
        build_case_controller("nn_central", case, cfg)
    with pytest.raises(ValueError, match="unknown controller"):
        build_case_controller("pid", case, cfg)


def test_the_opf_samples_at_its_own_period_with_that_step(repo, sim_config, tmp_path) -> None:
    cfg = yaml.safe_load((repo / "config.yaml").read_text())
    sections = ("bases", "network", "droop", "power_flow", "battery", "period", "opf")
    model = {k: cfg[k] for k in sections}
    network = tmp_path / "network.json"
    network.write_text(json.dumps(network_to_dict(cigre_lv_microgrid())))
    controllers = json.loads(json.dumps(sim_config["controllers"]))
    controllers["opf"]["sample_period_s"] = 0.25
    case = charging_case()
    ctrl = build_case_controller("opf", case, controllers, model=model, network=str(network))
    assert isinstance(ctrl, SampledController) and isinstance(ctrl.inner, OpfInTheLoop)
    assert ctrl.sample_period_s == 0.25  # not the NN's 10 ms
    assert ctrl.delay_s == sim_config["controllers"]["ems"]["delay_s"]
    settings = ctrl.inner.solver.settings
    assert settings.step_hours == pytest.approx(0.25 / 3600.0)
    assert settings.capacity_ah == case.capacity_ah


def test_local_from_joint_keeps_each_dgs_own_output() -> None:
    def joint(x: np.ndarray) -> np.ndarray:  # output i = 10 P_pv_i + f
        return 10.0 * x[:, :3] + x[:, 3:4]

    rows = np.array([[1.0, 0.1], [2.0, 0.2], [3.0, 0.3]])
    np.testing.assert_allclose(LocalFromJoint(joint)(rows), [10.1, 20.2, 30.3])


def test_opf_in_the_loop_solves_at_the_measured_state() -> None:
    seen = []

    class FakeSolver:
        net = SimpleNamespace(s_base_kva=100.0)

        def solve(self, inputs, previous):
            seen.append((inputs, previous))
            return SimpleNamespace(f_n=np.array([1.001, 1.0, 0.999]), exact="x", curtail_kw=0.0,
                                   shed_kw=0.0, status="optimal", solve_time_s=0.01,
                                   objective=0.0)  # fmt: skip

    policy = OpfInTheLoop(FakeSolver(), steps=20, load_norm_pu=1.5)
    m = Measurement(1.0, np.ones(3), np.array([40.0, 30.0, 20.0]), np.zeros(3),
                    np.array([14.0, 14.0, 14.0]), np.ones(3), load_pu=1.0)  # fmt: skip
    controller = SampledController(policy, 0.1, delay_s=0.02, enable_t_s=0.0)
    controller.reset(3)
    np.testing.assert_allclose(controller.setpoints(0.0, m), [1.0, 1.0, 1.0])  # in flight
    np.testing.assert_allclose(controller.setpoints(0.02, m), [1.001, 1.0, 0.999])
    inputs = seen[0][0]
    np.testing.assert_allclose(inputs.p_pv_avail, [0.4, 0.3, 0.2])
    # load 1.0 of 1.5: band 13 of 20, [0.996, 0.997].
    assert (inputs.fn_lower, inputs.fn_upper) == pytest.approx((0.996, 0.997))
    policy(m)
    assert seen[1][1] == "x"  # warm start from the last exact solution


def _trace(spread_after: float, drift: float = 0.0) -> pd.DataFrame:
    t = np.round(np.arange(0, 12.001, 0.5), 6)
    frame = pd.DataFrame({"t": t, "f": 1.0, "V_min": 0.97, "V_max": 1.0})
    spread = np.where(t < 2.0, 4.0, spread_after)
    frame["P_bat_1"], frame["P_bat_2"], frame["P_bat_3"] = -10.0, -10.0 + spread, -10.0
    for i in (1, 2, 3):
        frame[f"SoC_dif_{i}"] = 0.0
        frame[f"f_n_{i}"] = 1.0 + drift * t
    frame.attrs.update({"enable_t_s": 2.0, "load_step_t_s": None})
    return frame


METRICS_CFG = {"before_window_s": 1.0, "settle_s": 5.0, "load_step_settle_s": 2.0,
               "final_window_s": 1.0, "loop_tol_pu": 1e-6}  # fmt: skip


def test_case_metrics_on_a_hand_made_trace() -> None:
    m = case_metrics(_trace(0.2), metrics_cfg=METRICS_CFG)
    assert m["spread_before_kw"] == pytest.approx(4.0)
    assert m["spread_after_kw"] == pytest.approx(0.2)
    assert m["spread_reduction_pct"] == pytest.approx(95.0)
    assert m["spread_max_after_kw"] == pytest.approx(0.2)
    assert m["loop_converged"]
    drifting = case_metrics(_trace(0.2, drift=1e-5), metrics_cfg=METRICS_CFG)
    assert not drifting["loop_converged"]
    assert drifting["f_n_drift_final_pu"] == pytest.approx(1e-5)


def test_summary_against_fixed_droop_and_the_target() -> None:
    fixed = case_metrics(_trace(4.0), metrics_cfg=METRICS_CFG)
    good = case_metrics(_trace(0.3), metrics_cfg=METRICS_CFG)
    poor = case_metrics(_trace(0.8), metrics_cfg=METRICS_CFG)
    summary = summarise_cases(
        {"a": {"fixed_droop": fixed, "nn_central": good},
         "b": {"fixed_droop": fixed, "nn_central": poor}},
        target_reduction_pct=90.0, target_within_s=5.0,
    )  # fmt: skip
    assert summary["cases"]["a"]["nn_central"]["reduction_vs_fixed_pct"] == pytest.approx(92.5)
    assert summary["targets"]["a"]["met"] and not summary["targets"]["b"]["met"]


def test_simulate_case_job_writes_trace_and_metrics(tmp_path, sim_config, default_config):
    net_file = tmp_path / "network.json"
    net_file.write_text(json.dumps(network_to_dict(cigre_lv_microgrid())))
    sim = json.loads(json.dumps(sim_config))
    spec = sim["cases"]["discharging"]
    spec["duration_s"] = 0.6
    spec["events"] = [{"kind": "enable", "t_s": 0.2}, {"kind": "load", "t_s": 0.4, "bus": 15,
                      "p_kw": 5.0, "q_kvar": 3.0}]  # fmt: skip
    sim["metrics"].update({"before_window_s": 0.1, "settle_s": 0.05, "load_step_settle_s": 0.05,
                           "final_window_s": 0.05})  # fmt: skip
    model = {k: default_config[k] for k in ("bases", "network", "droop", "power_flow",
                                            "battery", "period", "opf")}  # fmt: skip
    out = tmp_path / "soc_adaptive_droop"
    metrics = simulate_case_job(
        case="discharging", controller="soc_adaptive_droop", simulation=sim, model=model,
        network=str(net_file), pv_fit=None, model_file=None,
        out_frame=f"{out}.parquet", out_metrics=f"{out}.metrics.json",
        job=untracked("simulate_case"),
    )  # fmt: skip
    frame = pd.read_parquet(f"{out}.parquet")
    assert len(frame) == 61 and frame["t"].iloc[-1] == pytest.approx(0.6)
    written = json.loads((tmp_path / "soc_adaptive_droop.metrics.json").read_text())
    assert written["controller"] == "soc_adaptive_droop" == metrics["controller"]
    assert "spread_after_load_step_max_kw" in written
