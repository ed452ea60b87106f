"""Tests of nnems.learning: LM, scaled models, training, metrics, baselines, export, loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from torch.func import jacfwd

from nnems.closed_loop.loop import iterate_fixed_point
from nnems.learning import (
    M_P_PU,
    DecentralisedEMS,
    NumpyMLP,
    ScaledMLP,
    TrainingConfig,
    evaluate_baselines,
    evaluate_trained,
    export_torchscript,
    fit_baseline,
    flatten_parameters,
    lm_step,
    load_controller,
    model_residuals,
    regression_metrics,
    split_indices,
    train_model,
    two_layer_jacobian,
    two_layer_normal_equations,
    two_layer_residuals,
    write_model_card,
)
from nnems.learning.levenberg_marquardt import levenberg_marquardt
from nnems.learning.training import select_optimal

F64 = torch.float64


def synthetic_frame(n: int = 2000, seed: int = 1) -> pd.DataFrame:
    """OPF-like rows from a smooth known map: the droop law on a smooth power sharing.

    ``P_inv_i = 11 + 0.25 (P_pv_i - mean P_pv) + 2 tanh((f - 1) / 0.005)`` [kW] and
    ``f_n_i = f + m_p P_inv_i / 100`` [p.u.], with P_pv in [0, 80] kW and f in
    [0.99, 1.01] p.u.
    """
    rng = np.random.default_rng(seed)
    p_pv = rng.uniform(0.0, 80.0, (n, 3))
    f = rng.uniform(0.99, 1.01, n)
    p_inv = (
        11 + 0.25 * (p_pv - p_pv.mean(axis=1, keepdims=True)) + 2 * np.tanh((f[:, None] - 1) / 5e-3)
    )
    data: dict[str, object] = {f"P_pv_{i + 1}": p_pv[:, i] for i in range(3)}
    data["f"] = f
    for i in range(3):
        data[f"f_n_{i + 1}"] = f + M_P_PU * p_inv[:, i] / 100
        data[f"P_inv_{i + 1}"] = p_inv[:, i]
    data["status"] = "optimal"
    return pd.DataFrame(data)


def raw_inputs(n: int = 16, seed: int = 3) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = 80 * torch.rand(n, 3, generator=g, dtype=F64)
    f = 0.99 + 0.02 * torch.rand(n, 1, generator=g, dtype=F64)
    return torch.cat((p, f), dim=1)


def randomised(module: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Give every parameter a random value (a stand-in for training)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=F64))
    return module


def fitted_central(target: str = "f_n") -> ScaledMLP:
    frame = synthetic_frame(200)
    x = torch.as_tensor(frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy())
    y = torch.as_tensor(frame[["f_n_1", "f_n_2", "f_n_3"]].to_numpy())
    net = ScaledMLP(4, 3, 6, target=target)
    net.fit_scaling(x, y)
    return randomised(net)


def fitted_decentral(target: str = "f_n") -> DecentralisedEMS:
    ems = DecentralisedEMS([ScaledMLP(2, 1, 4, target=target) for _ in range(3)])
    x = raw_inputs(50)
    for i, net in enumerate(ems.nets):
        net.fit_scaling(ems.local_inputs(x, i), x[:, -1:] + 1e-4 * i)
    return randomised(ems)


@pytest.fixture(scope="module")
def frame() -> pd.DataFrame:
    return synthetic_frame(2000)


@pytest.fixture(scope="module")
def central(frame: pd.DataFrame):
    return train_model(frame, kind="central", config=TrainingConfig(max_epochs=60, seed=0))


# --- Levenberg-Marquardt -----------------------------------------------------------------


def test_lm_recovers_exponential_parameters_from_exact_data() -> None:
    x = torch.linspace(0.0, 2.0, 40, dtype=F64)
    y = 2.5 * torch.exp(-1.3 * x)
    result = levenberg_marquardt(
        lambda p: p[0] * torch.exp(p[1] * x) - y, torch.tensor([1.0, 0.0], dtype=F64)
    )
    assert result.converged
    assert result.params.tolist() == pytest.approx([2.5, -1.3], abs=1e-8)


def test_one_lm_step_with_tiny_mu_is_the_normal_equations_solution() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(30, 4, generator=g, dtype=F64)
    b = torch.randn(30, generator=g, dtype=F64)
    step = lm_step(lambda p: a @ p - b, torch.zeros(4, dtype=F64), mu=1e-14)
    expected = torch.linalg.solve(a.T @ a, a.T @ b)
    assert step.accepted
    torch.testing.assert_close(step.params, expected, rtol=0, atol=1e-10)


def test_lm_step_carries_its_residuals_to_the_next_step() -> None:
    g = torch.Generator().manual_seed(1)
    a = torch.randn(30, 4, generator=g, dtype=F64)
    b = torch.randn(30, generator=g, dtype=F64)
    calls = []

    def residual_fn(p: torch.Tensor) -> torch.Tensor:
        calls.append(p)
        return torch.tanh(a @ p) - b

    first = lm_step(residual_fn, torch.zeros(4, dtype=F64), mu=1e-2)
    assert first.accepted
    # The accepted step's residuals are those at its parameters.
    assert torch.equal(first.residuals, residual_fn(first.params))
    calls.clear()
    carried = lm_step(residual_fn, first.params, first.mu, residuals=first.residuals)
    evaluated_at_start = len(calls)
    calls.clear()
    fresh = lm_step(residual_fn, first.params, first.mu)
    # One evaluation fewer, and the same step bit for bit.
    assert len(calls) == evaluated_at_start + 1
    assert torch.equal(carried.params, fresh.params) and carried.sse == fresh.sse
    # A rejected epoch hands on the residuals it started from.
    stuck = lm_step(lambda p: p - 1.0, torch.ones(2, dtype=F64), mu=1e-3)
    assert not stuck.accepted and torch.equal(stuck.residuals, torch.zeros(2, dtype=F64))


def test_lm_step_divides_mu_by_ten_on_success() -> None:
    step = lm_step(lambda p: p - 1.0, torch.zeros(2, dtype=F64), mu=1e-3)
    assert step.accepted and step.mu == pytest.approx(1e-4)


def test_lm_step_at_the_exact_minimum_fails_past_mu_max() -> None:
    step = lm_step(lambda p: p - 1.0, torch.ones(2, dtype=F64), mu=1e-3)
    assert not step.accepted
    assert step.mu > 1e10
    assert step.solves == 14  # 1e-3 * 10^k <= 1e10 for k = 0..13


def test_model_jacobian_matches_forward_mode_jacobian() -> None:
    net = fitted_central()
    x = raw_inputs(8)
    y = torch.zeros(8, 3, dtype=F64)
    residual_fn, jacobian_fn = model_residuals(net, x, y, "forward_scaled")
    p = flatten_parameters(net)
    torch.testing.assert_close(jacobian_fn(p), jacfwd(residual_fn)(p), rtol=0, atol=1e-12)


def test_closed_form_jacobian_equals_the_autodiff_jacobian() -> None:
    net = fitted_central()
    assert [name for name, _ in net.named_parameters()] == [
        "hidden.weight",
        "hidden.bias",
        "output.weight",
        "output.bias",
    ]
    x = raw_inputs(8)
    _, jacobian_fn = model_residuals(net, x, torch.zeros(8, 3, dtype=F64), "forward_scaled")
    p = flatten_parameters(net) + 0.1 * torch.randn(flatten_parameters(net).shape, dtype=F64)
    closed = two_layer_jacobian(net.hidden, net.output, net.scale_inputs(x).detach())
    torch.testing.assert_close(closed(p), jacobian_fn(p), rtol=0, atol=1e-12)


@pytest.mark.parametrize(("n_in", "n_out"), [(4, 3), (2, 1)])
def test_closed_form_residuals_equal_the_modules_bit_for_bit(n_in, n_out) -> None:
    """The training loop's residuals without functional_call: the same values to the last bit
    as the module's own forward_scaled, so the fits (and every trained network) are unchanged,
    at parameters away from the module's and for a one-output (decentralised) network."""
    generator = torch.Generator().manual_seed(n_in)
    net = ScaledMLP(n_in, n_out, hidden=7)
    x = torch.rand(50, n_in, dtype=F64, generator=generator) * 100
    net.fit_scaling(x, torch.rand(50, n_out, dtype=F64, generator=generator) * 0.02 + 0.99)
    y = torch.rand(50, n_out, dtype=F64, generator=generator) * 2 - 1
    reference, _ = model_residuals(net, x, y, "forward_scaled")
    closed = two_layer_residuals(net.hidden, net.output, net.scale_inputs(x).detach(), y)
    p0 = flatten_parameters(net).detach()
    for p in (p0, p0 + 0.3 * torch.randn(p0.shape, dtype=F64, generator=generator)):
        with torch.no_grad():
            assert torch.equal(closed(p), reference(p))
    # And not by accident: another target gives other residuals.
    other = two_layer_residuals(net.hidden, net.output, net.scale_inputs(x).detach(), y + 1e-9)
    assert not torch.equal(other(p0), reference(p0))


