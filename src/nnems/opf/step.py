"""The MILP optimal power flow of the droop-controlled PV-battery microgrid, one 5-minute step.

The OPF chooses the no-load frequency set-points ``f_n`` of the grid-forming inverters so
that the batteries' states of charge stay equal (Gupta & Amin, section "OPF formulation";
docs/model/opf.md). One problem is compiled once in cvxpy with parameters (DPP) and
re-solved by HiGHS for every step; a step's SoC is the next step's start.

The network model is linear: LinDistFlow-style line flows and voltage drops on the radial
feeder, with the line losses as a first-order Taylor expansion. The expansion point is an
exact droop power flow (:mod:`nnems.grid.powerflow`); after each solve (the LP relaxation where
its optimum is feasible for the MILP, which makes it the MILP's optimum; the MILP otherwise)
the label's ``f_n`` is re-solved exactly and, while the linear model and the exact solution
disagree by more than the configured tolerances, the linearisation is moved to the exact
point and the step solved again (successive linear programming). At the fixed point the
linear model is exact at the label, which is what makes every label physically consistent.

Every constraint family has its own ``define_<family>_constraints`` function with its
equation in the docstring. Variables and equations are in per unit on S_base, SoC in %.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Any

import numpy as np

from nnems.grid.microgrid import Microgrid
from nnems.grid.network import Network, downstream_buses, path_lines
from nnems.grid.powerflow import (
    DroopSolution,
    LoadModel,
    PowerFlowDidNotConverge,
)
from nnems.opf.highs_model import HighsStep, StepModel, complementary

logger = logging.getLogger(__name__)


class _Cvxpy:
    """cvxpy, imported at its first use (``cp.Parameter`` and the like below).

    The HiGHS backend takes its step model from the compiled cache
    (:mod:`nnems.opf.step_model_cache`) and never builds the cvxpy problem, so a job that
    solves steps that were compiled before does not pay cvxpy's import and compilation, about
    half a second of an OPF job's start (0.5-0.6 s measured). The cvxpy backend, the
    compilation and the infeasibility diagnosis import it as before.
    """

    def __getattr__(self, name: str) -> Any:
        import cvxpy

        return getattr(cvxpy, name)


cp = _Cvxpy()

CONSTRAINT_FAMILIES = (
    "droop",
    "dc_link",
    "battery",
    "soc_balance",
    "power_balance",
    "voltage_limits",
    "frequency_limits",
    "fn_band",
    "power_sharing",
    "loss_limit",
)


class OpfInfeasible(RuntimeError):
    """A step has no solution even with the curtailment and shedding slacks."""


class OpfSolverFailure(RuntimeError):
    """HiGHS failed on a step (error, time limit without a solution, unknown status)."""


# --- settings -----------------------------------------------------------------------------


@dataclass(frozen=True)
class OpfSettings:
    """Limits, battery data, penalties and solver options of the step OPF.

    Attributes are in the units of their names; ``from_config`` reads a scenario config.
    """

    f_min_pu: float = 0.98
    f_max_pu: float = 1.02
    v_min_pu: float = 0.95
    v_max_pu: float = 1.0
    sharing_error_max_pct: float = 60.0
    loss_max_frac_rated_load: float = 0.10
    dsoc_max_pct: float = 10.0
    step_hours: float = 5.0 / 60.0
    curtailment_penalty_per_kw: float = 1.0
    shedding_penalty_per_kw: float = 100.0
    soc_limit_excess_penalty_per_pct: float = 100.0
    sharing_excess_penalty_per_kw: float = 10.0
    tie_break: str = "band_centre"
    tie_break_weight: float = 1.0e-3
    linearisation_max_iterations: int = 6
    linearisation_tol_f_pu: float = 1.0e-8
    linearisation_tol_p_kw: float = 1.0e-4
    highs_options: Mapping[str, Any] = field(
        default_factory=lambda: {
            "threads": 1,
            "random_seed": 0,
            "mip_rel_gap": 1.0e-6,
            "mip_abs_gap": 1.0e-9,
            "time_limit": 10.0,
        }
    )
    mip_gap_tolerance: float = 1.0e-6
    backend: str = "highs"

    @classmethod
    def from_config(cls, config: Mapping[str, Any], threads: int = 1) -> OpfSettings:
        """Settings from a scenario's configuration (sections ``opf``, ``period`` and the
        pairwise SoC limit ``battery.dsoc_max_pct``; the batteries themselves are the
        microgrid's, :class:`nnems.grid.battery.Battery`)."""
        battery, opf = config["battery"], config["opf"]
        solver = opf["solver"]
        return cls(
            f_min_pu=opf["f_min_pu"],
            f_max_pu=opf["f_max_pu"],
            v_min_pu=opf["v_min_pu"],
            v_max_pu=opf["v_max_pu"],
            sharing_error_max_pct=opf["sharing_error_max_pct"],
            loss_max_frac_rated_load=opf["loss_max_frac_rated_load"],
            dsoc_max_pct=battery["dsoc_max_pct"],
            step_hours=config["period"]["step_minutes"] / 60.0,
            curtailment_penalty_per_kw=opf["penalties"]["curtailment_per_kw"],
            shedding_penalty_per_kw=opf["penalties"]["shedding_per_kw"],
            soc_limit_excess_penalty_per_pct=opf["penalties"]["soc_limit_excess_per_pct"],
            sharing_excess_penalty_per_kw=opf["penalties"]["sharing_excess_per_kw"],
            tie_break=opf["tie_break"]["kind"],
            tie_break_weight=opf["tie_break"]["weight"],
            linearisation_max_iterations=opf["linearisation"]["max_iterations"],
            linearisation_tol_f_pu=opf["linearisation"]["tol_f_pu"],
            linearisation_tol_p_kw=opf["linearisation"]["tol_p_kw"],
            highs_options={
                "threads": int(threads),
                "random_seed": solver["random_seed"],
                "mip_rel_gap": solver["mip_rel_gap"],
                "mip_abs_gap": solver["mip_abs_gap"],
                "time_limit": solver["time_limit_s"],
            },
            mip_gap_tolerance=solver["mip_rel_gap"],
            backend=solver["backend"],
        )


