"""The MILP optimal power flow of the droop-controlled PV-battery microgrid, one 5-minute step.

The OPF chooses the no-load frequency set-points ``f_n`` of the grid-forming inverters so
that the batteries' states of charge stay equal (Gupta & Amin, section "OPF formulation";
``MODEL.md`` "The OPF"). One problem is compiled once in cvxpy with parameters (DPP) and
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
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import cvxpy as cp
import numpy as np

from nnems.grid import battery as battery_law
from nnems.grid.network import Network, downstream_buses, path_lines
from nnems.grid.powerflow import (
    DroopParams,
    DroopSolution,
    LoadModel,
    PowerFlowDidNotConverge,
    solve_droop_power_flow,
)

logger = logging.getLogger(__name__)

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
    soc_min_pct: float = 10.0
    soc_max_pct: float = 90.0
    dsoc_max_pct: float = 10.0
    eta_charge: float = 0.95
    eta_discharge: float = 0.95
    v_bat_v: float = 550.0
    capacity_ah: float = 4500.0
    p_bat_max_kw: float = 100.0
    step_hours: float = 5.0 / 60.0
    curtailment_penalty_per_kw: float = 1.0
    shedding_penalty_per_kw: float = 100.0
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

    @classmethod
    def from_config(cls, config: Mapping[str, Any], threads: int = 1) -> OpfSettings:
        """Settings from a scenario's configuration (sections ``battery``, ``opf``)."""
        battery, opf = config["battery"], config["opf"]
        solver = opf["solver"]
        return cls(
            f_min_pu=opf["f_min_pu"],
            f_max_pu=opf["f_max_pu"],
            v_min_pu=opf["v_min_pu"],
            v_max_pu=opf["v_max_pu"],
            sharing_error_max_pct=opf["sharing_error_max_pct"],
            loss_max_frac_rated_load=opf["loss_max_frac_rated_load"],
            soc_min_pct=battery["soc_min_pct"],
            soc_max_pct=battery["soc_max_pct"],
            dsoc_max_pct=battery["dsoc_max_pct"],
            eta_charge=battery["eta_charge"],
            eta_discharge=battery["eta_discharge"],
            v_bat_v=battery["v_bat_v"],
            capacity_ah=battery["capacity_ah"],
            p_bat_max_kw=battery["p_max_kw"],
            step_hours=config["period"]["step_minutes"] / 60.0,
            curtailment_penalty_per_kw=opf["penalties"]["curtailment_per_kw"],
            shedding_penalty_per_kw=opf["penalties"]["shedding_per_kw"],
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
        )

    @property
    def energy_kwh(self) -> float:
        """Battery energy capacity ``V_bat C`` [kWh]."""
        return battery_law.energy_kwh(self.v_bat_v, self.capacity_ah)

    def soc_change_pct(self, p_bat_kw: np.ndarray | float) -> np.ndarray:
        """SoC change over one step for a battery power (> 0 discharging) [kW] -> [%].

        :func:`nnems.grid.battery.soc_change_pct`, the law of the OPF's battery constraints.
        """
        return battery_law.soc_change_pct(
            p_bat_kw, self.step_hours, self.energy_kwh, self.eta_charge, self.eta_discharge
        )


# --- f_n bands -----------------------------------------------------------------------------


