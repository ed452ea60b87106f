"""Inputs by name: the vocabulary, the formulations, the exported interface, the policy that
feeds a network from a measurement, and the day-blocked split."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from nnems.closed_loop.controllers import Measurement, NamedInputPolicy
from nnems.learning.export import export_torchscript, load_controller
from nnems.learning.formulations import (
    FORMULATIONS,
    InputVector,
    add_input_columns,
    band_lower_pu,
    band_rule,
    expand_names,
    input_units,
    local_positions,
    local_values,
)
from nnems.learning.models import DecentralisedEMS, NumpyMLP, ScaledMLP
from nnems.learning.training import TrainingConfig, day_blocked_indices, train_model
from nnems.opf.bands import step_bands
from nnems.pipeline.config import SOC_AWARE_FORMULATIONS

SOC_NAMES = ["P_pv_1", "P_pv_2", "P_pv_3", "f", "SoC_dev_1", "SoC_dev_2", "SoC_dev_3"]


def test_names_expand_per_dg_in_order():
    assert expand_names(FORMULATIONS["decentral-soc-fn"].inputs, 3) == SOC_NAMES
    # decentral-soc feeds each DG's P_pv forward: it comes first, and f is not an input
    assert expand_names(FORMULATIONS["decentral-soc"].inputs, 3) == [
        "P_pv_1", "P_pv_2", "P_pv_3", "SoC_dev_1", "SoC_dev_2", "SoC_dev_3",
    ]  # fmt: skip
    # central-soc learns the set-point, which converts back with f: f comes last
    assert expand_names(FORMULATIONS["central-soc"].inputs, 3) == [
        "P_pv_1", "P_pv_2", "P_pv_3", "SoC_dev_1", "SoC_dev_2", "SoC_dev_3", "f",
    ]  # fmt: skip
    assert expand_names(FORMULATIONS["central-load"].inputs, 2) == [
        "P_pv_1", "P_pv_2", "P_load", "fn_lower", "SoC_dev_1", "SoC_dev_2",
    ]  # fmt: skip
    assert input_units(["P_pv_1", "f", "SoC_dev_2", "P_load"]) == [
        ("P_pv_1", "kW"), ("f", "p.u."), ("SoC_dev_2", "pp"), ("P_load", "kW"),
    ]  # fmt: skip
    with pytest.raises(ValueError, match="unknown input 'Q_pv_i'"):
        expand_names(["Q_pv_i"], 3)
    with pytest.raises(ValueError, match="not in the vocabulary"):
        input_units(["V_3"])


def test_the_configs_soc_aware_list_is_the_formulations():
    assert set(SOC_AWARE_FORMULATIONS) == {n for n, f in FORMULATIONS.items() if f.soc_aware}


def test_each_dg_sees_its_own_and_the_network_wide_inputs():
    assert local_positions(SOC_NAMES, 3) == [[0, 3, 4], [1, 3, 5], [2, 3, 6]]
    assert local_positions(["P_pv_1", "P_pv_2", "f"], 2) == [[0, 2], [1, 2]]
    with pytest.raises(ValueError, match="differ in number"):
        local_positions(["P_pv_1", "P_pv_2", "f", "SoC_dev_1"], 2)


def test_soc_deviation_comes_from_the_soc_before_the_step():
    frame = pd.DataFrame(
        {
            "SoC_prev_1": [80.0, 50.0],
            "SoC_prev_2": [70.0, 50.0],
            "SoC_prev_3": [75.0, 50.0],
            # The step's results: a formulation must not read them.
            "SoC_1": [0.0, 0.0],
            "SoC_2": [0.0, 0.0],
            "SoC_3": [0.0, 0.0],
        }
    )
    out = add_input_columns(frame, ["SoC_dev_1", "SoC_dev_2", "SoC_dev_3"])
    assert out.loc[0, ["SoC_dev_1", "SoC_dev_2", "SoC_dev_3"]].tolist() == [5.0, -5.0, 0.0]
    assert out.loc[1, ["SoC_dev_1", "SoC_dev_2", "SoC_dev_3"]].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="step's result"):
        add_input_columns(frame, ["SoC_1"])
    with pytest.raises(ValueError, match="SoC_prev_i columns"):
        add_input_columns(frame.drop(columns=["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]),
                          ["SoC_dev_1"])  # fmt: skip
    with pytest.raises(ValueError, match="P_load is not a column"):
        add_input_columns(frame, ["P_load"])


def test_a_measurement_gives_the_vector_in_the_networks_order():
    values = local_values(
        ["P_load", "SoC_dev_2", "f", "P_pv_3", "SoC_1", "P_inv_2"],
        p_pv_kw=np.array([1.0, 2.0, 3.0]),
        f=0.999,
        soc_pct=np.array([60.0, 50.0, 40.0]),
        p_inv_kw=np.array([7.0, 8.0, 9.0]),
        p_load_kw=33.0,
    )
    assert values.tolist() == [33.0, 0.0, 0.999, 3.0, 60.0, 8.0]
    with pytest.raises(ValueError, match="load measurement"):
        local_values(["P_load"], p_pv_kw=np.zeros(3), f=1.0, soc_pct=np.zeros(3),
                     p_inv_kw=np.zeros(3), p_load_kw=None)  # fmt: skip


def test_the_vector_holds_the_measured_values_to_the_bit():
    """Assembled by index arrays, the vector has exactly the values a name-by-name fill
    gives: SoC_dev_i is SoC_i minus numpy's mean, to the last bit, for SoCs whose mean is not
    exact in binary."""
    rng = np.random.default_rng(7)
    names = ["SoC_dev_3", "P_pv_2", "f", "SoC_dev_1", "SoC_2", "P_inv_3", "fn_lower"]
    vector = InputVector(names)
    for _ in range(200):
        soc, p_pv, p_inv = rng.uniform(10, 90, 3), rng.uniform(0, 60, 3), rng.normal(0, 30, 3)
        f = float(rng.uniform(0.98, 1.02))
        values = vector(p_pv_kw=p_pv, f=f, soc_pct=soc, p_inv_kw=p_inv, p_load_kw=None,
                        fn_lower_pu=0.995)  # fmt: skip
        mean = float(soc.mean())
        expected = [soc[2] - mean, p_pv[1], f, soc[0] - mean, soc[1], p_inv[2], 0.995]
        assert values.tolist() == expected
    with pytest.raises(ValueError, match="f_n band rule"):
        vector(p_pv_kw=p_pv, f=f, soc_pct=soc, p_inv_kw=p_inv, p_load_kw=None)
    # A fourth SoC would move the mean the deviations are taken from: refused, named.
    with pytest.raises(ValueError, match="mean over 3 DGs; 4 SoCs measured"):
        vector(p_pv_kw=p_pv, f=f, soc_pct=np.append(soc, 50.0), p_inv_kw=p_inv,
               p_load_kw=None, fn_lower_pu=0.995)  # fmt: skip


def test_a_local_policy_needs_one_frequency_per_dg():
    policy = NamedInputPolicy(lambda x: np.atleast_2d(x)[:, :3], SOC_NAMES, local=True)
    with pytest.raises(ValueError, match="2 local frequencies measured for 3 DGs"):
        policy(_measurement(f_local=(0.999, 0.998)))


def _measurement(f_local=(0.999, 0.998, 0.997)) -> Measurement:
    return Measurement(
        f=1.0,
        f_local=np.array(f_local),
        p_pv_kw=np.array([10.0, 20.0, 30.0]),
        p_inv_kw=np.zeros(3),
        soc_pct=np.array([54.0, 48.0, 48.0]),
        f_n=np.ones(3),
        p_load_kw=40.0,
    )


def test_the_named_policy_runs_central_and_local():
    seen = []

    def joint(x: np.ndarray) -> np.ndarray:
        seen.append(np.array(x))
        x = np.atleast_2d(x)
        # Output i: its own P_pv, the f entry and its own SoC deviation, distinguishable.
        return np.column_stack([x[:, i] + 100 * x[:, 3] + 1000 * x[:, 4 + i] for i in range(3)])

    central = NamedInputPolicy(joint, SOC_NAMES, local=False)(_measurement())
    assert seen[-1].tolist() == [10.0, 20.0, 30.0, 1.0, 4.0, -2.0, -2.0]
    assert central.tolist() == pytest.approx([10 + 100 + 4000, 20 + 100 - 2000, 30 + 100 - 2000])
    local = NamedInputPolicy(joint, SOC_NAMES, local=True)(_measurement())
    # DG i evaluates the joint model with its own frequency and keeps output i.
    assert local.tolist() == pytest.approx([10 + 99.9 + 4000, 20 + 99.8 - 2000, 30 + 99.7 - 2000])
    with pytest.raises(ValueError, match="not in the vocabulary"):
        NamedInputPolicy(joint, ["P_pv_1", "V_1"], local=False)


def _tanh_joint(n_inputs: int, seed: int):
    """A two-layer tanh map (n, n_inputs) -> (n, 3): every input moves every output."""
    rng = np.random.default_rng(seed)
    w1, b1 = rng.normal(size=(8, n_inputs)) * 0.05, rng.normal(size=8)
    w2, b2 = rng.normal(size=(3, 8)) * 1e-3, 1.0 + rng.normal(size=3) * 1e-3

    def joint(x: np.ndarray) -> np.ndarray:
        return (np.tanh(np.atleast_2d(x) @ w1.T + b1) @ w2.T + b2).squeeze()

    return joint


@pytest.mark.parametrize("local", [False, True])
def test_the_policy_at_a_frequency_is_the_policy_bit_for_bit(local):
    # The month evaluates the policy at many frequencies with every other input held; the
    # vector built once must give the very set-points of a fresh measurement at each f.
    names = ["P_pv_1", "P_pv_2", "P_pv_3", "P_load", "fn_lower", "SoC_dev_1", "SoC_dev_2",
             "SoC_dev_3", "P_inv_1", "P_inv_2", "P_inv_3", "SoC_1", "f"]  # fmt: skip
    rule = band_rule(20, BAND, 1.5)
    policy = NamedInputPolicy(_tanh_joint(len(names), 3), names, local=local, band=rule)
    held = Measurement(
        f=0.9991, f_local=np.full(3, 0.9991), p_pv_kw=np.array([12.5, 3.25, 40.0]),
        p_inv_kw=np.array([20.0, 18.5, 31.0]), soc_pct=np.array([54.0, 47.5, 49.0]),
        f_n=np.ones(3), load_pu=0.8, p_load_kw=61.0,
    )  # fmt: skip
    at_f = policy.at_frequency(held)
    for f in (0.9991, 0.9987, 1.0013, 0.9991):
        fresh = replace(held, f=f, f_local=np.full(3, f))
        expected = policy(fresh)
        got = at_f(f)
        assert got.tobytes() == expected.tobytes()
        assert got.shape == (3,)
    # The frequency does move the set-points (the test would pass for a map without f).
    assert not np.array_equal(at_f(0.9987), at_f(1.0013))


def test_a_decentral_network_on_soc_inputs_exports_its_interface(tmp_path):
    torch.manual_seed(0)
    module = DecentralisedEMS([ScaledMLP(3, 1, 4) for _ in range(3)], local_positions(SOC_NAMES, 3),
                              7)  # fmt: skip
    path = export_torchscript(module, tmp_path / "model.pt", inputs=SOC_NAMES)
    loaded = load_controller(path)
    assert loaded.input_names == SOC_NAMES
    assert loaded.output_names == ["f_n_1", "f_n_2", "f_n_3"]
    assert loaded.local_index == [[0, 3, 4], [1, 3, 5], [2, 3, 6]]
    x = np.random.default_rng(1).normal(size=(6, 7))
    expected = module(torch.from_numpy(x)).detach().numpy()
    assert loaded(x) == pytest.approx(expected, abs=1e-14)
    assert load_controller(path, backend="torchscript")(x) == pytest.approx(expected, abs=0)
    # Output i depends on DG i's local inputs only (the folded weights are zero elsewhere).
    folded = NumpyMLP.from_module(module)
    x2 = x.copy()
    x2[:, 5] += 1.0  # DG 2's SoC deviation
    changed = np.abs(folded(x2) - folded(x)) > 0
    assert not changed[:, 0].any() and changed[:, 1].all() and not changed[:, 2].any()
    with pytest.raises(ValueError, match="does not fit"):
        export_torchscript(module, tmp_path / "bad.pt", inputs=SOC_NAMES[:4])


def test_a_file_without_interface_is_the_papers(tmp_path):
    module = ScaledMLP(4, 3, 3)
    path = export_torchscript(module, tmp_path / "m.pt")
    loaded = load_controller(path)
    assert loaded.input_names == ["P_pv_1", "P_pv_2", "P_pv_3", "f"]
    assert loaded.local_index is None


def _rows(n_days: int = 6) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    time = pd.date_range("2020-05-01", periods=n_days * 24, freq="h", tz="UTC")
    n = len(time)
    soc = 50 + rng.uniform(-5, 5, size=(n, 3))
    frame = pd.DataFrame({"time": time})
    for i in range(3):
        frame[f"P_pv_{i + 1}"] = rng.uniform(0, 60, n)
        frame[f"SoC_prev_{i + 1}"] = soc[:, i]
    frame["f"] = rng.uniform(0.99, 1.0, n)
    dev = soc - soc.mean(axis=1, keepdims=True)
    for i in range(3):
        frame[f"f_n_{i + 1}"] = frame["f"] + 1e-4 * dev[:, i] + 1e-6 * frame[f"P_pv_{i + 1}"]
    return frame


def test_a_network_trains_on_named_inputs_and_learns_the_soc_term():
    frame = add_input_columns(_rows(), SOC_NAMES)
    trained = train_model(
        frame, kind="decentral", config=TrainingConfig(hidden=4, max_epochs=30), inputs=SOC_NAMES
    )
    assert trained.inputs == SOC_NAMES
    assert trained.module.local_index.tolist() == [[0, 3, 4], [1, 3, 5], [2, 3, 6]]
    x = frame[SOC_NAMES].to_numpy()
    error = (
        trained.module(torch.from_numpy(x)).detach().numpy()
        - frame[["f_n_1", "f_n_2", "f_n_3"]].to_numpy()
    )
    assert np.sqrt(np.mean(error**2)) < 2e-5  # the 1e-4 p.u./pp SoC term is learned
    with pytest.raises(ValueError, match="last input"):
        train_model(frame, target="power_setpoint", inputs=SOC_NAMES)
    with pytest.raises(ValueError, match="lack the columns"):
        train_model(frame, inputs=["P_pv_1", "P_pv_2", "P_pv_3", "P_load"])


def test_central_soc_learns_the_set_point_and_exports_it_by_name(tmp_path):
    spec = FORMULATIONS["central-soc"]
    names = expand_names(spec.inputs, 3)
    frame = add_input_columns(_rows(), names)
    trained = train_model(
        frame, kind=spec.kind, target=spec.target, inputs=names,
        config=TrainingConfig(hidden=4, max_epochs=30),
    )  # fmt: skip
    x = frame[names].to_numpy()
    labels = frame[["f_n_1", "f_n_2", "f_n_3"]].to_numpy()
    predicted = trained.module(torch.from_numpy(x)).detach().numpy()
    # The module converts the set-point back with the last input, f: the f_n level is right
    # (an f taken from another column would be off by up to 1e-2 p.u.), and so is the
    # spread between DGs, the 1e-4 p.u./pp SoC term.
    assert np.sqrt(np.mean((predicted - labels) ** 2)) < 2e-5
    spread = labels - labels.mean(axis=1, keepdims=True)
    spread_error = predicted - predicted.mean(axis=1, keepdims=True) - spread
    assert np.sqrt(np.mean(spread_error**2)) < 0.02 * np.sqrt(np.mean(spread**2))
    loaded = load_controller(export_torchscript(trained.module, tmp_path / "soc.pt", inputs=names))
    assert loaded.input_names == names
    assert np.max(np.abs(loaded(x) - predicted)) < 1e-12
    # The certificate's folded network carries the set-point's direct f term on f's column.
    folded = NumpyMLP.from_module(trained.module)
    assert np.all(folded.f_coeff == 1.0)
    assert np.max(np.abs(folded(x) - predicted)) < 1e-12


def test_a_day_blocked_split_keeps_every_day_in_one_part():
    frame = _rows(10)
    envelope = pd.DataFrame({"time": [pd.NaT] * 20})
    times = pd.concat([frame["time"], envelope["time"]], ignore_index=True)
    train, val, test = day_blocked_indices(times, (0.8, 0.1, 0.1), seed=3)
    assert sorted(np.concatenate([train, val, test]).tolist()) == list(range(len(times)))
    day = pd.DatetimeIndex(times).strftime("%Y-%m-%d")
    parts = [set(day[p][~pd.isna(times.iloc[p]).to_numpy()]) for p in (train, val, test)]
    assert parts[0].isdisjoint(parts[1]) and parts[0].isdisjoint(parts[2])
    assert parts[1].isdisjoint(parts[2])
    assert [len(p) for p in parts] == [8, 1, 1]
    # The envelope points (no time) are drawn at random over the three parts.
    untimed = set(range(len(frame), len(times)))
    assert all(untimed & set(p.tolist()) for p in (train, val, test))
    with pytest.raises(ValueError, match="at least 3 days"):
        day_blocked_indices(frame["time"].iloc[:30], (0.8, 0.1, 0.1), seed=0)


BAND = {"low_pu": 0.99, "high_pu": 1.01, "higher_load_lower_band": True}
LOAD_NAMES = ["P_pv_1", "P_pv_2", "P_pv_3", "P_load", "fn_lower", "SoC_dev_1", "SoC_dev_2",
              "SoC_dev_3"]  # fmt: skip


def test_the_band_input_is_the_band_the_labels_were_solved_with():
    """fn_lower in the loop: the OPF's own band map of the month, load by load."""
    load = np.random.default_rng(4).uniform(0.85, 1.5, 500)
    lower, _ = step_bands(load, 20, BAND)  # as the month's labels: norm at the month's maximum
    rule = band_rule(20, BAND, float(load.max()))
    assert [band_lower_pu(x, rule) for x in load] == lower.tolist()
    # A step function of the load: loads of 0.85..1.5 p.u. (0.57..1 of the norm) fall in 9 of
    # the 20 bands, a lower band for a higher load.
    assert len(set(lower.tolist())) == 9
    assert band_lower_pu(1.5, rule) < band_lower_pu(0.9, rule)
    # A load above the month's largest gets the top load's band, not an extrapolated one.
    assert band_lower_pu(3.0, rule) == band_lower_pu(float(load.max()), rule)
    with pytest.raises(ValueError, match="lacks"):
        band_lower_pu(1.0, {"steps": 20})
    with pytest.raises(ValueError, match="positive"):
        band_rule(20, BAND, 0.0)