@pytest.mark.parametrize(("n_in", "n_hidden", "n_out"), [(4, 10, 3), (7, 20, 3), (2, 5, 1)])
def test_normal_equations_equal_those_of_the_closed_form_jacobian(n_in, n_hidden, n_out) -> None:
    """J^T J and J^T r from the Jacobian's structure, in the parameters' order, against the
    products of the formed Jacobian: equal to rounding, for other shapes than the paper's."""
    generator = torch.Generator().manual_seed(n_in * n_hidden)
    hidden, output = torch.nn.Linear(n_in, n_hidden).double(), torch.nn.Linear(n_hidden, n_out)
    output = output.double()
    u = torch.rand(300, n_in, dtype=F64, generator=generator) * 2 - 1
    p = torch.randn(n_hidden * (n_in + 1) + n_out * (n_hidden + 1), dtype=F64, generator=generator)
    r = torch.randn(300 * n_out, dtype=F64, generator=generator)
    jac = two_layer_jacobian(hidden, output, u)(p)
    jtj, grad = two_layer_normal_equations(hidden, output, u)(p, r)
    dense = jac.T @ jac
    torch.testing.assert_close(jtj, dense, rtol=0, atol=1e-13 * float(dense.abs().max()))
    torch.testing.assert_close(grad, jac.T @ r, rtol=0, atol=1e-13 * float((jac.T @ r).abs().max()))
    # Symmetric to rounding: the hidden-output blocks are mirrored by construction, the
    # diagonal blocks are matrix products whose two triangles BLAS may round differently on
    # some CPUs (the Cholesky factorisation reads one triangle only).
    torch.testing.assert_close(jtj, jtj.T, rtol=0, atol=1e-13 * float(dense.abs().max()))


