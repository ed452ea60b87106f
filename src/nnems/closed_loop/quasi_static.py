"""The month in closed loop: quasi-static, one exact droop power flow per profile step.

Every controller drives the same microgrid through the same profile from the same start.
At each profile step ``k`` (5 minutes, 1 minute as an option) the PV power available from
the MPPT and the load are those of the profile; the controller chooses the set-points
``f_n``; the plant is the exact droop power flow (``nnems.grid.powerflow``) at those set-points;
the batteries take ``P_bat_i = P_inv_i - P_pv_i`` and their SoC is integrated over the step
with the real capacity and the charge and discharge efficiencies.

The EMS keeps its own sample period ``T_s`` (0.1 s, say) between profile steps. Within a
step the inputs are constant and the plant is algebraic, so sample ``j`` reads the
frequency its own previous set-points produced: ``f_{j+1} = g(f_j)``, with
``g(f) = PF(controller(P_pv, f))`` (``nnems.closed_loop.loop.loop_map``). Running the
``step / T_s`` samples of a step is therefore the fixed-point iteration of ``g`` started at
the previous step's frequency; once ``|f_{j+1} - f_j| <= tol`` every further sample
reproduces the same operating point, so the iteration is stopped there and the step's
operating point is the fixed point (the SoC moves by less than 1e-4 % during the few
samples of the transient, which is neglected). Where the iteration has not converged after
``min(max_iter, step / T_s)`` samples the last iterate is the operating point and the step
is flagged. A controller whose set-points do not depend on ``f`` (fixed droop, the
SoC-adaptive droop) converges at the second sample with one power flow. The loop gain
``|g'(f*)|`` is measured at each fixed point by central differences (two more power
flows), where asked.

Battery limits, handled physically and simply:

- **Full battery (curtailment).** If battery ``i`` would charge beyond ``soc_max`` in the
  step, its DG curtails its PV (the MPPT leaves the maximum power point) so that the
  battery takes exactly the remaining headroom. The inverter's output is set by its droop
  and is unchanged, so the ac operating point does not change; only ``P_pv_i`` and
  ``P_bat_i`` do. The curtailed power is ``P_pv_avail_i - P_pv_i``.
- **Empty battery (shedding).** If battery ``i`` would discharge below ``soc_min``, the
  load is shed proportionally (one served share ``s`` for every load, as the OPF's slack)
  until no battery discharges more than it holds above ``soc_min``; the droop split of the
  remaining load is kept and the power flow is solved again at each trial ``s`` (a few
  Newton-like updates of ``s``). The shed power is ``(1 - s)`` times the nominal load.
- The SoC is then clipped to ``[soc_min, soc_max]`` (only rounding remains there); any
  energy a battery could still not absorb or deliver (for example an inverter importing
  power into a full battery) is counted as ``unbalanced_kW`` and reported.

The OPF as a controller (``opf_month``) solves the MILP step at each profile step from the
closed-loop SoC; its set-points, its curtailment and its served share are applied, the
plant point is its exact re-solve (the same power flow), and the same limit handling
catches what the linearisation leaves.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from nnems.closed_loop.controllers import Controller, Measurement
from nnems.closed_loop.loop import (
    controller_inputs,
    iterate_delayed,
    loop_gain,
    samples_to_settle,
    steffensen,
)
from nnems.grid.battery import Battery
from nnems.grid.microgrid import Microgrid
from nnems.grid.powerflow import DroopSolution, PowerFlowDidNotConverge

logger = logging.getLogger(__name__)

__all__ = [
    "LoopSettings",
    "MonthPlant",
    "closed_loop_month",
    "opf_month",
    "resample_profiles",
]


@dataclass(frozen=True)
class LoopSettings:
    """The EMS sampling between profile steps and the fixed-point check.

    Parameters
    ----------
    sample_period_s : float
        EMS sample period ``T_s`` [s]; ``step / T_s`` samples fit in a profile step.
    tol_pu : float
        Convergence of the loop: ``|f_{j+1} - f_j|`` at most this [p.u.].
    max_iter : int
        Samples per step at most (further capped by ``step / T_s``).
    fd_step_pu : float
        Half-width of the central difference of the loop gain [p.u.].
    loop_gain : bool
        Measure the loop gain (two power flows) where the samples are iterated directly;
        at a Steffensen fixed point it is always measured, since the settling estimate
        needs it.
    delay_samples : int
        Samples between computing a set-point and its arrival at the inverters (the central
        EMS's communication delay over ``T_s``; 0 for a local controller): the sampled loop
        is ``f_{k+1} = g(f_{k-d})``, which settles ``d + 1`` times slower.
    """

    sample_period_s: float = 0.1
    tol_pu: float = 1e-9
    max_iter: int = 50
    fd_step_pu: float = 1e-6
    loop_gain: bool = True
    delay_samples: int = 0

    def __post_init__(self) -> None:
        if self.delay_samples < 0:
            raise ValueError(f"delay_samples must be >= 0, got {self.delay_samples}")


class MonthPlant:
    """The microgrid's exact droop power flow, warm-started from its last solution.

    Parameters
    ----------
    microgrid : Microgrid
        The network, droop, load model and power-flow settings.
    """

    def __init__(self, microgrid: Microgrid) -> None:
        self.microgrid = microgrid
        self.net = microgrid.network
        self.last: DroopSolution | None = None
        self.solves = 0

    def solve(
        self, f_n: np.ndarray, load_scale: float, x0: DroopSolution | None = None
    ) -> DroopSolution:
        """Solve at ``f_n`` [p.u.] and uniform load scale [-], warm-started from ``x0`` or the
        last solution; retried from a flat start. ``x0`` given: the last solution is kept."""
        solution = self.at_load(load_scale, self.last if x0 is None else x0)(f_n)
        if x0 is None:
            self.last = solution
        return solution

    def at_load(
        self, load_scale: float, x0: DroopSolution | None
    ) -> Callable[[np.ndarray], DroopSolution]:
        """``f_n ->`` the solution from ``x0`` at this load, retried from a flat start where
        that fails (not where ``x0`` is None), each attempt counted in ``solves``; the part of
        the power flow that does not depend on ``f_n`` is done once
        (:meth:`nnems.grid.microgrid.Microgrid.solver_at`). The month's steps call it for
        their several set-points; :meth:`solve` is one call of it."""
        warm = self.microgrid.solver_at(load_scale=load_scale, x0=x0)
        flat: list[Callable[[np.ndarray], DroopSolution]] = []

        def solve(f_n: np.ndarray) -> DroopSolution:
            self.solves += 1
            try:
                return warm(f_n)
            except PowerFlowDidNotConverge:
                if x0 is None:
                    raise
                self.solves += 1
                if not flat:
                    flat.append(self.microgrid.solver_at(load_scale=load_scale, x0=None))
                return flat[0](f_n)

        return solve


def resample_profiles(profiles: pd.DataFrame, step_minutes: int) -> pd.DataFrame:
    """The profiles at ``step_minutes`` by linear interpolation in time.

    Parameters
    ----------
    profiles : pandas.DataFrame
        ``time`` and numeric columns (``irr_i`` [W/m2], ``P_pv_i`` [kW], ``load_pu``).
    step_minutes : int
        Target step [min]; a divisor of the profiles' own step.

    Returns
    -------
    pandas.DataFrame
        Same columns; the last original step is kept as the last row.
    """
    time_index = pd.DatetimeIndex(profiles["time"])
    own = (time_index[1] - time_index[0]) / pd.Timedelta(minutes=1)
    if step_minutes == own:
        return profiles.reset_index(drop=True)
    if own % step_minutes:
        raise ValueError(f"step {step_minutes} min does not divide the profiles' {own} min")
    new_index = pd.date_range(time_index[0], time_index[-1], freq=f"{step_minutes}min")
    numeric = profiles.drop(columns="time").set_index(time_index)
    values = numeric.reindex(numeric.index.union(new_index)).interpolate(method="time")
    out = values.loc[new_index].reset_index(names="time")
    return out


def _cols(prefix: str, n_dg: int) -> list[str]:
    return [f"{prefix}_{i}" for i in range(1, n_dg + 1)]


@dataclass
class _Decision:
    f_n: np.ndarray
    solution: DroopSolution
    served: float = 1.0
    p_pv_kw: np.ndarray | None = None  # PV used as decided (OPF); None: the available PV
    iterations: int = 1
    converged: bool = True
    loop_gain: float = float("nan")
    extra: dict[str, Any] | None = None


def _apply_limits(
    decision: _Decision,
    plant: MonthPlant,
    p_pv_avail: np.ndarray,
    load_pu: float,
    soc: np.ndarray,
    battery: Battery,
    dt_h: float,
    tol_kw: float = 1e-6,
    max_shed_iter: int = 20,
) -> dict[str, Any]:
    """Shed load while a battery would empty, curtail PV while one would overfill."""
    s_base = plant.net.s_base_kva
    n_dg = plant.net.n_dg
    solution, served = decision.solution, decision.served
    p_pv_plan = p_pv_avail if decision.p_pv_kw is None else decision.p_pv_kw
    max_dis = battery.max_discharge_kw(soc, dt_h)
    max_ch = battery.max_charge_kw(soc, dt_h)
    p_load_nom_kw = float(plant.net.p_load_rated_pu.sum()) * load_pu * s_base
    rating = plant.microgrid.rating_kva
    for _ in range(max_shed_iter):
        deficit = solution.p_inv * s_base - p_pv_plan - max_dis
        worst_dg = int(np.argmax(deficit))
        worst = float(deficit[worst_dg])
        if worst <= tol_kw or served <= 0.0:
            break
        # Each DG takes about its rated share S_i / sum(S) of a change of the load (the droop
        # split; 1 / N_DG with equal ratings).
        inverse_share = float(rating.sum() / rating[worst_dg])
        served = max(0.0, served - inverse_share * worst / max(p_load_nom_kw, 1e-9) * 1.02)
        solution = plant.solve(decision.f_n, load_pu * served, x0=solution)
    p_inv = solution.p_inv * s_base
    p_bat = p_inv - p_pv_plan
    # np.maximum / np.minimum for np.clip, which numpy documents as their composition: the
    # same values at a fifth of the call's cost, paid several times per step of every month.
    # Full battery: the DG's PV gives up what the battery cannot take.
    over = np.maximum(-p_bat - max_ch, 0.0)
    p_pv = np.maximum(p_pv_plan - over, 0.0)
    p_bat = p_inv - p_pv
    # What no local action could resolve (clipped, counted).
    unbalanced = np.maximum(-p_bat - max_ch, 0.0) + np.maximum(p_bat - max_dis, 0.0)
    p_bat_applied = np.minimum(np.maximum(p_bat, -max_ch), max_dis)
    return {
        "solution": solution,
        "served": served,
        "p_pv": p_pv,
        "p_bat": p_bat_applied,
        "curtail_kw": float(np.maximum(p_pv_avail - p_pv, 0.0).sum()),
        "shed_kw": (1.0 - served) * p_load_nom_kw,
        "unbalanced_kw": float(unbalanced.sum()),
        "n_dg": n_dg,
    }


def _row(
    time_value: Any,
    load_pu: float,
    p_pv_avail: np.ndarray,
    decision: _Decision,
    applied: dict[str, Any],
    soc: np.ndarray,
    s_base: float,
) -> dict[str, Any]:
    solution = applied["solution"]
    n_dg = applied["n_dg"]
    row: dict[str, Any] = {"time": time_value, "load_pu": load_pu}
    for prefix, values in (
        ("P_pv_avail", p_pv_avail),
        ("P_pv", applied["p_pv"]),
        ("f_n", decision.f_n),
        ("P_inv", solution.p_inv * s_base),
        ("Q_inv", solution.q_inv * s_base),
        ("P_bat", applied["p_bat"]),
        ("SoC", soc),
    ):
        for i in range(n_dg):
            row[f"{prefix}_{i + 1}"] = float(values[i])
    row["f"] = float(solution.f)
    row["V_min"], row["V_max"] = float(solution.v.min()), float(solution.v.max())
    row["P_loss"] = float(solution.p_loss * s_base)
    row["served"] = float(applied["served"])
    row["curtail_kW"] = applied["curtail_kw"]
    row["shed_kW"] = applied["shed_kw"]
    row["unbalanced_kW"] = applied["unbalanced_kw"]
    row["loop_iterations"] = int(decision.iterations)  # power flows of the EMS loop
    row["loop_converged"] = bool(decision.converged)
    row["loop_gain"] = float(decision.loop_gain)
    for key, value in (decision.extra or {}).items():
        row[key] = value
    return row


def _run_month(
    profiles: pd.DataFrame,
    plant: MonthPlant,
    battery: Battery,
    soc_initial: Sequence[float],
    decide: Callable[[int, float, np.ndarray, float, np.ndarray, DroopSolution], _Decision],
    f_n_initial: np.ndarray,
    progress_every: int,
    label: str,
) -> pd.DataFrame:
    net = plant.net
    n_dg, s_base = net.n_dg, net.s_base_kva
    time_index = pd.DatetimeIndex(profiles["time"])
    dt_h = float((time_index[1] - time_index[0]) / pd.Timedelta(hours=1))
    p_pv_all = profiles[_cols("P_pv", n_dg)].to_numpy(dtype=float)
    load_all = profiles["load_pu"].to_numpy(dtype=float)
    soc = np.asarray(soc_initial, dtype=float).copy()
    if soc.shape != (n_dg,):
        raise ValueError(f"soc_initial needs {n_dg} values, got {soc}")
    # The state before the first step: fixed set-points at the first step's load.
    previous = plant.solve(np.asarray(f_n_initial, dtype=float), float(load_all[0]))
    rows = []
    # The steps' timestamps at once: indexing the DatetimeIndex per step cost several
    # microseconds a step.
    times = list(time_index)
    started = time.perf_counter()
    for k in range(len(profiles)):
        p_pv_avail = p_pv_all[k]
        load_pu = float(load_all[k])
        decision = decide(k, dt_h, p_pv_avail, load_pu, soc, previous)
        applied = _apply_limits(decision, plant, p_pv_avail, load_pu, soc, battery, dt_h)
        soc = np.minimum(
            np.maximum(soc + battery.soc_change_pct(applied["p_bat"], dt_h), battery.soc_min_pct),
            battery.soc_max_pct,
        )
        rows.append(_row(times[k], load_pu, p_pv_avail, decision, applied, soc, s_base))
        previous = applied["solution"]
        if progress_every and (k + 1) % progress_every == 0:
            rate = (k + 1) / (time.perf_counter() - started)
            logger.info(
                "%s: %d/%d steps, %.0f steps/s, SoC %s",
                label,
                k + 1,
                len(profiles),
                rate,
                np.round(soc, 3),
            )
    frame = pd.DataFrame(rows)
    frame.attrs["step_hours"] = dt_h
    return frame


def closed_loop_month(
    profiles: pd.DataFrame,
    controller: Controller,
    plant: MonthPlant,
    battery: Battery,
    soc_initial: Sequence[float],
    *,
    loop: LoopSettings = LoopSettings(),
    f_n_initial: float | Sequence[float] = 1.0,
    progress_every: int = 0,
    label: str = "month",
) -> pd.DataFrame:
    """Drive the month with a set-point controller (fixed droop, NN-EMS, SoC droop).

    Within a step the EMS samples iterate ``f_{j+1} = g(f_j)`` from the previous step's
    frequency (module docstring). The step's operating point is found as follows:

    - the first sample is taken; if the second sample returns the same set-points (a
      controller that does not read ``f``), that is the operating point (one power flow);
    - otherwise the fixed point ``f* = g(f*)`` is solved by Steffensen's method (Aitken's
      extrapolation of two samples, two power flows per round, quadratic convergence) to
      ``|g(f*) - f*| <= tol_pu``, and the loop gain ``a = |g'(f*)|`` is measured. Where
      ``a < 1`` the samples converge to that fixed point geometrically, after about
      ``n = log(tol / |f_0 - f*|) / log(a)`` samples; the operating point is the fixed
      point when ``n`` fits in the step (``step / T_s`` samples), which is reported per step
      (``loop_samples``) and flagged (``loop_converged``). This is the equivalence that
      lets the month skip the ``step / T_s`` samples: with loop gains near one (the
      learned controllers' are about 0.99, see the loop-stability summary) the direct
      iteration needs hundreds of samples per step.
    - where ``a >= 1``, Steffensen fails, or ``n`` exceeds the step, the samples themselves
      are iterated (``min(max_iter, step / T_s)`` of them) and the last one is the
      operating point (not converged).

    Parameters
    ----------
    profiles : pandas.DataFrame
        ``time``, ``P_pv_1..n`` (available PV) [kW], ``load_pu`` [-], equally spaced.
    controller : Controller
        Called with the measurement (``f`` of the last sample's operating point, the
        available PV power, the SoC at the start of the step, the applied set-points and
        the load); ``reset`` first.
    plant : MonthPlant
        The exact droop power flow.
    battery : Battery
    soc_initial : sequence of float
        Starting SoC per DG [%].
    loop : LoopSettings
        EMS sample period, fixed-point tolerance and cap, loop-gain measurement.
    f_n_initial : float or sequence of float
        Set-points in force before the first step [p.u.] (its frequency is the first
        sample's measurement).
    progress_every : int
        Log progress every this many steps (0: never).
    label : str
        Name in the log.

    Returns
    -------
    pandas.DataFrame
        One row per step: ``time``, ``load_pu``, ``P_pv_avail_i``, ``P_pv_i`` (used),
        ``f_n_i``, ``P_inv_i``, ``Q_inv_i``, ``P_bat_i`` [kW], ``SoC_i`` (after the step)
        [%], ``f``, ``V_min``, ``V_max`` [p.u.], ``P_loss``, ``curtail_kW``, ``shed_kW``,
        ``unbalanced_kW`` [kW], ``served`` [-], ``loop_iterations`` (power flows of the
        loop), ``loop_samples`` (EMS samples to settle, estimated), ``loop_converged``,
        ``loop_gain`` [-], ``pf_failed``.
    """
    n_dg = plant.net.n_dg
    s_base = plant.net.s_base_kva
    p_load_rated_kw = float(plant.net.p_load_rated_pu.sum()) * s_base
    controller.reset(n_dg)
    f_n_initial_array = np.broadcast_to(np.asarray(f_n_initial, dtype=float), (n_dg,)).copy()
    time_index = pd.DatetimeIndex(profiles["time"])
    step_s = float((time_index[1] - time_index[0]) / pd.Timedelta(seconds=1))
    n_samples = max(1, int(np.floor(step_s / loop.sample_period_s + 1e-9)))
    delay = int(loop.delay_samples)
    applied_f_n = {"value": f_n_initial_array}
    at_frequency = getattr(controller, "at_frequency", None)

    def decide(
        k: int,
        dt_h: float,
        p_pv: np.ndarray,
        load: float,
        soc: np.ndarray,
        previous: DroopSolution,
    ) -> _Decision:
        t = k * dt_h * 3600.0
        held = applied_f_n["value"]
        p_inv_prev = previous.p_inv * s_base
        p_load_kw = load * p_load_rated_kw
        power_flows = 0

        def policy(x: np.ndarray) -> np.ndarray:
            m = Measurement(
                f=float(x[-1]), f_local=np.full(n_dg, float(x[-1])), p_pv_kw=x[:-1],
                p_inv_kw=p_inv_prev, soc_pct=soc, f_n=held, load_pu=load,
                p_load_kw=p_load_kw,
            )  # fmt: skip
            return np.asarray(controller.setpoints(t, m), dtype=float)

        if at_frequency is not None:
            # Everything but f is fixed over the step: the controller's vector is built once
            # (NamedInputPolicy.at_frequency), the same set-points bit for bit.
            policy_f = at_frequency(
                Measurement(
                    f=float(previous.f),
                    f_local=np.full(n_dg, float(previous.f)),
                    p_pv_kw=controller_inputs(p_pv, float(previous.f))[:-1],
                    p_inv_kw=p_inv_prev,
                    soc_pct=soc,
                    f_n=held,
                    load_pu=load,
                    p_load_kw=p_load_kw,
                )  # fmt: skip
            )
        else:

            def policy_f(f: float) -> np.ndarray:
                return policy(controller_inputs(p_pv, f))

        # Within a step every power flow starts from the previous step's solution, so a
        # set-point seen before has the same solution: Steffensen's last evaluations and the
        # final re-solve repeat earlier ones. ``power_flows`` counts evaluations (reported as
        # loop_iterations), solved or recalled.
        solved: dict[bytes, DroopSolution | None] = {}
        solve_at_step = plant.at_load(load, previous)

        def solve(f_n: np.ndarray) -> DroopSolution | None:
            nonlocal power_flows
            power_flows += 1
            key = np.asarray(f_n, dtype=float).tobytes()
            if key not in solved:
                try:
                    solved[key] = solve_at_step(f_n)
                except PowerFlowDidNotConverge:
                    solved[key] = None
            return solved[key]

        def plant_f(f_n: np.ndarray) -> float:
            solution = solve(f_n)
            return float("nan") if solution is None else float(solution.f)

        def g(f: float) -> float:  # loop_map(policy, plant_f, p_pv), through policy_f
            return float(plant_f(np.asarray(policy_f(f), dtype=np.float64)))

        f0 = float(previous.f)
        f_n1 = policy_f(f0)
        first = solve(f_n1)
        if first is None:
            # No operating point at the first set-points: the inverters keep the last ones.
            solution = plant.solve(held, load, x0=previous)
            return _Decision(held, solution, iterations=power_flows, converged=False,
                             extra={"pf_failed": True, "loop_samples": np.nan})  # fmt: skip
        f_n2 = policy_f(first.f)
        if np.array_equal(f_n2, f_n1):
            # The controller does not read f: its first set-points arrive after the delay.
            applied_f_n["value"] = f_n1
            return _Decision(f_n1, first, iterations=power_flows, converged=True,
                             extra={"pf_failed": False,
                                    "loop_samples": 1.0 + delay})  # fmt: skip
        f_star, converged = steffensen(g, f0, loop.tol_pu)
        gain = float("nan")
        samples = float("nan")
        if converged:
            gain = loop_gain(g, f_star, loop.fd_step_pu)
            samples = samples_to_settle(gain, abs(f0 - f_star), loop.tol_pu, delay)
            converged = bool(gain < 1.0 and samples <= n_samples)
        if converged:
            f_n = policy_f(f_star)
            solution = solve(f_n)
            if solution is None:
                converged = False
        if not converged:
            # Iterate the samples themselves, with the delay; the last one is the operating
            # point. Without delay the first sample is the one taken above.
            budget = min(loop.max_iter, n_samples)
            if delay == 0:
                f_n, _, failed = iterate_delayed(
                    plant_f, policy_f, float(first.f), f_n1, budget - 1, 0
                )
            else:
                f_n, _, failed = iterate_delayed(plant_f, policy_f, f0, held, budget, delay)
            # Its operating point was solved in the loop (recalled, not counted again). Where
            # the plant failed at the very first delayed sample (at the held set-points), the
            # step keeps the first sample's set-points and their operating point, a pair.
            solution = solved.get(np.asarray(f_n, dtype=float).tobytes())
            if solution is None:
                f_n, solution = f_n1, first
            if loop.loop_gain and not np.isfinite(gain) and not failed:
                gain = loop_gain(g, float(solution.f), loop.fd_step_pu)
            applied_f_n["value"] = f_n
            extra = {"pf_failed": failed, "loop_samples": samples}
            return _Decision(f_n, solution, iterations=power_flows, converged=False,
                             loop_gain=gain, extra=extra)  # fmt: skip
        applied_f_n["value"] = f_n
        return _Decision(f_n, solution, iterations=power_flows, converged=True, loop_gain=gain,
                         extra={"pf_failed": False, "loop_samples": samples})  # fmt: skip

    return _run_month(
        profiles, plant, battery, soc_initial, decide, f_n_initial_array, progress_every, label
    )


def opf_month(
    profiles: pd.DataFrame,
    solver: Any,
    fn_lower: np.ndarray,
    fn_upper: np.ndarray,
    battery: Battery,
    soc_initial: Sequence[float],
    *,
    f_n_initial: float | Sequence[float] = 1.0,
    progress_every: int = 0,
    label: str = "month opf",
) -> pd.DataFrame:
    """Drive the month with the step OPF solved from the closed-loop SoC at every step.

    Parameters
    ----------
    profiles : pandas.DataFrame
        As for :func:`closed_loop_month`.
    solver : nnems.opf.step.StepSolver
        Its ``settings.step_hours`` must equal the profile step.
    fn_lower, fn_upper : numpy.ndarray
        f_n band of every step [p.u.] (``nnems.opf.days.step_bands``).
    battery, soc_initial, f_n_initial, progress_every, label
        As for :func:`closed_loop_month`.

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`closed_loop_month` plus ``opf_status``, ``opf_objective``,
        ``opf_solve_time_s``; where a step fails the last set-points are held
        (``opf_status`` names the failure).
    """
    from nnems.opf.step import OpfInfeasible, OpfSolverFailure, StepInputs

    net = solver.net
    plant = MonthPlant(solver.microgrid)
    state: dict[str, Any] = {"previous": None, "f_n": np.broadcast_to(
        np.asarray(f_n_initial, dtype=float), (net.n_dg,)).copy()}  # fmt: skip
    time_index = pd.DatetimeIndex(profiles["time"])
    dt_h = float((time_index[1] - time_index[0]) / pd.Timedelta(hours=1))
    if abs(solver.settings.step_hours - dt_h) > 1e-9:
        raise ValueError(
            f"the OPF's step ({solver.settings.step_hours} h) is not the profile's ({dt_h} h)"
        )

    def decide(
        k: int,
        dt_h: float,
        p_pv: np.ndarray,
        load: float,
        soc: np.ndarray,
        previous: DroopSolution,
    ) -> _Decision:
        inputs = StepInputs(
            p_pv_avail=p_pv / net.s_base_kva,
            load_pu=load,
            soc_prev=soc.copy(),
            fn_lower=float(fn_lower[k]),
            fn_upper=float(fn_upper[k]),
        )
        try:
            result = solver.solve(inputs, state["previous"])
        except (OpfInfeasible, OpfSolverFailure) as error:
            solution = plant.solve(state["f_n"], load, x0=previous)
            return _Decision(
                f_n=state["f_n"],
                solution=solution,
                extra={"opf_status": f"failed: {type(error).__name__}",
                       "opf_objective": float("nan"), "opf_solve_time_s": float("nan")},
            )  # fmt: skip
        state["previous"] = result.exact
        state["f_n"] = np.asarray(result.f_n, dtype=float)
        return _Decision(
            f_n=state["f_n"],
            solution=result.exact,
            served=float(result.served),
            p_pv_kw=np.minimum(np.asarray(result.p_pv, dtype=float), p_pv),
            extra={
                "opf_status": result.status,
                "opf_objective": float(result.objective),
                "opf_solve_time_s": float(result.solve_time_s),
            },
        )

    return _run_month(
        profiles, plant, battery, soc_initial, decide, state["f_n"], progress_every, label
    )