def test_a_band_input_needs_the_band_rule_in_the_file_and_in_the_policy(tmp_path):
    module = ScaledMLP(len(LOAD_NAMES), 3, 3)
    with pytest.raises(ValueError, match="needs its band rule"):
        export_torchscript(module, tmp_path / "no_band.pt", inputs=LOAD_NAMES)
    with pytest.raises(ValueError, match="lacks"):
        export_torchscript(module, tmp_path / "half.pt", inputs=LOAD_NAMES, band={"steps": 20})
    rule = band_rule(20, BAND, 1.5)
    path = export_torchscript(module, tmp_path / "m.pt", inputs=LOAD_NAMES, band=rule)
    loaded = load_controller(path)
    assert loaded.input_names == LOAD_NAMES and loaded.band == rule
    # A file whose interface lists fn_lower without a rule (written by hand) is refused, named.
    scripted = torch.jit.script(module)
    interface = json.dumps({"inputs": LOAD_NAMES, "outputs": ["f_n_1", "f_n_2", "f_n_3"]})
    torch.jit.save(scripted, str(tmp_path / "hand.pt"), _extra_files={"interface.json": interface})
    with pytest.raises(ValueError, match=r"hand\.pt: .*no band rule"):
        load_controller(tmp_path / "hand.pt")
    with pytest.raises(ValueError, match="band rule"):
        NamedInputPolicy(lambda x: x, LOAD_NAMES, local=False)


def test_the_named_policy_computes_the_band_from_the_measured_load():
    seen = []

    def joint(x: np.ndarray) -> np.ndarray:
        seen.append(np.array(x))
        return np.zeros(3)

    rule = band_rule(20, BAND, 1.5)
    policy = NamedInputPolicy(joint, LOAD_NAMES, local=False, band=rule)
    for load in (0.9, 1.2, 1.49):
        policy(replace(_measurement(), load_pu=load))
        assert seen[-1][4] == band_lower_pu(load, rule)
        assert seen[-1][3] == 40.0  # P_load
    assert seen[0][4] > seen[1][4] > seen[2][4]  # higher load, lower band
    with pytest.raises(ValueError, match="load_pu"):
        policy(_measurement())  # no load_pu measured