class _UncheckedParameter:
    """Writes a cvxpy Parameter's (or a compiled model's :class:`_Value`'s) value without
    cvxpy's checks of shape and sign at every
    assignment, which cost more than HiGHS's solve of the step; ``set_parameters`` builds
    every value in its parameter's shape, and its signs from positive impedances, voltages and
    loads."""

    __slots__ = ("_parameter",)

    def __init__(self, parameter: cp.Parameter | _Value) -> None:
        self._parameter = parameter

    @property
    def value(self) -> Any:
        return self._parameter.value

    @value.setter
    def value(self, value: Any) -> None:
        self._parameter.save_value(np.asarray(value, dtype=float))


class _Value:
    """A parameter's or a variable's value in a compiled step model (no cvxpy object); it
    takes ``save_value`` as a cvxpy leaf does, so :class:`_UncheckedParameter` writes both."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value: Any = None

    def save_value(self, value: Any) -> None:
        self.value = value


def _neutral_inputs(microgrid: Microgrid) -> StepInputs:
    """A step to give the parameters values with before the compilation, which needs values
    but does not depend on them: no PV, rated load, mid SoC, a band around 1 p.u."""
    n_dg = microgrid.n_dg
    return StepInputs(np.zeros(n_dg), 1.0, np.full(n_dg, 50.0), 0.995, 1.005)


def _scalar_if_equal(values: np.ndarray) -> float | np.ndarray:
    """One float when every DG's value is the same, else the per-DG array."""
    values = np.asarray(values, dtype=float)
    return float(values[0]) if np.all(values == values[0]) else values


def _scaled(coefficient: float | np.ndarray, expression: cp.Expression) -> cp.Expression:
    """``coefficient * expression``, elementwise for a per-DG array of coefficients."""
    if np.ndim(coefficient) == 0:
        return coefficient * expression
    return cp.multiply(coefficient, expression)


# --- the linearisation point ------------------------------------------------------------


@dataclass(frozen=True)
class LinearisationPoint:
    """Line flows, voltages and losses of an exact solution, where the linear model is exact."""

    f: float
    v: np.ndarray  # bus voltages [p.u.]
    p_send: np.ndarray  # sending-end line flows [p.u.]
    q_send: np.ndarray
    p_loss_line: np.ndarray  # r |I|^2 per line [p.u.]
    q_loss_line: np.ndarray  # x f |I|^2 per line [p.u.]
    load_factor_p: np.ndarray  # V^a_p (1 + k_pf (f - 1)) per bus [-]
    load_factor_q: np.ndarray

    @classmethod
    def no_load(cls, net: Network) -> LinearisationPoint:
        """The unloaded network (V = 1, no flows, no losses): the expansion point of last
        resort, where shedding every load is feasible in the linear model too."""
        zeros_line, ones_bus = np.zeros(net.n_line), np.ones(net.n_bus)
        return cls(
            1.0, ones_bus, zeros_line, zeros_line, zeros_line, zeros_line, ones_bus, ones_bus
        )

    @classmethod
    def from_solution(
        cls, net: Network, solution: DroopSolution, load_model: LoadModel
    ) -> LinearisationPoint:
        """Evaluate the line quantities of an exact droop power-flow solution."""
        a, b = net.from_bus, net.to_bus
        voltage = solution.v * np.exp(1j * solution.theta)
        z = net.r_pu + 1j * net.x_pu * solution.f
        current = (voltage[a] - voltage[b]) / z
        s_send = voltage[a] * np.conj(current)
        i2 = np.abs(current) ** 2
        return cls(
            f=float(solution.f),
            v=np.array(solution.v),
            p_send=s_send.real,
            q_send=s_send.imag,
            p_loss_line=net.r_pu * i2,
            q_loss_line=net.x_pu * solution.f * i2,
            load_factor_p=solution.v**load_model.a_p * (1 + load_model.k_pf * (solution.f - 1)),
            load_factor_q=solution.v**load_model.a_q * (1 + load_model.k_qf * (solution.f - 1)),
        )


# --- the linear network model's derived quantities ------------------------------------------


class _ValuesOf:
    """``terms[name].value`` as ``values[name]``: the step's variables and parameters read as
    the numbers they hold, for the functions that also build them as expressions."""

    __slots__ = ("_terms",)

    def __init__(self, terms: Mapping[str, Any]) -> None:
        self._terms = terms

    def __getitem__(self, name: str) -> Any:
        return self._terms[name].value


def _linear_bus_voltages(
    terms: Mapping[str, Any] | _ValuesOf, path: np.ndarray, below_dg: np.ndarray, multiply: Any
) -> Any:
    """Bus voltages of the linear feeder model [p.u.]: the root's minus the drops on each
    bus's path, a line's drop exact at the expansion point (``set_parameters``).

    ``terms`` maps names to the step's cvxpy variables and parameters (with
    ``multiply=cp.multiply``: the expression the problem is built with) or to their values
    (:class:`_ValuesOf`, ``np.multiply``: the label's voltages); one function, so both are the
    same operations in the same order.
    """
    drop = (
        terms["drop_load"] * terms["served"]
        - multiply(terms["alpha"], below_dg @ terms["p_inv"])
        - multiply(terms["beta"], below_dg @ terms["q_inv"])
        + terms["drop_const"]
    )
    return terms["v_root"] - path @ drop


def _linear_losses(terms: Mapping[str, Any] | _ValuesOf, kind: str) -> Any:
    """The feeder's active (``kind="p"``) or reactive (``"q"``) losses [p.u.], first-order in
    the served share and the inverters' powers; ``terms`` as for :func:`_linear_bus_voltages`."""
    return (
        terms[f"loss_{kind}_served"] * terms["served"]
        + terms[f"loss_{kind}_wp"] @ terms["p_inv"]
        + terms[f"loss_{kind}_wq"] @ terms["q_inv"]
        + terms[f"loss_{kind}_const"]
    )


