"""The compiled step OPF on disk (nnems.opf.step_model_cache): read back, it solves the steps
the compilation solves, bit for bit; its key follows every input; a bad file or folder is
reported and compiled around; a job with a compiled model does not import cvxpy."""

from __future__ import annotations

import logging
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest
from paper_microgrid import paper_microgrid

from nnems.opf import step_model_cache
from nnems.opf.highs_model import StepModel, StepModelFileError
from nnems.opf.step import (
    CONSTRAINT_FAMILIES,
    LinearisationPoint,
    OpfSettings,
    StepInputs,
    StepOpf,
    StepSolver,
)
from nnems.opf.step_model_cache import compiled_step_model, step_model_key

MICROGRID = paper_microgrid()
SETTINGS = OpfSettings()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NNEMS_CACHE_DIR", str(tmp_path))
    return tmp_path / "step_opf"


def _steps(n: int = 16) -> list[StepInputs]:
    """Balanced and unequal SoCs (the binaries' patterns), night, full and empty batteries."""
    rng = np.random.default_rng(7)
    steps = []
    for k in range(n):
        soc = np.full(3, 50.0) if k % 2 else 50.0 + rng.uniform(-1.0, 1.0, 3)
        soc = {3: np.full(3, 10.0), 5: np.full(3, 90.0)}.get(k % 7, soc)
        band = 0.99 + 0.001 * rng.integers(0, 20)
        p_pv = rng.uniform(0.0, 0.7, 3) * (k % 5 != 0)
        steps.append(StepInputs(p_pv, float(rng.uniform(0.85, 1.5)), soc, band, band + 0.001))
    return steps


def _compile_in_memory() -> StepModel:
    reference = StepOpf(MICROGRID, SETTINGS, integral=False)
    reference.set_parameters(_steps(1)[0], LinearisationPoint.no_load(MICROGRID.network))
    return StepModel.from_problem(
        reference.problem, reference.par, reference.var, reference.var["charging"]
    )


def _same_model(a: StepModel, b: StepModel) -> bool:
    arrays = ("a_start", "a_index", "b_rows", "charging_cols", "col_lower", "col_upper")
    return (
        all(np.array_equal(getattr(a, k), getattr(b, k)) for k in arrays)
        and all((getattr(a, k) != getattr(b, k)).nnz == 0 for k in ("reduced", "q"))
        and all(getattr(a, k).shape == getattr(b, k).shape for k in ("reduced", "q"))
        and (a.n_col, a.n_row, a.n_eq, a.constant_col, a.theta_size)
        == (b.n_col, b.n_row, b.n_eq, b.constant_col, b.theta_size)
        and (a.parameters, a.parameter_names, dict(a.variables))
        == (b.parameters, b.parameter_names, dict(b.variables))
    )


