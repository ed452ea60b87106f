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

What HiGHS needs of the compiled problem is kept as :class:`StepModel`: the map's matrices and
the columns of every parameter and variable, by name. It is plain numpy and scipy, written to a
file once (:mod:`nnems.opf.step_model_cache`), so that a job whose problem was compiled before
needs neither cvxpy's import nor its compilation (about half a second of an OPF job's start);
the numbers HiGHS receives are the same.
"""

from __future__ import annotations

import io
import itertools
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["HighsSolve", "HighsStep", "StepModel", "StepModelFileError", "complementary"]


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


class StepModelFileError(ValueError):
    """A step-model file that cannot be read as one; the message names the file and why."""


@dataclass(frozen=True, eq=False)
class StepModel:
    """The LP of a DPP step problem as HiGHS takes it: ``[A | b](theta)``, ``[c | d](theta)``.

    Attributes
    ----------
    reduced : scipy.sparse.csr_matrix
        The non-zeros of ``A``'s columns, then ``b``'s, as rows; times ``theta`` they are the
        values (cvxpy's ``reduced_A``).
    a_start, a_index : numpy.ndarray of int32
        ``A``'s column starts and row indices (column-wise), the pattern of those values.
    b_rows : numpy.ndarray
        The rows of ``b``'s non-zeros.
    q : scipy.sparse.csr_matrix
        ``[c | d] = q theta``: the costs of the columns, then the objective's constant.
    n_col, n_row, n_eq : int
        Columns, rows, and the equality rows among them (first).
    parameters : tuple of (str, int, int, bool)
        Each parameter in ``theta`` by name: its first position, size, and whether it is a
        matrix (copied in column-major order).
    parameter_names : tuple of str
        Every parameter of the problem, also those that the compiled LP does not use.
    constant_col, theta_size : int
        The position of ``theta``'s constant 1, and ``theta``'s length.
    variables : mapping of str to (int, int, int)
        Each variable by name: its first column, size and number of dimensions.
    charging_cols : numpy.ndarray
        The charge/discharge selectors' columns.
    col_lower, col_upper : numpy.ndarray
        The columns' bounds (the selectors' within [0, 1]).
    """

    reduced: sp.csr_matrix
    a_start: np.ndarray
    a_index: np.ndarray
    b_rows: np.ndarray
    q: sp.csr_matrix
    n_col: int
    n_row: int
    n_eq: int
    parameters: tuple[tuple[str, int, int, bool], ...]
    parameter_names: tuple[str, ...]
    constant_col: int
    theta_size: int
    variables: Mapping[str, tuple[int, int, int]]
    charging_cols: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray

    @classmethod
    def from_problem(
        cls,
        problem: Any,
        parameters: Mapping[str, Any],
        variables: Mapping[str, Any],
        charging: Any,
    ) -> StepModel:
        """Compile a cvxpy problem (DPP, its parameters' values set) for HiGHS.

        ``parameters`` and ``variables`` map names to the problem's cvxpy parameters and
        variables; ``charging`` is the selectors' variable.
        """
        import cvxpy as cp

        data, _, _ = problem.get_problem_data(cp.HIGHS)
        prog = data[cp.settings.PARAM_PROB]
        prog.reduced_A.cache(keep_zeros=False)
        if prog.reduced_A.problem_data_index is None:
            raise ValueError("the step problem has no parametric constraint matrix")
        indices, indptr, shape = prog.reduced_A.problem_data_index
        n = int(prog.x.size)
        a_end = int(indptr[n])  # values of A's columns; the last column is b
        name_of = {param.id: name for name, param in parameters.items()}
        in_theta = []
        for pid, col in prog.param_id_to_col.items():
            parameter = prog.id_to_param.get(pid)
            if parameter is None:
                continue  # the constant's column
            if parameter.id not in name_of:
                raise ValueError(
                    f"the problem has a parameter {parameter.name()} not given by name"
                )
            in_theta.append(
                (
                    name_of[parameter.id],
                    int(col),
                    int(prog.param_id_to_size[pid]),
                    parameter.ndim > 1,
                )
            )
        inf = np.inf
        lower = data[cp.settings.LOWER_BOUNDS]
        upper = data[cp.settings.UPPER_BOUNDS]
        col_lower = np.full(n, -inf) if lower is None else np.asarray(lower, float).copy()
        col_upper = np.full(n, inf) if upper is None else np.asarray(upper, float).copy()
        charging_cols = prog.var_id_to_col[charging.id] + np.arange(charging.size)
        # Binaries in the compiled data are columns bounded to [0, 1] here (the relaxation).
        col_lower[charging_cols] = np.maximum(col_lower[charging_cols], 0)
        col_upper[charging_cols] = np.minimum(col_upper[charging_cols], 1)
        return cls(
            reduced=prog.reduced_A.reduced_mat.tocsr(),
            a_start=np.asarray(indptr[: n + 1], dtype=np.int32),
            a_index=np.asarray(indices[:a_end], dtype=np.int32),
            b_rows=np.asarray(indices[indptr[n] : indptr[n + 1]]),
            q=prog.q.tocsr(),
            n_col=n,
            n_row=int(shape[0]),
            n_eq=int(data["dims"].zero),
            parameters=tuple(in_theta),
            parameter_names=tuple(parameters),
            constant_col=int(prog.param_id_to_col.get(-1, prog.total_param_size)),
            theta_size=int(prog.total_param_size) + 1,
            variables={
                name: (int(prog.var_id_to_col[var.id]), int(var.size), int(var.ndim))
                for name, var in variables.items()
            },
            charging_cols=np.asarray(charging_cols),
            col_lower=col_lower,
            col_upper=col_upper,
        )

    # -- as a file ---------------------------------------------------------------------------

    _ARRAYS = ("a_start", "a_index", "b_rows", "charging_cols", "col_lower", "col_upper")
    _SIZES = ("n_col", "n_row", "n_eq", "constant_col", "theta_size")

    def to_bytes(self, key: str) -> bytes:
        """The model as an ``.npz`` archive that records ``key`` (its cache key)."""
        meta = {
            "key": key,
            "parameters": [list(entry) for entry in self.parameters],
            "parameter_names": list(self.parameter_names),
            "variables": {name: list(cols) for name, cols in self.variables.items()},
            **{name: getattr(self, name) for name in self._SIZES},
        }
        arrays = {name: getattr(self, name) for name in self._ARRAYS}
        for name in ("reduced", "q"):
            matrix = getattr(self, name)
            arrays |= {
                f"{name}_data": matrix.data,
                f"{name}_indices": matrix.indices,
                f"{name}_indptr": matrix.indptr,
                f"{name}_shape": np.asarray(matrix.shape),
            }
        buffer = io.BytesIO()
        np.savez(buffer, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, raw: bytes, key: str, source: str) -> StepModel:
        """The model of :meth:`to_bytes`'s archive.

        Raises
        ------
        StepModelFileError
            The archive is unreadable, incomplete or inconsistent, or records another key;
            the message names ``source``.
        """
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
            meta = json.loads(arrays.pop("meta").tobytes().decode())
            if meta["key"] != key:
                raise StepModelFileError(f"{source}: made for key {meta['key']}, not {key}")
            matrices = {
                name: sp.csr_matrix(
                    (arrays[f"{name}_data"], arrays[f"{name}_indices"], arrays[f"{name}_indptr"]),
                    shape=tuple(int(x) for x in arrays[f"{name}_shape"]),
                )
                for name in ("reduced", "q")
            }
            model = cls(
                **matrices,
                **{name: arrays[name] for name in cls._ARRAYS},
                **{name: int(meta[name]) for name in cls._SIZES},
                parameters=tuple(
                    (str(n), int(c), int(z), bool(m)) for n, c, z, m in meta["parameters"]
                ),
                parameter_names=tuple(str(n) for n in meta["parameter_names"]),
                variables={str(n): tuple(int(x) for x in v) for n, v in meta["variables"].items()},
            )
        except StepModelFileError:
            raise
        except Exception as error:  # noqa: BLE001 - any failure to parse is a bad file
            raise StepModelFileError(
                f"{source}: not a step model ({type(error).__name__}: {error})"
            ) from error
        try:
            model.check()
        except StepModelFileError as error:
            raise StepModelFileError(f"{source}: {error}") from None
        return model

    def check(self) -> None:
        """Raise :class:`StepModelFileError` where the parts do not fit together."""
        problems = []
        if self.a_start.shape != (self.n_col + 1,) or int(self.a_start[-1]) != self.a_index.size:
            problems.append("A's column starts do not fit its row indices")
        if self.reduced.shape[0] != self.a_index.size + self.b_rows.size:
            problems.append("the map's rows are not A's and b's non-zeros")
        if self.reduced.shape[1] != self.theta_size or self.q.shape != (
            self.n_col + 1,
            self.theta_size,
        ):
            problems.append("the map's columns are not theta's")
        if self.col_lower.shape != (self.n_col,) or self.col_upper.shape != (self.n_col,):
            problems.append("the bounds are not one per column")
        unknown = {name for name, *_ in self.parameters} - set(self.parameter_names)
        if unknown:
            problems.append(f"theta holds unnamed parameters {sorted(unknown)}")
        # A slice past the end would be silently short: every range must lie inside.
        outside = [
            name
            for name, col, size, _ in self.parameters
            if not (0 <= col and col + size <= self.theta_size and size > 0)
        ] + [
            name
            for name, (col, size, _) in self.variables.items()
            if not (0 <= col and col + size <= self.n_col and size > 0)
        ]
        if outside:
            problems.append(f"the columns of {sorted(outside)} lie outside the LP")
        if not 0 <= self.constant_col < self.theta_size:
            problems.append("theta's constant lies outside theta")
        if (
            self.charging_cols.size == 0
            or not ((self.charging_cols >= 0) & (self.charging_cols < self.n_col)).all()
        ):
            problems.append("the selectors' columns lie outside the LP")
        if problems:
            raise StepModelFileError("; ".join(problems))


class HighsStep:
    """A compiled step problem (:class:`StepModel`) on a persistent HiGHS instance.

    Parameters
    ----------
    model : StepModel
        The LP of the step problem.
    parameters : mapping of str to object
        Every parameter by name, each with a ``value`` (a float array in the parameter's
        shape) that is read at each solve.
    variables : mapping of str to object
        The variables the caller reads, by name, each with a ``value`` that is written after
        each solve (None where there is no solution).
    highs_options : mapping
        HiGHS options (``threads``, ``random_seed``, ``time_limit``, ...).
    """

    def __init__(
        self,
        model: StepModel,
        parameters: Mapping[str, Any],
        variables: Mapping[str, Any],
        highs_options: Mapping[str, Any],
    ) -> None:
        import highspy

        self.model = model
        self.n_col, self.n_row = model.n_col, model.n_row
        self._reduced, self._q = model.reduced, model.q
        self._a_end = int(model.a_index.size)
        self._b_rows = model.b_rows
        missing = [name for name, *_ in model.parameters if name not in parameters]
        if missing:
            raise ValueError(f"the step model's parameters {missing} have no values given")
        # (holder, first position, size, whether it is a matrix): a vector or a scalar is
        # copied as it is, a matrix in column-major order (cvxpy's).
        self._params = [
            (parameters[name], col, size, matrix) for name, col, size, matrix in model.parameters
        ]
        self._constant_col = model.constant_col
        self._param_vec = np.zeros(model.theta_size)
        self._param_vec[self._constant_col] = 1.0
        self._n_eq = model.n_eq
        unknown = [name for name in variables if name not in model.variables]
        if unknown:
            raise ValueError(f"the step model has no variables {unknown}")
        self._variables = {
            name: (holder, *model.variables[name]) for name, holder in variables.items()
        }
        self._charging_cols = model.charging_cols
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
        if inf != np.inf:
            # The model writes an unbounded column as numpy's infinity, HiGHS's own.
            raise RuntimeError(f"this HiGHS takes {inf} as infinity, not IEEE infinity")
        self._col_lower = model.col_lower.copy()
        self._col_upper = model.col_upper.copy()
        self._row_lower = np.full(self.n_row, -inf)
        lp = highspy.HighsLp()
        lp.num_col_ = self.n_col
        lp.num_row_ = self.n_row
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = model.a_start
        lp.a_matrix_.index_ = model.a_index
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
        for holder, col, size, matrix in self._params:
            value = holder.value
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
        for holder, col, size, ndim in self._variables.values():
            if x is None:
                holder.value = None
            else:
                holder.value = x[col : col + size] if ndim else np.float64(x[col])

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
