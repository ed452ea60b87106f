"""The batteries of the DGs: one store per DG, its state-of-charge law and its limits.

Every stage that moves a state of charge uses this one law: the OPF's battery constraints
(:mod:`nnems.opf.step`), its day planner (:mod:`nnems.opf.days`), the quasi-static month
(:mod:`nnems.closed_loop.quasi_static`) and the dynamic model's SoC rate
(:mod:`nnems.closed_loop.dynamics`). Battery power ``P_bat`` [kW] is ac-side and positive
when discharging. Discharging draws ``P_bat / eta_d`` from the cells, charging stores
``eta_c P_bat``; the store of DG ``i`` holds ``E_i = V_bat,i C_i / 1000`` [kWh]
(docs/model/battery.md). SoC is in %.

.. math:: \\Delta SoC_i = -100\\, \\Delta t\\, P_{cells,i} / E_i, \\quad
          P_{cells} = P / \\eta_d \\ (P > 0), \\ \\eta_c P \\ (P \\le 0)

With ``eta_c = eta_d = 1`` this is the paper's lossless equation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = ["Battery", "energy_kwh", "initial_soc_pct"]


def energy_kwh(v_bat_v: float | np.ndarray, capacity_ah: float | np.ndarray) -> np.ndarray:
    """Energy capacity ``V_bat C / 1000`` [kWh] of batteries of ``v_bat_v`` [V] and
    ``capacity_ah`` [Ah]."""
    return np.asarray(v_bat_v, dtype=float) * np.asarray(capacity_ah, dtype=float) / 1000.0


def _per_dg(value: float | Sequence[float] | np.ndarray, n_dg: int, key: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n_dg, float(array))
    if array.shape != (n_dg,):
        raise ValueError(f"{key} needs one value or {n_dg} values (one per DG), got {value}")
    array = array.copy()
    array.setflags(write=False)
    return array


def initial_soc_pct(battery: Mapping[str, Any], n_dg: int) -> np.ndarray:
    """``battery.soc_initial_pct``: one value for every DG or one per DG [%]."""
    return _per_dg(battery["soc_initial_pct"], n_dg, "battery.soc_initial_pct").copy()


@dataclass(frozen=True, eq=False)
class Battery:
    """The batteries of all DGs, one entry per DG in each per-DG array.

    Parameters
    ----------
    capacity_ah : numpy.ndarray, shape (n_dg,)
        Rated charge capacity of each DG's battery [Ah].
    v_bat_v : numpy.ndarray, shape (n_dg,)
        Battery voltage [V].
    p_max_kw : numpy.ndarray, shape (n_dg,)
        Converter rating [kW]; the OPF's big-M of the charge/discharge binary.
    eta_charge, eta_discharge : float
        Charge and discharge efficiencies, in (0, 1] [-].
    soc_min_pct, soc_max_pct : float
        SoC limits, common to all DGs [%] (the pairwise SoC comparison needs one scale).

    Raises
    ------
    ValueError
        A non-positive capacity, voltage or rating, an efficiency outside (0, 1], SoC limits
        not ordered inside [0, 100], or per-DG arrays of different lengths.
    """

    capacity_ah: np.ndarray
    v_bat_v: np.ndarray
    p_max_kw: np.ndarray
    eta_charge: float = 0.95
    eta_discharge: float = 0.95
    soc_min_pct: float = 10.0
    soc_max_pct: float = 90.0

    def __post_init__(self) -> None:
        capacity = np.atleast_1d(np.asarray(self.capacity_ah, dtype=float))
        n_dg = capacity.size
        for name in ("capacity_ah", "v_bat_v", "p_max_kw"):
            array = _per_dg(getattr(self, name), n_dg, f"battery.{name}")
            if not np.all(array > 0):
                raise ValueError(f"battery.{name} must be positive, got {array.tolist()}")
            object.__setattr__(self, name, array)
        for name in ("eta_charge", "eta_discharge"):
            value = float(getattr(self, name))
            if not 0.0 < value <= 1.0:
                raise ValueError(f"battery.{name} must lie in (0, 1], got {value}")
            object.__setattr__(self, name, value)
        if not 0.0 <= self.soc_min_pct < self.soc_max_pct <= 100.0:
            raise ValueError(
                f"battery SoC limits must satisfy 0 <= min < max <= 100, got "
                f"[{self.soc_min_pct}, {self.soc_max_pct}]"
            )
        object.__setattr__(self, "soc_min_pct", float(self.soc_min_pct))
        object.__setattr__(self, "soc_max_pct", float(self.soc_max_pct))
        # Derived once: the dynamic model evaluates the rate form at every integration stage.
        energy = energy_kwh(self.v_bat_v, self.capacity_ah)
        energy.setflags(write=False)
        object.__setattr__(self, "_energy_kwh", energy)
        object.__setattr__(self, "_rate_per_cell_kw", 100.0 / (energy * 3600.0))

    @classmethod
    def from_config(cls, battery: Mapping[str, Any], n_dg: int) -> Battery:
        """The ``battery`` section: per-DG keys take one value (broadcast) or one per DG."""
        return cls(
            capacity_ah=_per_dg(battery["capacity_ah"], n_dg, "battery.capacity_ah"),
            v_bat_v=_per_dg(battery["v_bat_v"], n_dg, "battery.v_bat_v"),
            p_max_kw=_per_dg(battery["p_max_kw"], n_dg, "battery.p_max_kw"),
            eta_charge=battery["eta_charge"],
            eta_discharge=battery["eta_discharge"],
            soc_min_pct=battery["soc_min_pct"],
            soc_max_pct=battery["soc_max_pct"],
        )

    def with_capacity(self, capacity_ah: float | Sequence[float]) -> Battery:
        """The same batteries with another capacity (the 40 s cases' small stores) [Ah]."""
        return replace(self, capacity_ah=_per_dg(capacity_ah, self.n_dg, "capacity_ah"))

    @property
    def n_dg(self) -> int:
        """Number of DGs (one battery each)."""
        return int(self.capacity_ah.size)

    @property
    def energy_kwh(self) -> np.ndarray:
        """Energy capacity ``V_bat C / 1000`` of each battery [kWh], shape (n_dg,)."""
        return self._energy_kwh

    @property
    def equal(self) -> bool:
        """True when every DG's battery has the same capacity and voltage."""
        return bool(np.all(self.energy_kwh == self.energy_kwh[0]))

    def cell_power_kw(self, p_bat_kw: np.ndarray | float) -> np.ndarray:
        """Power drawn from the cells for an ac-side battery power (> 0 discharges) [kW]."""
        p = np.asarray(p_bat_kw, dtype=float)
        return np.where(p > 0, p / self.eta_discharge, p * self.eta_charge)

    def soc_change_pct(self, p_bat_kw: np.ndarray | float, hours: float) -> np.ndarray:
        """SoC change over ``hours`` [h] at battery power ``p_bat_kw`` [kW] (> 0
        discharges), per DG [%]; ``p_bat_kw`` of shape (n_dg,) or (n_steps, n_dg)."""
        return -100.0 * hours * self.cell_power_kw(p_bat_kw) / self.energy_kwh

    @property
    def soc_rate_per_cell_kw(self) -> np.ndarray:
        """``dSoC/dt`` per kW drawn from the cells, ``100 / (3600 E)`` [%/s per kW], per DG;
        the coefficient of :meth:`soc_rate_pct_per_s` (and of the compiled dynamic model's)."""
        return self._rate_per_cell_kw

    def soc_rate_pct_per_s(self, p_bat_kw: np.ndarray) -> np.ndarray:
        """The rate form of :meth:`soc_change_pct`, ``dSoC/dt`` [%/s], for the dynamic model."""
        return -self._rate_per_cell_kw * self.cell_power_kw(p_bat_kw)

    def soc_per_cell_power(self, hours: float, power_base_kw: float = 1.0) -> np.ndarray:
        """SoC change [%] per unit of cell power over ``hours`` [h], the coefficient of the
        OPF's linear SoC update; ``power_base_kw`` [kW] is the power unit (S_base for p.u.)."""
        return 100.0 * hours * power_base_kw / self.energy_kwh

    def max_discharge_kw(self, soc_pct: np.ndarray, hours: float) -> np.ndarray:
        """Largest ac-side discharge power that keeps SoC >= soc_min over ``hours`` [kW]."""
        room = np.clip(np.asarray(soc_pct, dtype=float) - self.soc_min_pct, 0.0, None)
        return room / 100.0 * self.energy_kwh / hours * self.eta_discharge

    def max_charge_kw(self, soc_pct: np.ndarray, hours: float) -> np.ndarray:
        """Largest ac-side charge power that keeps SoC <= soc_max over ``hours`` [kW]."""
        room = np.clip(self.soc_max_pct - np.asarray(soc_pct, dtype=float), 0.0, None)
        return room / 100.0 * self.energy_kwh / hours / self.eta_charge

    def balanced_split_kw(self, p_bat_total_kw: np.ndarray | float) -> np.ndarray:
        """The per-DG battery powers that move every SoC alike for a total [kW]:
        ``P_i = P_total E_i / sum_j E_j``, shape (..., n_dg)."""
        # Written as a division by sum(E) / E_i: with equal batteries that is a division by
        # n_dg, exactly the paper's equal split P_total / N_DG.
        ratio = self.energy_kwh.sum() / self.energy_kwh
        return np.asarray(p_bat_total_kw, dtype=float)[..., None] / ratio

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON-able)."""
        return {
            "capacity_ah": self.capacity_ah.tolist(),
            "v_bat_v": self.v_bat_v.tolist(),
            "p_max_kw": self.p_max_kw.tolist(),
            "eta_charge": self.eta_charge,
            "eta_discharge": self.eta_discharge,
            "soc_min_pct": self.soc_min_pct,
            "soc_max_pct": self.soc_max_pct,
        }
