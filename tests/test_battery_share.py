"""The battery-share formulation (``decentral-soc``): its droop structure through the exact
power flow, the labels converted to its frame, training on local inputs, the exported
interface, and what refuses it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from paper_microgrid import paper_microgrid

from nnems.grid.powerflow import DroopParams
from nnems.learning.certification import FoldedNetwork
from nnems.learning.evaluation import rank_decentral
from nnems.learning.export import export_torchscript, load_controller
from nnems.learning.formulations import (
    FORMULATIONS,
    add_input_columns,
    battery_share_labels,
    expand_names,
    local_positions,
)
from nnems.learning.models import F_REF_PU, DecentralisedEMS, NumpyMLP, ScaledMLP
from nnems.learning.physics import evaluate_set_points
from nnems.learning.training import TrainingConfig, train_model

S_BASE = 100.0
NAMES = expand_names(FORMULATIONS["decentral-soc"].inputs, 3)


def _operating_points(n: int, seed: int) -> pd.DataFrame:
    """Unequal PV per DG and loads over the month's range."""
    rng = np.random.default_rng(seed)
    frame = pd.DataFrame({"load_pu": rng.uniform(0.85, 1.5, n)})
    common = rng.uniform(0.0, 60.0, n)
    for i in range(3):
        frame[f"P_pv_{i + 1}"] = common * rng.uniform(1.0, 1.14, n)
    return frame


def _zero_share_ems(m_p: np.ndarray) -> DecentralisedEMS:
    """Each DG's net outputs a share of exactly 0 kW: the structure alone."""
    nets = []
    for i in range(3):
        net = ScaledMLP(2, 1, 3, target="battery_share", m_p=float(m_p[i]), s_base_kva=S_BASE)
        with torch.no_grad():
            net.output.weight.zero_()
            net.output.bias.zero_()  # identity output scaling: z = 0 is a share of 0 kW
        nets.append(net)
    return DecentralisedEMS(nets, local_positions(NAMES, 3), len(NAMES))


@pytest.mark.parametrize("rating", [[100.0, 100.0, 100.0], [100.0, 50.0, 75.0]])
def test_with_no_learned_share_every_battery_takes_its_rated_part_whatever_the_pv(rating):
    """f_n_i = f_ref + m_p,i P_pv_i / S_base: through the exact droop power flow (losses,
    voltages, the lines' X f) every battery gives its rating's part of the total battery
    power, and f reads that total; fixed droop on the same rows spreads them by kW."""
    droop = DroopParams.from_physical(rating_kva=rating, rating_ref_kva=100.0)
    microgrid = paper_microgrid(droop=droop, rating_kva=rating)
    m_p = droop.m_p_per_dg(3)
    rows = _operating_points(40, seed=1)
    x = np.column_stack([rows[[f"P_pv_{i}" for i in (1, 2, 3)]].to_numpy(), np.zeros((40, 3))])
    with torch.no_grad():
        f_n = _zero_share_ems(m_p)(torch.from_numpy(x)).numpy()
    result = evaluate_set_points(microgrid, f_n, rows)
    assert result["converged"].all()
    p_bat = result[["P_bat_1", "P_bat_2", "P_bat_3"]].to_numpy()
    weight = (1 / m_p) / (1 / m_p).sum()
    np.testing.assert_allclose(p_bat, weight * p_bat.sum(axis=1, keepdims=True), atol=1e-8)
    # The common frequency is the signal of the batteries' total power.
    expected_f = F_REF_PU - p_bat.sum(axis=1) / (S_BASE * (1 / m_p).sum())
    np.testing.assert_allclose(result["f"].to_numpy(), expected_f, atol=1e-12)
    fixed = evaluate_set_points(microgrid, np.full((40, 3), 1.0), rows)
    fixed_bat = fixed[["P_bat_1", "P_bat_2", "P_bat_3"]].to_numpy()
    spread = fixed_bat / weight
    assert np.median(spread.max(axis=1) - spread.min(axis=1)) > 5.0