def test_the_normal_equations_reuse_their_buffers_without_carrying_values_between_calls() -> None:
    """The products are written into buffers allocated once per training set: each call's
    matrices depend on its own parameters and residuals only, bit for bit as from a fresh
    function, and what a call returned is not overwritten by the next."""
    generator = torch.Generator().manual_seed(3)
    hidden, output = torch.nn.Linear(4, 10).double(), torch.nn.Linear(10, 3).double()
    u = torch.rand(200, 4, dtype=F64, generator=generator) * 2 - 1
    n_params = 10 * 5 + 3 * 11
    p1, p2 = (torch.randn(n_params, dtype=F64, generator=generator) for _ in range(2))
    r1, r2 = (torch.randn(600, dtype=F64, generator=generator) for _ in range(2))
    reused = two_layer_normal_equations(hidden, output, u)
    first = reused(p1, r1)
    kept = [t.clone() for t in first]
    reused(p2, r2)
    again = reused(p1, r1)
    fresh = two_layer_normal_equations(hidden, output, u)(p1, r1)
    for a, b, c, d in zip(first, kept, again, fresh, strict=True):
        assert torch.equal(a, b) and torch.equal(c, d) and torch.equal(a, d)


def test_an_lm_step_on_the_normal_equations_equals_the_step_on_the_jacobian() -> None:
    net = fitted_central()
    x = raw_inputs(64)
    target = torch.zeros(64, 3, dtype=F64)
    residual_fn, _ = model_residuals(net, x, target, "forward_scaled")
    u = net.scale_inputs(x).detach()
    p = flatten_parameters(net)
    on_jacobian = lm_step(
        residual_fn, p, 1e-3, jacobian_fn=two_layer_jacobian(net.hidden, net.output, u)
    )
    on_normal = lm_step(
        residual_fn, p, 1e-3, normal_fn=two_layer_normal_equations(net.hidden, net.output, u)
    )
    assert on_normal.accepted and on_normal.solves == on_jacobian.solves
    torch.testing.assert_close(on_normal.params, on_jacobian.params, rtol=0, atol=1e-12)
    assert on_normal.sse == pytest.approx(on_jacobian.sse, rel=1e-12)


