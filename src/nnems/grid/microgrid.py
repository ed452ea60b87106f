"""The microgrid, described once: network, DGs and their ratings, droop, batteries, loads.

Every stage builds one :class:`Microgrid` from the configuration (:meth:`Microgrid.from_config`)
and hands it on: the OPF (:mod:`nnems.opf.step`) takes its network, droop, batteries and load
model; the learning stage evaluates set-points through its exact power flow; the closed loop
(:mod:`nnems.closed_loop`) drives it. A change to a DG's rating, a battery or the network is
made in one place, the configuration, and reaches every stage the same way.

Per-DG quantities are arrays over the DGs in the order of ``network.dg_buses``. Ratings set
the droop slopes (``m_p,i = m_p S_ref / S_i``, :meth:`nnems.grid.powerflow.DroopParams.
from_physical`) and the power-sharing error, which is measured against each DG's share of
the total in proportion to its rating (:meth:`Microgrid.sharing_error_pct`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from nnems.grid.battery import Battery
from nnems.grid.network import Network, network_from_dict
from nnems.grid.powerflow import (
    DroopParams,
    DroopSolution,
    LoadModel,
    PowerFlowDidNotConverge,
    droop_power_flow_at,
    droop_power_flow_batch,
    per_dg,
)

__all__ = [
    "Microgrid",
    "PowerFlowSettings",
    "build_network",
    "rated_shares_kw",
    "sharing_error_pct",
]


@dataclass(frozen=True)
class PowerFlowSettings:
    """Newton's method of the exact droop power flow (``power_flow`` section).

    Parameters
    ----------
    tol_pu : float
        Largest admissible power mismatch [p.u.].
    max_iter : int
        Newton steps at most.
    """

    tol_pu: float = 1e-10
    max_iter: int = 20


def rated_shares_kw(p_inv_kw: np.ndarray, rating_kva: np.ndarray) -> np.ndarray:
    """Each DG's share of the total inverter power in proportion to its rating [kW].

    ``P_share,i = sum_j P_j S_i / sum_j S_j``; with equal ratings the paper's ``P_avg``.
    ``p_inv_kw`` has shape (..., n_dg).
    """
    p = np.asarray(p_inv_kw, dtype=float)
    rating = np.asarray(rating_kva, dtype=float)
    # A division by sum(S) / S_i: with equal ratings exactly the mean, sum / N_DG.
    return p.sum(axis=-1, keepdims=True) / (rating.sum() / rating)


def sharing_error_pct(p_inv_kw: np.ndarray, rating_kva: np.ndarray) -> np.ndarray:
    """Power-sharing error of each DG relative to its rated share [%].

    ``100 |P_i - P_share,i| / |P_share,i|`` (:func:`rated_shares_kw`); the paper's
    ``|P_inv,i - P_avg| / P_avg`` for equal ratings. NaN-free only where the shares are not
    zero; callers leave out steps where the inverters carry (almost) nothing.
    """
    p = np.asarray(p_inv_kw, dtype=float)
    share = rated_shares_kw(p, rating_kva)
    with np.errstate(invalid="ignore", divide="ignore"):
        return 100.0 * np.abs(p - share) / np.abs(share)


def build_network(config: Mapping[str, Any]) -> tuple[Network, list[str]]:
    """The network of the sections ``bases`` and ``network`` (imports pandapower).

    ``network.source``: ``cigre_lv_residential`` (the paper's feeder,
    :func:`nnems.grid.network.cigre_lv_microgrid`, buses by the paper's numbers 1..18) or
    ``pandapower_json`` (any radial network written by ``pandapower.to_json``, islanded at
    the DG buses, :func:`nnems.grid.network.islanded_from_pandapower`).

    Returns
    -------
    network : Network
    dropped : list of str
        What islanding a pandapower network dropped (empty for the CIGRE feeder).
    """
    from nnems.grid.network import (
        cigre_lv_microgrid,
        islanded_from_pandapower,
        read_pandapower_json,
    )

    bases, section = config["bases"], config["network"]
    loads = None
    if section["loads"] is not None:
        loads = {x["bus"]: (float(x["p_kw"]), float(x["q_kvar"])) for x in section["loads"]}
    common = {
        "s_base_kva": bases["s_base_kva"],
        "v_base_kv": bases["v_base_v"] / 1000.0,
        "f_base_hz": bases["f_base_hz"],
    }
    if section["source"] == "cigre_lv_residential":
        network = cigre_lv_microgrid(
            loads_kw_kvar=None if loads is None else {int(k): v for k, v in loads.items()},
            dg_buses=[int(bus) for bus in section["dg_buses"]],
            **common,
        )
        return network, []
    if section["source"] == "pandapower_json":
        path = section["pandapower_json"]
        return islanded_from_pandapower(
            read_pandapower_json(path),
            dg_buses=list(section["dg_buses"]),
            loads_kw_kvar=loads,
            source=str(path),
            **common,
        )
    raise ValueError(f"network.source: unknown source {section['source']!r}")


@dataclass(frozen=True, eq=False)
class Microgrid:
    """The islanded microgrid: the one description every stage uses.

    Parameters
    ----------
    network : Network
        Buses, lines, rated loads and the DG buses, in per unit.
    droop : DroopParams
        P-f and Q-V droop of the grid-forming inverters (per-DG slopes from the ratings).
    battery : Battery
        One battery per DG.
    rating_kva : numpy.ndarray, shape (n_dg,)
        Rating of each DG's inverter [kVA]: its share of the load and its sharing error.
    load_model : LoadModel
        Voltage and frequency dependence of the loads.
    power_flow : PowerFlowSettings
        Newton's method of the exact droop power flow.
    """

    network: Network
    droop: DroopParams
    battery: Battery
    rating_kva: np.ndarray
    load_model: LoadModel = LoadModel()
    power_flow: PowerFlowSettings = PowerFlowSettings()

    def __post_init__(self) -> None:
        n_dg = self.network.n_dg
        rating = per_dg(self.rating_kva, n_dg, "network.dg_rating_kva", copy=True)
        if not np.all(rating > 0):
            raise ValueError(f"network.dg_rating_kva must be positive, got {rating.tolist()}")
        rating.setflags(write=False)
        object.__setattr__(self, "rating_kva", rating)
        if self.battery.n_dg != n_dg:
            raise ValueError(f"{self.battery.n_dg} batteries for {n_dg} DGs")
        for name, value in (("m_p", self.droop.m_p), ("n_q", self.droop.n_q)):
            per_dg(value, n_dg, f"droop.{name}")
        per_dg(self.droop.v_n, n_dg, "droop.v_n_pu")

    @classmethod
    def from_config(
        cls, config: Mapping[str, Any], network_file: str | Path | None = None
    ) -> Microgrid:
        """The microgrid of the sections ``bases``, ``network``, ``droop``, ``battery`` and
        ``power_flow``.

        ``network_file`` (the rule ``build_network``'s ``network.json``) spares a job the
        import of pandapower, which costs more than a day of OPF steps.
        """
        if network_file is not None:
            network = network_from_dict(json.loads(Path(network_file).read_text()))
        else:
            network, _ = build_network(config)
        bases, section, droop = config["bases"], config["network"], config["droop"]
        n_dg = network.n_dg
        rating = per_dg(section["dg_rating_kva"], n_dg, "network.dg_rating_kva", copy=True)
        droop_params = DroopParams.from_physical(
            droop["m_p_rad_s_per_kw"],
            droop["n_q_v_per_kvar"],
            v_n_pu=droop["v_n_pu"],
            s_base_kva=bases["s_base_kva"],
            v_base_v=bases["v_base_v"],
            f_base_hz=bases["f_base_hz"],
            rating_kva=rating,
            rating_ref_kva=droop["rating_ref_kva"],
        )
        pf = config["power_flow"]
        return cls(
            network=network,
            droop=droop_params,
            battery=Battery.from_config(config["battery"], n_dg),
            rating_kva=rating,
            load_model=LoadModel(**{k: float(v) for k, v in section["load_model"].items()}),
            power_flow=PowerFlowSettings(
                tol_pu=float(pf["tolerance_pu"]), max_iter=int(pf["max_iterations"])
            ),
        )

    # -- what the stages read ------------------------------------------------------------------

    @property
    def n_dg(self) -> int:
        """Number of DGs."""
        return self.network.n_dg

    @property
    def s_base_kva(self) -> float:
        """Power base [kVA]."""
        return self.network.s_base_kva

    @property
    def equal_ratings(self) -> bool:
        """True when every DG has the same rating."""
        return bool(np.all(self.rating_kva == self.rating_kva[0]))

    def with_battery(self, battery: Battery) -> Microgrid:
        """The same microgrid with other batteries (the 40 s cases' small stores)."""
        return replace(self, battery=battery)

    def with_network(self, network: Network) -> Microgrid:
        """The same microgrid on another network of as many DGs (a load step, say)."""
        return replace(self, network=network)

    def rated_shares_kw(self, p_inv_kw: np.ndarray) -> np.ndarray:
        """Each DG's rated share of the total inverter power [kW] (:func:`rated_shares_kw`)."""
        return rated_shares_kw(p_inv_kw, self.rating_kva)

    def sharing_error_pct(self, p_inv_kw: np.ndarray) -> np.ndarray:
        """Power-sharing error of each DG relative to its rated share [%]."""
        return sharing_error_pct(p_inv_kw, self.rating_kva)

    # -- the exact droop power flow -----------------------------------------------------------

    def solve(
        self,
        f_n: float | Sequence[float] | np.ndarray,
        *,
        load_scale: float = 1.0,
        p_load_pu: np.ndarray | None = None,
        q_load_pu: np.ndarray | None = None,
        x0: DroopSolution | None = None,
        retry_flat: bool = False,
    ) -> DroopSolution:
        """The exact steady state at set-points ``f_n`` [p.u.] (the droop power flow).

        Parameters
        ----------
        f_n : float or array_like
            No-load frequency set-points [p.u.].
        load_scale : float
            Multiplier of the rated loads [-], unless ``p_load_pu``/``q_load_pu`` are given.
        p_load_pu, q_load_pu : numpy.ndarray, optional
            Nominal load of each bus [p.u.].
        x0 : DroopSolution, optional
            Warm start.
        retry_flat : bool
            When the warm start fails, try once more from a flat start.

        Raises
        ------
        PowerFlowDidNotConverge
            No steady state within the iteration budget (from both starts).
        """
        try:
            return self.solver_at(
                load_scale=load_scale, p_load_pu=p_load_pu, q_load_pu=q_load_pu, x0=x0
            )(f_n)
        except PowerFlowDidNotConverge:
            if not retry_flat or x0 is None:
                raise
        return self.solver_at(
            load_scale=load_scale, p_load_pu=p_load_pu, q_load_pu=q_load_pu, x0=None
        )(f_n)

    def solver_at(
        self,
        *,
        load_scale: float = 1.0,
        p_load_pu: np.ndarray | None = None,
        q_load_pu: np.ndarray | None = None,
        x0: DroopSolution | None = None,
    ) -> Callable[[float | Sequence[float] | np.ndarray], DroopSolution]:
        """``f_n -> self.solve(f_n, ..., x0=x0)`` at these loads (no retry), with what does not
        depend on ``f_n`` done once (:func:`nnems.grid.powerflow.droop_power_flow_at`)."""
        return droop_power_flow_at(
            self.network,
            droop=self.droop,
            load_scale=load_scale,
            p_load_pu=p_load_pu,
            q_load_pu=q_load_pu,
            load_model=self.load_model,
            x0=x0,
            tol=self.power_flow.tol_pu,
            max_iter=self.power_flow.max_iter,
        )

    def solve_batch(self, f_n_rows: np.ndarray, load_scale_rows: np.ndarray) -> dict:
        """Many operating points, warm-started in sequence
        (:func:`nnems.grid.powerflow.droop_power_flow_batch`)."""
        return droop_power_flow_batch(
            self.network,
            f_n_rows,
            load_scale_rows,
            self.droop,
            load_model=self.load_model,
            tol=self.power_flow.tol_pu,
            max_iter=self.power_flow.max_iter,
        )
