"""The paper's microgrid for tests: one builder, shared by conftest's fixtures and by the test
modules that need it at import time (parametrisation, module constants)."""

from __future__ import annotations

import functools

import numpy as np

from nnems.grid.battery import Battery
from nnems.grid.microgrid import Microgrid
from nnems.grid.network import Network, cigre_lv_microgrid
from nnems.grid.powerflow import DroopParams, LoadModel

#: The paper's droop slopes in p.u. (m_p = 1.5915e-3, n_q = 0.025).
DROOP = DroopParams.from_physical()


@functools.cache
def paper_network() -> Network:
    """The islanded CIGRE LV residential feeder with the paper's loads and DGs (1, 14, 18)."""
    return cigre_lv_microgrid()


def paper_battery(n_dg: int = 3, **changes: object) -> Battery:
    """The paper's batteries (4500 Ah at 550 V, 10..90 %, 0.95 each way), one per DG."""
    values = {
        "capacity_ah": np.full(n_dg, 4500.0),
        "v_bat_v": np.full(n_dg, 550.0),
        "p_max_kw": np.full(n_dg, 100.0),
        "eta_charge": 0.95,
        "eta_discharge": 0.95,
        "soc_min_pct": 10.0,
        "soc_max_pct": 90.0,
    }
    values.update(changes)
    return Battery(**values)


def paper_microgrid(
    network: Network | None = None,
    *,
    droop: DroopParams = DROOP,
    battery: Battery | None = None,
    rating_kva: float | list[float] = 100.0,
    load_model: LoadModel = LoadModel(),
) -> Microgrid:
    """The paper's microgrid, or the same description on another network or battery."""
    network = paper_network() if network is None else network
    return Microgrid(
        network=network,
        droop=droop,
        battery=paper_battery(network.n_dg) if battery is None else battery,
        rating_kva=np.broadcast_to(np.asarray(rating_kva, dtype=float), (network.n_dg,)).copy(),
        load_model=load_model,
    )