# --- the step problem ------------------------------------------------------------------------


@dataclass
class StepInputs:
    """What changes from one step to the next."""

    p_pv_avail: np.ndarray  # per DG [p.u.]
    load_pu: float  # profile value [-]
    soc_prev: np.ndarray  # per DG [%]
    fn_lower: float  # band [p.u.]
    fn_upper: float


@dataclass
class StepResult:
    """One solved step: the MILP's decision and its exact re-solve."""

    status: str
    f: float
    f_n: np.ndarray
    p_inv: np.ndarray
    q_inv: np.ndarray
    p_bat: np.ndarray
    p_pv: np.ndarray
    soc: np.ndarray
    p_loss: float
    v_min: float
    v_max: float
    curtail_kw: float
    shed_kw: float  # nominal load not served [kW]
    served: float  # served share of every load [-]
    dsoc_excess_pct: float  # largest excess of a pairwise SoC difference over its limit [%]
    sharing_excess_kw: float  # total excess of the sharing errors over their limit [kW]
    mip_gap: float
    solve_time_s: float
    objective: float
    lin_iterations: int
    lin_converged: bool
    solved_as: str  # "lp_relaxation" (its optimum was MILP-feasible) or "milp"
    exact: DroopSolution


class StepOpf:
    """The step OPF compiled once: set the parameters, solve, read the variables.

    Parameters
    ----------
    microgrid : Microgrid
        The network (radial, DGs on ``network.dg_bus``), droop, batteries, ratings and load
        model (the loads are linearised at each iterate).
    settings : OpfSettings
        Limits, penalties, step length, solver options.
    families : sequence of str
        Constraint families to include (all by default; the infeasibility diagnosis drops
        one at a time).
    integral : bool
        Keep the charge/discharge binaries (the MILP); False builds its LP relaxation.
    """

    def __init__(
        self,
        microgrid: Microgrid,
        settings: OpfSettings,
        families: Sequence[str] = CONSTRAINT_FAMILIES,
        integral: bool = True,
        build: bool = True,
    ) -> None:
        unknown = set(families) - set(CONSTRAINT_FAMILIES)
        if unknown:
            raise ValueError(f"unknown constraint families: {sorted(unknown)}")
        net = microgrid.network
        self.microgrid, self.settings = microgrid, settings
        self.net, self.droop, self.load_model = net, microgrid.droop, microgrid.load_model
        self.battery = microgrid.battery
        self.families = tuple(families)
        self.integral = integral
        n_bus, n_line, n_dg = net.n_bus, net.n_line, net.n_dg
        self.s_base = net.s_base_kva

        # Static topology: D[l, k] = 1 if bus k lies below line l; D_lines[l, m] = 1 if line m
        # lies below line l (itself included); path[k, l] = 1 if line l is on bus k's path.
        below = downstream_buses(net)
        self.D = np.zeros((n_line, n_bus))
        for line, child in enumerate(net.to_bus):
            self.D[line, below[int(child)]] = 1.0
        self.D_lines = self.D[:, net.to_bus]
        self.path = np.zeros((n_bus, n_line))
        for bus, lines in enumerate(path_lines(net)):
            self.path[bus, lines] = 1.0
        self.G = np.zeros((n_bus, n_dg))
        self.G[net.dg_bus, np.arange(n_dg)] = 1.0
        self.below_dg = self.D @ self.G  # (n_line, n_dg): 1 if DG j feeds in below line l
        self.v_n = np.broadcast_to(np.asarray(self.droop.v_n, dtype=float), (n_dg,)).copy()
        # Per-DG coefficients, kept scalar where the DGs are alike: the paper's equations as
        # the paper writes them (and the same floating-point problem as before N DGs).
        soc_per_pu = self.battery.soc_per_cell_power(settings.step_hours, self.s_base)
        self.soc_per_pu = _scalar_if_equal(soc_per_pu)  # SoC change [%] per p.u. over a step
        self.p_bat_max_pu = _scalar_if_equal(self.battery.p_max_kw / self.s_base)
        self.m_p = self.droop.m_p if self.droop.equal_slopes else self.droop.m_p_per_dg(n_dg)
        self.n_q = self.droop.n_q if self.droop.equal_slopes else self.droop.n_q_per_dg(n_dg)
        # Each DG's share of the total in proportion to its rating (1 / N_DG when equal).
        self.rated_share = (
            None if microgrid.equal_ratings else microgrid.rating_kva / microgrid.rating_kva.sum()
        )
        #: The compiled LP (:class:`~nnems.opf.highs_model.StepModel`) of a step model made by
        #: :meth:`for_highs`; None for a cvxpy problem.
        self.model: StepModel | None = None
        if build:
            self._build()

    @classmethod
    def for_highs(cls, microgrid: Microgrid, settings: OpfSettings) -> StepOpf:
        """The LP relaxation for the HiGHS backend, from its compiled model.

        The compiled model comes from the cache (:func:`nnems.opf.step_model_cache.
        compiled_step_model`), which compiles the cvxpy problem only where no model was
        compiled for these inputs. Its parameters and variables are value holders
        (``par[name].value``, ``var[name].value``, as on the cvxpy problem); there is no
        ``problem`` and no ``expr``: :meth:`v_bus_value` and :meth:`p_loss_value` evaluate the
        same expressions in numpy.
        """
        from nnems.opf.step_model_cache import compiled_step_model

        opf = cls(microgrid, settings, integral=False, build=False)

        def compile_now() -> StepModel:
            reference = cls(microgrid, settings, integral=False)
            # get_problem_data applies the parameters: any values do, the compiled map does
            # not depend on them.
            reference.set_parameters(
                _neutral_inputs(microgrid), LinearisationPoint.no_load(opf.net)
            )
            return StepModel.from_problem(
                reference.problem, reference.par, reference.var, reference.var["charging"]
            )

        opf.model = compiled_step_model(microgrid, settings, opf.families, compile_now)
        opf.par = {name: _Value() for name in opf.model.parameter_names}
        opf.var = {name: _Value() for name in opf.model.variables}
        opf._terms = {**opf.par, **opf.var}
        opf._unchecked = {name: _UncheckedParameter(holder) for name, holder in opf.par.items()}
        return opf

    # .. variables and parameters ..

    def _build(self) -> None:
        n_line, n_dg = self.net.n_line, self.net.n_dg
        p = {
            "p_pv_avail": cp.Parameter(n_dg, nonneg=True, name="p_pv_avail"),
            "p_load_total": cp.Parameter(nonneg=True, name="p_load_total"),
            "q_load_total": cp.Parameter(name="q_load_total"),
            "soc_prev": cp.Parameter(n_dg, name="soc_prev"),
            "fn_lower": cp.Parameter(name="fn_lower"),
            "fn_upper": cp.Parameter(name="fn_upper"),
            "fn_centre": cp.Parameter(name="fn_centre"),
            "alpha": cp.Parameter(n_line, nonneg=True, name="alpha"),
            "beta": cp.Parameter(n_line, nonneg=True, name="beta"),
            "drop_load": cp.Parameter(n_line, name="drop_load"),
            "drop_const": cp.Parameter(n_line, name="drop_const"),
        }
        for kind in ("p", "q"):
            p[f"loss_{kind}_served"] = cp.Parameter(name=f"loss_{kind}_served")
            p[f"loss_{kind}_wp"] = cp.Parameter(n_dg, name=f"loss_{kind}_wp")
            p[f"loss_{kind}_wq"] = cp.Parameter(n_dg, name=f"loss_{kind}_wq")
            p[f"loss_{kind}_const"] = cp.Parameter(name=f"loss_{kind}_const")
        v = {
            "f": cp.Variable(name="f"),
            "f_n": cp.Variable(n_dg, name="f_n"),
            "p_inv": cp.Variable(n_dg, name="p_inv"),
            "q_inv": cp.Variable(n_dg, name="q_inv"),
            "v_root": cp.Variable(name="v_root"),
            "p_charge": cp.Variable(n_dg, nonneg=True, name="p_charge"),
            "p_discharge": cp.Variable(n_dg, nonneg=True, name="p_discharge"),
            "charging": cp.Variable(n_dg, boolean=self.integral, bounds=[0, 1], name="charging"),
            "p_pv": cp.Variable(n_dg, nonneg=True, name="p_pv"),
            # Served share of every load: shedding is proportional, all buses alike, so that
            # the label does not hop between equally cheap buses from one iterate to the next.
            "served": cp.Variable(bounds=[0, 1], name="served"),
            "soc": cp.Variable(n_dg, name="soc"),
            "soc_pair_abs": cp.Variable(len(list(combinations(range(n_dg), 2))), name="dsoc"),
            # Slacks of the two limits that can leave a step without a solution from an
            # unequal start: the pairwise SoC limit [%] and the sharing limit [p.u.].
            "dsoc_excess": cp.Variable(
                len(list(combinations(range(n_dg), 2))), nonneg=True, name="dsoc_excess"
            ),
            "sharing_excess": cp.Variable(n_dg, nonneg=True, name="sharing_excess"),
            "tie_break_abs": cp.Variable(nonneg=True, name="tie_break"),
        }
        # The linear network model. A line's sending-end flow is the served load below it,
        # plus the losses below it (constants of the expansion point), minus the inverters
        # below it; every product of a parameter with a decision is precomputed as one
        # parameter (``set_parameters``), which keeps the problem DPP.
        # The same two functions evaluate a label's V and P_loss in numpy (v_bus_value,
        # p_loss_value), so cvxpy's values and those are the same operations in one order.
        self._terms = {**p, **v}
        e = {
            "v_bus": _linear_bus_voltages(self._terms, self.path, self.below_dg, cp.multiply),
            "p_loss": _linear_losses(self._terms, "p"),
            "q_loss": _linear_losses(self._terms, "q"),
        }
        self.par, self.var, self.expr = p, v, e
        self._unchecked = {name: _UncheckedParameter(param) for name, param in p.items()}

        constraints: list[cp.Constraint] = []
        builders = {
            "droop": define_droop_constraints,
            "dc_link": define_dc_link_constraints,
            "battery": define_battery_constraints,
            "soc_balance": define_soc_balance_constraints,
            "power_balance": define_power_balance_constraints,
            "voltage_limits": define_voltage_constraints,
            "frequency_limits": define_frequency_constraints,
            "fn_band": define_fn_band_constraints,
            "power_sharing": define_power_sharing_constraints,
            "loss_limit": define_loss_constraints,
        }
        for family in self.families:
            constraints += builders[family](self)
        # The slacks' own bounds belong to no family: they must always hold.
        constraints += [v["p_pv"] <= p["p_pv_avail"]]
        objective, tie_break_constraints = define_objective(self)
        constraints += tie_break_constraints
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        if not self.problem.is_dpp():
            raise AssertionError("the step OPF must be DPP so that it compiles once")

    # .. parameters from a linearisation point ..

    def set_parameters(self, inputs: StepInputs, lin: LinearisationPoint) -> None:
        """Load the step's data and the linear network model around ``lin``."""
        net, p = self.net, self._unchecked
        p_load = net.p_load_rated_pu * inputs.load_pu * lin.load_factor_p
        q_load = net.q_load_rated_pu * inputs.load_pu * lin.load_factor_q
        p["p_pv_avail"].value = np.maximum(np.asarray(inputs.p_pv_avail, dtype=float), 0.0)
        p["p_load_total"].value = float(p_load.sum())
        p["q_load_total"].value = float(q_load.sum())
        p["soc_prev"].value = np.asarray(inputs.soc_prev, dtype=float)
        p["fn_lower"].value = float(inputs.fn_lower)
        p["fn_upper"].value = float(inputs.fn_upper)
        p["fn_centre"].value = 0.5 * (inputs.fn_lower + inputs.fn_upper)

        # Flow of line l = served * load_below + loss_below - injections_below.
        load_below_p, load_below_q = self.D @ p_load, self.D @ q_load
        loss_below_p = self.D_lines @ lin.p_loss_line
        loss_below_q = self.D_lines @ lin.q_loss_line
        v_recv = lin.v[net.to_bus]
        v_send = lin.v[net.from_bus]
        alpha = net.r_pu / v_recv
        beta = net.x_pu * lin.f / v_recv
        p["alpha"].value = alpha
        p["beta"].value = beta
        # V_a - V_b = (V_a0 - V_b0) + (r dP + x f0 dQ) / V_b0: exact at the expansion point.
        p["drop_load"].value = alpha * load_below_p + beta * load_below_q
        p["drop_const"].value = (
            (v_send - v_recv)
            + alpha * (loss_below_p - lin.p_send)
            + beta * (loss_below_q - lin.q_send)
        )
        # Losses: first-order Taylor of r (P^2 + Q^2) / V_a^2 in the sending-end flows.
        v2 = v_send**2
        for kind, resistance in (("p", net.r_pu), ("q", net.x_pu * lin.f)):
            grad_p = 2 * resistance * lin.p_send / v2
            grad_q = 2 * resistance * lin.q_send / v2
            loss0 = lin.p_loss_line if kind == "p" else lin.q_loss_line
            p[f"loss_{kind}_served"].value = float(grad_p @ load_below_p + grad_q @ load_below_q)
            p[f"loss_{kind}_wp"].value = -(self.below_dg.T @ grad_p)
            p[f"loss_{kind}_wq"].value = -(self.below_dg.T @ grad_q)
            p[f"loss_{kind}_const"].value = float(
                loss0.sum()
                + grad_p @ (loss_below_p - lin.p_send)
                + grad_q @ (loss_below_q - lin.q_send)
            )

    # .. the solution's derived quantities ..

    def v_bus_value(self) -> np.ndarray:
        """The linear model's bus voltages at the solution [p.u.] (the label's ``V_min``,
        ``V_max``; the exact power flow's are ``V_*_exact``): ``expr["v_bus"].value``, bit for
        bit.

        cvxpy evaluates an expression by walking its tree, about 0.2 ms here, as long as the
        solve itself; this applies the expression's own function (:func:`_linear_bus_voltages`)
        to the values, the same operations in the same order (``a + (-b)`` is ``a - b`` in
        IEEE arithmetic), checked in ``tests/test_opf.py``.
        """
        values = _ValuesOf(self._terms)
        return _linear_bus_voltages(values, self.path, self.below_dg, np.multiply)

    def p_loss_value(self) -> float:
        """The linear model's active losses at the solution [p.u.]: ``expr["p_loss"].value``,
        bit for bit (as :meth:`v_bus_value`)."""
        return float(_linear_losses(_ValuesOf(self._terms), "p"))

    def solve_milp(self) -> tuple[str, float, float]:
        """Solve the compiled problem; return (cvxpy status, MIP gap, HiGHS run time [s])."""
        try:
            self.problem.solve(solver=cp.HIGHS, **dict(self.settings.highs_options))
        except cp.error.SolverError as error:
            raise OpfSolverFailure(str(error)) from error
        info = self.problem.solver_stats.extra_stats
        gap = float(getattr(info, "mip_gap", np.nan)) if info is not None else np.nan
        run_time = float(self.problem.solver_stats.solve_time or 0.0)
        return self.problem.status, gap, run_time


