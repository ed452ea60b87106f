"""Tests of nnems.grid.droop_newton: the compiled Newton iteration against the numpy
formulation of nnems.grid.powerflow, its reference."""

import numpy as np
import pytest

from nnems.grid.droop_newton import _solve_in_place, droop_mismatch_jacobian_compiled
from nnems.grid.network import Network, cigre_lv_microgrid
from nnems.grid.powerflow import (
    DroopParams,
    LoadModel,
    PowerFlowDidNotConverge,
    _droop_arrays,
    _evaluate,
    _static,
    solve_droop_power_flow,
)

EQUAL = DroopParams.from_physical()
# Ratings 1 : 1.5 : 0.8: per-DG slopes, and a ceiling of 1.01 p.u. on one DG.
UNEQUAL = DroopParams.from_physical(
    rating_kva=[100.0, 150.0, 80.0], rating_ref_kva=100.0, v_n_pu=[1.0, 1.01, 1.0]
)
EXPONENTIAL = LoadModel(a_p=1.3, a_q=2.0, k_pf=1.5, k_qf=-0.7)


@pytest.fixture(scope="module")
def paper_net() -> Network:
    return cigre_lv_microgrid()


@pytest.fixture(scope="module")
def shared_bus_net() -> Network:
    # Two of four DGs on bus 14: the per-bus droop sums count both.
    return cigre_lv_microgrid(dg_buses=[1, 14, 14, 18])


def _for_dg_count(droop: DroopParams, n_dg: int) -> DroopParams:
    """``UNEQUAL``'s per-DG slopes for a network of four DGs; other droops as they are."""
    if droop is UNEQUAL and n_dg == 4:
        return DroopParams.from_physical(
            rating_kva=[100.0, 150.0, 80.0, 120.0], rating_ref_kva=100.0
        )
    return droop


def _compiled_at(net, droop, load_model, f, v, theta, f_n, p0, q0):
    static, arrays = _static(net), _droop_arrays(net, droop)
    return droop_mismatch_jacobian_compiled(
        static.from_bus, static.to_bus, static.r, static.x, static.dg_bus, f, v, theta,
        f_n, arrays.v_n, arrays.m_p_per_dg, arrays.n_q_per_dg, p0, q0,
        load_model.a_p, load_model.a_q, load_model.k_pf, load_model.k_qf,
        arrays.droop_p_bus, arrays.droop_q_bus,
    )  # fmt: skip


@pytest.mark.parametrize("load_model", [LoadModel(), EXPONENTIAL], ids=["constant", "exponential"])
@pytest.mark.parametrize("droop", [EQUAL, UNEQUAL], ids=["equal_slopes", "per_dg_slopes"])
@pytest.mark.parametrize("net_name", ["paper_net", "shared_bus_net"])
def test_compiled_mismatch_and_jacobian_equal_the_numpy_formulation(
    request: pytest.FixtureRequest, net_name: str, droop: DroopParams, load_model: LoadModel
) -> None:
    net = request.getfixturevalue(net_name)
    droop = _for_dg_count(droop, net.n_dg)
    static, arrays = _static(net), _droop_arrays(net, droop)
    rng = np.random.default_rng(11)
    for _ in range(20):
        # Iterates off the solution, so that every term is exercised.
        theta = np.concatenate([[0.0], rng.uniform(-0.03, 0.03, net.n_bus - 1)])
        v = rng.uniform(0.93, 1.03, net.n_bus)
        f = float(rng.uniform(0.98, 1.02))
        f_n = rng.uniform(0.99, 1.02, net.n_dg)
        p0 = net.p_load_rated_pu * rng.uniform(0.3, 1.8)
        q0 = net.q_load_rated_pu * rng.uniform(0.3, 1.8)
        mismatch, jacobian, _, _, _ = _evaluate(
            static, f, v, theta, f_n, arrays.v_n, arrays.m_p, arrays.n_q, p0, q0, load_model, True
        )
        mismatch_c, jacobian_c = _compiled_at(net, droop, load_model, f, v, theta, f_n, p0, q0)
        np.testing.assert_allclose(mismatch_c, mismatch, rtol=0, atol=1e-13)
        scale = np.abs(jacobian).max()
        np.testing.assert_allclose(jacobian_c, jacobian, rtol=0, atol=1e-13 * scale)