# --- models ------------------------------------------------------------------------------


def test_scaling_maps_training_min_and_max_to_minus_one_and_one() -> None:
    x = raw_inputs(40)
    net = ScaledMLP(4, 3, 5)
    net.fit_scaling(x, x[:, -1:].repeat(1, 3) + 1e-4)
    scaled = net.scale_inputs(x)
    torch.testing.assert_close(scaled.min(dim=0).values, -torch.ones(4, dtype=F64))
    torch.testing.assert_close(scaled.max(dim=0).values, torch.ones(4, dtype=F64))


def test_module_output_is_the_inverse_output_scaling_of_the_network() -> None:
    net = fitted_central()
    x = raw_inputs()
    with torch.no_grad():
        expected = (net.forward_scaled(x) + 1) / net.out_gain + net.out_min
        torch.testing.assert_close(net(x), expected, rtol=0, atol=0)
        torch.testing.assert_close(net.unscale_outputs(net.scale_outputs(x[:, :3])), x[:, :3])


def test_power_setpoint_converts_back_with_the_droop_law_exactly() -> None:
    net = fitted_central("power_setpoint")
    x = raw_inputs()
    with torch.no_grad():
        p_set = net.unscale_outputs(net.forward_scaled(x))  # [kW]
        torch.testing.assert_close(net(x), x[:, -1:] + M_P_PU * p_set / 100, rtol=0, atol=0)


def test_power_setpoint_label_is_the_droop_power() -> None:
    frame = synthetic_frame(50)
    x = torch.as_tensor(frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy())
    f_n = torch.as_tensor(frame[["f_n_1", "f_n_2", "f_n_3"]].to_numpy())
    net = ScaledMLP(4, 3, target="power_setpoint")
    expected = torch.as_tensor(frame[["P_inv_1", "P_inv_2", "P_inv_3"]].to_numpy())
    torch.testing.assert_close(net.learned_target(x, f_n), expected, rtol=0, atol=1e-9)


def test_decentralised_net_sees_only_its_own_pv_and_f() -> None:
    ems = fitted_decentral()
    x = raw_inputs()
    moved = x.clone()
    moved[:, 1] += 10.0  # P_pv_2 only
    with torch.no_grad():
        before, after = ems(x), ems(moved)
    torch.testing.assert_close(after[:, [0, 2]], before[:, [0, 2]], rtol=0, atol=0)
    assert (after[:, 1] != before[:, 1]).all()


@pytest.mark.parametrize("kind", ["central", "decentral"])
@pytest.mark.parametrize("target", ["f_n", "power_setpoint", "battery_share"])
def test_numpy_mlp_reproduces_the_module(kind: str, target: str) -> None:
    module = fitted_central(target) if kind == "central" else fitted_decentral(target)
    x = raw_inputs()
    with torch.no_grad():
        expected = module(x).numpy()
    numpy_mlp = NumpyMLP.from_module(module)
    np.testing.assert_allclose(numpy_mlp(x.numpy()), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(numpy_mlp(x[3].numpy()), expected[3], rtol=0, atol=1e-12)


# --- export ------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["central", "decentral"])
def test_torchscript_round_trip_reproduces_the_module(kind: str, tmp_path: Path) -> None:
    module = fitted_central("power_setpoint") if kind == "central" else fitted_decentral()
    path = export_torchscript(module, tmp_path / "model.pt")
    loaded = torch.jit.load(str(path))
    x = raw_inputs(64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), module(x), rtol=0, atol=1e-15)


@pytest.mark.parametrize("backend", ["numpy", "torchscript"])
def test_loaded_controller_takes_single_and_batch_numpy_inputs(
    backend: str, tmp_path: Path
) -> None:
    module = fitted_central()
    controller = load_controller(export_torchscript(module, tmp_path / "m.pt"), backend)
    x = raw_inputs(5)
    with torch.no_grad():
        expected = module(x).numpy()
    np.testing.assert_allclose(controller(x.numpy()), expected, rtol=0, atol=1e-12)
    single = controller(x[2].numpy())
    assert single.shape == (3,)
    np.testing.assert_allclose(single, expected[2], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["central", "decentral"])