# --- constraint families -----------------------------------------------------------------


def define_droop_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """P-f and Q-V droop of each grid-forming inverter.

    .. math:: P_{inv,i} = (f_{n,i} - f) / m_p, \\quad Q_{inv,i} = (V_{n,i} - V_{k(i)}) / n_q
    """
    v, e = opf.var, opf.expr
    return [
        v["p_inv"] == cp.multiply(1.0 / opf.m_p, v["f_n"] - v["f"])
        if np.ndim(opf.m_p)
        else v["p_inv"] == (v["f_n"] - v["f"]) / opf.m_p,
        v["q_inv"] == cp.multiply(1.0 / opf.n_q, opf.v_n - e["v_bus"][opf.net.dg_bus])
        if np.ndim(opf.n_q)
        else v["q_inv"] == (opf.v_n - e["v_bus"][opf.net.dg_bus]) / opf.n_q,
    ]


def define_dc_link_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Lossless power balance of each DG's dc link (PV used plus battery feed the inverter).

    .. math::
        P_{inv,i} = P_{dis,i} - P_{ch,i} + P_{pv,i}, \\quad 0 \\le P_{pv,i} \\le P_{pv,i}^{avail}

    The PV bound is always imposed (curtailment is ``P_pv^avail - P_pv``).
    """
    v = opf.var
    return [v["p_inv"] == v["p_discharge"] - v["p_charge"] + v["p_pv"]]


def define_battery_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Charge or discharge (one binary per DG), SoC update and SoC limits.

    .. math::
        P_{ch,i} \\le \\bar P u_i, \\quad P_{dis,i} \\le \\bar P (1 - u_i), \\quad
        SoC_i = SoC_i^{prev} - \\frac{100\\, \\Delta T}{V_{bat} C}
                (P_{dis,i} / \\eta_d - \\eta_c P_{ch,i}),\\quad
        SoC_{min} \\le SoC_i \\le SoC_{max}

    Without the binary, with efficiencies below one, simultaneous charging and discharging
    would "balance" SoC by burning energy.
    """
    v, b = opf.var, opf.battery
    p_max, per_pu = opf.p_bat_max_pu, opf.soc_per_pu
    cells = v["p_discharge"] / b.eta_discharge - b.eta_charge * v["p_charge"]
    return [
        v["p_charge"] <= _scaled(p_max, v["charging"]),
        v["p_discharge"] <= _scaled(p_max, 1 - v["charging"]),
        v["soc"] == opf.par["soc_prev"] - _scaled(per_pu, cells),
        v["soc"] >= b.soc_min_pct,
        v["soc"] <= b.soc_max_pct,
    ]


