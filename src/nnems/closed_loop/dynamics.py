"""Reduced-order phasor model of the three grid-forming droop inverters (closed-loop cases).

The paper simulates a switched Simulink model at 2.5 us. At the time scale of the droop
and power-measurement filters the same phenomena (power sharing, P_bat and SoC divergence,
their correction by the f_n set-points) are captured by the reduced-order model of Pogaku,
Prodanovic & Green (2007), "Modeling, analysis and testing of autonomous operation of an
inverter-based microgrid", IEEE Trans. Power Electron. 22(2): the inner voltage and current
loops are ideal, so inverter ``i`` is an ideal voltage source ``E_i angle delta_i`` at its DG
bus, set by its droop lines from the low-pass filtered measured powers.

States per inverter ``i`` (all in per unit unless stated):

    d delta_i / dt = omega_base (omega_i - f),     omega_i = f_n_i - m_p P_f_i
    d P_f_i  / dt = omega_c (P_i - P_f_i),         E_i = V_n_i - n_q Q_f_i
    d Q_f_i  / dt = omega_c (Q_i - Q_f_i)
    d P_pv_i / dt = (P_mppt(Irr_i) - P_pv_i) / tau_pv                    [kW/s]
    d SoC_i  / dt = -100 / 3600 * P_bat_dc_i / (V_bat C / 1000)         [%/s]

with ``P_bat_i = P_i S_base - P_pv_i`` [kW] (lossless converters; the battery controls the
dc link, so it absorbs every difference between inverter and PV power) and
``P_bat_dc = P_bat / eta_discharge`` when discharging, ``P_bat eta_charge`` when charging.

Reference frame: the angles rotate with the common frequency ``f = mean_i omega_i`` (the
centre of the inverters' frequencies; with equal droop slopes it is also the slope-weighted
one), so ``sum_i delta_i`` is constant and no angle drifts. ``f`` is the network frequency
for the line reactances ``X(f) = X_50Hz f``, for frequency-dependent loads and for
reporting; after a transient every ``omega_i`` equals ``f``.

The network is algebraic. Given the DG bus voltages, the other buses' voltages satisfy
``Y_LL(f) V_L + Y_LD(f) V_D = -conj(S_load(V_L, f) / V_L)``, solved by the Z-bus
fixed-point iteration (implicit Gauss) warm-started from the previous solution. The
inverse ``Z_0 = Y_LL(f_0)^-1`` is factorised once and kept while ``|f - f_0| < 1e-3``; the
difference ``Y_LL(f) - Y_LL(f_0)`` is moved to the right-hand side, so the fixed point is
exact at any ``f``. The load model is ``LoadModel`` (exponential; default constant power,
``a = 2`` is constant impedance), the same as the exact droop power flow's, so the model's
equilibria are exactly ``solve_droop_power_flow``'s. On this feeder the iteration contracts
by about 0.03 per step; warm-started it needs one or two iterations in quiet periods and a
few during transients.

Integration: classical fixed-step RK4 (default) or forward Euler, ``dt = 1 ms``; the
set-points ``f_n`` and the irradiation are held over a step (the controller and the events
act at step boundaries). The fastest filter pole is ``omega_c = 31.4 rad/s``, so
``omega_c dt = 0.03``. A step runs compiled by default (``_Plant.step``); the right-hand side
``_Plant.rhs`` is the numpy reference the compiled step is tested against.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd

from nnems.closed_loop.droop_inverter_step import (
    MAX_DG,
    STEP_DONE,
    STEP_NOT_CONVERGED,
    plant_step,
)
from nnems.closed_loop.load_bus_iteration import solve_load_buses
from nnems.data.pv import array_power_kw
from nnems.grid.microgrid import Microgrid
from nnems.grid.network import Network, incidence
from nnems.grid.powerflow import LoadModel, per_dg

logger = logging.getLogger(__name__)

PROGRESS_EVERY_S = 5.0  # simulated seconds between progress lines in the log

if TYPE_CHECKING:
    from nnems.closed_loop.controllers import Controller

__all__ = [
    "DEMO_CAPACITY_AH",
    "Case",
    "Event",
    "NetworkDidNotConverge",
    "SimulationParameters",
    "charging_case",
    "charging_decentralised_case",
    "discharging_case",
    "simulate",
]

#: Battery capacity of the paper's closed-loop cases [Ah]. The paper does not state the
#: capacity of its Simulink batteries; its SoC_dif traces move visibly within seconds, which
#: 4500 Ah (2475 kWh at 550 V) cannot do: the charging case's 3.6 kW P_bat spread moves
#: SoC_dif by 5e-5 %/s there. With 5 Ah (2.75 kWh) the same spread moves it by about
#: 0.04 %/s, about 1 % over the 34 s after the irradiation step.
DEMO_CAPACITY_AH = 5.0

# An event or sample "at" t acts at the first step with t_k >= t - _T_EPS [s]; this absorbs
# the rounding of k * dt.
_T_EPS = 1e-9

EventKind = Literal["irradiation", "load", "enable"]


@dataclass(frozen=True)
class SimulationParameters:
    """Parameters of the reduced-order dynamic model and its integration.

    The microgrid itself (network, droop, batteries, load model) is the stages' one
    :class:`nnems.grid.microgrid.Microgrid`; these are the model's own parameters.

    Parameters
    ----------
    omega_c_rad_s : float
        Cut-off of the first-order power-measurement filters [rad/s]; Pogaku et al. (2007),
        Table I: 31.41.
    tau_pv_s : float
        Time constant of the PV output following its MPPT power [s]; not in the paper (its
        Fig. shows P_pv settling within a fraction of a second); 0.1 is typical of a
        perturb-and-observe MPPT with a boost converter.
    dt_s : float
        Integration step [s].
    output_interval_s : float
        Interval of the returned samples [s]; a multiple of ``dt_s``.
    pv_c1, pv_c2 : float
        Panel line ``P_panel = c1 Irr + c2`` [W per W/m2], [W]; the fit of the paper's table.
    n_panels : int
        Panels per DG [-]; the paper: 8 x 29 = 232.
    method : {"rk4", "euler"}
        Fixed-step integration scheme; Euler needs one network solve per step instead of 4.
    network_tol_pu : float
        Convergence tolerance of the load-bus voltage iteration, largest change [p.u.].
    network_max_iter : int
        Most fixed-point iterations per network solve.
    network_kernel : {"compiled", "numpy"}
        How a step is computed: compiled, the whole RK4 step in one call
        (:mod:`nnems.closed_loop.droop_inverter_step`, with the load-bus iteration of
        :mod:`nnems.closed_loop.load_bus_iteration`), or the numpy reference, ``_Plant.rhs``
        per stage with the numpy iteration (a 40 s case takes about 10 times as long,
        ``benchmarks/bench_dynamics.py``); they agree to rounding.
    """

    omega_c_rad_s: float = 31.41
    tau_pv_s: float = 0.1
    dt_s: float = 1e-3
    output_interval_s: float = 1e-2
    pv_c1: float = 0.30717
    pv_c2: float = -2.19443
    n_panels: int = 232
    method: Literal["rk4", "euler"] = "rk4"
    network_tol_pu: float = 1e-11
    network_max_iter: int = 60
    network_kernel: Literal["compiled", "numpy"] = "compiled"

    def __post_init__(self) -> None:
        for name in ("omega_c_rad_s", "tau_pv_s", "dt_s", "output_interval_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.method not in ("rk4", "euler"):
            raise ValueError(f"method must be 'rk4' or 'euler', got {self.method!r}")
        if not (isinstance(self.network_max_iter, int) and self.network_max_iter >= 1):
            raise ValueError(
                f"network_max_iter must be an integer of at least 1, got {self.network_max_iter!r}"
            )
        if self.network_kernel not in ("compiled", "numpy"):
            raise ValueError(
                f"network_kernel must be 'compiled' or 'numpy', got {self.network_kernel!r}"
            )
        ratio = self.output_interval_s / self.dt_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"output_interval_s ({self.output_interval_s}) must be a multiple of dt_s "
                f"({self.dt_s})"
            )

    @classmethod
    def from_config(
        cls,
        dynamics: Mapping[str, Any],
        pv_line: Mapping[str, float] | None = None,
        n_panels: int = 232,
    ) -> SimulationParameters:
        """``simulation.dynamics``, the fitted panel line (``pv_fit.json``; the paper's fit when
        None) and the panels per DG (``pv.n_panels``, as the profiles and the OPF)."""
        pv = (
            {}
            if pv_line is None
            else {"pv_c1": float(pv_line["c1"]), "pv_c2": float(pv_line["c2"])}
        )
        return cls(
            omega_c_rad_s=dynamics["omega_c_rad_s"],
            tau_pv_s=dynamics["tau_pv_s"],
            dt_s=dynamics["dt_s"],
            output_interval_s=dynamics["output_interval_s"],
            method=dynamics["method"],
            network_tol_pu=dynamics["network_tol_pu"],
            network_max_iter=dynamics["network_max_iter"],
            n_panels=int(n_panels),
            **pv,
        )


@dataclass(frozen=True)
class Event:
    """A step change during a simulation, applied at the first step with ``t >= t_s``.

    Parameters
    ----------
    t_s : float
        Time of the event [s].
    kind : {"irradiation", "load", "enable"}
        ``"irradiation"``: the irradiation of DG ``dg`` becomes ``irr_w_m2``; ``"load"``:
        ``p_kw`` and ``q_kvar`` are added to the load of bus ``bus`` (not scaled by the
        case's load scale); ``"enable"``: the controller takes over the set-points from the
        case's fixed ``f_n``.
    dg : int, optional
        1-based DG number (1..n_dg), for ``"irradiation"``.
    irr_w_m2 : float, optional
        New irradiation [W/m2], for ``"irradiation"``.
    bus : int, optional
        The paper's 1-based bus number, for ``"load"``.
    p_kw, q_kvar : float
        Added active [kW] and reactive [kvar] load, for ``"load"``.
    """

    t_s: float
    kind: EventKind
    dg: int | None = None
    irr_w_m2: float | None = None
    bus: int | None = None
    p_kw: float = 0.0
    q_kvar: float = 0.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.t_s) or self.t_s < 0:
            raise ValueError(f"event time must be finite and >= 0, got {self.t_s}")
        if self.kind == "irradiation":
            if self.dg is None or self.irr_w_m2 is None:
                raise ValueError("an irradiation event needs dg and irr_w_m2")
            if self.irr_w_m2 < 0:
                raise ValueError(f"irradiation must not be negative, got {self.irr_w_m2}")
        elif self.kind == "load":
            if self.bus is None:
                raise ValueError("a load event needs bus (the paper's 1-based number)")
        elif self.kind != "enable":
            raise ValueError(f"unknown event kind {self.kind!r}")

    @classmethod
    def irradiation_step(cls, t_s: float, dg: int, irr_w_m2: float) -> Event:
        """Irradiation of DG ``dg`` (1-based) becomes ``irr_w_m2`` [W/m2] at ``t_s`` [s]."""
        return cls(t_s=t_s, kind="irradiation", dg=dg, irr_w_m2=irr_w_m2)

    @classmethod
    def load_step(cls, t_s: float, bus: int, p_kw: float, q_kvar: float) -> Event:
        """Add ``p_kw`` [kW] and ``q_kvar`` [kvar] to the paper's bus ``bus`` at ``t_s`` [s]."""
        return cls(t_s=t_s, kind="load", bus=bus, p_kw=p_kw, q_kvar=q_kvar)

    @classmethod
    def controller_enable(cls, t_s: float) -> Event:
        """The controller takes over the set-points at ``t_s`` [s]."""
        return cls(t_s=t_s, kind="enable")


@dataclass(frozen=True)
class Case:
    """A closed-loop test case.

    Parameters
    ----------
    name : str
        Label of the case.
    duration_s : float
        Simulated time [s].
    irr_w_m2 : float or tuple of float
        Initial irradiation, one for every DG or one per DG [W/m2].
    load_scale : float
        Multiplier of the rated loads [-].
    soc_pct : float or tuple of float
        Initial SoC, one for every DG or one per DG [%].
    f_n : float or tuple of float
        Fixed droop set-point(s) until the controller is enabled [p.u.].
    events : tuple of Event
        Applied in time order (events at the same time in list order).
    capacity_ah : float or tuple of float, optional
        Battery capacity, one for every DG or one per DG [Ah]; replaces the microgrid's.

    Notes
    -----
    Without an ``"enable"`` event the controller is in charge from ``t = 0``.
    """

    name: str
    duration_s: float
    irr_w_m2: float | tuple[float, ...]
    load_scale: float
    soc_pct: float | tuple[float, ...]
    f_n: float | tuple[float, ...]
    events: tuple[Event, ...] = ()
    capacity_ah: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("irr_w_m2", "soc_pct", "f_n", "capacity_ah"):
            value = getattr(self, name)
            if value is not None and not np.isscalar(value):
                object.__setattr__(self, name, tuple(float(v) for v in np.ravel(value)))
            elif value is not None:
                object.__setattr__(self, name, float(value))
        object.__setattr__(self, "events", tuple(self.events))
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be positive, got {self.duration_s}")

    @classmethod
    def from_config(cls, name: str, spec: Mapping[str, Any]) -> Case:
        """A case from its configuration (``simulation.cases.<name>``)."""
        events = []
        for event in spec["events"]:
            kind = event["kind"]
            if kind == "irradiation":
                events.append(Event.irradiation_step(event["t_s"], event["dg"], event["irr_w_m2"]))
            elif kind == "load":
                events.append(
                    Event.load_step(event["t_s"], event["bus"], event["p_kw"], event["q_kvar"])
                )
            elif kind == "enable":
                events.append(Event.controller_enable(event["t_s"]))
            else:
                raise ValueError(f"case {name}: unknown event kind {kind!r}")
        return cls(
            name=name,
            duration_s=spec["duration_s"],
            irr_w_m2=spec["irr_w_m2"],
            load_scale=spec["load_scale"],
            soc_pct=spec["soc_pct"],
            f_n=spec["f_n_pu"],
            events=tuple(events),
            capacity_ah=spec["capacity_ah"],
        )

    def microgrid_of(self, microgrid: Microgrid) -> Microgrid:
        """``microgrid`` with the case's battery capacity where the case sets one: the plant
        :func:`simulate` runs, and what a controller of the case must be built on."""
        if self.capacity_ah is None:
            return microgrid
        return microgrid.with_battery(microgrid.battery.with_capacity(self.capacity_ah))

    @property
    def enable_t_s(self) -> float | None:
        """Time of the first ``"enable"`` event [s], or None."""
        times = [event.t_s for event in self.events if event.kind == "enable"]
        return min(times) if times else None

    @property
    def load_step_t_s(self) -> float | None:
        """Time of the first ``"load"`` event [s], or None."""
        times = [event.t_s for event in self.events if event.kind == "load"]
        return min(times) if times else None


def charging_case(*, capacity_ah: float = DEMO_CAPACITY_AH) -> Case:
    """The paper's "Battery charging scenario" (docs/model/closed_loop.md).

    Fixed droop at f_n = 50.25 Hz (1.005 p.u.) until 6 s; SoC 14 % on every DG; irradiation
    600 W/m2, load 1 p.u.; at 4 s the irradiation steps to 575 / 600 / 550 W/m2 on
    DG1/2/3; the controller is enabled at 6 s; 40 s.

    Parameters
    ----------
    capacity_ah : float
        Battery capacity per DG [Ah]; default ``DEMO_CAPACITY_AH``.

    Returns
    -------
    Case
    """
    return Case(
        name="charging",
        duration_s=40.0,
        irr_w_m2=600.0,
        load_scale=1.0,
        soc_pct=14.0,
        f_n=1.005,
        events=(
            Event.irradiation_step(4.0, 1, 575.0),
            Event.irradiation_step(4.0, 2, 600.0),
            Event.irradiation_step(4.0, 3, 550.0),
            Event.controller_enable(6.0),
        ),
        capacity_ah=capacity_ah,
    )


def discharging_case(*, capacity_ah: float = DEMO_CAPACITY_AH) -> Case:
    """The paper's "Battery discharging scenario" (docs/model/closed_loop.md).

    Fixed droop at f_n = 49.38 Hz (0.9876 p.u.) until 6 s; SoC 31 % on every DG;
    irradiation 150 W/m2, load 1.66 p.u. (outside the training range); at 4 s the
    irradiation steps to 150 / 140 / 130 W/m2; the controller is enabled at 6 s; at 30 s
    5 kW + 3 kvar are added on bus 15; 40 s.

    Parameters
    ----------
    capacity_ah : float
        Battery capacity per DG [Ah]; default ``DEMO_CAPACITY_AH``.

    Returns
    -------
    Case
    """
    return Case(
        name="discharging",
        duration_s=40.0,
        irr_w_m2=150.0,
        load_scale=1.66,
        soc_pct=31.0,
        f_n=49.38 / 50.0,
        events=(
            Event.irradiation_step(4.0, 1, 150.0),
            Event.irradiation_step(4.0, 2, 140.0),
            Event.irradiation_step(4.0, 3, 130.0),
            Event.controller_enable(6.0),
            Event.load_step(30.0, 15, 5.0, 3.0),
        ),
        capacity_ah=capacity_ah,
    )


def charging_decentralised_case(*, capacity_ah: float = DEMO_CAPACITY_AH) -> Case:
    """The charging scenario as run with the decentralised controllers (the paper's Fig.).

    The plant and events are those of ``charging_case``; only the name differs, so that the
    decentralised run is labelled as such.

    Parameters
    ----------
    capacity_ah : float
        Battery capacity per DG [Ah]; default ``DEMO_CAPACITY_AH``.

    Returns
    -------
    Case
    """
    return replace(charging_case(capacity_ah=capacity_ah), name="charging_decentralised")


class NetworkDidNotConverge(RuntimeError):
    """The load-bus voltage iteration did not converge within its budget."""


class _AlgebraicNetwork:
    """Load-bus voltages and DG injections for given DG bus voltages (the algebraic part).

    Buses split into the DG buses ``D`` (voltage sources) and the others ``L``. The state is
    the warm start ``v_l``, the last solution.
    """

    # Refactorise Z_0 when f has moved this far from the factorised frequency [p.u.]: the
    # correction term then contributes at most about 1e-3 to the contraction factor.
    refactor_df = 1e-3

    def __init__(
        self,
        net: Network,
        load_model: LoadModel,
        params: SimulationParameters,
        v_l0: np.ndarray,
    ) -> None:
        a = incidence(net)
        dg = np.asarray(net.dg_bus)
        if np.unique(dg).size != dg.size:
            raise ValueError("the dynamic model needs one DG per bus")
        others = np.setdiff1d(np.arange(net.n_bus), dg)
        self.dg = dg
        self.others = others
        self.a_l = a[others]
        self.a_d = a[dg]
        self.r = np.asarray(net.r_pu, dtype=float)
        self.x = np.asarray(net.x_pu, dtype=float)
        self.load_model = load_model
        self.constant_power = load_model.a_p == 0.0 and load_model.a_q == 0.0
        self.tol = params.network_tol_pu
        self.max_iter = params.network_max_iter
        self.v_l = np.array(v_l0, dtype=complex)
        # For the compiled iteration: branch ends, and each bus's index among the DG buses
        # or among the others.
        self.from_bus = np.asarray(net.from_bus, dtype=np.int64)
        self.to_bus = np.asarray(net.to_bus, dtype=np.int64)
        self.is_dg = np.zeros(net.n_bus, dtype=bool)
        self.is_dg[dg] = True
        self.position = np.empty(net.n_bus, dtype=np.int64)
        self.position[dg] = np.arange(dg.size)
        self.position[others] = np.arange(others.size)
        self.kernel = params.network_kernel
        self._factorise(1.0)

    def _factorise(self, f: float) -> None:
        y = 1.0 / (self.r + 1j * self.x * f)
        self.f_factor = f
        self.y_ll0 = (self.a_l * y) @ self.a_l.T
        self.z_ll0 = np.linalg.inv(self.y_ll0)

    def solve(
        self,
        v_d: np.ndarray,
        f: float,
        p0: np.ndarray,
        q0: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Solve the load buses; return the DG injections (complex, load included) and V_L.

        Parameters
        ----------
        v_d : numpy.ndarray of complex, shape (n_dg,)
            DG bus voltages [p.u.].
        f : float
            Network frequency [p.u.].
        p0, q0 : numpy.ndarray, shape (n_bus,)
            Nominal loads [p.u.].

        Returns
        -------
        s_dg : numpy.ndarray of complex, shape (n_dg,)
            Power delivered by each DG, network injection plus its own bus's load [p.u.].
        v_l : numpy.ndarray of complex, shape (n_bus - n_dg,)
            Voltages of the other buses [p.u.].
        """
        if abs(f - self.f_factor) > self.refactor_df:
            self._factorise(f)
        if self.kernel == "numpy":
            return self._solve_numpy(v_d, f, p0, q0)
        model = self.load_model
        converged, change, s_dg, v_l = solve_load_buses(
            self.from_bus,
            self.to_bus,
            self.is_dg,
            self.position,
            self.r,
            self.x,
            float(f),
            self.z_ll0,
            self.y_ll0,
            np.ascontiguousarray(v_d, dtype=np.complex128),
            self.v_l,
            self.others,
            self.dg,
            np.ascontiguousarray(p0, dtype=float),
            np.ascontiguousarray(q0, dtype=float),
            float(model.a_p),
            float(model.a_q),
            float(model.k_pf),
            float(model.k_qf),
            self.constant_power,
            float(self.tol),
            int(self.max_iter),
        )
        if not converged:
            raise self._not_converged(change, f)
        self.v_l = v_l
        return s_dg, v_l

    def _not_converged(self, change: float, f: float) -> NetworkDidNotConverge:
        return NetworkDidNotConverge(
            f"load-bus voltages did not converge in {self.max_iter} iterations "
            f"(last change {change:.3e} p.u., f = {f:.6f} p.u.)"
        )

    def _solve_numpy(
        self, v_d: np.ndarray, f: float, p0: np.ndarray, q0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`solve` in numpy, the compiled iteration's reference."""
        y = 1.0 / (self.r + 1j * self.x * f)
        ay_l = self.a_l * y
        # The part of Y_LL(f) not in the factorised Z_0, moved to the right-hand side.
        dy_ll = ay_l @ self.a_l.T - self.y_ll0
        b = -(ay_l @ (self.a_d.T @ v_d))
        model = self.load_model
        ff_p = 1.0 + model.k_pf * (f - 1.0)
        ff_q = 1.0 + model.k_qf * (f - 1.0)
        lo = self.others
        s_l0 = p0[lo] * ff_p + 1j * q0[lo] * ff_q
        v_l = self.v_l
        for _ in range(self.max_iter):
            if self.constant_power:
                s_l = s_l0
            else:
                magnitude = np.abs(v_l)
                s_l = p0[lo] * ff_p * magnitude**model.a_p + 1j * q0[lo] * ff_q * (
                    magnitude**model.a_q
                )
            v_new = self.z_ll0 @ (b - np.conj(s_l / v_l) - dy_ll @ v_l)
            change = np.abs(v_new - v_l).max()
            v_l = v_new
            if change < self.tol:
                break
        else:
            raise self._not_converged(change, f)
        self.v_l = v_l
        # DG current from the lines: rows D of A diag(y) A^T V.
        branch = y * (self.a_l.T @ v_l + self.a_d.T @ v_d)
        s_net = v_d * np.conj(self.a_d @ branch)
        dg = self.dg
        magnitude_d = np.abs(v_d)
        s_load_d = p0[dg] * ff_p * magnitude_d**model.a_p + 1j * q0[dg] * ff_q * (
            magnitude_d**model.a_q
        )
        return s_net + s_load_d, v_l


class _Plant:
    """Right-hand side of the reduced-order model; states as rows of a (5, n_dg) array.

    Rows: 0 delta [rad], 1 P_f [p.u.], 2 Q_f [p.u.], 3 P_pv [kW], 4 SoC [%].
    """

    def __init__(self, microgrid: Microgrid, params: SimulationParameters) -> None:
        net, droop = microgrid.network, microgrid.droop
        self.n_dg = net.n_dg
        if params.network_kernel == "compiled" and net.n_dg > MAX_DG:
            raise ValueError(
                f"the compiled dynamic model takes at most {MAX_DG} DGs, the network has "
                f"{net.n_dg}: use SimulationParameters(network_kernel='numpy')"
            )
        self.s_base_kva = net.s_base_kva
        self.omega_base = 2.0 * np.pi * net.f_base_hz
        self.m_p = droop.m_p if droop.equal_slopes else droop.m_p_per_dg(net.n_dg)
        self.n_q = droop.n_q if droop.equal_slopes else droop.n_q_per_dg(net.n_dg)
        self.v_n = np.broadcast_to(np.asarray(droop.v_n, dtype=float), (net.n_dg,))
        self.omega_c = params.omega_c_rad_s
        self.tau_pv = params.tau_pv_s
        # The SoC law of every stage (nnems.grid.battery), in its rate form.
        self.battery = microgrid.battery
        self.network: _AlgebraicNetwork | None = None
        # Work arrays and fixed arguments of the compiled step.
        self._stage_rates = np.zeros((4, 5, self.n_dg))
        self._stage_f = np.zeros(4)
        self._kernel_constants: tuple[Any, ...] | None = None

    def frequencies(self, x: np.ndarray, f_n: np.ndarray) -> tuple[np.ndarray, float]:
        """Each inverter's frequency and the common one, ``mean_i omega_i`` [p.u.]."""
        omega = f_n - self.m_p * x[1]
        # sum / n: numpy's mean to the bit (its own definition), without its overhead.
        return omega, float(omega.sum() / omega.size)

    def rhs(
        self,
        x: np.ndarray,
        f_n: np.ndarray,
        p_mppt_kw: np.ndarray,
        p0: np.ndarray,
        q0: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Time derivative of the state, the DG powers, the common f and the load voltages.

        Returns
        -------
        dx : numpy.ndarray, shape (5, n_dg)
            Derivatives [rad/s], [p.u./s], [p.u./s], [kW/s], [%/s].
        s_dg : numpy.ndarray of complex, shape (n_dg,)
            Instantaneous inverter outputs [p.u.].
        f : float
            Common frequency [p.u.].
        v_l : numpy.ndarray of complex
            Voltages of the non-DG buses [p.u.].
        """
        assert self.network is not None
        omega, f = self.frequencies(x, f_n)
        e = self.v_n - self.n_q * x[2]
        v_d = e * np.exp(1j * x[0])
        s_dg, v_l = self.network.solve(v_d, f, p0, q0)
        p_bat_kw = s_dg.real * self.s_base_kva - x[3]
        dx = np.empty_like(x)
        dx[0] = self.omega_base * (omega - f)
        dx[1] = self.omega_c * (s_dg.real - x[1])
        dx[2] = self.omega_c * (s_dg.imag - x[2])
        dx[3] = (p_mppt_kw - x[3]) / self.tau_pv
        dx[4] = self.battery.soc_rate_pct_per_s(p_bat_kw)
        return dx, s_dg, f, v_l

    def step(
        self,
        x: np.ndarray,
        f_n: np.ndarray,
        p_mppt_kw: np.ndarray,
        p0: np.ndarray,
        q0: np.ndarray,
        dt: float,
        *,
        rk4: bool,
        advance: bool,
    ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """One integration step from ``x`` with the inputs held.

        Returns the first stage's DG powers ``s_dg`` [p.u.], common frequency ``f`` [p.u.]
        and load-bus voltages ``v_l`` [p.u.] (the sample at the step's start), and the state
        at the step's end (``x`` itself when not ``advance``: the last sample).

        With the compiled network kernel the whole step is one call of
        :func:`nnems.closed_loop.droop_inverter_step.plant_step`; with ``"numpy"`` it is
        :meth:`rhs` per stage, the reference.
        """
        network = self.network
        assert network is not None
        if network.kernel == "numpy":
            k1, s_dg, f, v_l = self.rhs(x, f_n, p_mppt_kw, p0, q0)
            if not advance:
                return s_dg, f, v_l, x
            if not rk4:
                return s_dg, f, v_l, x + dt * k1
            k2 = self.rhs(x + 0.5 * dt * k1, f_n, p_mppt_kw, p0, q0)[0]
            k3 = self.rhs(x + 0.5 * dt * k2, f_n, p_mppt_kw, p0, q0)[0]
            k4 = self.rhs(x + dt * k3, f_n, p_mppt_kw, p0, q0)[0]
            return s_dg, f, v_l, x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if self._kernel_constants is None:
            self._kernel_constants = self._constants_of(network)
        n_stages = 4 if rk4 and advance else 1
        s_dg = np.empty(self.n_dg, dtype=np.complex128)
        v_l = np.empty_like(network.v_l)
        x_next = np.empty_like(x) if advance else x
        f_n = np.ascontiguousarray(f_n, dtype=float)
        p_mppt_kw = np.ascontiguousarray(p_mppt_kw, dtype=float)
        p0 = np.ascontiguousarray(p0, dtype=float)
        q0 = np.ascontiguousarray(q0, dtype=float)
        stage = 0
        while True:
            status, stage, change = plant_step(
                x, f_n, p_mppt_kw, p0, q0, dt, n_stages, advance, stage,
                self._stage_rates, self._stage_f, network.v_l, network.z_ll0, network.y_ll0,
                network.f_factor, network.refactor_df, s_dg, v_l, x_next,
                *self._kernel_constants,
            )  # fmt: skip
            if status == STEP_DONE:
                return s_dg, float(self._stage_f[0]), v_l, x_next
            f = float(self._stage_f[stage])
            if status == STEP_NOT_CONVERGED:
                raise network._not_converged(change, f)
            # The reference refactorises in the same place: before this stage's solve.
            network._factorise(f)

    def _constants_of(self, network: _AlgebraicNetwork) -> tuple[Any, ...]:
        """The arguments of ``plant_step`` that do not change during a run, in its order."""
        n_dg = self.n_dg

        def per_dg_array(value: Any) -> np.ndarray:
            return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), (n_dg,)))

        battery, model = self.battery, network.load_model
        return (
            per_dg_array(self.m_p),
            per_dg_array(self.n_q),
            per_dg_array(self.v_n),
            float(self.omega_base),
            float(self.omega_c),
            float(self.tau_pv),
            float(self.s_base_kva),
            per_dg_array(battery.soc_rate_per_cell_kw),
            float(battery.eta_charge),
            float(battery.eta_discharge),
            network.from_bus,
            network.to_bus,
            network.is_dg,
            network.position,
            network.r,
            network.x,
            network.others,
            network.dg,
            float(model.a_p),
            float(model.a_q),
            float(model.k_pf),
            float(model.k_qf),
            network.constant_power,
            float(network.tol),
            int(network.max_iter),
        )


def _columns(n_dg: int) -> list[str]:
    names = ["t", "f"]
    for prefix in ("f_n", "P_inv", "Q_inv", "P_pv", "P_bat", "SoC", "SoC_dif"):
        names += [f"{prefix}_{i}" for i in range(1, n_dg + 1)]
    names.append("SoC_avg")
    names += [f"irr_{i}" for i in range(1, n_dg + 1)]
    return [*names, "V_min", "V_max"]


@dataclass
class _Inputs:
    """What the events move during a run: irradiation, MPPT power and nominal loads."""

    irr: np.ndarray  # per DG [W/m2]
    p_mppt_kw: np.ndarray  # per DG [kW]
    p0: np.ndarray  # per bus [p.u.]
    q0: np.ndarray  # per bus [p.u.]
    enabled: bool


def _checked_events(case: Case, net: Network) -> list[tuple[Event, int | None]]:
    """The case's events in time order, each with the 0-based bus of a load event."""
    events = sorted(case.events, key=lambda event: event.t_s)  # stable: ties keep list order
    checked = []
    for event in events:
        bus = None
        if event.kind == "irradiation" and not 1 <= int(event.dg) <= net.n_dg:
            raise ValueError(
                f"case {case.name}: irradiation event for DG {event.dg}: the DGs are 1..{net.n_dg}"
            )
        if event.kind == "load":
            bus = net.bus_position(event.bus, f"case {case.name}: load event bus")
        checked.append((event, bus))
    return checked


def _initial_state(
    microgrid: Microgrid, plant: _Plant, params: SimulationParameters, f_n: np.ndarray,
    inputs: _Inputs, soc0: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """The exact steady state at the fixed set-points (nothing moves without an event)."""
    net = microgrid.network
    steady = microgrid.solve(f_n, p_load_pu=inputs.p0, q_load_pu=inputs.q0)
    v_complex = steady.v * np.exp(1j * steady.theta)
    others = np.setdiff1d(np.arange(net.n_bus), net.dg_bus)
    plant.network = _AlgebraicNetwork(net, microgrid.load_model, params, v_complex[others])
    x = np.empty((5, net.n_dg))
    x[0] = steady.theta[net.dg_bus]
    x[1] = steady.p_inv
    x[2] = steady.q_inv
    x[3] = inputs.p_mppt_kw
    x[4] = soc0
    return x


def _apply_event(event: Event, bus: int | None, inputs: _Inputs, mppt, s_base: float) -> None:
    if event.kind == "irradiation":
        inputs.irr[int(event.dg) - 1] = float(event.irr_w_m2)
        inputs.p_mppt_kw = mppt(inputs.irr)
    elif event.kind == "load":
        inputs.p0[bus] += event.p_kw / s_base
        inputs.q0[bus] += event.q_kvar / s_base
    else:
        inputs.enabled = True


def _output_row(
    t: float, f: float, f_n: np.ndarray, x: np.ndarray, s_dg: np.ndarray, v_l: np.ndarray,
    irr: np.ndarray, plant: _Plant,
) -> np.ndarray:  # fmt: skip
    """One row of :func:`_columns` at time ``t``."""
    s_base = plant.s_base_kva
    p_inv_kw = s_dg.real * s_base
    soc = x[4]
    soc_avg = soc.mean()
    v_magnitudes = np.abs(v_l)
    e = plant.v_n - plant.n_q * x[2]
    return np.concatenate(
        [
            [t, f],
            f_n,
            p_inv_kw,
            s_dg.imag * s_base,
            x[3],
            p_inv_kw - x[3],
            soc,
            soc - soc_avg,
            [soc_avg],
            irr,
            [min(v_magnitudes.min(), e.min()), max(v_magnitudes.max(), e.max())],
        ]
    )


def simulate(
    case: Case,
    controller: Controller,
    microgrid: Microgrid,
    params: SimulationParameters | None = None,
) -> pd.DataFrame:
    """Simulate a closed-loop case with the reduced-order droop-inverter model.

    The initial state is the exact steady state (the microgrid's droop power flow) at the
    case's fixed ``f_n``, load and irradiation, so that without events nothing moves. At
    every step the events due are applied, then the set-points are chosen: the case's fixed
    ``f_n`` before its ``"enable"`` event, ``controller.setpoints(t, measurement)`` from
    then on, held over the step.

    The measurement (``nnems.closed_loop.controllers.Measurement``) is what a controller
    can see at the step: the common frequency ``mean_i omega_i`` and each ``omega_i`` (with
    the set-points of the previous step), the filtered inverter powers ``P_f`` (the
    inverters' own measurement), the PV powers, the SoCs and the applied set-points.

    Parameters
    ----------
    case : Case
        Initial conditions and events; its ``capacity_ah`` replaces the microgrid's.
    controller : Controller
        Set-point controller (``nnems.closed_loop.controllers``); ``reset(n_dg)`` first.
    microgrid : Microgrid
        Network, droop, batteries and load model.
    params : SimulationParameters, optional
        Model and integration parameters; default ``SimulationParameters()``.

    Returns
    -------
    pandas.DataFrame
        One row per output interval, ``t`` from 0 to the duration: ``t`` [s], ``f`` [p.u.],
        ``f_n_i`` [p.u.] (applied from ``t`` on), ``P_inv_i`` [kW], ``Q_inv_i`` [kvar]
        (instantaneous), ``P_pv_i``, ``P_bat_i`` [kW], ``SoC_i``, ``SoC_dif_i``
        (``SoC_i - SoC_avg``), ``SoC_avg`` [%], ``irr_i`` [W/m2], ``V_min``, ``V_max``
        [p.u.] over all buses. ``attrs`` holds ``case``, ``enable_t_s`` and
        ``load_step_t_s`` (None when absent).

    Raises
    ------
    ValueError
        If the case's per-DG data or the controller's set-points have the wrong length, or
        an event names a DG or bus that does not exist.
    NetworkDidNotConverge
        If the load-bus voltage iteration fails (a voltage collapse).
    """
    from nnems.closed_loop.controllers import Measurement

    params = SimulationParameters() if params is None else params
    microgrid = case.microgrid_of(microgrid)
    net = microgrid.network
    n_dg, s_base = net.n_dg, net.s_base_kva
    f_n_fixed = per_dg(case.f_n, n_dg, f"case {case.name}: f_n", copy=True)
    soc0 = per_dg(case.soc_pct, n_dg, f"case {case.name}: soc_pct", copy=True)
    events = _checked_events(case, net)

    def mppt(irradiation: np.ndarray) -> np.ndarray:
        return np.asarray(array_power_kw(irradiation, params.pv_c1, params.pv_c2, params.n_panels))

    irr = per_dg(case.irr_w_m2, n_dg, f"case {case.name}: irr_w_m2", copy=True)
    inputs = _Inputs(
        irr=irr,
        p_mppt_kw=mppt(irr),
        p0=np.asarray(net.p_load_rated_pu, dtype=float) * case.load_scale,
        q0=np.asarray(net.q_load_rated_pu, dtype=float) * case.load_scale,
        enabled=case.enable_t_s is None,
    )
    # The EMS's load measurement: total nominal load over the total rated load [-].
    rated_p_total = float(np.sum(net.p_load_rated_pu))
    plant = _Plant(microgrid, params)
    x = _initial_state(microgrid, plant, params, f_n_fixed, inputs, soc0)

    dt = params.dt_s
    n_steps = int(round(case.duration_s / dt))
    stride = int(round(params.output_interval_s / dt))
    columns = _columns(n_dg)
    out = np.empty((n_steps // stride + 1, len(columns)))
    row = 0
    controller.reset(n_dg)
    setpoints_when = getattr(controller, "setpoints_when", None)
    f_n = f_n_fixed.copy()
    next_event = 0
    rk4 = params.method == "rk4"
    progress_stride = max(1, int(round(PROGRESS_EVERY_S / dt)))
    started = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * dt
        while next_event < len(events) and events[next_event][0].t_s <= t + _T_EPS:
            _apply_event(*events[next_event], inputs, mppt, s_base)
            next_event += 1
        if inputs.enabled:

            def measure(x: np.ndarray = x, f_n: np.ndarray = f_n) -> Measurement:
                # This step's state, bound here; called during this step's call of the
                # controller, if at all.
                omega, f_measured = plant.frequencies(x, f_n)
                return Measurement(
                    f=f_measured,
                    f_local=omega,
                    p_pv_kw=x[3].copy(),
                    p_inv_kw=x[1] * s_base,
                    soc_pct=x[4].copy(),
                    f_n=f_n.copy(),
                    load_pu=float(inputs.p0.sum() / rated_p_total),
                    p_load_kw=float(inputs.p0.sum() * s_base),
                )

            if setpoints_when is not None:
                # A sampled controller reads the measurement at its samples only.
                new_f_n = np.asarray(setpoints_when(t, measure), dtype=float)
            else:
                new_f_n = np.asarray(controller.setpoints(t, measure()), dtype=float)
            if new_f_n.shape != (n_dg,):
                raise ValueError(
                    f"controller returned set-points of shape {new_f_n.shape}, expected ({n_dg},)"
                )
            f_n = new_f_n
        last = k == n_steps  # sampled, not advanced
        s_dg, f, v_l, x_next = plant.step(
            x, f_n, inputs.p_mppt_kw, inputs.p0, inputs.q0, dt, rk4=rk4, advance=not last
        )
        if k % stride == 0:
            out[row] = _output_row(t, f, f_n, x, s_dg, v_l, inputs.irr, plant)
            row += 1
        if last:
            break
        if k and k % progress_stride == 0:
            elapsed = time.perf_counter() - started
            logger.info(
                "%s: %.1f of %.1f s simulated, %.1f s wall, ETA %.1f s",
                case.name,
                t,
                case.duration_s,
                elapsed,
                elapsed * (n_steps - k) / k,
            )
        x = x_next

    frame = pd.DataFrame(out[:row], columns=columns)
    frame.attrs["case"] = case.name
    frame.attrs["enable_t_s"] = case.enable_t_s
    frame.attrs["load_step_t_s"] = case.load_step_t_s
    frame.attrs["battery_energy_kwh"] = microgrid.battery.energy_kwh.tolist()
    return frame
