"""The sound loop-gain certificate (nnems.learning.certification) and its figure."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from nnems.figures.certification import certified_region_grid, plot_certified_region
from nnems.learning.certification import (
    FoldedNetwork,
    affine_interval,
    band_box,
    certification_summary,
    certify_box,
    jacobian_column_bounds,
    loop_gain_bounds,
    sampled_cell_gains,
    sampled_jacobian,
    tanh_derivative_interval,
    tanh_second_derivative_interval,
    tighten_with_sensitivity_sum,
)
from nnems.learning.models import DecentralisedEMS, NumpyMLP, ScaledMLP


def _net(w1, b1, w2, f_coeff=None, f_coeff_column=None) -> FoldedNetwork:
    w1, w2 = np.atleast_2d(np.asarray(w1, float)), np.atleast_2d(np.asarray(w2, float))
    f_coeff = np.zeros(w2.shape[0]) if f_coeff is None else f_coeff
    column = w1.shape[1] - 1 if f_coeff_column is None else f_coeff_column
    return FoldedNetwork(w1, np.asarray(b1, float), w2, np.zeros(w2.shape[0]), f_coeff, column)


def _corners(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    return np.array(list(itertools.product(*zip(lower, upper, strict=True))))


# --- interval primitives -----------------------------------------------------------------


def test_affine_interval_is_the_range_over_the_corners() -> None:
    rng = np.random.default_rng(1)
    w, b = rng.normal(size=(5, 3)), rng.normal(size=5)
    lower, upper = np.array([-1.0, 0.0, 2.0]), np.array([0.5, 3.0, 2.0])
    lo, hi = affine_interval(w, b, lower, upper)
    values = _corners(lower, upper) @ w.T + b
    # A linear map is extreme at a corner: the bounds are the corners' extremes, widened
    # only by the rounding margin.
    assert np.all(lo <= values.min(axis=0)) and np.all(hi >= values.max(axis=0))
    np.testing.assert_allclose(lo, values.min(axis=0), atol=1e-13)
    np.testing.assert_allclose(hi, values.max(axis=0), atol=1e-13)


def test_affine_interval_is_batched() -> None:
    rng = np.random.default_rng(2)
    w, b = rng.normal(size=(4, 2)), rng.normal(size=4)
    lower = rng.uniform(-2, 0, size=(6, 2))
    upper = lower + rng.uniform(0, 1, size=(6, 2))
    lo, hi = affine_interval(w, b, lower, upper)
    assert lo.shape == hi.shape == (6, 4)
    one_lo, one_hi = affine_interval(w, b, lower[3], upper[3])
    # Equal up to rounding (a batched product may sum in another order).
    np.testing.assert_allclose(lo[3], one_lo, rtol=1e-14)
    np.testing.assert_allclose(hi[3], one_hi, rtol=1e-14)


def test_affine_interval_names_an_inverted_box() -> None:
    with pytest.raises(ValueError, match=r"box 1, input column 0"):
        affine_interval(np.eye(2), np.zeros(2), [[0.0, 0.0], [1.0, 0.0]], [[1.0, 1.0], [0.5, 1.0]])


@pytest.mark.parametrize(
    ("z_lo", "z_hi", "nearest", "farthest"),
    [
        (0.5, 2.0, 0.5, 2.0),  # positive: max at the left end, min at the right
        (-3.0, -1.0, 1.0, 3.0),  # negative: max at the right end, min at the left
        (-1.0, 3.0, 0.0, 3.0),  # straddles 0: max 1, min at the end farther from 0
        (-2.5, 0.5, 0.0, 2.5),
        (1.25, 1.25, 1.25, 1.25),  # a point
    ],
)
def test_tanh_derivative_interval_exact_extremes(z_lo, z_hi, nearest, farthest) -> None:
    lo, hi = tanh_derivative_interval(np.array([z_lo]), np.array([z_hi]))
    exact_hi, exact_lo = 1.0 - np.tanh(nearest) ** 2, 1.0 - np.tanh(farthest) ** 2
    assert lo[0] <= exact_lo <= exact_hi <= hi[0]
    assert lo[0] == pytest.approx(exact_lo, rel=1e-13) and hi[0] == pytest.approx(
        exact_hi, rel=1e-13
    )
    dense = 1.0 - np.tanh(np.linspace(z_lo, z_hi, 10_001)) ** 2
    assert np.all((dense >= lo[0]) & (dense <= hi[0]))


def test_tanh_derivative_interval_far_out_is_tiny_not_zero() -> None:
    # 1 - tanh(30)^2 cancels to 0 in float64; 1/cosh(30)^2 = 3.5e-26 does not.
    lo, hi = tanh_derivative_interval(np.array([30.0, 500.0]), np.array([40.0, 900.0]))
    assert 0.0 < hi[0] == pytest.approx(4.0 * np.exp(-60.0), rel=1e-12)
    assert lo[1] == 0.0 and hi[1] >= 0.0  # cosh overflows past ~710: the bound is 0


def test_tanh_second_derivative_interval_holds_the_peaks() -> None:
    z_star, peak = np.arctanh(1.0 / np.sqrt(3.0)), 4.0 / (3.0 * np.sqrt(3.0))
    cases = [(-3.0, 3.0), (0.1, 0.5), (0.5, 2.0), (-2.0, -0.7), (-0.2, 0.3), (2.0, 9.0)]
    z_lo, z_hi = np.array(cases).T
    lo, hi = tanh_second_derivative_interval(z_lo, z_hi)
    for k, (a, b) in enumerate(cases):
        z = np.linspace(a, b, 20_001)
        dense = -2.0 * np.tanh(z) * (1.0 - np.tanh(z) ** 2)
        assert lo[k] <= dense.min() and dense.max() <= hi[k]
        assert lo[k] == pytest.approx(dense.min(), abs=1e-8)  # the grid comes within 1e-8
        assert hi[k] == pytest.approx(dense.max(), abs=1e-8)
    assert lo[0] == pytest.approx(-peak) and hi[0] == pytest.approx(peak)  # both peaks held
    assert z_star == pytest.approx(0.6584789484624084)


def test_loop_gain_bounds_take_the_four_products() -> None:
    # s in [0.4, 0.6] times d in [-1, 2] is in [-0.6, 1.2]; s in [0.5, 0.5] times d in
    # [0.9, 1.1] in [0.45, 0.55]: g in [-0.15, 1.75].
    g_lo, g_hi = loop_gain_bounds(
        np.array([-1.0, 0.9]), np.array([2.0, 1.1]), np.array([0.4, 0.5]), np.array([0.6, 0.5])
    )
    assert g_lo <= -0.15 and g_lo == pytest.approx(-0.15, abs=1e-14)
    assert g_hi >= 1.75 and g_hi == pytest.approx(1.75, abs=1e-14)
    with pytest.raises(ValueError, match="s_lo <= s_hi"):
        loop_gain_bounds(np.zeros(1), np.ones(1), np.ones(1), np.zeros(1))


# --- hand-checked Jacobian bounds ----------------------------------------------------------


def test_one_unit_by_hand() -> None:
    # f_n = 0.5 tanh(2 x), x in [0, 1]: z = 2 x in [0, 2], tanh'(z) in
    # [1 - tanh(2)^2, 1] = [1 - 0.9640275800758169^2, 1] = [1 - 0.9293491751468356, 1]
    # = [0.0706508248531644, 1], and df_n/dx = 0.5 * 2 * tanh'(z) in [0.0706508248531644, 1].
    net = _net([[2.0]], [0.0], [[0.5]])
    z_lo, z_hi = affine_interval(net.w1, net.b1, np.array([0.0]), np.array([1.0]))
    # Up to the outward rounding margin (~1e-15).
    assert z_lo[0] == pytest.approx(0.0, abs=1e-14) and z_hi[0] == pytest.approx(2.0, rel=1e-14)
    lo, hi = jacobian_column_bounds(net, np.array([0.0]), np.array([1.0]), 0)
    assert lo[0] <= 0.0706508248531644 and lo[0] == pytest.approx(0.0706508248531644, rel=1e-13)
    assert hi[0] >= 1.0 and hi[0] == pytest.approx(1.0, rel=1e-14)


def test_two_units_of_opposite_signs_by_hand() -> None:
    # f_n = tanh(x) - tanh(x - 1), x in [0, 1]. Unit 1: z in [0, 1], term +tanh'(z) in
    # [sech^2(1), 1] = [0.4199743416140261, 1]. Unit 2: z in [-1, 0], term -tanh'(z) in
    # [-1, -0.4199743416140261]. Term by term: [0.41997 - 1, 1 - 0.41997] = +-0.580025658385974,
    # which the true derivative reaches at x = 0 and x = 1. (Pairing the lower ends
    # regardless of sign would give [0, 0]: wrong.)
    net = _net([[1.0], [1.0]], [0.0, -1.0], [[1.0, -1.0]])
    lo, hi = jacobian_column_bounds(net, np.array([0.0]), np.array([1.0]), 0)
    assert lo[0] == pytest.approx(-0.580025658385974, rel=1e-13)
    assert hi[0] == pytest.approx(0.580025658385974, rel=1e-13)
    at_ends = sampled_jacobian(net, np.array([[0.0], [1.0]]), 0)[:, 0]
    np.testing.assert_allclose(at_ends, [0.580025658385974, -0.580025658385974], rtol=1e-13)
    assert lo[0] <= at_ends.min() and at_ends.max() <= hi[0]


def test_negative_weight_and_an_interval_straddling_zero_by_hand() -> None:
    # f_n = 0.25 tanh(-2 x + 0.5), x in [-0.5, 1]: z in [-1.5, 1.5] straddles 0, so
    # tanh'(z) in [sech^2(1.5), 1] = [0.18070663892364855, 1]; a = 0.25 * (-2) = -0.5 < 0
    # reverses the interval: df_n/dx in [-0.5 * 1, -0.5 * 0.18070663892364855]
    # = [-0.5, -0.09035331946182427].
    net = _net([[-2.0]], [0.5], [[0.25]])
    z_lo, z_hi = affine_interval(net.w1, net.b1, np.array([-0.5]), np.array([1.0]))
    assert z_lo[0] == pytest.approx(-1.5, rel=1e-14) and z_hi[0] == pytest.approx(1.5, rel=1e-14)
    lo, hi = jacobian_column_bounds(net, np.array([-0.5]), np.array([1.0]), 0)
    assert lo[0] <= -0.5 and lo[0] == pytest.approx(-0.5, rel=1e-14)
    assert hi[0] >= -0.09035331946182427 and hi[0] == pytest.approx(-0.09035331946182427, rel=1e-13)


def test_direct_f_term_counts_only_on_its_column() -> None:
    # f_n = 0.5 tanh(2 P + f) + 1.0 * f: d/df = 0.5 tanh'(z) + 1, d/dP = tanh'(z).
    net = _net([[2.0, 1.0]], [0.0], [[0.5]], f_coeff=np.array([1.0]), f_coeff_column=1)
    lower, upper = np.array([0.0, 0.0]), np.array([0.5, 1.0])  # z in [0, 2]
    by_f = jacobian_column_bounds(net, lower, upper, 1)
    by_p = jacobian_column_bounds(net, lower, upper, 0)
    t_min = 1.0 - np.tanh(2.0) ** 2
    np.testing.assert_allclose(by_f, [[1.0 + 0.5 * t_min], [1.5]], rtol=1e-13)
    np.testing.assert_allclose(by_p, [[t_min], [1.0]], rtol=1e-13)
    with pytest.raises(ValueError, match=r"f_coeff \* x\[1\].*f_column = 0"):
        certify_box(net, lower, upper, 0, [1.0], [1.0])


# --- the analytic Jacobian against autograd ----------------------------------------------


@pytest.mark.parametrize("target", ["f_n", "power_setpoint"])
@pytest.mark.parametrize("kind", ["central", "decentral"])
def test_sampled_jacobian_matches_autograd_of_the_module(target: str, kind: str) -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0, 80, size=(200, 3)), rng.uniform(0.99, 1.0, 200)])
    f_n = 1.0 + 1e-3 * rng.normal(size=(200, 3))
    xt, ft = torch.from_numpy(x), torch.from_numpy(f_n)
    if kind == "central":
        module = ScaledMLP(4, 3, hidden=6, target=target)
        module.fit_scaling(xt, ft)
    else:
        nets = [ScaledMLP(2, 1, hidden=4, target=target) for _ in range(3)]
        for i, net in enumerate(nets):
            net.fit_scaling(xt[:, [i, 3]], ft[:, [i]])
        module = DecentralisedEMS(nets)
    points = torch.from_numpy(x[:20]).requires_grad_(True)
    out = module(points)
    expected = np.column_stack(
        [torch.autograd.grad(out[:, j].sum(), points, retain_graph=True)[0][:, 3] for j in range(3)]
    )
    got = sampled_jacobian(NumpyMLP.from_module(module), x[:20], 3)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)


# --- soundness, by property ----------------------------------------------------------------


def _random_case(rng: np.random.Generator):
    n_in, hidden, n_out = rng.integers(2, 5), rng.integers(1, 7), rng.integers(1, 4)
    physical = rng.random() < 0.5  # f near 1 with weights of ~300, like the paper's network
    scale = rng.uniform(0.1, 4.0)
    w1 = rng.normal(size=(hidden, n_in)) * scale
    b1 = rng.normal(size=hidden)
    lower = rng.uniform(-2, 1, size=n_in)
    width = rng.uniform(0, 2, size=n_in) * (rng.random(n_in) < 0.8)  # some point columns
    if physical:
        w1[:, -1] *= 300.0
        b1 -= w1[:, -1]  # z ~ W1 (f - 1)
        lower[-1], width[-1] = rng.uniform(0.97, 1.0), rng.uniform(0, 0.03)
    w2 = rng.normal(size=(n_out, hidden)) * (1e-3 if physical else 1.0)
    f_coeff = rng.integers(0, 2, size=n_out).astype(float)
    net = FoldedNetwork(w1, b1, w2, rng.normal(size=n_out), f_coeff, n_in - 1)
    s_lo = rng.uniform(-0.5, 1.0, size=n_out)
    s_hi = s_lo + rng.uniform(0, 0.3, size=n_out) * (rng.random(n_out) < 0.8)
    return net, lower, lower + width, s_lo, s_hi


@pytest.mark.parametrize("mean_value", [False, True])
def test_samples_and_corners_lie_inside_the_certified_bounds(mean_value: bool) -> None:
    rng = np.random.default_rng(12345)
    for _ in range(300):
        net, lower, upper, s_lo, s_hi = _random_case(rng)
        column = int(rng.integers(0, net.n_inputs))
        d_lo, d_hi = jacobian_column_bounds(net, lower, upper, column, mean_value=mean_value)
        points = np.vstack(
            [
                _corners(lower, upper),
                rng.uniform(lower, upper, size=(200, net.n_inputs)),
                0.5 * (lower + upper),
            ]
        )
        d = sampled_jacobian(net, points, column)
        assert np.all(d >= d_lo) and np.all(d <= d_hi), (column, d_lo, d_hi)
        g_lo, g_hi = loop_gain_bounds(d_lo, d_hi, s_lo, s_hi)
        s = np.vstack(
            [_corners(s_lo, s_hi), rng.uniform(s_lo, s_hi, size=(len(points), net.n_outputs))]
        )
        for s_row in s[: len(points)]:
            gain = d @ s_row
            assert np.all(gain >= g_lo) and np.all(gain <= g_hi)


def test_point_boxes_hold_their_own_value() -> None:
    # A box of zero width is where rounding alone decides: the margins must cover it.
    rng = np.random.default_rng(7)
    for _ in range(300):
        net, lower, _, _, _ = _random_case(rng)
        d_lo, d_hi = jacobian_column_bounds(net, lower, lower, net.n_inputs - 1, mean_value=True)
        d = sampled_jacobian(net, lower, net.n_inputs - 1)
        assert np.all(d_lo <= d) and np.all(d <= d_hi)
        # ... and are tight: rounding margins only, relative to the terms that enter.
        magnitude = np.abs(net.w2 * net.w1[:, -1]).sum(axis=1) + np.abs(net.f_coeff)
        assert np.all(d_hi - d_lo <= 1e-10 * magnitude)


def test_mean_value_form_is_tighter_on_small_boxes() -> None:
    # Two units whose terms cancel: the mean-value form follows the true (small) variation.
    net = _net([[1.0, 1.0], [1.0, 1.0]], [0.0, 0.1], [[1.0, -1.0]])
    lower, upper = np.array([0.2, 0.0]), np.array([0.25, 0.05])
    plain = jacobian_column_bounds(net, lower, upper, 1)
    centred = jacobian_column_bounds(net, lower, upper, 1, mean_value=True)
    assert centred[0][0] >= plain[0][0] and centred[1][0] <= plain[1][0]
    assert centred[1][0] - centred[0][0] < 0.5 * (plain[1][0] - plain[0][0])


# --- certify_box --------------------------------------------------------------------------


def _threshold_net() -> FoldedNetwork:
    # f_n = 150 tanh(P + 0.01 f): d = 1.5 tanh'(P + 0.01 f); with s = 1, |g| = d < 1 exactly
    # where tanh'(z) < 2/3, i.e. z > atanh(1/sqrt(3)) = 0.65848; over f in [-1, 1] a cell is
    # contractive iff 1.5 tanh'(P_lo - 0.01) < 1, i.e. P_lo > 0.66848.
    return _net([[1.0, 0.01]], [0.0], [[150.0]])


def test_certify_box_marks_the_contractive_cells() -> None:
    cells = certify_box(
        _threshold_net(),
        [0.0, -1.0],
        [4.0, 1.0],
        1,
        [1.0],
        [1.0],
        cells=8,
        input_names=["P", "f"],
        mean_value=False,
    )
    assert len(cells) == 8
    np.testing.assert_allclose(cells["P_lo"], np.arange(8) * 0.5)
    assert (cells["f_lo"] == -1.0).all() and (cells["f_hi"] == 1.0).all()
    assert cells["contractive"].tolist() == [False, False] + [True] * 6
    assert cells["unique_fixed_point"].equals(cells["contractive"])  # every cell spans f
    # Cell [1, 1.5]: z in [0.99, 1.51], sup g = 1.5 tanh'(0.99).
    assert cells.loc[2, "g_hi"] == pytest.approx(1.5 * (1.0 - np.tanh(0.99) ** 2), rel=1e-12)
    summary = certification_summary(cells)
    assert summary["fraction_contractive_count"] == 0.75
    assert summary["fraction_contractive_volume"] == pytest.approx(0.75)
    assert summary["worst_abs_gain"] == pytest.approx(1.5, rel=1e-12)  # at z = 0 in cell 0


def test_refinement_certifies_more_and_never_a_cell_it_must_not() -> None:
    args = (_threshold_net(), [0.0, -1.0], [4.0, 1.0], 1, [1.0], [1.0])
    plain = certify_box(*args, cells=8)
    refined = certify_box(*args, cells=8, refine=8)
    assert refined["volume_fraction"].sum() == pytest.approx(1.0, rel=1e-12)  # tiles the box
    assert (refined["x0_lo"][refined["contractive"]] > 0.66848).all()  # sound: see _threshold_net
    before = certification_summary(plain)["fraction_contractive_volume"]
    after = certification_summary(refined)["fraction_contractive_volume"]
    assert before == 0.75 and after > (4.0 - 0.68) / 4.0
    # The sampled |g| is a lower bound of sup |g|, the certified one an upper bound.
    assert (refined["probe_abs_gain"] <= refined["g_abs_max"]).all()
    assert (refined["probe_abs_gain"][refined["x0_hi"] < 0.65] >= 1.0).all()
    assert refined.attrs["refine_stopped"] == "depth"


def _random_net() -> FoldedNetwork:
    """Six tanh units on (x0, x1, f), two outputs, the f column last (seeded)."""
    rng = np.random.default_rng(3)
    return FoldedNetwork(
        rng.normal(size=(6, 3)) * 3, rng.normal(size=6), rng.normal(size=(2, 6)),
        np.zeros(2), np.zeros(2), 2,
    )  # fmt: skip


def test_refinement_mixes_halving_and_f_pieces_and_still_tiles_the_box() -> None:
    net = _random_net()
    args = (net, [0.0, 0.0, -1.0], [1.0, 1.0, 1.0], 2, [0.1, 0.1], [0.15, 0.15])
    shares = []
    for rounds in (0, 3, 6):
        cells = certify_box(*args, cells=2, refine=rounds)
        assert cells["volume_fraction"].sum() == pytest.approx(1.0, rel=1e-12)
        assert cells["spans_f_range"].all()
        assert sampled_cell_gains(net, cells, [0.12, 0.12], points_per_axis=4)["inside"].all()
        shares.append(certification_summary(cells)["fraction_contractive_volume"])
    assert (cells["f_pieces"] > 1).any() and len(cells) > 4  # both moves were taken
    assert shares[0] < shares[1] <= shares[2]


def test_refinement_stops_at_max_boxes() -> None:
    args = (_threshold_net(), [0.0, -1.0], [4.0, 1.0], 1, [1.0], [1.0])
    cells = certify_box(*args, cells=8, refine=5, max_boxes=9)
    assert cells.attrs["refine_stopped"] == "max_boxes" and len(cells) == 8


def test_splitting_f_gives_up_the_uniqueness_statement() -> None:
    cells = certify_box(
        _threshold_net(), [0.0, -1.0], [4.0, 1.0], 1, [1.0], [1.0], split=[0, 1], cells=[8, 2]
    )
    assert len(cells) == 16 and cells["contractive"].sum() == 12
    assert not cells["spans_f_range"].any() and not cells["unique_fixed_point"].any()


def test_f_pieces_tighten_without_narrowing_the_f_range() -> None:
    net = _random_net()
    args = (net, [0.0, 0.0, -1.0], [1.0, 1.0, 1.0], 2, [0.4, 0.4], [0.6, 0.6])
    one, many = certify_box(*args, cells=4), certify_box(*args, cells=4, f_pieces=16)
    assert many["spans_f_range"].all()
    assert (many["g_hi"] <= one["g_hi"]).all() and (many["g_lo"] >= one["g_lo"]).all()
    assert (many["g_hi"] < one["g_hi"]).any()
    check = sampled_cell_gains(net, many, [0.5, 0.5], points_per_axis=4)
    assert check["inside"].all()


def test_sampled_cell_gains_flags_a_bound_that_does_not_hold() -> None:
    cells = certify_box(_threshold_net(), [0.0, -1.0], [4.0, 1.0], 1, [1.0], [1.0], cells=4)
    assert sampled_cell_gains(_threshold_net(), cells, [1.0])["inside"].all()
    tampered = cells.copy()
    tampered.loc[1, "g_hi"] = tampered.loc[1, "g_lo"]  # a bound that samples exceed
    assert sampled_cell_gains(_threshold_net(), tampered, [1.0])["inside"].tolist() == [
        True,
        False,
        True,
        True,
    ]
    with pytest.raises(ValueError, match="not inside the certified"):
        sampled_cell_gains(_threshold_net(), cells, [1.1])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"s_lo": [0.6, 0.5], "s_hi": [0.5, 0.5]}, "s_lo <= s_hi"),
        ({"cells": [4, 4, 4]}, "one positive integer per split column"),
        ({"cells": [4, 0]}, "one positive integer per split column"),
        ({"upper": [1.0, 1.0, -2.0]}, "input column 2"),
        ({"split": [0, 0]}, "twice"),
    ],
)
def test_certify_box_rejects_bad_arguments(kwargs, message) -> None:
    net = FoldedNetwork(np.ones((2, 3)), np.zeros(2), np.ones((2, 2)), np.zeros(2), np.zeros(2), 2)
    args = {
        "lower": [0.0, 0.0, -1.0],
        "upper": [1.0, 1.0, 1.0],
        "s_lo": [0.5, 0.5],
        "s_hi": [0.5, 0.5],
    } | kwargs
    with pytest.raises(ValueError, match=message):
        certify_box(
            net, args.pop("lower"), args.pop("upper"), 2, args.pop("s_lo"), args.pop("s_hi"), **args
        )


# --- figure -------------------------------------------------------------------------------


def _three_input_cells() -> pd.DataFrame:
    # f_n = 150 tanh(a + 0.3 b + 0.01 f): contractivity depends on a and b.
    net = _net([[1.0, 0.3, 0.01]], [0.0], [[150.0]])
    return certify_box(
        net,
        [0.0, 0.0, -1.0],
        [3.0, 2.0, 1.0],
        2,
        [1.0],
        [1.0],
        cells=[6, 4],
        input_names=["a", "b", "f"],
    )


def test_region_grid_takes_the_worst_over_the_other_inputs() -> None:
    cells = _three_input_cells()
    x_edges, y_edges, worst = certified_region_grid(cells, x_column="a", y_column="f")
    np.testing.assert_allclose(x_edges, np.linspace(0, 3, 7))
    np.testing.assert_array_equal(y_edges, [-1.0, 1.0])
    expected = cells.groupby("a_lo")["g_abs_max"].max().to_numpy()
    np.testing.assert_array_equal(worst[0], expected)
    with pytest.raises(KeyError, match="no input 'P_pv_1'"):
        certified_region_grid(cells, x_column="P_pv_1", y_column="b")


def test_plot_certified_region_writes_a_png(tmp_path: Path) -> None:
    cells = _three_input_cells()
    assert 0 < cells["contractive"].sum() < len(cells)  # both colours and a boundary
    out = plot_certified_region(
        cells, x_column="a", y_column="b", out=tmp_path / "fig" / "cert.png", units={"a": "kW"}
    )
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    again = plot_certified_region(
        cells, x_column="a", y_column="b", out=tmp_path / "b.png", units={"a": "kW"}
    )
    assert again.read_bytes() == data


def test_a_sensitivity_sum_tightens_the_gain_and_still_holds() -> None:
    # d_1 = 0.9 tanh'(2 f - 2), d_2 = 0.75 tanh'(1.5 f - 1.5): near f = 1 independent
    # s_j in [0.4, 0.6] allow g up to 0.6 (0.9 + 0.75) = 0.99; a sum in [0.99, 1.01]
    # allows at most 1.01 * 0.9 = 0.909.
    rng = np.random.default_rng(4)
    net = _net([[0.0, 2.0], [0.0, 1.5]], [-2.0, -1.5], [[0.45, 0.0], [0.0, 0.5]])
    cells = certify_box(net, [0.0, 0.9], [1.0, 1.1], 1, [0.4, 0.4], [0.6, 0.6], cells=4)
    tight = tighten_with_sensitivity_sum(cells, 0.99, 1.01)
    assert np.all(tight["g_hi"] <= cells["g_hi"]) and np.all(tight["g_lo"] >= cells["g_lo"])
    assert cells["g_hi"].max() == pytest.approx(0.99, abs=1e-3)
    assert tight["g_hi"].max() == pytest.approx(0.909, abs=1e-3)
    d_hi = cells[["d_hi_1", "d_hi_2"]].to_numpy().max(axis=1)
    assert np.all(tight["g_hi"].to_numpy() <= np.maximum(0.99 * d_hi, 1.01 * d_hi) + 1e-12)
    # Every sampled gain with s_j >= 0 summing to 0.99..1.01 lies inside the tightened bound.
    for _, cell in tight.iterrows():
        x = np.column_stack(
            [
                rng.uniform(cell["x0_lo"], cell["x0_hi"], 50),
                rng.uniform(cell["x1_lo"], cell["x1_hi"], 50),
            ]
        )
        d = sampled_jacobian(net, x, 1)
        share = rng.uniform(0.4, 0.6, 50)
        total = rng.uniform(0.99, 1.01, 50)
        s = np.column_stack([share, 1.0 - share]) * total[:, None]
        g = (s * d).sum(axis=1)
        assert np.all(g >= cell["g_lo"]) and np.all(g <= cell["g_hi"])
    with pytest.raises(ValueError, match="s_sum_lo <= s_sum_hi"):
        tighten_with_sensitivity_sum(cells, 1.01, 0.99)
    negative = certify_box(net, [0.0, 0.9], [1.0, 1.1], 1, [-0.1, 0.4], [0.6, 0.6], cells=2)
    with pytest.raises(ValueError, match="s_lo >= 0"):
        tighten_with_sensitivity_sum(negative, 0.99, 1.01)


def test_the_box_covers_every_soc_deviation_the_envelope_draws() -> None:
    from nnems.learning.certification import controller_box
    from nnems.opf.envelope import EnvelopeSpec, sample_envelope

    points = sample_envelope(
        EnvelopeSpec(4096, 1, (0.5, 2.0), None, 50.0, 8.0),
        n_dg=3, gains={"low": 1.0, "high": 1.14}, c1=0.30717, c2=-2.19443, n_panels=232,
        month_irradiance_max_w_m2=1100.0,
    )  # fmt: skip
    soc = points[["SoC_prev_1", "SoC_prev_2", "SoC_prev_3"]].to_numpy()
    deviation = soc - soc.mean(axis=1, keepdims=True)
    month = pd.DataFrame({f"P_pv_avail_{i}": [0.0, 80.0] for i in (1, 2, 3)})
    box = controller_box(month, n_dg=3, f_band=(0.98, 1.02), soc_deviation_pp=8.0,
                         load_kw=(16.0, 64.0))  # fmt: skip
    # One DG at +8, two at -8: that DG's deviation is 16 - 16/3 = 10.67 pp.
    assert box["SoC_dev_1"] == pytest.approx((-32 / 3, 32 / 3))
    assert np.abs(deviation).max() > 8.0  # beyond the draw bound D itself
    assert np.abs(deviation).max() <= 32 / 3
    assert box["P_pv_2"] == (0.0, 80.0) and box["P_load"] == (16.0, 64.0)
    # fn_lower only for a controller with a band rule, over the rule's range.
    assert "fn_lower" not in box and band_box(box, None) == box
    rule = {"steps": 20, "low_pu": 0.99, "high_pu": 1.01, "higher_load_lower_band": True,
            "load_norm_pu": 1.5}  # fmt: skip
    assert band_box(box, rule)["fn_lower"] == (0.99, 1.01)