def _opf_like_labels(microgrid, n: int, seed: int) -> pd.DataFrame:
    """Labels as an OPF gives them: f_n in a band with kW-sized spreads between DGs, and the
    frequency the exact power flow settles at."""
    rng = np.random.default_rng(seed)
    rows = _operating_points(n, seed)
    level = rng.uniform(0.991, 1.009, n)[:, None]
    f_n = level + rng.normal(0.0, 2e-4, (n, 3))
    solved = evaluate_set_points(microgrid, f_n, rows)
    assert solved["converged"].all()
    rows["f"] = solved["f"].to_numpy()
    for i in range(3):
        rows[f"f_n_{i + 1}"] = f_n[:, i]
    return rows


def test_the_labels_in_the_battery_share_frame_keep_the_opfs_dispatch(microgrid):
    labels = _opf_like_labels(microgrid, 60, seed=2)
    converted = battery_share_labels(
        labels, m_p=microgrid.droop.m_p, s_base_kva=S_BASE, f_ref=F_REF_PU
    )
    before = evaluate_set_points(microgrid, labels[["f_n_1", "f_n_2", "f_n_3"]].to_numpy(), labels)
    after = evaluate_set_points(
        microgrid, converted[["f_n_1", "f_n_2", "f_n_3"]].to_numpy(), converted
    )
    bat = ["P_bat_1", "P_bat_2", "P_bat_3"]
    # The same dispatch: only the common frequency moved (by up to 1e-2 p.u. here), and with
    # it the lines' reactances, which shift the losses by watts.
    shift = np.abs(after["f"].to_numpy() - before["f"].to_numpy())
    assert shift.max() > 5e-3
    np.testing.assert_allclose(after[bat].to_numpy(), before[bat].to_numpy(), atol=2e-2)
    # The frame's f is where the converted droop lines meet, to the losses' shift.
    np.testing.assert_allclose(converted["f"].to_numpy(), after["f"].to_numpy(), atol=1e-6)
    np.testing.assert_array_equal(converted["f_opf"].to_numpy(), labels["f"].to_numpy())
    np.testing.assert_array_equal(
        converted[["f_n_opf_1", "f_n_opf_2", "f_n_opf_3"]].to_numpy(),
        labels[["f_n_1", "f_n_2", "f_n_3"]].to_numpy(),
    )
    share = converted[["P_bat_share_1", "P_bat_share_2", "P_bat_share_3"]].to_numpy()
    np.testing.assert_allclose(share.sum(axis=1), 0.0, atol=1e-9)
    spread = before[bat].to_numpy()
    np.testing.assert_allclose(share, spread - spread.mean(axis=1, keepdims=True), atol=2e-2)
    with pytest.raises(ValueError, match=r"need the columns \['f'\]"):
        battery_share_labels(labels.drop(columns="f"), m_p=1e-3, s_base_kva=S_BASE, f_ref=1.0)
    with pytest.raises(ValueError, match="no f_n_i labels"):
        battery_share_labels(labels[["P_pv_1", "f"]], m_p=1e-3, s_base_kva=S_BASE, f_ref=1.0)
    with pytest.raises(ValueError, match="must be positive"):
        battery_share_labels(labels, m_p=[1e-3, 0.0, 1e-3], s_base_kva=S_BASE, f_ref=1.0)
    # Converted twice, the OPF's labels would be overwritten by converted ones: refused.
    with pytest.raises(ValueError, match="battery-share frame already"):
        battery_share_labels(converted, m_p=microgrid.droop.m_p, s_base_kva=S_BASE, f_ref=1.0)


def test_unequal_battery_energies_under_a_rating_share_are_logged(caplog):
    """The structure shares the batteries' total by rating; with other energies equal SoCs
    need a share of the total that no DG sees, which the stage says rather than hides."""
    import logging

    from paper_microgrid import paper_battery

    from nnems.stages.learning import _warn_if_shares_need_the_total

    with caplog.at_level(logging.WARNING, logger="nnems.stages.learning"):
        _warn_if_shares_need_the_total(paper_microgrid(), "decentral-soc")
        assert not caplog.records
        unequal = paper_battery(capacity_ah=np.array([4000.0, 4500.0, 5000.0]))
        _warn_if_shares_need_the_total(paper_microgrid(battery=unequal), "decentral-soc")
    assert "shares the batteries' total power by rating" in caplog.text


