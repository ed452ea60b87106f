"""scripts/compare_runs.py: the differences of two runs, timing left out, rounding floored."""

from __future__ import annotations

import importlib.util
import json

import pandas as pd
import pytest


@pytest.fixture(scope="module")
def compare_runs(repo):
    spec = importlib.util.spec_from_file_location("compare_runs", repo / "scripts/compare_runs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(root, *, f_n, p_inv, mse, wall, gain, v_max=(1.0, 0.999)):
    (root / "opf/K20").mkdir(parents=True)
    pd.DataFrame(
        {
            "time": pd.date_range("2020-05-01", periods=2, freq="5min", tz="UTC"),
            "f": [1.0, 1.0],
            "f_n_1": f_n,
            "P_inv_1": p_inv,
            "SoC_1": [50.0, 50.1],
            "V_max": list(v_max),
            "status": ["optimal", "optimal"],
            "solve_time_s": [wall, wall],
        }
    ).to_parquet(root / "opf/K20/dataset.parquet")
    (root / "models/central_K20_h10_s0").mkdir(parents=True)
    (root / "models/central_K20_h10_s0/metrics.json").write_text(
        json.dumps({"fit": {"test": {"mse_pu2": mse}}, "train_seconds": wall})
    )
    (root / "sim").mkdir()
    summary = {"cases": {"charging": {"cut_pct": 96.0, "wall_s": wall, "loop_gain": gain}}}
    (root / "sim/cases_summary.json").write_text(json.dumps(summary))


def test_two_runs_are_compared_by_kind_without_timing_and_below_the_floor(compare_runs, tmp_path):
    before, after = tmp_path / "before", tmp_path / "after"
    _run(before, f_n=[1.01, 1.02], p_inv=[10.0, 20.0], mse=1e-10, wall=1.0, gain=0.0)
    _run(after, f_n=[1.01, 1.02 + 3e-15], p_inv=[10.0 + 2e-9, 20.0], mse=1.1e-10, wall=9.0,
         gain=5e-14, v_max=(1.0, 0.999 + 4e-12))  # fmt: skip
    lines = compare_runs.compare(before, after, floor=1e-12)
    assert lines[0] == (
        "OPF K20: f_n, f <= 3.11e-15 p.u.; V <= 4.00e-12 p.u.; powers <= 2.00e-09 kW; "
        "SoC <= 0.00e+00 %; statuses equal"
    )
    # The fit (1e-10, no floor for fits) moved by a tenth of its value; the training time is
    # not compared.
    assert lines[1] == (
        "learned variants: 0 of 1 equal bit for bit; largest relative difference 9.09e-02 "
        "(central_K20_h10_s0 .fit.test.mse_pu2)"
    )
    # wall_s is timing, the loop gain of 0 against 5e-14 is below the floor: nothing differs.
    assert (
        lines[2] == "sim/cases_summary.json: 0 numbers differ, the largest by (of their values) -"
    )
    (after / "sim/cases_summary.json").write_text(
        json.dumps({"cases": {"charging": {"cut_pct": 95.0, "wall_s": 1.0, "loop_gain": 0.0}}})
    )
    assert compare_runs.compare(before, after, floor=1e-12)[2] == (
        "sim/cases_summary.json: 1 numbers differ, the largest by (of their values) "
        "1.04e-02 .cases.charging.cut_pct"
    )


def test_a_file_of_one_run_missing_in_the_other_is_named(compare_runs, tmp_path, capsys):
    before, after = tmp_path / "before", tmp_path / "after"
    _run(before, f_n=[1.0, 1.0], p_inv=[1.0, 1.0], mse=1e-10, wall=1.0, gain=0.0)
    after.mkdir()
    assert compare_runs.main([str(before), str(after)]) == 1
    assert "opf/K20/dataset.parquet" in capsys.readouterr().err


def _store(root, *, cut_pct, wall_s, commit):
    """A store with one scenario's parent and one job's run, as the pipeline writes them."""
    from nnems.pipeline.tracking import TrackingSettings, start_parent_run, tracked_run

    settings = TrackingSettings(
        enabled=True,
        tracking_uri=f"sqlite:///{root}/mlflow.db",
        artifact_root=str(root / "artifacts"),
        experiment="test",
    )
    parent = root / "parent_run.json"
    start_parent_run(
        settings=settings, scenario="paper", scenario_config={"seed": 7}, out=str(parent)
    )
    with tracked_run(
        parent=parent,
        rule="simulate_case",
        wildcards={"run": "paper", "case": "charging", "controller": "nn_central"},
        params={"dt_s": 0.001},
        config_hash=commit,  # another configuration file: provenance, not compared
    ) as run:
        run.log_metrics({"spread_reduction_pct": cut_pct, "wall_s": wall_s})
    return settings.tracking_uri


def test_two_stores_are_compared_run_by_run_without_times_and_provenance(
    compare_runs, tmp_path, monkeypatch
):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("NNEMS_TRACKING_RELAY", raising=False)
    for name in ("a", "b", "c"):
        (tmp_path / name).mkdir()
    same_a = _store(tmp_path / "a", cut_pct=96.1, wall_s=1.0, commit="one")
    same_b = _store(tmp_path / "b", cut_pct=96.1, wall_s=9.0, commit="two")
    other = _store(tmp_path / "c", cut_pct=95.0, wall_s=1.0, commit="one")
    assert compare_runs.compare_stores(same_a, same_b, "paper") == [
        "store runs: 2 -> 2; 0 differ",
        "store logged models: 0 -> 0; 0 differ",
    ]
    assert compare_runs.compare_stores(same_a, other, "paper")[0] == (
        "store runs: 2 -> 2; 1 differ (simulate_case[case=charging,controller=nn_central]: metrics)"
    )