def define_soc_balance_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Pairwise SoC differences: their absolute values (objective) and their soft limit.

    .. math:: t_{ij} \\ge \\pm (SoC_i - SoC_j), \\quad
              t_{ij} \\le dSoC_{max} + e_{ij}, \\quad e_{ij} \\ge 0

    The excess ``e_ij`` [%] is penalised heavily in the objective and flagged in the labels.
    A hard limit leaves a step from a spread above it without a solution, and near it forces
    load shedding while the batteries hold energy; soft, the limit binds as long as it can
    hold and the step stays solvable when it cannot.
    """
    v = opf.var
    constraints = []
    for k, (i, j) in enumerate(combinations(range(opf.net.n_dg), 2)):
        diff = v["soc"][i] - v["soc"][j]
        constraints += [v["soc_pair_abs"][k] >= diff, v["soc_pair_abs"][k] >= -diff]
    constraints.append(v["soc_pair_abs"] <= opf.settings.dsoc_max_pct + v["dsoc_excess"])
    return constraints


def define_power_balance_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Network-wide active and reactive balance with the linearised losses.

    .. math:: \\sum_i P_{inv,i} = \\sigma \\sum_k P_{L,k} + P_{loss}, \\quad
              \\sum_i Q_{inv,i} = \\sigma \\sum_k Q_{L,k} + Q_{loss}

    ``sigma`` in [0, 1] is the served share of every load (1 - sigma is shed).

    Line flows and voltages follow from the bus balances through the tree (see ``_build``).
    """
    v, p, e = opf.var, opf.par, opf.expr
    return [
        cp.sum(v["p_inv"]) == p["p_load_total"] * v["served"] + e["p_loss"],
        cp.sum(v["q_inv"]) == p["q_load_total"] * v["served"] + e["q_loss"],
    ]


