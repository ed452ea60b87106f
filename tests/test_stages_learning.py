"""The learning stage end to end on a small synthetic OPF dataset (no results/ needed)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from paper_microgrid import paper_network

from nnems.grid.network import network_to_dict
from nnems.grid.powerflow import DroopParams, solve_droop_power_flow
from nnems.learning import TrainingConfig, load_controller, train_model
from nnems.learning.dataset import training_rows, variant_name
from nnems.pipeline.config import fixed_point_learning
from nnems.pipeline.job import untracked
from nnems.pipeline.outputs import write_json_atomic
from nnems.stages.learning import (
    assemble_ablation,
    find_fixed_point,
    rows_digest,
    select_best_decentral,
    train_models,
)

N_ROWS, N_SHED = 300, 12


def synthetic_dataset(n: int = N_ROWS, seed: int = 0) -> pd.DataFrame:
    """OPF-like rows: smooth f_n labels solved through the exact droop power flow."""
    rng = np.random.default_rng(seed)
    net = paper_network()
    droop = DroopParams.from_physical(0.005, 0.1)
    p_pv = rng.uniform(0.0, 60.0, (n, 1)) * rng.uniform(0.9, 1.1, (n, 3))
    load = rng.uniform(0.85, 1.5, n)
    centre = 1.0 - 0.005 * (load - 1.2)
    # Sharing the PV surplus: a DG with more PV gets a slightly higher f_n.
    f_n = centre[:, None] + 2e-6 * (p_pv - p_pv.mean(axis=1, keepdims=True))
    records = []
    for k in range(n):
        sol = solve_droop_power_flow(net, f_n[k], droop=droop, load_scale=load[k])
        p_inv = sol.p_inv_kw
        records.append(
            {
                "f": sol.f,
                "V_min": sol.v_min,
                "V_max": sol.v_max,
                **{f"P_inv_{i + 1}": p_inv[i] for i in range(3)},
                **{f"P_bat_{i + 1}": p_inv[i] - p_pv[k, i] for i in range(3)},
            }
        )
    frame = pd.DataFrame(records)
    # Half-hourly, so that the rows span six days (the day-blocked split needs three).
    frame.insert(0, "time", pd.date_range("2020-05-01", periods=n, freq="30min", tz="UTC"))
    for i in range(3):
        frame[f"P_pv_{i + 1}"] = p_pv[:, i]
        frame[f"f_n_{i + 1}"] = f_n[:, i]
    frame["load_pu"] = load
    frame["P_load"] = load * net.total_rated_load_kw
    frame["fn_lower"], frame["fn_upper"] = centre - 5e-4, centre + 5e-4
    frame["curtail_kW"] = 0.0
    frame["shed_kW"] = 0.0
    frame.loc[: N_SHED - 1, "shed_kW"] = 1.0  # marked rows, left out by the exclusion
    frame["status"] = "optimal"
    return frame


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory, _default_config: dict) -> dict:
    root = tmp_path_factory.mktemp("learning")
    dataset = root / "dataset.parquet"
    synthetic_dataset().to_parquet(dataset)
    network = root / "network.json"
    write_json_atomic(network_to_dict(paper_network()), network)
    cfg = _default_config
    learning = {
        **cfg["learning"],
        "hidden": [3],
        "seeds": [0],
        "max_epochs": 8,
        "baselines": ["linear"],
    }
    model = {
        **{k: cfg[k] for k in ("bases", "network", "droop", "power_flow", "battery")},
        "opf": {
            k: cfg["opf"][k]
            for k in ("v_min_pu", "v_max_pu", "f_min_pu", "f_max_pu", "sharing_error_max_pct")
        },
    }
    tables = {}
    for formulation in ("central", "decentral", "decentral-pset"):
        name = variant_name(formulation, 20, 3, 0)
        tables[formulation] = root / "ablation" / f"{formulation}_K20.csv"
        train_models(
            dataset=str(dataset),
            network=str(network),
            formulation=formulation,
            steps=20,
            learning=learning,
            model=model,
            threads=1,
            out_models=[str(root / name / "model.pt")],
            out_table=str(tables[formulation]),
            job=untracked("train_models"),
        )
    return {
        "root": root,
        "dataset": dataset,
        "network": network,
        "learning": learning,
        "model": model,
        "tables": tables,
    }


def test_training_rows_leave_out_shedding_and_count_it() -> None:
    kept, counts = training_rows(
        synthetic_dataset(40), {"shedding": True, "curtailment": True, "slack_tol_kw": 1e-6}
    )
    assert len(kept) == 40 - N_SHED
    assert counts == {
        "rows_total": 40,
        "rows_shedding": N_SHED,
        "rows_curtailment": 0,
        "excluded_total": N_SHED,
    }
    kept, counts = training_rows(
        synthetic_dataset(40), {"shedding": False, "curtailment": True, "slack_tol_kw": 1e-6}
    )
    assert len(kept) == 40 and counts["excluded_total"] == 0


def test_every_variant_has_model_metrics_and_card(workspace: dict) -> None:
    for formulation in ("central", "decentral", "decentral-pset"):
        folder = workspace["root"] / variant_name(formulation, 20, 3, 0)
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["rows"]["excluded_total"] == N_SHED
        assert metrics["split"]["test"] == round(0.1 * (N_ROWS - N_SHED))
        assert np.isfinite(metrics["fit"]["test"]["mse_pu2"])
        assert metrics["physics_test"]["n_rows"] == metrics["split"]["test"]
        assert "linear" in metrics["baselines"]
        card = (folder / "model_card.md").read_text()
        assert "P_pv_1" in card and "excluded" in card
        table = pd.read_csv(workspace["tables"][formulation])
        assert table.loc[0, "variant"] == folder.name


def test_exported_torchscript_equals_the_retrained_module(workspace: dict) -> None:
    frame, _ = training_rows(
        pd.read_parquet(workspace["dataset"]), workspace["learning"]["exclude"]
    )
    trained = train_model(frame, kind="central", config=TrainingConfig(hidden=3, max_epochs=8))
    x = frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy()
    scripted = load_controller(
        workspace["root"] / "central_K20_h3_s0" / "model.pt", backend="torchscript"
    )
    with torch.no_grad():
        expected = trained.module(torch.as_tensor(x)).numpy()
    np.testing.assert_array_equal(scripted(x), expected)


def test_ablation_best_decentral_and_fixed_point(workspace: dict) -> None:
    root = workspace["root"]
    ablation = root / "ablation.csv"
    table = assemble_ablation(
        tables=[str(p) for p in workspace["tables"].values()],
        out=str(ablation),
        job=untracked("assemble_ablation"),
    )
    assert len(table) == 3 and {"phys_p_bat_abs_err_mean_kW", "viol_label_v_gt_1eps"} <= set(table)
    best = root / "best_decentral"
    selection = select_best_decentral(
        ablation=str(ablation),
        models=[
            str(root / variant_name(f, 20, 3, 0) / "model.pt")
            for f in ("decentral", "decentral-pset")
        ],
        steps=20,
        out_model=str(best / "model.pt"),
        out_card=str(best / "model_card.md"),
        out_selection=str(best / "selection.json"),
        job=untracked("select_best_decentral"),
    )
    source = Path(selection["source"])
    assert (best / "model.pt").read_bytes() == source.read_bytes()
    assert selection["chosen"] in (best / "model_card.md").read_text()
    summary = find_fixed_point(
        dataset=str(workspace["dataset"]),
        network=str(workspace["network"]),
        model_files=[str(root / "central_K20_h3_s0" / "model.pt")],
        steps=20,
        variants=["central_K20_h3_s0"],
        # What the workflow passes (its params): only the keys the study reads.
        learning=fixed_point_learning(workspace["learning"], ["central"]),
        model=workspace["model"],
        ems={"sample_period_s": 0.01, "delay_s": 0.02},
        cases={"a": {"f_n_pu": 1.005}, "b": {"f_n_pu": 0.9876}},
        out=str(root / "fixed_point_K20.json"),
        job=untracked("find_fixed_point"),
    )
    assert summary["n_test"] == round(0.1 * (N_ROWS - N_SHED))
    assert 0.0 <= summary["fraction_converged"] <= 1.0
    assert np.isfinite(summary["loop_gain"]["median"])
    assert summary["delay_samples"] == 2
    assert list(summary["starts"]) == [
        "band_centre", "neighbouring_band", "fixed_0.9876", "fixed_1.005",
    ]  # fmt: skip
    settle = summary["starts"]["neighbouring_band"]["samples_to_settle"]
    if settle["no_delay"]["max"] is not None and settle["no_delay"]["max"] > 1:
        assert settle["with_delay"]["max"] == 3 * settle["no_delay"]["max"]
    split = summary["split_comparison"]
    assert split["random"]["test_month_rows"] == summary["n_test"]
    assert split["day_blocked"]["test_days"] >= 1
    assert split["day_blocked"]["test_days"] < split["random"]["test_days"]


def test_envelope_rows_join_the_split_and_are_scored_apart(workspace: dict) -> None:
    root = workspace["root"]
    envelope = synthetic_dataset(60, seed=1).assign(time=pd.NaT, source="envelope")
    envelope.loc[:, "shed_kW"] = 0.0
    envelope_file = root / "envelope.parquet"
    envelope.to_parquet(envelope_file)
    name = variant_name("central", 20, 3, 0)
    out = root / "with_envelope" / name / "model.pt"
    train_models(
        dataset=str(workspace["dataset"]),
        envelope=str(envelope_file),
        network=str(workspace["network"]),
        formulation="central",
        steps=20,
        learning=workspace["learning"],
        model=workspace["model"],
        threads=1,
        out_models=[str(out)],
        out_table=str(root / "with_envelope" / "central_K20.csv"),
        job=untracked("train_models"),
    )
    metrics = json.loads((out.parent / "metrics.json").read_text())
    assert metrics["rows"]["rows_envelope"] == 60
    assert metrics["rows"]["rows_total"] == N_ROWS + 60
    n_test = metrics["split"]["test"]
    assert n_test == round(0.1 * (N_ROWS - N_SHED + 60))
    fit = metrics["fit"]
    assert fit["test_month"]["rows"] + fit["test_envelope"]["rows"] == n_test
    assert fit["test_envelope"]["rows"] > 0
    table = pd.read_csv(root / "with_envelope" / "central_K20.csv")
    assert {"test_month_mse_pu2", "test_envelope_mse_pu2"} <= set(table.columns)

    # The fixed point iterates the month's rows of the network's own test split, none it
    # was trained on.
    def study(envelope_path: str | None, out_name: str) -> dict:
        return find_fixed_point(
            dataset=str(workspace["dataset"]),
            envelope=envelope_path,
            network=str(workspace["network"]),
            model_files=[str(out)],
            steps=20,
            variants=[name],
            learning=fixed_point_learning(workspace["learning"], ["central"]),
            model=workspace["model"],
            ems={"sample_period_s": 0.01, "delay_s": 0.02},
            cases={"a": {"f_n_pu": 1.005}},
            out=str(root / "with_envelope" / out_name),
            job=untracked("find_fixed_point"),
        )

    summary = study(str(envelope_file), "fixed_point_K20.json")
    assert summary["n_test"] == fit["test_month"]["rows"]
    assert summary["loop_gain_at_envelope_labels"]["rows"] == 60
    # Given other rows than it was trained on (here without the envelope), the study's split
    # positions would point at other rows: refused, naming the variant.
    with pytest.raises(ValueError, match=f"{name}: the rows rebuilt for the study .* trained on"):
        study(None, "refused.json")
    # So would rows of the same counts and other values (labels drawn with another seed).
    assert re.fullmatch(r"[0-9a-f]{64}", metrics["rows_digest"])
    other = synthetic_dataset(60, seed=2).assign(time=pd.NaT, source="envelope")
    other.loc[:, "shed_kW"] = 0.0
    other_file = root / "envelope_other_seed.parquet"
    other.to_parquet(other_file)
    with pytest.raises(ValueError, match=f"{name}: .* the counts it was trained on but other"):
        study(str(other_file), "refused_values.json")


def test_the_rows_digest_follows_the_labels_and_not_the_solvers_wall_time():
    """The same labels solved again (another solve_time_s) digest the same, so that two runs
    of one configuration record one digest; a label that moves by one ulp does not."""
    rows = synthetic_dataset(40, seed=3).assign(solve_time_s=np.linspace(0.01, 0.02, 40))
    again = rows.assign(solve_time_s=rows["solve_time_s"] * 1.7)
    assert rows_digest(again) == rows_digest(rows)
    moved = rows.copy()
    moved.loc[7, "f_n_2"] = np.nextafter(moved.loc[7, "f_n_2"], 2.0)
    assert rows_digest(moved) != rows_digest(rows)
