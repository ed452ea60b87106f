"""The battery's state-of-charge law, shared by the OPF, the quasi-static month and the tests.

Battery power ``P_bat`` [kW] is ac-side and positive when discharging. Discharging draws
``P / eta_d`` from the store, charging stores ``eta_c P``; the store holds ``V_bat C / 1000``
[kWh] (``MODEL.md`` "Battery"). SoC is in %.
"""

from __future__ import annotations

import numpy as np

__all__ = ["energy_kwh", "soc_change_pct"]


def energy_kwh(v_bat_v: float, capacity_ah: float) -> float:
    """Energy capacity ``V_bat C`` [kWh] of a battery of ``v_bat_v`` [V] and ``capacity_ah``
    [Ah]."""
    return v_bat_v * capacity_ah / 1000.0


def soc_change_pct(
    p_bat_kw: np.ndarray | float,
    hours: float,
    energy_kwh: float,
    eta_charge: float,
    eta_discharge: float,
) -> np.ndarray:
    """SoC change over ``hours`` [h] at battery power ``p_bat_kw`` (> 0 discharges) [%].

    .. math:: \\Delta SoC = -100\\, \\Delta t\\, P_{cells} / E, \\quad
              P_{cells} = P / \\eta_d \\ (P > 0), \\ \\eta_c P \\ (P \\le 0)
    """
    p = np.asarray(p_bat_kw, dtype=float)
    drawn = np.where(p > 0, p / eta_discharge, p * eta_charge)
    return -100.0 * hours * drawn / energy_kwh