def _soc_rows(microgrid, n: int = 400) -> pd.DataFrame:
    """Labels whose share follows the SoC deviation: 3 kW per pp away from the mean."""
    rng = np.random.default_rng(5)
    rows = _operating_points(n, seed=5)
    rows["time"] = pd.date_range("2020-05-01", periods=n, freq="h", tz="UTC")
    soc = 50.0 + rng.uniform(-4.0, 4.0, (n, 3))
    for i in range(3):
        rows[f"SoC_prev_{i + 1}"] = soc[:, i]
    dev = soc - soc.mean(axis=1, keepdims=True)
    m_p = microgrid.droop.m_p
    # An f_n level of the band's kind, not a function of the local inputs.
    rows["f"] = rng.uniform(0.991, 1.009, n)
    p_bat_common = rng.uniform(-30.0, 10.0, n)[:, None]
    p_inv = rows[["P_pv_1", "P_pv_2", "P_pv_3"]].to_numpy() + p_bat_common + 3.0 * dev
    for i in range(3):
        rows[f"f_n_{i + 1}"] = rows["f"] + m_p * p_inv[:, i] / S_BASE
    return add_input_columns(rows, NAMES), 3.0 * dev


def test_a_battery_share_network_learns_the_share_from_local_inputs_and_exports_it(
    microgrid, tmp_path
):
    rows, share = _soc_rows(microgrid)
    frame = battery_share_labels(rows, m_p=microgrid.droop.m_p, s_base_kva=S_BASE, f_ref=F_REF_PU)
    np.testing.assert_allclose(
        frame[["P_bat_share_1", "P_bat_share_2", "P_bat_share_3"]].to_numpy(), share, atol=1e-8
    )
    spec = FORMULATIONS["decentral-soc"]
    trained = train_model(
        frame, kind=spec.kind, target=spec.target, inputs=NAMES, m_p=microgrid.droop.m_p,
        s_base_kva=S_BASE, config=TrainingConfig(hidden=4, max_epochs=40),
    )  # fmt: skip
    assert trained.inputs == NAMES
    x = frame[NAMES].to_numpy()
    with torch.no_grad():
        f_n = trained.module(torch.from_numpy(x)).numpy()
    learned = (f_n - F_REF_PU) * S_BASE / microgrid.droop.m_p - x[:, :3]
    # 3 kW per pp of a local SoC deviation, learned to well under a tenth of its spread.
    assert np.sqrt(np.mean((learned - share) ** 2)) < 0.1 * np.sqrt(np.mean(share**2))
    path = export_torchscript(trained.module, tmp_path / "soc.pt", inputs=NAMES)
    folded = load_controller(path, backend="numpy")
    assert folded.input_names == NAMES
    assert folded.local_index == [[0, 3], [1, 4], [2, 5]]
    assert folded.numpy.feed_index.tolist() == [0, 1, 2]
    np.testing.assert_allclose(folded.numpy.feed_coeff, microgrid.droop.m_p / S_BASE, rtol=1e-15)
    assert np.max(np.abs(folded(x) - f_n)) < 1e-12
    assert np.max(np.abs(load_controller(path, backend="torchscript")(x) - f_n)) < 1e-12
    assert np.max(np.abs(folded(x[7]) - f_n[7])) < 1e-12
    # DG 2's PV moves its own set-point by exactly its droop slope per kW (fed forward) plus
    # what its net makes of it, and no other DG's.
    x2 = x.copy()
    x2[:, 1] += 1.0
    moved = folded(x2) - folded(x)
    assert np.all(moved[:, [0, 2]] == 0.0) and np.all(moved[:, 1] != 0.0)
    # The certificates' bounds leave a fed-forward input out: refused, named.
    with pytest.raises(ValueError, match="forward"):
        FoldedNetwork.from_numpy_mlp(folded.numpy)
    # P_pv must come first in each DG's inputs, where the module takes it from.
    late = ["SoC_dev_1", "SoC_dev_2", "SoC_dev_3", "P_pv_1", "P_pv_2", "P_pv_3"]
    with pytest.raises(ValueError, match="must come first"):
        train_model(frame, kind="decentral", target="battery_share", inputs=late)


