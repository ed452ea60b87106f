"""The compiled step on a persistent HiGHS instance equals cvxpy's solve of the same problem."""

from __future__ import annotations

import numpy as np
import pytest
from paper_microgrid import paper_microgrid

from nnems.opf.step import OpfSettings, StepInputs, StepSolver

MICROGRID = paper_microgrid()


def _steps(n: int, seed: int = 0) -> list[StepInputs]:
    """Steps of every kind: balanced and unequal SoCs (the MILP's), night, an empty and a full
    battery (shedding and curtailment), several bands."""
    rng = np.random.default_rng(seed)
    steps = []
    for k in range(n):
        p_pv = rng.uniform(0.0, 0.7, 3) * (k % 5 != 0)
        soc = np.full(3, 50.0) if k % 2 else 50.0 + rng.uniform(-1.0, 1.0, 3)
        if k % 7 == 3:
            soc = np.full(3, 10.0)
        if k % 7 == 5:
            soc = np.full(3, 90.0)
        band = 0.99 + 0.001 * rng.integers(0, 20)
        steps.append(StepInputs(p_pv, float(rng.uniform(0.85, 1.5)), soc, band, band + 0.001))
    return steps


@pytest.fixture(scope="module")
def both() -> tuple[list, list]:
    fast = StepSolver(MICROGRID, OpfSettings(backend="highs"))
    reference = StepSolver(MICROGRID, OpfSettings(backend="cvxpy"))
    steps = _steps(28)
    return [fast.solve(s) for s in steps], [reference.solve(s) for s in steps]


def test_the_persistent_highs_instance_gives_cvxpys_labels(both):
    fast, reference = both
    for a, b in zip(fast, reference, strict=True):
        assert a.f_n == pytest.approx(b.f_n, abs=1e-10)
        assert a.p_inv == pytest.approx(b.p_inv, abs=1e-6)
        assert a.soc == pytest.approx(b.soc, abs=1e-8)
        assert a.curtail_kw == pytest.approx(b.curtail_kw, abs=1e-6)
        assert a.shed_kw == pytest.approx(b.shed_kw, abs=1e-6)
        assert a.objective == pytest.approx(b.objective, abs=1e-6)


def test_the_binaries_patterns_reach_the_milps_optimum(both):
    """Where the relaxation charges and discharges a battery at once, the best of the 2^N
    patterns is branch and bound's optimum: the same objective, a complementary solution."""
    fast, reference = both
    milp = [(a, b) for a, b in zip(fast, reference, strict=True) if b.solved_as == "milp"]
    assert len(milp) >= 5  # the steps above do exercise it
    for a, b in milp:
        assert a.solved_as == "milp_patterns"
        assert a.objective == pytest.approx(b.objective, abs=1e-6)
        charge, discharge = np.clip(-a.p_bat, 0, None), np.clip(a.p_bat, 0, None)
        assert np.all(np.minimum(charge, discharge) <= 1e-9)


def test_the_patterns_load_the_lp_of_the_current_parameters_when_it_is_not_there():
    """The patterns change only the selectors' bounds of the LP HiGHS holds; called without
    the relaxation at the same parameters, they pass the current parameters' LP first."""
    from nnems.opf.highs_model import HighsStep
    from nnems.opf.step import LinearisationPoint

    lin = LinearisationPoint.no_load(MICROGRID.network)
    first, second = _steps(2, seed=4)  # unequal SoCs, then equal: different optima

    def patterns(*, after: StepInputs | None) -> float:
        opf = StepSolver(MICROGRID, OpfSettings(backend="highs")).relaxed
        highs = HighsStep(opf.model, opf.par, opf.var, {"threads": 1})
        if after is not None:
            opf.set_parameters(after, lin)
            highs.solve_relaxation()  # HiGHS now holds that step's LP
        opf.set_parameters(second, lin)
        return highs.solve_milp_by_patterns().objective

    fresh = patterns(after=None)
    assert patterns(after=first) == fresh
    assert patterns(after=second) == fresh  # the LP already there is used as it is
    opf = StepSolver(MICROGRID, OpfSettings(backend="cvxpy")).opf  # the MILP, by cvxpy
    opf.set_parameters(second, lin)
    opf.solve_milp()
    assert fresh == pytest.approx(opf.problem.value, abs=1e-6)


def test_a_warm_start_does_not_change_the_label():
    """The same step solved cold and after other steps (from their bases) agrees."""
    steps = _steps(12, seed=1)
    warm = StepSolver(MICROGRID, OpfSettings(backend="highs"))
    for step in steps[:-1]:
        warm.solve(step)
    cold = StepSolver(MICROGRID, OpfSettings(backend="highs")).solve(steps[-1])
    assert warm.solve(steps[-1]).f_n == pytest.approx(cold.f_n, abs=1e-10)


def _with_time_limit(seconds: float) -> OpfSettings:
    options = {**OpfSettings().highs_options, "time_limit": seconds}
    return OpfSettings(backend="highs", highs_options=options)


def test_the_time_limit_is_per_step_not_over_the_instances_life():
    # HiGHS counts its run time over every run() of one instance; without the per-run limit
    # the steps after 0.2 s of solving in all would all stop at the limit.
    solver = StepSolver(MICROGRID, _with_time_limit(0.2))
    steps = _steps(14) * 12
    results = [solver.solve(step) for step in steps]
    assert all(r.status == "optimal" for r in results)
    assert solver._highs._highs.getRunTime() > 0.2  # the instance did solve beyond it


def test_a_step_without_a_solution_is_refused_not_given_the_last_ones():
    from nnems.opf.step import OpfSolverFailure

    solver = StepSolver(MICROGRID, _with_time_limit(10.0))
    first, second = _steps(2)
    assert solver.solve(first).status == "optimal"
    solver._highs._time_limit = 0.0  # every later run stops before it has a solution
    with pytest.raises(OpfSolverFailure, match="without a solution"):
        solver.solve(second)