def fn_band(
    load_norm: np.ndarray | float,
    steps: int,
    low_pu: float = 0.99,
    high_pu: float = 1.01,
    higher_load_lower_band: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The f_n band of each step, stepped by the forecast load (``MODEL.md`` "The OPF").

    ``K = steps`` equal bands of width ``(high - low) / K``; the band index is
    ``b = min(K - 1, floor(x K))`` for the load ``x`` normalised by its maximum over the
    horizon. With ``higher_load_lower_band`` (the default, the paper's commented-out table)
    band ``b`` is ``[high - (b + 1) w, high - b w]``, otherwise ``[low + b w, low + (b + 1) w]``.

    Parameters
    ----------
    load_norm : array_like
        Forecast load over its horizon maximum, in (0, 1] [-].
    steps : int
        Number of bands K (1 gives the fixed bounds ``[low, high]``).

    Returns
    -------
    (lower, upper) : tuple of numpy.ndarray
        Band limits per step [p.u.].
    """
    if steps < 1:
        raise ValueError(f"the number of f_n bands must be at least 1, got {steps}")
    x = np.asarray(load_norm, dtype=float)
    if np.any(x < 0) or np.any(x > 1 + 1e-12) or np.any(~np.isfinite(x)):
        raise ValueError("normalised load must lie in [0, 1]")
    width = (high_pu - low_pu) / steps
    band = np.minimum(steps - 1, np.floor(x * steps)).astype(int)
    if higher_load_lower_band:
        upper = high_pu - band * width
        lower = upper - width
    else:
        lower = low_pu + band * width
        upper = lower + width
    return lower, upper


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
    net : Network
        The radial network (DGs on ``net.dg_bus``).
    droop : DroopParams
        Droop slopes and no-load voltages [p.u.].
    settings : OpfSettings
        Limits, battery, penalties, solver options.
    load_model : LoadModel
        Voltage and frequency dependence of the loads (linearised at each iterate).
    families : sequence of str
        Constraint families to include (all by default; the infeasibility diagnosis drops
        one at a time).
    integral : bool
        Keep the charge/discharge binaries (the MILP); False builds its LP relaxation.
    """

    def __init__(
        self,
        net: Network,
        droop: DroopParams,
        settings: OpfSettings,
        load_model: LoadModel = LoadModel(),
        families: Sequence[str] = CONSTRAINT_FAMILIES,
        integral: bool = True,
    ) -> None:
        unknown = set(families) - set(CONSTRAINT_FAMILIES)
        if unknown:
            raise ValueError(f"unknown constraint families: {sorted(unknown)}")
        self.net, self.droop, self.settings, self.load_model = net, droop, settings, load_model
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
        self.v_n = np.broadcast_to(np.asarray(droop.v_n, dtype=float), (n_dg,)).copy()
        self.soc_per_pu = (
            100.0 * settings.step_hours * self.s_base / settings.energy_kwh
        )  # SoC change [%] per p.u. of battery power over one step

        self._build()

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
            "tie_break_abs": cp.Variable(nonneg=True, name="tie_break"),
        }
        # The linear network model. A line's sending-end flow is the served load below it,
        # plus the losses below it (constants of the expansion point), minus the inverters
        # below it; every product of a parameter with a decision is precomputed as one
        # parameter (``set_parameters``), which keeps the problem DPP.
        p_inj_below = self.below_dg @ v["p_inv"]
        q_inj_below = self.below_dg @ v["q_inv"]
        drop = (
            p["drop_load"] * v["served"]
            - cp.multiply(p["alpha"], p_inj_below)
            - cp.multiply(p["beta"], q_inj_below)
            + p["drop_const"]
        )
        e = {
            "v_bus": v["v_root"] - self.path @ drop,
            "p_loss": p["loss_p_served"] * v["served"]
            + p["loss_p_wp"] @ v["p_inv"]
            + p["loss_p_wq"] @ v["q_inv"]
            + p["loss_p_const"],
            "q_loss": p["loss_q_served"] * v["served"]
            + p["loss_q_wp"] @ v["p_inv"]
            + p["loss_q_wq"] @ v["q_inv"]
            + p["loss_q_const"],
        }
        self.par, self.var, self.expr = p, v, e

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
        net, p = self.net, self.par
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
        v["p_inv"] == (v["f_n"] - v["f"]) / opf.droop.m_p,
        v["q_inv"] == (opf.v_n - e["v_bus"][opf.net.dg_bus]) / opf.droop.n_q,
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
    v, s = opf.var, opf.settings
    p_max = s.p_bat_max_kw / opf.s_base
    return [
        v["p_charge"] <= p_max * v["charging"],
        v["p_discharge"] <= p_max * (1 - v["charging"]),
        v["soc"]
        == opf.par["soc_prev"]
        - opf.soc_per_pu * (v["p_discharge"] / s.eta_discharge - s.eta_charge * v["p_charge"]),
        v["soc"] >= s.soc_min_pct,
        v["soc"] <= s.soc_max_pct,
    ]


def define_soc_balance_constraints(opf: StepOpf) -> list[cp.Constraint]:
    """Pairwise SoC differences: their absolute values (objective) and their limit.

    .. math:: t_{ij} \\ge \\pm (SoC_i - SoC_j), \\quad t_{ij} \\le dSoC_{max}
    """
    v = opf.var
    constraints = []
    for k, (i, j) in enumerate(combinations(range(opf.net.n_dg), 2)):
        diff = v["soc"][i] - v["soc"][j]
        constraints += [v["soc_pair_abs"][k] >= diff, v["soc_pair_abs"][k] >= -diff]
    constraints.append(v["soc_pair_abs"] <= opf.settings.dsoc_max_pct)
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
    """Power-sharing error of equally rated DGs.

    .. math:: |P_{inv,i} - P_{avg}| \\le \\epsilon P_{avg}, \\quad
              P_{avg} = \\frac{1}{N_{DG}} \\sum_j P_{inv,j}
    """
    v = opf.var
    p_avg = cp.sum(v["p_inv"]) / opf.net.n_dg
    eps = opf.settings.sharing_error_max_pct / 100.0
    return [v["p_inv"] - p_avg <= eps * p_avg, p_avg - v["p_inv"] <= eps * p_avg]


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
        + w_s (1 - \\sigma) \\sum_k P_{L,k} + w_t\\, T

    ``T`` is ``|mean(f_n) - centre of the band|`` (``band_centre``) or the power-sharing
    error ``sum_i |P_inv,i - P_avg|`` (``power_sharing``). Once the SoCs are equal the f_n
    level is free; without ``T`` the solver returns an arbitrary vertex.
    Penalties are per kW, so that their weights read as "% SoC per kW".
    """
    v, p, s = opf.var, opf.par, opf.settings
    curtail_kw = opf.s_base * cp.sum(p["p_pv_avail"] - v["p_pv"])
    shed_kw = opf.s_base * p["p_load_total"] * (1 - v["served"])
    objective = (
        cp.sum(v["soc_pair_abs"])
        + s.curtailment_penalty_per_kw * curtail_kw
        + s.shedding_penalty_per_kw * shed_kw
    )
    if s.tie_break == "none" or s.tie_break_weight == 0:
        return objective, []
    if s.tie_break == "band_centre":
        deviation = cp.sum(v["f_n"]) / opf.net.n_dg - p["fn_centre"]
        constraints = [v["tie_break_abs"] >= deviation, v["tie_break_abs"] >= -deviation]
        tie_break = v["tie_break_abs"] * 1000.0  # per mille of f_base
    elif s.tie_break == "power_sharing":
        p_avg = cp.sum(v["p_inv"]) / opf.net.n_dg
        constraints = []
        tie_break = opf.s_base * cp.sum(cp.abs(v["p_inv"] - p_avg))  # [kW]
    else:
        raise ValueError(f"unknown tie-break {s.tie_break!r}")
    return objective + s.tie_break_weight * tie_break, constraints


# --- one step: MILP plus exact re-solve, iterated -------------------------------------------

ACCEPTED_STATUSES = ("optimal", "optimal_inaccurate", "user_limit")


class StepSolver:
    """Solve steps of the OPF: MILP, exact re-solve of its f_n, relinearise until they agree.

    Parameters
    ----------
    net, droop, settings, load_model
        As for :class:`StepOpf`.
    power_flow_tol : float
        Mismatch tolerance of the exact droop power flow [p.u.].
    power_flow_max_iter : int
        Newton steps of the exact droop power flow at most.
    """

    def __init__(
        self,
        net: Network,
        droop: DroopParams,
        settings: OpfSettings,
        load_model: LoadModel = LoadModel(),
        power_flow_tol: float = 1e-10,
        power_flow_max_iter: int = 20,
    ) -> None:
        self.net, self.droop, self.settings, self.load_model = net, droop, settings, load_model
        self.opf = StepOpf(net, droop, settings, load_model)
        # The LP relaxation first: when its optimum already charges or discharges each
        # battery (never both), it is feasible for the MILP at the MILP's lower bound, hence
        # optimal, and HiGHS's branch-and-bound set-up (most of a MILP solve here) is saved.
        self.relaxed = StepOpf(net, droop, settings, load_model, integral=False)
        self.pf_tol, self.pf_max_iter = power_flow_tol, power_flow_max_iter

    def exact(
        self,
        f_n: np.ndarray,
        p_load_pu: np.ndarray,
        q_load_pu: np.ndarray,
        x0: DroopSolution | None = None,
    ) -> DroopSolution:
        """The exact droop power flow at these set-points and nominal loads."""
        return solve_droop_power_flow(
            self.net,
            f_n,
            droop=self.droop,
            p_load_pu=p_load_pu,
            q_load_pu=q_load_pu,
            load_model=self.load_model,
            x0=x0,
            tol=self.pf_tol,
            max_iter=self.pf_max_iter,
        )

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
        lin = LinearisationPoint.from_solution(net, point, self.load_model)
        tried_no_load = False
        exact = None
        for iteration in range(1, s.linearisation_max_iterations + 1):  # noqa: B007 - read after
            opf = self.relaxed
            opf.set_parameters(inputs, lin)
            status, gap, run_time = opf.solve_milp()
            total_time += run_time
            if status == "optimal" and _complementary(opf):
                gap, solved_as = 0.0, "lp_relaxation"
            else:
                opf = self.opf
                opf.set_parameters(inputs, lin)
                status, gap, run_time = opf.solve_milp()
                total_time += run_time
                solved_as = "milp"
            if status in ("infeasible", "infeasible_or_unbounded") and not tried_no_load:
                # Far from the expansion point (most load shed, say) the tangent of the
                # losses turns negative and the linear model can be infeasible where the
                # network is not: expand at the unloaded network once and go on from there.
                lin, tried_no_load = LinearisationPoint.no_load(net), True
                continue
            if status in ("infeasible", "infeasible_or_unbounded"):
                families = diagnose_infeasibility(net, self.droop, s, self.load_model, inputs, lin)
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
            lin = LinearisationPoint.from_solution(net, point, self.load_model)
        if exact is None:
            raise OpfInfeasible("the linear model stayed infeasible at every expansion point")
        v_bus = np.asarray(opf.expr["v_bus"].value, dtype=float)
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
            p_loss=float(opf.expr["p_loss"].value) * net.s_base_kva,
            v_min=float(v_bus.min()),
            v_max=float(v_bus.max()),
            curtail_kw=float(np.clip(avail - p_pv, 0.0, None).sum()),
            shed_kw=(1.0 - served) * float(p_nominal.sum()) * net.s_base_kva,
            served=served,
            mip_gap=gap,
            solve_time_s=total_time,
            objective=float(opf.problem.value),
            lin_iterations=iteration,
            lin_converged=converged,
            solved_as=solved_as,
            exact=exact,
        )


def _complementary(opf: StepOpf, tol_pu: float = 1e-9) -> bool:
    """True when no battery of the solved LP charges and discharges at once."""
    charge, discharge = opf.var["p_charge"].value, opf.var["p_discharge"].value
    if charge is None or discharge is None:
        return False
    return bool(np.all(np.minimum(charge, discharge) <= tol_pu))


def diagnose_infeasibility(
    net: Network,
    droop: DroopParams,
    settings: OpfSettings,
    load_model: LoadModel,
    inputs: StepInputs,
    lin: LinearisationPoint,
) -> list[str]:
    """Constraint families whose removal alone makes an infeasible step feasible."""
    binding = []
    for family in CONSTRAINT_FAMILIES:
        reduced = StepOpf(
            net, droop, settings, load_model, [f for f in CONSTRAINT_FAMILIES if f != family]
        )
        reduced.set_parameters(inputs, lin)
        with warnings.catch_warnings():
            # cvxpy warns that HiGHS cannot tell infeasible from unbounded: expected here.
            warnings.simplefilter("ignore", UserWarning)
            status, _, _ = reduced.solve_milp()
        if status in ACCEPTED_STATUSES:
            binding.append(family)
    return binding