def define_voltage_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Bus voltage band from the linearised drops along each path from bus 1.

    .. math:: V_k = V_1 - \\sum_{l \\in path(k)} \\Delta V_l, \\quad V_{min} \\le V_k \\le V_{max}
    """
    e, s = opf.expr, opf.settings
    return [e["v_bus"] >= s.v_min_pu, e["v_bus"] <= s.v_max_pu]


def define_frequency_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Frequency band of the islanded system.

    .. math:: f_{min} \\le f \\le f_{max}
    """
    v, s = opf.var, opf.settings
    return [v["f"] >= s.f_min_pu, v["f"] <= s.f_max_pu]


def define_fn_band_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """No-load frequency set-points inside the step's load-dependent band.

    .. math:: f_n^{lo}(b) \\le f_{n,i} \\le f_n^{hi}(b)
    """
    v, p = opf.var, opf.par
    return [v["f_n"] >= p["fn_lower"], v["f_n"] <= p["fn_upper"]]


def define_power_sharing_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Power-sharing error against each DG's rated share, a soft limit.

    .. math:: |P_{inv,i} - P_{share,i}| \\le \\epsilon P_{share,i} + e_i, \\quad e_i \\ge 0,
              \\quad P_{share,i} = \\frac{S_i}{\\sum_j S_j} \\sum_j P_{inv,j}

    With equal ratings ``P_share,i`` is the paper's ``P_avg``. The excess ``e_i`` [p.u.] is
    penalised in the objective (below the shedding penalty) and flagged: a DG whose battery
    is empty at night cannot carry its share, and a hard limit would shed load that the other
    batteries can serve.
    """
    v = opf.var
    p_share = _rated_share(opf)
    eps = opf.settings.sharing_error_max_pct / 100.0
    excess = v["sharing_excess"]
    return [
        v["p_inv"] - p_share <= eps * p_share + excess,
        p_share - v["p_inv"] <= eps * p_share + excess,
    ]


def _rated_share(opf: StepOpf) -> cp.Expression:
    """Each DG's share of the total inverter power by rating (the paper's P_avg if equal)."""
    total = cp.sum(opf.var["p_inv"])
    if opf.rated_share is None:
        return total / opf.net.n_dg
    return total * opf.rated_share


def define_loss_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Line losses limited to a share of the total rated load.

    .. math:: P_{loss} \\le \\lambda_{loss} \\sum_k P_{L,k}^{rated}

    with ``lambda_loss = settings.loss_max_frac_rated_load`` (0.1, the paper).
    """
    limit = opf.settings.loss_max_frac_rated_load * float(opf.net.p_load_rated_pu.sum())
    return [opf.expr["p_loss"] <= limit]


def define_objective(opf: StepOpf) -> tuple[cp.Expression, list[cp.Constraint]]:
    """Pairwise SoC differences plus the slacks' penalties and the tie-break.

    .. math::
        \\min \\sum_{i<j} |SoC_i - SoC_j| + w_c \\sum_i (P^{avail}_{pv,i} - P_{pv,i})
        + w_s (1 - \\sigma) \\sum_k P_{L,k} + w_d \\sum_{i<j} e_{ij} + w_e \\sum_i e_i
        + w_t\\, T

    ``T`` is ``|mean(f_n) - centre of the band|`` (``band_centre``) or the power-sharing
    error ``sum_i |P_inv,i - P_share,i|`` (``power_sharing``). Once the SoCs are equal the f_n
    level is free; without ``T`` the solver returns an arbitrary vertex.
    Penalties are per kW, so that their weights read as "% SoC per kW"; the pairwise
    excess's per % of SoC. The order ``w_e < w_s`` makes a DG's sharing give way before load is
    shed; ``w_d`` is far above the balancing term's 1 per %, so the pairwise limit holds
    whenever it can.
    """
    v, p, s = opf.var, opf.par, opf.settings
    curtail_kw = opf.s_base * cp.sum(p["p_pv_avail"] - v["p_pv"])
    shed_kw = opf.s_base * p["p_load_total"] * (1 - v["served"])
    objective = (
        cp.sum(v["soc_pair_abs"])
        + s.curtailment_penalty_per_kw * curtail_kw
        + s.shedding_penalty_per_kw * shed_kw
        + s.soc_limit_excess_penalty_per_pct * cp.sum(v["dsoc_excess"])
        + s.sharing_excess_penalty_per_kw * opf.s_base * cp.sum(v["sharing_excess"])
    )
    if s.tie_break == "none" or s.tie_break_weight == 0:
        return objective, []
    if s.tie_break == "band_centre":
        deviation = cp.sum(v["f_n"]) / opf.net.n_dg - p["fn_centre"]
        constraints = [v["tie_break_abs"] >= deviation, v["tie_break_abs"] >= -deviation]
        tie_break = v["tie_break_abs"] * 1000.0  # per mille of f_base
    elif s.tie_break == "power_sharing":
        constraints = []
        tie_break = opf.s_base * cp.sum(cp.abs(v["p_inv"] - _rated_share(opf)))  # [kW]
    else:
        raise ValueError(f"unknown tie-break {s.tie_break!r}")
    return objective + s.tie_break_weight * tie_break, constraints