def test_a_folded_network_refuses_a_feed_without_its_coefficients():
    w1, b1, w2, b2 = np.ones((2, 3)), np.zeros(2), np.ones((1, 2)), np.zeros(1)
    with pytest.raises(ValueError, match="go together"):
        NumpyMLP(w1, b1, w2, b2, np.zeros(1), feed_index=np.array([0]))
    with pytest.raises(ValueError, match="outside 0..2"):
        NumpyMLP(w1, b1, w2, b2, np.zeros(1), feed_index=np.array([3]), feed_coeff=np.ones(1))
    net = NumpyMLP(w1, b1, w2, b2, np.zeros(1), feed_index=np.array([2]), feed_coeff=[0.5])
    again = NumpyMLP.from_npz_bytes(net.to_npz_bytes())
    x = np.array([0.1, -0.2, 4.0])
    assert again(x).tolist() == net(x).tolist() == [float(2 * np.tanh(3.9) + 0.5 * 4.0)]


def test_the_best_decentral_variant_is_chosen_among_the_papers_structure_only():
    rows = []
    for formulation, err in (("decentral", 0.6), ("decentral-pset", 0.5),
                             ("decentral-soc", 0.1), ("decentral-soc-fn", 0.2)):  # fmt: skip
        rows.append({
            "variant": f"{formulation}_K20_h10_s0", "K": 20, "formulation": formulation,
            "kind": "decentral", "val_phys_p_bat_abs_err_mean_kW": err, "val_mse_pu2": 1e-10,
            "phys_p_bat_abs_err_mean_kW": err, "test_mse_pu2": 1e-10, "test_rmse_mHz": 0.1,
            "test_r": 1.0, "phys_p_bat_spread_pred_mean_kW": 1.0,
            "phys_p_bat_spread_label_mean_kW": 0.1, "viol_pred_v_gt_1eps": 0,
            "viol_pred_f_gt_1eps": 0, "viol_pred_sharing_gt_1eps": 0,
        })  # fmt: skip
    candidates, selection = rank_decentral(pd.DataFrame(rows), 20)
    assert selection["chosen"] == "decentral-pset_K20_h10_s0"
    assert set(candidates["variant"]) == {"decentral_K20_h10_s0", "decentral-pset_K20_h10_s0"}


def test_the_pv_feedforward_droop_is_the_structure_with_an_soc_share(microgrid):
    """The communication-free baseline: with k = 0 its set-points are the zero-share
    network's to rounding; with k > 0 a fuller battery gives more, by k dSoC S_base / m_p."""
    from nnems.closed_loop.controllers import Measurement, PvFeedforwardDroop

    m_p = microgrid.droop.m_p
    rows = _operating_points(30, seed=4)
    p_pv = rows[["P_pv_1", "P_pv_2", "P_pv_3"]].to_numpy()
    soc = np.array([55.0, 45.0, 50.0])

    def measured(p: np.ndarray) -> Measurement:
        return Measurement(f=1.0, f_local=np.ones(3), p_pv_kw=p, p_inv_kw=np.zeros(3),
                           soc_pct=soc, f_n=np.ones(3))  # fmt: skip

    plain = PvFeedforwardDroop(m_p, S_BASE, k_soc_pu_per_pct=0.0)
    x = np.column_stack([p_pv, np.zeros((30, 3))])
    with torch.no_grad():
        structure = _zero_share_ems(np.full(3, m_p))(torch.from_numpy(x)).numpy()
    f_n = np.array([plain(measured(p)) for p in p_pv])
    np.testing.assert_allclose(f_n, structure, rtol=0, atol=1e-15)
    k = 1e-5
    with_soc = np.array([PvFeedforwardDroop(m_p, S_BASE, k_soc_pu_per_pct=k)(measured(p))
                         for p in p_pv])  # fmt: skip
    result = evaluate_set_points(microgrid, with_soc, rows)
    p_bat = result[["P_bat_1", "P_bat_2", "P_bat_3"]].to_numpy()
    share = k * (soc - soc.mean()) * S_BASE / m_p  # 3.1 kW per 5 pp
    np.testing.assert_allclose(p_bat - p_bat.mean(axis=1, keepdims=True), np.tile(share, (30, 1)),
                               atol=1e-8)  # fmt: skip
    with pytest.raises(ValueError, match="must not be negative"):
        PvFeedforwardDroop(m_p, S_BASE, k_soc_pu_per_pct=-1.0)
    with pytest.raises(ValueError, match="positive droop slopes"):
        PvFeedforwardDroop(0.0, S_BASE)