@pytest.mark.parametrize("load_model", [LoadModel(), EXPONENTIAL], ids=["constant", "exponential"])
@pytest.mark.parametrize("droop", [EQUAL, UNEQUAL], ids=["equal_slopes", "per_dg_slopes"])
@pytest.mark.parametrize("net_name", ["paper_net", "shared_bus_net"])
def test_compiled_solutions_equal_the_numpy_iterations(
    request: pytest.FixtureRequest, net_name: str, droop: DroopParams, load_model: LoadModel
) -> None:
    net = request.getfixturevalue(net_name)
    droop = _for_dg_count(droop, net.n_dg)
    rng = np.random.default_rng(3)
    previous = None
    for _ in range(30):
        f_n = rng.uniform(0.995, 1.012) + rng.uniform(-3e-4, 3e-4, net.n_dg)
        load_scale = float(rng.uniform(0.4, 1.8))
        for start in (None, previous):
            kwargs = dict(droop=droop, load_scale=load_scale, load_model=load_model, x0=start)
            compiled = solve_droop_power_flow(net, f_n, **kwargs)
            reference = solve_droop_power_flow(net, f_n, kernel="numpy", **kwargs)
            # The same Newton steps: rounding of the last step is all that differs.
            assert compiled.iterations == reference.iterations
            assert abs(compiled.f - reference.f) < 1e-14
            np.testing.assert_allclose(compiled.v, reference.v, rtol=0, atol=1e-13)
            np.testing.assert_allclose(compiled.theta, reference.theta, rtol=0, atol=1e-13)
            np.testing.assert_allclose(compiled.p_inv, reference.p_inv, rtol=0, atol=1e-10)
            np.testing.assert_allclose(compiled.q_inv, reference.q_inv, rtol=0, atol=1e-10)
            np.testing.assert_allclose(compiled.p_load, reference.p_load, rtol=0, atol=1e-14)
            assert abs(compiled.p_loss - reference.p_loss) < 1e-14
            assert abs(compiled.q_loss - reference.q_loss) < 1e-14
            assert compiled.mismatch < 1e-10
        previous = compiled


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        (dict(load_scale=50.0), "did not converge"),
        (dict(load_scale=1.5, max_iter=1), "after 1 Newton iterations"),
    ],
    ids=["impossible_load", "iteration_budget"],
)
def test_compiled_failures_are_the_numpy_ones(
    paper_net: Network, kwargs: dict, reason: str
) -> None:
    messages = []
    for kernel in ("compiled", "numpy"):
        with pytest.raises(PowerFlowDidNotConverge, match=reason) as caught:
            solve_droop_power_flow(
                paper_net, [1.001, 1.0, 0.999], droop=EQUAL, kernel=kernel, **kwargs
            )
        messages.append(caught.value)
    compiled, reference = messages
    assert compiled.iterations == reference.iterations
    # The reason (non-finite iterate, singular Jacobian, ...) is the same.
    assert str(compiled).split(":")[0] == str(reference).split(":")[0]


def test_a_zero_voltage_in_the_warm_start_fails_alike(paper_net: Network) -> None:
    # A division by zero must end as the numpy iteration's failure, not as ZeroDivisionError
    # (which droop_power_flow_batch would not catch).
    start = solve_droop_power_flow(paper_net, 1.0, droop=EQUAL, load_scale=1.0)
    start.v[5] = 0.0
    reasons = []
    for kernel in ("compiled", "numpy"):
        with pytest.raises(PowerFlowDidNotConverge) as caught:
            solve_droop_power_flow(
                paper_net, 1.0, droop=EQUAL, load_scale=1.0, x0=start, kernel=kernel
            )
        reasons.append(str(caught.value).split(":")[0])
    assert reasons[0] == reasons[1]


def test_unknown_kernel_is_refused(paper_net: Network) -> None:
    with pytest.raises(ValueError, match="kernel must be 'compiled' or 'numpy', got 'fortran'"):
        solve_droop_power_flow(paper_net, 1.0, droop=EQUAL, kernel="fortran")


def test_lu_solve_equals_lapack_and_refuses_a_singular_matrix() -> None:
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 36):
        matrix = rng.normal(size=(n, n))
        rhs = rng.normal(size=n)
        expected = np.linalg.solve(matrix, rhs)
        work, step = matrix.copy(), rhs.copy()
        assert _solve_in_place(work, step)
        np.testing.assert_allclose(step, expected, rtol=1e-9, atol=1e-12)
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]])
    assert not _solve_in_place(singular, np.ones(3))