@pytest.mark.parametrize("target", ["f_n", "power_setpoint", "battery_share"])
def test_the_folded_network_in_the_file_is_the_one_folded_from_its_weights(
    kind: str, target: str, tmp_path: Path
) -> None:
    """The numpy backend reads the folded network the export stored; it must be, bit for
    bit, what folding the saved TorchScript module gives (the path before the entry)."""
    module = fitted_central(target) if kind == "central" else fitted_decentral(target)
    path = export_torchscript(module, tmp_path / "model.pt")
    stored = load_controller(path, backend="numpy")
    through_torch = load_controller(path, backend="torchscript")
    for name in ("w1", "b1", "w2", "b2", "f_coeff"):
        assert np.array_equal(getattr(stored.numpy, name), getattr(through_torch.numpy, name))
    for name in ("feed_index", "feed_coeff"):  # P_pv fed forward by the battery share only
        fed = getattr(stored.numpy, name)
        assert (fed is None) == (target != "battery_share")
        if fed is not None:
            assert np.array_equal(fed, getattr(through_torch.numpy, name))
    assert stored.local_index == through_torch.local_index
    assert (stored.local_index is None) == (kind == "central")
    x = raw_inputs(16).numpy()
    assert np.array_equal(stored(x), through_torch.numpy(x))