# --- one step: MILP plus exact re-solve, iterated -------------------------------------------

ACCEPTED_STATUSES = ("optimal", "optimal_inaccurate", "user_limit")


class StepSolver:
    """Solve steps of the OPF: MILP, exact re-solve of its f_n, relinearise until they agree.

    Parameters
    ----------
    microgrid : Microgrid
        As for :class:`StepOpf`; its exact droop power flow re-solves every label.
    settings : OpfSettings
        As for :class:`StepOpf`.
    """

    def __init__(self, microgrid: Microgrid, settings: OpfSettings) -> None:
        self.microgrid, self.settings = microgrid, settings
        self.net = microgrid.network
        # The LP relaxation first: when its optimum already charges or discharges each
        # battery (never both), it is feasible for the MILP at the MILP's lower bound, hence
        # optimal, and HiGHS's branch-and-bound set-up (most of a MILP solve here) is saved.
        # Backend highs: the compiled LP and the binaries' patterns (StepOpf.for_highs);
        # backend cvxpy: the cvxpy problems, the MILP solved by HiGHS's branch and bound.
        if settings.backend == "highs":
            self.relaxed = StepOpf.for_highs(microgrid, settings)
        else:
            self.relaxed = StepOpf(microgrid, settings, integral=False)
        self._milp: StepOpf | None = None
        self._highs: HighsStep | None = None  # built at the first solve (backend highs)

    @property
    def opf(self) -> StepOpf:
        """The MILP as a cvxpy problem (the reference backend's; built at first use)."""
        if self._milp is None:
            self._milp = StepOpf(self.microgrid, self.settings)
        return self._milp

    @classmethod
    def from_config(
        cls,
        config: Mapping[str, Any],
        microgrid: Microgrid,
        *,
        threads: int = 1,
        step_hours: float | None = None,
    ) -> StepSolver:
        """The step OPF of a scenario (section ``opf``) for ``microgrid``; ``step_hours`` [h]
        replaces the period's step (the closed-loop cases' EMS sample period)."""
        settings = OpfSettings.from_config(config, threads=threads)
        if step_hours is not None:
            settings = replace(settings, step_hours=step_hours)
        return cls(microgrid, settings)

    def exact(
        self,
        f_n: np.ndarray,
        p_load_pu: np.ndarray,
        q_load_pu: np.ndarray,
        x0: DroopSolution | None = None,
    ) -> DroopSolution:
        """The exact droop power flow at these set-points and nominal loads."""
        return self.microgrid.solve(f_n, p_load_pu=p_load_pu, q_load_pu=q_load_pu, x0=x0)

    def _solve_linear_model(
        self, inputs: StepInputs, lin: LinearisationPoint
    ) -> tuple[StepOpf, str, float, float, str, float]:
        """The linear model's optimum around ``lin``: the LP relaxation where it is
        complementary, the MILP otherwise.

        Returns the problem holding the solution, the status, the MIP gap, HiGHS's time [s],
        how it was solved and the objective. Backend ``highs``: one persistent HiGHS instance
        with its last basis (:mod:`nnems.opf.highs_model`), the MILP as the best of the
        binaries' patterns; ``cvxpy``: ``problem.solve`` each time (the reference).
        """
        opf = self.relaxed
        opf.set_parameters(inputs, lin)
        if self.settings.backend == "highs":
            if self._highs is None:
                self._highs = HighsStep(
                    opf.model, opf.par, opf.var, dict(self.settings.highs_options)
                )
            relaxed = self._highs.solve_relaxation()
            if relaxed.status == "optimal" and _complementary(opf):
                return (
                    opf,
                    relaxed.status,
                    0.0,
                    relaxed.run_time_s,
                    "lp_relaxation",
                    relaxed.objective,
                )
            exact = self._highs.solve_milp_by_patterns()
            run_time = relaxed.run_time_s + exact.run_time_s
            return opf, exact.status, 0.0, run_time, "milp_patterns", exact.objective
        status, gap, run_time = opf.solve_milp()
        if status == "optimal" and _complementary(opf):
            return opf, status, 0.0, run_time, "lp_relaxation", _value(opf)
        total = run_time
        opf = self.opf
        opf.set_parameters(inputs, lin)
        status, gap, run_time = opf.solve_milp()
        return opf, status, gap, total + run_time, "milp", _value(opf)

    def forget_warm_start(self) -> None:
        """Solve the next step as a new solver would: without the last step's HiGHS basis.

        Where a step's optimum is not unique, the warm basis can select another of its
        optima; a day that starts cold has the same labels whichever job solves it, and
        after whichever day.
        """
        if self._highs is not None:
            self._highs.forget_basis()

    def initial_point(self, inputs: StepInputs) -> DroopSolution:
        """Exact solution with every f_n at the band's centre: the first expansion point."""
        centre = np.full(self.net.n_dg, 0.5 * (inputs.fn_lower + inputs.fn_upper))
        return self.exact(
            centre,
            self.net.p_load_rated_pu * inputs.load_pu,
            self.net.q_load_rated_pu * inputs.load_pu,
        )

    def solve(self, inputs: StepInputs, previous: DroopSolution | None = None) -> StepResult:
        """Solve one step, starting the linearisation at ``previous`` (the last step's label).

        Raises
        ------
        OpfInfeasible
            No solution even with the slacks; the message names the binding families.
        OpfSolverFailure
            HiGHS failed, or the exact re-solve of the label did not converge.
        """
        s, net = self.settings, self.net
        point = previous if previous is not None else self.initial_point(inputs)
        p_nominal = net.p_load_rated_pu * inputs.load_pu
        q_nominal = net.q_load_rated_pu * inputs.load_pu
        total_time = 0.0
        converged = False
        lin = LinearisationPoint.from_solution(net, point, self.microgrid.load_model)
        tried_no_load = False
        exact = None
        for iteration in range(1, s.linearisation_max_iterations + 1):  # noqa: B007 - read after
            opf, status, gap, run_time, solved_as, objective = self._solve_linear_model(inputs, lin)
            total_time += run_time
            if status in ("infeasible", "infeasible_or_unbounded") and not tried_no_load:
                # Far from the expansion point (most load shed, say) the tangent of the
                # losses turns negative and the linear model can be infeasible where the
                # network is not: expand at the unloaded network once and go on from there.
                lin, tried_no_load = LinearisationPoint.no_load(net), True
                continue
            if status in ("infeasible", "infeasible_or_unbounded"):
                families = diagnose_infeasibility(self.microgrid, s, inputs, lin)
                raise OpfInfeasible(
                    "infeasible even with curtailment and shedding; binding constraint "
                    f"families: {', '.join(families) or 'a combination (none alone)'}"
                )
            values = opf.var
            if status not in ACCEPTED_STATUSES or values["f_n"].value is None:
                raise OpfSolverFailure(f"HiGHS returned status {status!r} without a solution")
            f_n = np.array(values["f_n"].value, dtype=float)
            served = float(np.clip(values["served"].value, 0.0, 1.0))
            try:
                exact = self.exact(f_n, p_nominal * served, q_nominal * served, x0=point)
            except PowerFlowDidNotConverge as error:
                raise OpfSolverFailure(f"exact re-solve of the label failed: {error}") from None
            diff_f = abs(float(values["f"].value) - exact.f)
            diff_p_kw = float(np.max(np.abs(values["p_inv"].value - exact.p_inv))) * net.s_base_kva
            point = exact
            if diff_f <= s.linearisation_tol_f_pu and diff_p_kw <= s.linearisation_tol_p_kw:
                converged = True
                break
            lin = LinearisationPoint.from_solution(net, point, self.microgrid.load_model)
        if exact is None:
            raise OpfInfeasible("the linear model stayed infeasible at every expansion point")
        v_bus = np.asarray(opf.v_bus_value(), dtype=float)
        p_bat = (values["p_discharge"].value - values["p_charge"].value) * net.s_base_kva
        p_pv = np.asarray(values["p_pv"].value, dtype=float) * net.s_base_kva
        avail = np.asarray(inputs.p_pv_avail, dtype=float) * net.s_base_kva
        if status == "optimal" and np.isfinite(gap) and gap > s.mip_gap_tolerance:
            status = "gap_exceeded"
        return StepResult(
            status=status,
            f=float(values["f"].value),
            f_n=f_n,
            p_inv=np.asarray(values["p_inv"].value, dtype=float) * net.s_base_kva,
            q_inv=np.asarray(values["q_inv"].value, dtype=float) * net.s_base_kva,
            p_bat=np.asarray(p_bat, dtype=float),
            p_pv=p_pv,
            soc=np.asarray(values["soc"].value, dtype=float),
            p_loss=opf.p_loss_value() * net.s_base_kva,
            v_min=float(v_bus.min()),
            v_max=float(v_bus.max()),
            curtail_kw=float(np.clip(avail - p_pv, 0.0, None).sum()),
            shed_kw=(1.0 - served) * float(p_nominal.sum()) * net.s_base_kva,
            served=served,
            dsoc_excess_pct=float(np.max(values["dsoc_excess"].value, initial=0.0)),
            sharing_excess_kw=float(np.sum(values["sharing_excess"].value)) * net.s_base_kva,
            mip_gap=gap,
            solve_time_s=total_time,
            objective=objective,
            lin_iterations=iteration,
            lin_converged=converged,
            solved_as=solved_as,
            exact=exact,
        )


def _value(opf: StepOpf) -> float:
    value = opf.problem.value
    return float("nan") if value is None else float(value)


def _complementary(opf: StepOpf, tol_pu: float = 1e-9) -> bool:
    """True when no battery of the solved LP charges and discharges at once."""
    charge, discharge = opf.var["p_charge"].value, opf.var["p_discharge"].value
    if charge is None or discharge is None:
        return False
    return complementary(charge, discharge, tol_pu)


def diagnose_infeasibility(
    microgrid: Microgrid,
    settings: OpfSettings,
    inputs: StepInputs,
    lin: LinearisationPoint,
) -> list[str]:
    """Constraint families whose removal alone makes an infeasible step feasible."""
    binding = []
    for family in CONSTRAINT_FAMILIES:
        reduced = StepOpf(microgrid, settings, [f for f in CONSTRAINT_FAMILIES if f != family])
        reduced.set_parameters(inputs, lin)
        with warnings.catch_warnings():
            # cvxpy warns that HiGHS cannot tell infeasible from unbounded: expected here.
            warnings.simplefilter("ignore", UserWarning)
            status, _, _ = reduced.solve_milp()
        if status in ACCEPTED_STATUSES:
            binding.append(family)
    return binding
