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
from nnems.closed_loop.dynamics import Case, charging_case, discharging_case
from nnems.closed_loop.metrics import case_metrics, summarise_cases
from nnems.closed_loop.registry import CaseContext, build_case_controller
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.job import untracked
from nnems.stages.simulation import simulate_case


@pytest.fixture(scope="module")
def sim_config(repo) -> dict:
    return yaml.safe_load((repo / "config.yaml").read_text())["simulation"]


def test_the_config_section_matches_its_schema(repo, sim_config) -> None:
    schema = yaml.safe_load((repo / "workflow/schemas/config.schema.yaml").read_text())
    section = {**schema["properties"]["simulation"], "$defs": schema["$defs"]}
    jsonschema.validate(sim_config, section)
    bad = json.loads(json.dumps(sim_config))
    bad["month"]["unknown"] = 1
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, section)


@pytest.mark.parametrize(("name", "factory"), [("charging", charging_case),
                                              ("discharging", discharging_case)])  # fmt: skip
def test_configured_cases_are_the_papers(sim_config, name, factory) -> None:
    assert Case.from_config(name, sim_config["cases"][name]) == factory()


def _context(case, controllers, paper_config, network_file) -> CaseContext:
    grid = Microgrid.from_config(paper_config, network_file)
    grid = grid.with_battery(grid.battery.with_capacity(case.capacity_ah))
    return CaseContext(case, grid, controllers, None, paper_config)


def test_controllers_by_name(sim_config, paper_config, network_file) -> None:
    case = charging_case()
    ctx = _context(case, sim_config["controllers"], paper_config, network_file)
    assert isinstance(build_case_controller("fixed_droop", ctx), FixedDroop)
    soc = build_case_controller("soc_adaptive_droop", ctx)
    assert isinstance(soc, SocAdaptiveDroop) and soc.soc_ref_pct == pytest.approx(14.0)
    with pytest.raises(ValueError, match="needs an exported model"):
        build_case_controller("nn_central", ctx)
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        build_case_controller("pid", ctx)


def test_the_opf_samples_at_its_own_period_with_that_step(
    sim_config, paper_config, network_file
) -> None:
    controllers = json.loads(json.dumps(sim_config["controllers"]))
    controllers["opf"]["sample_period_s"] = 0.25
    case = charging_case()
    ctrl = build_case_controller("opf", _context(case, controllers, paper_config, network_file))
    assert isinstance(ctrl, SampledController) and isinstance(ctrl.inner, OpfInTheLoop)
    assert ctrl.sample_period_s == 0.25  # not the NN's 10 ms
    assert ctrl.delay_s == sim_config["controllers"]["ems"]["delay_s"]
    assert ctrl.inner.solver.settings.step_hours == pytest.approx(0.25 / 3600.0)
    assert ctrl.inner.solver.microgrid.battery.capacity_ah.tolist() == [case.capacity_ah] * 3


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


def test_simulate_case_writes_trace_and_metrics(tmp_path, sim_config, paper_config, network_file):
    sim = json.loads(json.dumps(sim_config))
    spec = sim["cases"]["discharging"]
    spec["duration_s"] = 0.6
    spec["events"] = [{"kind": "enable", "t_s": 0.2}, {"kind": "load", "t_s": 0.4, "bus": 15,
                      "p_kw": 5.0, "q_kvar": 3.0}]  # fmt: skip
    sim["metrics"].update({"before_window_s": 0.1, "settle_s": 0.05, "load_step_settle_s": 0.05,
                           "final_window_s": 0.05})  # fmt: skip
    out = tmp_path / "soc_adaptive_droop"
    metrics = simulate_case(
        case="discharging", controller="soc_adaptive_droop", case_spec=spec,
        dynamics=sim["dynamics"], controllers=sim["controllers"], metrics=sim["metrics"],
        model=paper_config, n_panels=232, network=str(network_file), pv_fit=None, model_file=None,
        out_frame=f"{out}.parquet", out_metrics=f"{out}.metrics.json",
        job=untracked("simulate_case"),
    )  # fmt: skip
    frame = pd.read_parquet(f"{out}.parquet")
    assert len(frame) == 61 and frame["t"].iloc[-1] == pytest.approx(0.6)
    written = json.loads((tmp_path / "soc_adaptive_droop.metrics.json").read_text())
    assert written["controller"] == "soc_adaptive_droop" == metrics["controller"]
    assert "spread_after_load_step_max_kw" in written