def test_a_numpy_controller_loads_without_importing_torch(tmp_path: Path) -> None:
    """A simulation job loads its controller and runs it without torch (1.5-2.5 s of its
    start here). A fresh interpreter, so that what the tests imported does not count."""
    import json
    import subprocess
    import sys

    module = fitted_decentral("power_setpoint")
    path = export_torchscript(module, tmp_path / "model.pt")
    x = raw_inputs(4)
    with torch.no_grad():
        expected = module(x).numpy()
    np.save(tmp_path / "x.npy", x.numpy())
    probe = (
        "import json, sys\n"
        "import numpy as np\n"
        "from nnems.learning.export import load_controller\n"
        f"controller = load_controller({str(path)!r})\n"
        f"y = controller(np.load({str(tmp_path / 'x.npy')!r}))\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'y': y.tolist(),\n"
        "                  'local': controller.local_index}))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    )
    seen = json.loads(result.stdout)
    assert seen["torch"] is False
    assert seen["local"] == module.local_index.tolist()
    np.testing.assert_allclose(np.array(seen["y"]), expected, rtol=0, atol=1e-12)


def test_a_file_without_the_folded_network_is_folded_through_torch(tmp_path: Path) -> None:
    """A TorchScript file saved by other code (only the interface, no folded network) loads
    for the numpy backend as before, through torch."""
    import json

    module = fitted_central("power_setpoint")
    interface = {"inputs": ["P_pv_1", "P_pv_2", "P_pv_3", "f"], "outputs": ["a", "b", "c"]}
    path = tmp_path / "plain.pt"
    torch.jit.save(
        torch.jit.script(module), str(path), _extra_files={"interface.json": json.dumps(interface)}
    )
    controller = load_controller(path, backend="numpy")
    assert controller.output_names == ["a", "b", "c"]
    x = raw_inputs(8)
    with torch.no_grad():
        expected = module(x).numpy()
    np.testing.assert_allclose(controller(x.numpy()), expected, rtol=0, atol=1e-12)


def test_a_file_whose_weights_changed_after_export_is_not_read_through_its_old_folding(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Weights edited and saved again with the old extra files: the stale folded network
    must not be used; the file's own weights are folded through torch, with a warning."""
    module = fitted_central("power_setpoint")
    path = export_torchscript(module, tmp_path / "model.pt")
    extra = {"interface.json": "", "folded_network.npz": ""}
    edited = torch.jit.load(str(path), _extra_files=extra)
    with torch.no_grad():
        edited.hidden.bias += 0.5
    torch.jit.save(edited, str(path), _extra_files=extra)
    x = raw_inputs(8)
    with torch.no_grad():
        expected, old = edited(x).numpy(), module(x).numpy()
    assert np.max(np.abs(expected - old)) > 1e-6  # the edit moves the outputs
    with caplog.at_level("WARNING", logger="nnems.learning.export"):
        controller = load_controller(path, backend="numpy")
    assert "made for other weights" in caplog.text
    np.testing.assert_allclose(controller(x.numpy()), expected, rtol=0, atol=1e-12)


def test_a_malformed_controller_file_is_refused_by_name(tmp_path: Path) -> None:
    import zipfile

    not_zip = tmp_path / "notes.pt"
    not_zip.write_text("not a model")
    with pytest.raises(ValueError, match="notes.pt is not a TorchScript archive"):
        load_controller(not_zip)
    # A folded network whose shapes do not make one network (an output row missing).
    path = export_torchscript(fitted_central(), tmp_path / "model.pt")
    with zipfile.ZipFile(path) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    folded_name = next(name for name in entries if name.endswith("/extra/folded_network.npz"))
    good = load_controller(path).numpy
    bad = type(good)(good.w1, good.b1, good.w2[:2], good.b2, good.f_coeff)
    entries[folded_name] = bad.to_npz_bytes()
    broken = tmp_path / "broken.pt"
    with zipfile.ZipFile(broken, "w") as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    with pytest.raises(ValueError, match=r"broken.pt: the folded network's shapes do not fit"):
        load_controller(broken)


def test_a_folded_network_whose_local_inputs_lie_outside_its_inputs_is_refused() -> None:
    from nnems.learning.folded_mlp import NumpyMLP

    rng = np.random.default_rng(0)
    # Two DGs of one hidden neuron each on (P_pv_i, f): inputs 0..2.
    w1 = np.array([[rng.normal(), 0.0, rng.normal()], [0.0, rng.normal(), rng.normal()]])
    arrays = (w1, np.zeros(2), np.eye(2), np.zeros(2), np.zeros(2))
    fine = NumpyMLP(*arrays, local_index=[[0, 2], [1, 2]])
    assert NumpyMLP.from_npz_bytes(fine.to_npz_bytes()).local_index == [[0, 2], [1, 2]]
    for wrong in ([[0, 2], [1, 3]], [[0, 2], [-1, 2]]):
        data = NumpyMLP(*arrays, local_index=wrong).to_npz_bytes()
        with pytest.raises(ValueError, match=r"names inputs outside 0\.\.2"):
            NumpyMLP.from_npz_bytes(data)


def test_model_card_lists_inputs_in_order_with_units_and_the_metrics(tmp_path: Path) -> None:
    metrics = pd.DataFrame({"output": ["f_n_1"], "mse_pu2": [2.0e-6], "r": [0.9999]})
    path = write_model_card(
        tmp_path / "card.md", metrics=metrics, data="results/x/dataset.parquet", K=20
    )
    text = path.read_text()
    assert "1. `P_pv_1` [kW]" in text and "4. `f` [p.u.]" in text
    assert "- **K**: 20" in text
    assert "| f_n_1 | 2e-06 | 0.9999 |" in text


# --- training ----------------------------------------------------------------------------


def test_split_is_random_80_10_10_disjoint_and_seeded() -> None:
    train, val, test = split_indices(1000, (0.8, 0.1, 0.1), seed=4)
    assert (train.size, val.size, test.size) == (800, 100, 100)
    assert np.array_equal(np.sort(np.concatenate([train, val, test])), np.arange(1000))
    assert np.array_equal(split_indices(1000, (0.8, 0.1, 0.1), seed=4)[1], val)
    assert not np.array_equal(split_indices(1000, (0.8, 0.1, 0.1), seed=5)[1], val)
    assert not np.array_equal(train, np.arange(800))  # shuffled, not a time split


def test_training_is_deterministic_by_seed() -> None:
    frame = synthetic_frame(300)
    config = TrainingConfig(hidden=5, max_epochs=10, seed=7)
    first = train_model(frame, config=config)
    second = train_model(frame, config=config)
    assert torch.equal(flatten_parameters(first.module), flatten_parameters(second.module))


def test_training_runs_with_deterministic_kernels_and_without_loading_torch_compile() -> None:
    """Deterministic algorithms are on while a model trains and off again after it; setting
    them does not import torch.compile's stack (torch._dynamo, about 1.5 s of a job's start).
    A fresh interpreter, so that what other tests imported does not count."""
    import subprocess
    import sys

    probe = (
        "import sys, torch\n"
        "from nnems.learning.training import TrainingConfig, train_model\n"
        "import nnems.learning.training as training\n"
        "import pandas as pd, numpy as np\n"
        "seen = []\n"
        "original = training._fit_network\n"
        "def spy(*args, **kwargs):\n"
        "    seen.append(torch.are_deterministic_algorithms_enabled())\n"
        "    return original(*args, **kwargs)\n"
        "training._fit_network = spy\n"
        "rng = np.random.default_rng(0)\n"
        "frame = pd.DataFrame({f'P_pv_{i}': rng.uniform(0, 80, 200) for i in (1, 2, 3)})\n"
        "frame['f'] = rng.uniform(0.99, 1.01, 200)\n"
        "for i in (1, 2, 3):\n"
        "    frame[f'f_n_{i}'] = frame['f'] + 1e-4 * frame[f'P_pv_{i}']\n"
        "frame['status'] = 'optimal'\n"
        "train_model(frame, config=TrainingConfig(hidden=3, max_epochs=2, seed=0))\n"
        "after = torch.are_deterministic_algorithms_enabled()\n"
        "print(seen, after, 'torch._dynamo' in sys.modules)\n"
    )
    printed = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert printed == "[True] False False"


def test_different_seeds_give_different_weights() -> None:
    frame = synthetic_frame(300)
    first = train_model(frame, config=TrainingConfig(hidden=5, max_epochs=5, seed=1))
    second = train_model(frame, config=TrainingConfig(hidden=5, max_epochs=5, seed=2))
    assert not torch.equal(flatten_parameters(first.module), flatten_parameters(second.module))


def test_central_model_fits_a_smooth_function(central, frame: pd.DataFrame) -> None:
    test = evaluate_trained(central, frame).query("split == 'test'")
    assert (test["r"] > 0.999).all()
    # The power-dependent part of f_n spans ~20 mHz; 0.2 mHz is 1 % of it.
    assert (test["rmse_mHz"] < 0.2).all()


def test_central_power_setpoint_model_fits_the_droop_power(frame: pd.DataFrame) -> None:
    trained = train_model(
        frame, target="power_setpoint", config=TrainingConfig(max_epochs=40, seed=0)
    )
    x = torch.as_tensor(frame[trained.inputs].to_numpy())
    with torch.no_grad():
        f_n = trained.module(x).numpy()
    p_set = (f_n - frame[["f"]].to_numpy()) / M_P_PU * 100
    test = trained.split["test"]
    error = p_set[test] - frame[["P_inv_1", "P_inv_2", "P_inv_3"]].to_numpy()[test]
    assert np.abs(error).max() < 0.1  # [kW]


def test_early_stopping_restores_the_best_epoch() -> None:
    frame = synthetic_frame(200, seed=2)
    noise = np.random.default_rng(0).normal(0, 2e-5, (200, 3))
    frame[["f_n_1", "f_n_2", "f_n_3"]] += noise  # 100 noisy rows, 163 weights: overfits
    config = TrainingConfig(hidden=20, max_epochs=200, max_fail=6, split=(0.5, 0.5, 0.0))
    trained = train_model(frame, config=config)
    history = trained.history
    best = trained.best_epoch[0]
    assert trained.stop_reason == ("max_fail",)
    assert history["epoch"].iloc[-1] == best + config.max_fail
    assert history["val_loss"].idxmin() == history.index[history["epoch"] == best][0]
    val = trained.split["val"]
    x = torch.as_tensor(frame[trained.inputs].to_numpy()[val])
    y = torch.as_tensor(frame[trained.outputs].to_numpy()[val])
    with torch.no_grad():
        restored = float(((trained.module(x) - y) ** 2).mean())
    assert restored == pytest.approx(history.loc[history["epoch"] == best, "val_mse"].item())


def test_non_optimal_rows_are_excluded_and_counted() -> None:
    frame = synthetic_frame(300)
    frame.loc[[5, 17, 250], "status"] = ["infeasible", "optimal_inaccurate", "time_limit"]
    trained = train_model(frame, config=TrainingConfig(hidden=3, max_epochs=2))
    assert trained.n_excluded == 3
    used = np.concatenate(list(trained.split.values()))
    assert used.size == 297 and not np.isin([5, 17, 250], used).any()


def test_rows_without_status_column_all_count_as_optimal() -> None:
    kept, excluded = select_optimal(synthetic_frame(10).drop(columns="status"))
    assert excluded == 0 and kept.tolist() == list(range(10))


def test_decentral_training_gives_one_fit_per_dg(frame: pd.DataFrame) -> None:
    trained = train_model(
        frame.iloc[:500], kind="decentral", config=TrainingConfig(hidden=4, max_epochs=5)
    )
    assert isinstance(trained.module, DecentralisedEMS)
    assert len(trained.best_epoch) == 3
    assert sorted(trained.history["net"].unique()) == ["DG1", "DG2", "DG3"]


def test_adam_training_lowers_the_validation_loss(frame: pd.DataFrame) -> None:
    config = TrainingConfig(optimiser="adam", adam_epochs=15, hidden=5, batch_size=128)
    history = train_model(frame.iloc[:500], config=config).history
    assert history["val_loss"].min() < 0.1 * history["val_loss"].iloc[0]


# --- metrics and baselines ---------------------------------------------------------------


def test_metrics_units_and_values_on_a_known_error() -> None:
    y = np.linspace(0.99, 1.01, 100)[:, None]
    pred = y + np.where(np.arange(100) % 2, 1e-5, -1e-5)[:, None]
    row = regression_metrics(y, pred).loc["f_n_1"]
    assert row["mse_pu2"] == pytest.approx(1e-10)
    assert row["rmse_mHz"] == pytest.approx(1e-5 * 50 * 1000)
    assert row["max_abs_err_pu"] == pytest.approx(1e-5)
    assert 0.999 < row["r"] < 1.0


def test_linear_baseline_is_exact_on_an_affine_map() -> None:
    frame = synthetic_frame(200)
    frame["f_n_1"] = frame["f"] + 1e-5 * frame["P_pv_1"] - 2e-6 * frame["P_pv_3"]
    baseline = fit_baseline("linear", frame, np.arange(150))
    x = frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy()[150:]
    np.testing.assert_allclose(baseline(x)[:, 0], frame["f_n_1"].to_numpy()[150:], atol=1e-13)


def test_baselines_report_every_model_split_and_output(central, frame: pd.DataFrame) -> None:
    table = evaluate_baselines(frame, central)
    assert set(table["model"]) == {"linear_central", "knn5_central"}
    assert len(table) == 2 * 3 * 3
    assert table.query("split == 'train' and model == 'knn5_central'")["mse_pu2"].max() == 0


def test_decentral_knn_baseline_uses_only_local_inputs(frame: pd.DataFrame) -> None:
    baseline = fit_baseline("knn5", frame, np.arange(1000), kind="decentral")
    x = frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy()[1000:1010]
    moved = x.copy()
    moved[:, 0] += 30.0
    np.testing.assert_array_equal(baseline(moved)[:, 1:], baseline(x)[:, 1:])


# --- closed-loop fixed point -------------------------------------------------------------


def linear_loop(c: float) -> tuple:
    """Controller f_n_i = a_i + c f, plant f = mean(f_n) - 0.01; fixed point, gain |c|."""
    a = np.array([0.5, 0.6, 0.7])

    def controller(x: np.ndarray) -> np.ndarray:
        return a + c * x[-1]

    def plant(f_n: np.ndarray) -> float:
        return float(f_n.mean() - 0.01)

    return controller, plant, (a.mean() - 0.01) / (1 - c)


def test_fixed_point_of_a_contracting_linear_loop() -> None:
    controller, plant, f_star = linear_loop(0.4)
    result = iterate_fixed_point(controller, plant, np.zeros(3), f0=1.0, max_iter=100)
    assert result.converged
    assert result.f_star == pytest.approx(f_star, abs=1e-8)
    assert result.loop_gain == pytest.approx(0.4, rel=1e-6)
    np.testing.assert_allclose(result.f_n_star, controller(np.append(np.zeros(3), f_star)))


def test_loop_with_gain_above_one_is_reported_not_converged() -> None:
    controller, plant, _ = linear_loop(-1.5)
    result = iterate_fixed_point(controller, plant, np.zeros(3), f0=1.0, max_iter=50)
    assert not result.converged
    assert result.iterations == 50
    assert result.loop_gain == pytest.approx(1.5, rel=1e-6)