def test_a_model_read_back_solves_the_steps_as_the_compilation_does(cache):
    compiling = StepSolver(MICROGRID, SETTINGS)  # compiles and writes the model
    assert len(list(cache.glob("*.npz"))) == 1
    reading = StepSolver(MICROGRID, SETTINGS)  # reads it
    assert _same_model(reading.relaxed.model, compiling.relaxed.model)
    assert _same_model(reading.relaxed.model, _compile_in_memory())
    solved_as = set()
    for inputs in _steps():
        a, b = compiling.solve(inputs), reading.solve(inputs)
        solved_as.add(a.solved_as)
        for name in ("f_n", "p_inv", "q_inv", "p_bat", "p_pv", "soc"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert (a.f, a.objective, a.v_min, a.v_max, a.p_loss, a.shed_kw, a.curtail_kw) == (
            b.f, b.objective, b.v_min, b.v_max, b.p_loss, b.shed_kw, b.curtail_kw,
        )  # fmt: skip
    assert solved_as == {"lp_relaxation", "milp_patterns"}  # both paths were exercised


def test_the_model_compiled_in_another_process_is_this_ones(cache):
    # cvxpy numbers its objects per process; the model is kept by name, so a process that
    # made other problems first compiles the same one.
    script = textwrap.dedent(
        """
        import cvxpy as cp
        from paper_microgrid import paper_microgrid
        from nnems.opf.step import OpfSettings, StepSolver
        for _ in range(3):
            cp.Problem(cp.Minimize(cp.sum(cp.Variable(5))), [cp.Variable(5) >= cp.Parameter(5)])
        StepSolver(paper_microgrid(), OpfSettings())
        """
    )
    tests = str(step_model_cache.Path(__file__).parent)
    subprocess.run(
        [sys.executable, "-c", script], check=True, cwd=tests, env=_env_with(cache, tests)
    )
    (written,) = cache.glob("*.npz")
    key = step_model_key(MICROGRID, SETTINGS, CONSTRAINT_FAMILIES)
    assert written.name == f"{key}.npz"
    read = StepModel.from_bytes(written.read_bytes(), key, str(written))
    assert _same_model(read, _compile_in_memory())


def _env_with(cache, tests) -> dict:
    import os

    env = dict(os.environ, NNEMS_CACHE_DIR=str(cache.parent))
    env["PYTHONPATH"] = os.pathsep.join([tests, *sys.path])
    return env


def test_the_key_follows_every_input_of_the_compilation():
    key = step_model_key(MICROGRID, SETTINGS, CONSTRAINT_FAMILIES)
    assert key == step_model_key(paper_microgrid(), OpfSettings(), CONSTRAINT_FAMILIES)
    battery = MICROGRID.battery
    droop = MICROGRID.droop
    others = [
        step_model_key(MICROGRID, replace(SETTINGS, v_max_pu=1.01), CONSTRAINT_FAMILIES),
        step_model_key(MICROGRID, replace(SETTINGS, step_hours=1 / 360000), CONSTRAINT_FAMILIES),
        step_model_key(
            MICROGRID.with_battery(battery.with_capacity(np.array([4000.0, 4500.0, 5000.0]))),
            SETTINGS,
            CONSTRAINT_FAMILIES,
        ),
        step_model_key(
            replace(MICROGRID, droop=replace(droop, m_p=droop.m_p * 1.01)),
            SETTINGS,
            CONSTRAINT_FAMILIES,
        ),
        step_model_key(MICROGRID, SETTINGS, CONSTRAINT_FAMILIES[:-1]),
    ]
    assert len({key, *others}) == len(others) + 1
    with pytest.raises(TypeError, match="no rule for object"):
        step_model_key(MICROGRID, {"unknown": object()}, CONSTRAINT_FAMILIES)


def test_a_damaged_or_foreign_file_is_reported_and_compiled_again(cache, caplog):
    key = step_model_key(MICROGRID, SETTINGS, CONSTRAINT_FAMILIES)
    cache.mkdir(parents=True)
    path = cache / f"{key}.npz"
    path.write_bytes(b"not an archive")
    compiled = []

    def compile_model() -> StepModel:
        compiled.append(1)
        return _compile_in_memory()

    with caplog.at_level(logging.WARNING, logger="nnems.opf.step_model_cache"):
        model = compiled_step_model(MICROGRID, SETTINGS, CONSTRAINT_FAMILIES, compile_model)
    assert compiled == [1] and "not a step model" in caplog.text and str(path) in caplog.text
    assert _same_model(StepModel.from_bytes(path.read_bytes(), key, "here"), model)  # repaired
    # Another key's model under this key's name: refused by the key it records.
    other = step_model_key(MICROGRID, replace(SETTINGS, v_max_pu=1.05), CONSTRAINT_FAMILIES)
    path.write_bytes(model.to_bytes(other))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nnems.opf.step_model_cache"):
        compiled_step_model(MICROGRID, SETTINGS, CONSTRAINT_FAMILIES, compile_model)
    assert compiled == [1, 1] and f"made for key {other}" in caplog.text
    with pytest.raises(StepModelFileError, match="the map's columns are not theta's"):
        StepModel.from_bytes(
            replace(model, theta_size=model.theta_size + 1).to_bytes(key), key, "x"
        )
    # A variable's columns past the LP's end would read a short slice, not fail: refused.
    shifted = dict(model.variables, f_n=(model.n_col - 1, 3, 1))
    with pytest.raises(StepModelFileError, match=r"the columns of \['f_n'\] lie outside the LP"):
        StepModel.from_bytes(replace(model, variables=shifted).to_bytes(key), key, "x")


def test_a_folder_that_cannot_be_written_compiles_in_memory(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a_file"
    blocker.write_text("the cache folder cannot be made below a file")
    monkeypatch.setenv("NNEMS_CACHE_DIR", str(blocker))
    with caplog.at_level(logging.WARNING, logger="nnems.opf.step_model_cache"):
        solver = StepSolver(MICROGRID, SETTINGS)
    assert "is not kept" in caplog.text
    assert solver.solve(_steps(2)[1]).status == "optimal"


def test_a_job_with_a_compiled_model_does_not_import_cvxpy(cache):
    script = textwrap.dedent(
        """
        import sys
        import numpy as np
        from paper_microgrid import paper_microgrid
        from nnems.opf.step import OpfSettings, StepInputs, StepSolver
        solver = StepSolver(paper_microgrid(), OpfSettings())
        result = solver.solve(StepInputs(np.full(3, 0.2), 1.0, np.full(3, 50.0), 0.995, 0.996))
        print(result.status, "cvxpy" in sys.modules)
        """
    )
    tests = str(step_model_cache.Path(__file__).parent)

    def run() -> str:
        return subprocess.run(
            [sys.executable, "-c", script], check=True, cwd=tests, capture_output=True,
            text=True, env=_env_with(cache, tests),
        ).stdout.split()[-2:]  # fmt: skip

    assert run() == ["optimal", "True"]  # compiles: cvxpy is needed
    assert run() == ["optimal", "False"]  # reads the compiled model: cvxpy is not imported
