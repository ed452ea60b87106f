"""The step OPF compiled once and solved by one persistent HiGHS instance.

The formulation is the cvxpy problem of :class:`nnems.opf.step.StepOpf`, the tested reference:
every constraint family is written there once. cvxpy compiles a DPP problem into a map from its
parameters to the LP's data, ``[A | b](theta)`` and ``[c | d](theta)``, linear in the parameter
vector ``theta``. Solving through ``problem.solve`` applies that map and builds a new HiGHS
model at every call, which costs about 15 times HiGHS's own solve on this small LP (31 columns,
91 rows). Here the map is applied with one sparse product per solve and the data are passed to
a HiGHS instance that lives for the whole run, starting from the last solve's basis: the
simplex then needs a few iterations where a cold start needs dozens.

The charge/discharge binaries are not branched on. The LP relaxation is solved first; when its
optimum never charges and discharges one battery at once it is feasible for the MILP at the
MILP's lower bound, hence its optimum (:func:`complementary`). Otherwise every pattern of the
binaries (charge or discharge, per DG: ``2^N_DG`` of them) is one LP with those columns fixed,
and the best is the MILP's optimum: an exact alternative to branch and bound for a handful of
binaries (:meth:`HighsStep.solve_milp_by_patterns`).

This module reads cvxpy's compiled problem (``param_prob`` of ``get_problem_data``:
``reduced_A``, ``q``, ``param_id_to_col``, ``var_id_to_col``), which is cvxpy's parametric
program interface of the pinned version (environment.lock); ``tests/test_opf_highs.py`` holds
its solutions equal to ``problem.solve``'s.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

__all__ = ["HighsSolve", "HighsStep", "complementary"]


@dataclass
class HighsSolve:
    """One solve: cvxpy's status name, the objective with its constant, HiGHS's time [s]."""

    status: str
    objective: float
    run_time_s: float
    lp_solves: int = 1


_STATUS = {
    "kOptimal": "optimal",
    "kInfeasible": "infeasible",
    "kUnboundedOrInfeasible": "infeasible_or_unbounded",
    "kUnbounded": "unbounded",
    "kTimeLimit": "user_limit",
    "kIterationLimit": "user_limit",
}


def complementary(charge: np.ndarray, discharge: np.ndarray, tol_pu: float = 1e-9) -> bool:
    """True when no battery charges and discharges at once (to ``tol_pu``)."""
    return bool((np.minimum(charge, discharge) <= tol_pu).all())


class HighsStep:
    """A :class:`~nnems.opf.step.StepOpf`'s problem on a persistent HiGHS instance.

    Parameters
    ----------
    problem : cvxpy.Problem
        The step problem, DPP, with every parameter set (its structure is compiled once).
    variables : mapping of str to cvxpy.Variable
        The variables whose values the caller reads; they are assigned after each solve, so
        that cvxpy expressions of them (``v_bus``, the losses) evaluate as after
        ``problem.solve``.
    charging : cvxpy.Variable
        The charge/discharge selectors (continuous in ``[0, 1]`` here).
    highs_options : mapping
        HiGHS options (``threads``, ``random_seed``, ``time_limit``, ...).
    """

    def __init__(
        self,
        problem: cp.Problem,
        variables: dict[str, cp.Variable],
        charging: cp.Variable,
        highs_options: dict[str, Any],
    ) -> None:
        import highspy

        data, _, _ = problem.get_problem_data(cp.HIGHS)
        prog = data[cp.settings.PARAM_PROB]
        prog.reduced_A.cache(keep_zeros=False)
        if prog.reduced_A.problem_data_index is None:
            raise ValueError("the step problem has no parametric constraint matrix")
        self._reduced = prog.reduced_A.reduced_mat.tocsr()
        indices, indptr, shape = prog.reduced_A.problem_data_index
        self.n_col = int(prog.x.size)
        self.n_row = int(shape[0])
        n = self.n_col
        self._a_end = int(indptr[n])  # values of A's columns; the last column is b
        self._b_rows = np.asarray(indices[indptr[n] : indptr[n + 1]])
        self._q = prog.q.tocsr()
        # (parameter, first column, size, whether it is a matrix): a vector or a scalar is
        # copied as it is, a matrix in column-major order (cvxpy's).
        self._params = [
            (parameter, col, prog.param_id_to_size[pid], parameter.ndim > 1)
            for pid, col in prog.param_id_to_col.items()
            if (parameter := prog.id_to_param.get(pid)) is not None
        ]
        self._constant_col = prog.param_id_to_col.get(-1, prog.total_param_size)
        self._param_vec = np.zeros(prog.total_param_size + 1)
        self._param_vec[self._constant_col] = 1.0
        self._n_eq = int(data["dims"].zero)
        self._variables = {
            name: (var, prog.var_id_to_col[var.id], var.size) for name, var in variables.items()
        }
        self._charging_cols = prog.var_id_to_col[charging.id] + np.arange(charging.size)
        self._charging_cols_i32 = self._charging_cols.astype(np.int32)  # changeColsBounds'

        self._highs = highspy.Highs()
        self._highs.setOptionValue("output_flag", False)
        options = dict(highs_options)
        # HiGHS's clock runs over every run() of one instance and its time_limit is checked
        # against that total (HiGHS issue 1331), so a persistent instance would hit the limit
        # after that much solving in all and fail every later step. The limit is therefore
        # set per run, on top of the time already counted (_run).
        self._time_limit = float(options.pop("time_limit", self._highs.inf))
        for key, value in options.items():
            self._highs.setOptionValue(key, value)
        inf = self._highs.inf
        lower = data[cp.settings.LOWER_BOUNDS]
        upper = data[cp.settings.UPPER_BOUNDS]
        self._col_lower = np.full(n, -inf) if lower is None else np.asarray(lower, float).copy()
        self._col_upper = np.full(n, inf) if upper is None else np.asarray(upper, float).copy()
        # Binaries in the compiled data are columns bounded to [0, 1] here (the relaxation).
        self._col_lower[self._charging_cols] = np.maximum(self._col_lower[self._charging_cols], 0)
        self._col_upper[self._charging_cols] = np.minimum(self._col_upper[self._charging_cols], 1)
        self._row_lower = np.full(self.n_row, -inf)
        lp = highspy.HighsLp()
        lp.num_col_ = n
        lp.num_row_ = self.n_row
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.asarray(indptr[: n + 1], dtype=np.int32)
        lp.a_matrix_.index_ = np.asarray(indices[: self._a_end], dtype=np.int32)
        self._lp = lp
        # The parameters of the LP HiGHS holds and its objective's constant: the patterns of
        # the binaries change only the selectors' bounds of that LP.
        self._loaded_theta: np.ndarray | None = None
        self._loaded_offset = 0.0
        self._basis = None
        self._highspy = highspy

    # -- the data of the current parameters ---------------------------------------------------

    def _parameter_vector(self) -> np.ndarray:
        vec = self._param_vec
        for parameter, col, size, matrix in self._params:
            value = parameter.value
            vec[col : col + size] = np.ravel(value, order="F") if matrix else value
        return vec

    def _load(self, col_lower: np.ndarray, col_upper: np.ndarray) -> float:
        """Pass the LP of the current parameters; return the objective's constant."""
        theta = self._parameter_vector()
        flat = self._reduced @ theta
        b = np.zeros(self.n_row)
        b[self._b_rows] = flat[self._a_end :]
        cost = self._q @ theta
        lp = self._lp
        # cvxpy's cone form is A x + b in K (zero cone first, then nonnegative): HiGHS's rows
        # are -A x = b and -A x <= b.
        lp.a_matrix_.value_ = -flat[: self._a_end]
        lp.col_cost_ = cost[: self.n_col]
        lp.col_lower_ = col_lower
        lp.col_upper_ = col_upper
        row_lower = self._row_lower
        row_lower[: self._n_eq] = b[: self._n_eq]
        lp.row_lower_ = row_lower
        lp.row_upper_ = b
        self._highs.passModel(lp)
        self._loaded_theta = theta.copy()
        self._loaded_offset = float(cost[self.n_col])
        return self._loaded_offset

    def _limit_this_run(self) -> None:
        """The time limit of the next run alone (see ``__init__``)."""
        self._highs.setOptionValue("time_limit", self._highs.getRunTime() + self._time_limit)

    def _run(self, offset: float) -> tuple[str, float, float, np.ndarray | None]:
        highs = self._highs
        if self._basis is not None:
            highs.setBasis(self._basis)
        self._limit_this_run()
        started = time.perf_counter()
        highs.run()
        run_time = time.perf_counter() - started
        status = _STATUS.get(highs.getModelStatus().name, highs.getModelStatus().name)
        if status != "optimal":
            if self._basis is not None:
                # A warm basis that no longer fits: one cold try before giving up.
                self._basis = None
                highs.clearSolver()
                self._limit_this_run()
                started = time.perf_counter()
                highs.run()
                run_time += time.perf_counter() - started
                status = _STATUS.get(highs.getModelStatus().name, highs.getModelStatus().name)
            if status != "optimal":
                return status, float("nan"), run_time, None
        x = np.asarray(highs.getSolution().col_value)
        self._basis = highs.getBasis()
        return status, float(highs.getObjectiveValue()) + offset, run_time, x

    def _assign(self, x: np.ndarray | None) -> None:
        """Give the variables the solution ``x``, or no value when there is none: a caller
        must never read the last step's solution as this one's."""
        # save_value: what cvxpy's own solution inversion uses; the value setter would check
        # every value against the variable's attributes, ten times the cost of the solve.
        for var, col, size in self._variables.values():
            if x is None:
                var.save_value(None)
            else:
                var.save_value(x[col : col + size] if var.ndim else np.float64(x[col]))

    def forget_basis(self) -> None:
        """Start the next run cold, as a new instance would (the start of a day)."""
        self._basis = None

    # -- solves -------------------------------------------------------------------------------

    def solve_relaxation(self) -> HighsSolve:
        """The LP relaxation at the current parameters; the variables take its solution."""
        offset = self._load(self._col_lower, self._col_upper)
        status, objective, run_time, x = self._run(offset)
        self._assign(x)
        return HighsSolve(status, objective, run_time)

    def solve_milp_by_patterns(self) -> HighsSolve:
        """The MILP's optimum as the best of the ``2^N`` LPs with the selectors fixed.

        Patterns are tried in a fixed order (all charging first); a strictly better objective
        replaces the best, so ties keep the first pattern found. The variables take the best
        pattern's solution.

        The LP of the current parameters is passed to HiGHS once (it is already there after
        :meth:`solve_relaxation` at the same parameters); each pattern then changes only the
        selectors' bounds. Passing the whole LP again for every pattern cost about as much as
        the pattern's solve (0.28 ms against 0.22 ms), and gave the same labels: bit for bit
        over the default month, to 4e-14 kW in one step of the small-battery month (HiGHS's
        own rounding from another starting state).
        """
        n_dg = self._charging_cols.size
        theta = self._parameter_vector()
        if self._loaded_theta is None or not np.array_equal(theta, self._loaded_theta):
            self._load(self._col_lower, self._col_upper)
        offset = self._loaded_offset
        columns = self._charging_cols_i32
        best: tuple[float, np.ndarray] | None = None
        total_time, solves, last_status = 0.0, 0, "infeasible"
        for pattern in itertools.product((1.0, 0.0), repeat=n_dg):
            fixed = np.asarray(pattern)
            self._highs.changeColsBounds(columns.size, columns, fixed, fixed)
            status, objective, run_time, x = self._run(offset)
            total_time += run_time
            solves += 1
            last_status = status
            if x is not None and (best is None or objective < best[0]):
                best = (objective, x)
        if best is None:
            self._assign(None)
            return HighsSolve(last_status, float("nan"), total_time, solves)
        self._assign(best[1])
        return HighsSolve("optimal", best[0], total_time, solves)
