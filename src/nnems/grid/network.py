"""The islanded microgrid: the residential feeder of the CIGRE LV benchmark network.

The paper's test system is the residential feeder (buses R1..R18 = the paper's buses 1..18,
17 underground cables) of the CIGRE low-voltage benchmark, islanded: the MV/LV transformer,
bus R0, the external grid, the industrial and commercial feeders and the benchmark's own
loads are dropped, and three grid-forming DGs sit on buses 1, 14 and 18. The line data are
read from pandapower's copy of the benchmark, ``pandapower.networks.create_cigre_network_lv``.

Everything here is in per unit on ``s_base_kva`` (three-phase), ``v_base_kv`` (line-to-line)
and ``f_base_hz``. Buses are indexed from 0 (index 0 = the paper's bus 1); the public
functions that take the paper's bus numbers say so.

The radial structure (parents, paths from bus 1, downstream sets, incidence) is what the
linearised network model of the OPF (LinDistFlow) is written in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pandapower.auxiliary import pandapowerNet

__all__ = [
    "DEFAULT_DG_BUSES",
    "DEFAULT_LOADS_KW_KVAR",
    "Network",
    "NetworkFileError",
    "cigre_lv_microgrid",
    "downstream_buses",
    "incidence",
    "islanded_from_pandapower",
    "network_from_dict",
    "network_to_dict",
    "parent_of",
    "path_lines",
    "read_pandapower_json",
    "to_pandapower",
]

#: The paper's Table "Load data": bus number (1-based) -> (P [kW], Q [kvar]) at profile 1.0.
DEFAULT_LOADS_KW_KVAR: dict[int, tuple[float, float]] = {
    11: (1.62, 1.00),
    15: (16.15, 10.01),
    16: (6.52, 4.04),
    17: (1.62, 1.00),
    18: (7.08, 4.39),
}

#: The paper's DG locations (1-based bus numbers).
DEFAULT_DG_BUSES: tuple[int, ...] = (1, 14, 18)

_N_RESIDENTIAL_BUSES = 18


def _frozen_array(values: object, dtype: type) -> np.ndarray:
    """Return a read-only copy, so that a frozen ``Network`` cannot be changed in place."""
    array = np.array(values, dtype=dtype)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Network:
    """A radial, balanced three-phase network in per unit.

    Equality is identity (``eq=False``): comparing arrays element-wise has no single truth
    value, and identity makes a ``Network`` hashable, so that solvers can cache what they
    precompute for it.

    Parameters
    ----------
    bus_names : tuple of str
        One name per bus; index 0 is the root (the paper's bus 1, pandapower's R1).
    from_bus, to_bus : numpy.ndarray of int
        0-based end buses of each line; ``from_bus`` is the parent side (towards bus 0).
    r_pu, x_pu : numpy.ndarray of float
        Series resistance and reactance of each line at ``f_base_hz`` [p.u.].
    p_load_rated_pu, q_load_rated_pu : numpy.ndarray of float
        Load of each bus at profile value 1.0 [p.u.].
    dg_bus : numpy.ndarray of int
        0-based bus of each DG.
    s_base_kva : float
        Three-phase power base [kVA].
    v_base_kv : float
        Line-to-line voltage base [kV].
    f_base_hz : float
        Frequency base [Hz]; the frequency at which ``x_pu`` holds.

    Raises
    ------
    ValueError
        If the arrays disagree in length, the lines do not form a tree rooted at bus 0 with
        every ``from_bus`` the parent of its ``to_bus``, an impedance is not positive, a load
        is negative, or a DG sits on a bus that does not exist.
    """

    bus_names: tuple[str, ...]
    from_bus: np.ndarray
    to_bus: np.ndarray
    r_pu: np.ndarray
    x_pu: np.ndarray
    p_load_rated_pu: np.ndarray
    q_load_rated_pu: np.ndarray
    dg_bus: np.ndarray
    s_base_kva: float = 100.0
    v_base_kv: float = 0.4
    f_base_hz: float = 50.0
    bus_numbers: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "bus_names", tuple(str(name) for name in self.bus_names))
        numbers = (
            tuple(range(1, len(self.bus_names) + 1))
            if self.bus_numbers is None
            else tuple(int(n) for n in self.bus_numbers)
        )
        object.__setattr__(self, "bus_numbers", numbers)
        for name, dtype in (
            ("from_bus", np.int64),
            ("to_bus", np.int64),
            ("r_pu", np.float64),
            ("x_pu", np.float64),
            ("p_load_rated_pu", np.float64),
            ("q_load_rated_pu", np.float64),
            ("dg_bus", np.int64),
        ):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), dtype))
        self._validate()

    def _validate(self) -> None:
        n_bus = self.n_bus
        if len(self.bus_numbers) != n_bus or len(set(self.bus_numbers)) != n_bus:
            raise ValueError(f"bus_numbers must be {n_bus} distinct integers, one per bus")
        if len(set(self.bus_names)) != n_bus:
            raise ValueError("bus names must be distinct")
        n_line = n_bus - 1
        for name in ("from_bus", "to_bus", "r_pu", "x_pu"):
            if getattr(self, name).shape != (n_line,):
                raise ValueError(
                    f"{name} must have n_bus - 1 = {n_line} entries (a radial network), "
                    f"got shape {getattr(self, name).shape}"
                )
        for name in ("p_load_rated_pu", "q_load_rated_pu"):
            if getattr(self, name).shape != (n_bus,):
                raise ValueError(f"{name} must have n_bus = {n_bus} entries")
        if np.any(self.p_load_rated_pu < 0) or np.any(self.q_load_rated_pu < 0):
            raise ValueError("rated loads must not be negative")
        if np.any(self.r_pu <= 0) or np.any(self.x_pu <= 0):
            raise ValueError("line resistances and reactances must be positive")
        if self.dg_bus.ndim != 1 or self.dg_bus.size == 0:
            raise ValueError("at least one DG bus is needed (an island has no slack)")
        if np.any((self.dg_bus < 0) | (self.dg_bus >= n_bus)):
            raise ValueError(f"DG buses must be 0-based indices below {n_bus}: {self.dg_bus}")
        for name in ("from_bus", "to_bus"):
            ends = getattr(self, name)
            if np.any((ends < 0) | (ends >= n_bus)):
                raise ValueError(f"{name} must hold 0-based bus indices below {n_bus}")
        # A tree rooted at bus 0: every other bus is the child end of exactly one line ...
        if sorted(self.to_bus.tolist()) != list(range(1, n_bus)):
            raise ValueError(
                "every bus but the root (index 0) must be the to_bus of exactly one line"
            )
        # ... and walking up from any bus reaches the root without a cycle.
        parent = parent_of(self)
        for bus in range(n_bus):
            node, steps = bus, 0
            while node != 0:
                node = parent[node]
                steps += 1
                if steps > n_bus:
                    raise ValueError(f"bus {bus} is on a cycle, not connected to the root")

    def bus_position(self, bus: int | str, what: str = "bus") -> int:
        """0-based index of a bus given by its number (int) or its name (str).

        Numbers are the network's own: the paper's 1..18 for the CIGRE feeder, pandapower's
        bus index for a network read from a pandapower file (:func:`islanded_from_pandapower`).

        Raises
        ------
        ValueError
            Naming ``what`` when no bus has that number or name.
        """
        if isinstance(bus, str):
            if bus not in self.bus_names:
                raise ValueError(
                    f"{what} {bus!r}: no bus of that name (buses: {', '.join(self.bus_names)})"
                )
            return self.bus_names.index(bus)
        if isinstance(bus, bool) or int(bus) != bus or int(bus) not in self.bus_numbers:
            raise ValueError(
                f"{what} {bus!r}: no bus of that number (bus numbers: "
                f"{', '.join(map(str, self.bus_numbers))})"
            )
        return self.bus_numbers.index(int(bus))

    @property
    def n_bus(self) -> int:
        """Number of buses."""
        return len(self.bus_names)

    @property
    def n_line(self) -> int:
        """Number of lines (``n_bus - 1``, radial)."""
        return int(self.from_bus.size)

    @property
    def n_dg(self) -> int:
        """Number of DGs (grid-forming inverters)."""
        return int(self.dg_bus.size)

    @property
    def z_base_ohm(self) -> float:
        """Impedance base, ``v_base_kv**2 / s_base_kva`` [ohm]."""
        return self.v_base_kv**2 / (self.s_base_kva / 1000.0)

    @property
    def total_rated_load_kw(self) -> float:
        """Sum of the rated active loads [kW]."""
        return float(self.p_load_rated_pu.sum() * self.s_base_kva)

    @property
    def total_rated_load_kvar(self) -> float:
        """Sum of the rated reactive loads [kvar]."""
        return float(self.q_load_rated_pu.sum() * self.s_base_kva)


def parent_of(net: Network) -> np.ndarray:
    """Parent bus of every bus (towards bus 0).

    Parameters
    ----------
    net : Network
        The radial network.

    Returns
    -------
    numpy.ndarray of int, shape (n_bus,)
        0-based parent of each bus; -1 for the root.
    """
    parent = np.full(net.n_bus, -1, dtype=np.int64)
    parent[net.to_bus] = net.from_bus
    return parent


def _parent_line_of(net: Network) -> np.ndarray:
    """Index of the line that feeds each bus from its parent; -1 for the root."""
    parent_line = np.full(net.n_bus, -1, dtype=np.int64)
    parent_line[net.to_bus] = np.arange(net.n_line)
    return parent_line


def path_lines(net: Network) -> list[np.ndarray]:
    """Lines on the path from bus 0 to every bus.

    Parameters
    ----------
    net : Network
        The radial network.

    Returns
    -------
    list of numpy.ndarray of int
        Entry ``k`` lists the 0-based line indices from the root down to bus ``k`` (empty for
        the root), ordered from the root outwards.
    """
    parent = parent_of(net)
    parent_line = _parent_line_of(net)
    paths: list[np.ndarray] = []
    for bus in range(net.n_bus):
        lines: list[int] = []
        node = bus
        while node != 0:
            lines.append(int(parent_line[node]))
            node = int(parent[node])
        paths.append(np.array(lines[::-1], dtype=np.int64))
    return paths


def downstream_buses(net: Network) -> list[np.ndarray]:
    """Buses in the subtree below every bus, the bus itself included.

    In LinDistFlow the flow on the line that feeds bus ``k`` is the sum of the net loads of
    ``downstream_buses(net)[k]``.

    Parameters
    ----------
    net : Network
        The radial network.

    Returns
    -------
    list of numpy.ndarray of int
        Entry ``k`` holds the sorted 0-based indices of bus ``k`` and all its descendants.
    """
    below: list[set[int]] = [{bus} for bus in range(net.n_bus)]
    for bus, path in enumerate(path_lines(net)):
        for line in path:
            below[int(net.from_bus[line])].add(bus)
    return [np.array(sorted(members), dtype=np.int64) for members in below]


def incidence(net: Network) -> np.ndarray:
    """Node-branch incidence matrix.

    Parameters
    ----------
    net : Network
        The network.

    Returns
    -------
    numpy.ndarray of float, shape (n_bus, n_line)
        +1 at (``from_bus[l]``, ``l``), -1 at (``to_bus[l]``, ``l``), 0 elsewhere; the bus
        admittance matrix is ``A @ diag(y) @ A.T``.
    """
    matrix = np.zeros((net.n_bus, net.n_line))
    lines = np.arange(net.n_line)
    matrix[net.from_bus, lines] = 1.0
    matrix[net.to_bus, lines] = -1.0
    return matrix


def _check_bus_numbers(numbers: Sequence[int], what: str) -> None:
    unknown = sorted(n for n in numbers if not 1 <= int(n) <= _N_RESIDENTIAL_BUSES)
    if unknown:
        raise ValueError(
            f"unknown {what} bus number(s) {unknown}: the feeder's buses are "
            f"1..{_N_RESIDENTIAL_BUSES}"
        )


def cigre_lv_microgrid(
    *,
    loads_kw_kvar: Mapping[int, tuple[float, float]] | None = None,
    dg_buses: Sequence[int] | None = None,
    s_base_kva: float = 100.0,
    v_base_kv: float = 0.4,
    f_base_hz: float = 50.0,
) -> Network:
    """Build the paper's islanded microgrid from pandapower's CIGRE LV benchmark.

    Keeps buses R1..R18 and the 17 residential lines between them (types UG1 trunk and UG3
    laterals, series impedance ``r_ohm_per_km * length_km`` etc. divided by ``parallel``);
    line capacitance is neglected.

    Parameters
    ----------
    loads_kw_kvar : mapping of int to (float, float), optional
        Paper's bus number (1..18) -> rated (P [kW], Q [kvar]); default
        ``DEFAULT_LOADS_KW_KVAR`` (the paper's Table "Load data").
    dg_buses : sequence of int, optional
        Paper's bus numbers (1..18) of the DGs; default ``DEFAULT_DG_BUSES`` = (1, 14, 18).
    s_base_kva : float
        Three-phase power base [kVA].
    v_base_kv : float
        Line-to-line voltage base [kV].
    f_base_hz : float
        Frequency base [Hz]; pandapower's reactances are at 50 Hz.

    Returns
    -------
    Network
        Bus ``k`` (0-based) is the paper's bus ``k + 1`` and is named ``"R{k+1}"``.

    Raises
    ------
    ValueError
        For a bus number outside 1..18, a negative load, or no DG.
    """
    import pandapower.networks as pn

    loads = DEFAULT_LOADS_KW_KVAR if loads_kw_kvar is None else dict(loads_kw_kvar)
    dgs = list(DEFAULT_DG_BUSES if dg_buses is None else dg_buses)
    _check_bus_numbers(list(loads), "load")
    _check_bus_numbers(dgs, "DG")
    negative = {bus: pq for bus, pq in loads.items() if pq[0] < 0 or pq[1] < 0}
    if negative:
        raise ValueError(f"loads must not be negative: {negative}")
    if not dgs:
        raise ValueError("at least one DG bus is needed")

    benchmark = pn.create_cigre_network_lv()
    bus_names = tuple(f"R{k}" for k in range(1, _N_RESIDENTIAL_BUSES + 1))
    pp_index_of = {
        name: int(index)
        for index, name in benchmark.bus["name"].items()
        if name.removeprefix("Bus ") in bus_names
    }
    ours_of_pp = {pp_index_of[f"Bus {name}"]: k for k, name in enumerate(bus_names)}
    lines = benchmark.line[
        benchmark.line["from_bus"].isin(ours_of_pp) & benchmark.line["to_bus"].isin(ours_of_pp)
    ]
    if len(lines) != _N_RESIDENTIAL_BUSES - 1:
        raise RuntimeError(
            f"expected 17 lines between R1..R18 in pandapower's CIGRE LV network, "
            f"found {len(lines)}: the installed pandapower's benchmark has changed"
        )

    ends = [
        (ours_of_pp[int(a)], ours_of_pp[int(b)])
        for a, b in zip(lines.from_bus, lines.to_bus, strict=True)
    ]
    from_bus, to_bus = _orient_from_root(ends, _N_RESIDENTIAL_BUSES)
    z_base_ohm = v_base_kv**2 / (s_base_kva / 1000.0)
    r_ohm = (lines["r_ohm_per_km"] * lines["length_km"] / lines["parallel"]).to_numpy()
    x_ohm = (lines["x_ohm_per_km"] * lines["length_km"] / lines["parallel"]).to_numpy()
    # pandapower's reactances hold at the network's own frequency; rescale them to f_base.
    x_ohm = x_ohm * f_base_hz / float(benchmark.f_hz)

    p_load = np.zeros(_N_RESIDENTIAL_BUSES)
    q_load = np.zeros(_N_RESIDENTIAL_BUSES)
    for bus, (p_kw, q_kvar) in loads.items():
        p_load[int(bus) - 1] += p_kw / s_base_kva
        q_load[int(bus) - 1] += q_kvar / s_base_kva

    return Network(
        bus_names=bus_names,
        from_bus=from_bus,
        to_bus=to_bus,
        r_pu=r_ohm / z_base_ohm,
        x_pu=x_ohm / z_base_ohm,
        p_load_rated_pu=p_load,
        q_load_rated_pu=q_load,
        dg_bus=np.array(dgs, dtype=np.int64) - 1,
        s_base_kva=s_base_kva,
        v_base_kv=v_base_kv,
        f_base_hz=f_base_hz,
    )


class NetworkFileError(ValueError):
    """A network file that cannot be islanded into a radial microgrid; the message names the
    file, the element (bus, line, switch) and the problem."""


def read_pandapower_json(path: str | Path) -> pandapowerNet:
    """A pandapower network from a file written by ``pandapower.to_json``.

    Raises
    ------
    NetworkFileError
        The file is missing or pandapower cannot read it; the message names the file.
    """
    import pandapower as pp

    path = Path(path)
    if not path.is_file():
        raise NetworkFileError(f"{path}: network file not found")
    try:
        return pp.from_json(str(path))
    except Exception as error:  # noqa: BLE001 - any failure to parse is a bad file
        raise NetworkFileError(
            f"{path}: not a network written by pandapower.to_json ({type(error).__name__}: {error})"
        ) from None


def _pandapower_bus(pp_net: pandapowerNet, bus: int | str, what: str, source: str) -> int:
    """pandapower's index of a bus given by index (int) or name (str)."""
    if isinstance(bus, str):
        matches = pp_net.bus.index[pp_net.bus["name"].astype(str) == bus].tolist()
        if len(matches) != 1:
            raise NetworkFileError(
                f"{source}: {what} {bus!r}: "
                + ("no bus of that name" if not matches else f"{len(matches)} buses of that name")
            )
        return int(matches[0])
    if isinstance(bus, bool) or int(bus) != bus or int(bus) not in pp_net.bus.index:
        raise NetworkFileError(f"{source}: {what} {bus!r}: no bus of that index")
    return int(bus)


def islanded_from_pandapower(
    pp_net: pandapowerNet,
    *,
    dg_buses: Sequence[int | str],
    loads_kw_kvar: Mapping[int | str, tuple[float, float]] | None = None,
    s_base_kva: float = 100.0,
    v_base_kv: float = 0.4,
    f_base_hz: float = 50.0,
    source: str = "<pandapower network>",
) -> tuple[Network, list[str]]:
    """Island a radial pandapower network at its DG buses.

    Islanding opens the network's connection to the upstream grid: external grids and
    transformers are dropped, and the island is what the in-service lines (with closed line
    switches) connect to the DG buses. Everything else is dropped and reported: the buses not
    connected to a DG (the medium-voltage side, say), out-of-service lines and lines behind
    open switches, static generators, storage, shunts and generators (the DGs replace them),
    the line capacitances (neglected, as for the CIGRE feeder). Bus ``0`` of the result is the
    first DG's bus; the others follow breadth-first, so every line runs from parent to child.

    Parameters
    ----------
    pp_net : pandapowerNet
        The network, e.g. from :func:`read_pandapower_json`.
    dg_buses : sequence of int or str
        The DGs' buses: pandapower bus indices (int) or bus names (str).
    loads_kw_kvar : mapping, optional
        Rated load per bus (index or name) -> (P [kW], Q [kvar]) at profile value 1.0; by
        default the network's own in-service loads (``p_mw``, ``q_mvar`` times ``scaling``).
    s_base_kva, v_base_kv, f_base_hz : float
        Bases [kVA], [kV line-to-line], [Hz]; every island bus must have ``vn_kv ==
        v_base_kv``; reactances are rescaled from the network's ``f_hz`` to ``f_base_hz``.
    source : str
        The file, for messages.

    Returns
    -------
    network : Network
        ``bus_numbers`` are pandapower's bus indices, ``bus_names`` its bus names.
    dropped : list of str
        One message per kind of element dropped, for the job's log.

    Raises
    ------
    NetworkFileError
        A DG or load bus that does not exist, two DGs on one bus, DGs not connected to each
        other after islanding, a bus-bus switch, a line of zero impedance, a meshed island (the
        OPF's LinDistFlow model needs a radial feeder), a bus voltage other than ``v_base_kv``.
    """
    dgs = [_pandapower_bus(pp_net, bus, "DG bus", source) for bus in dg_buses]
    if not dgs:
        raise NetworkFileError(f"{source}: at least one DG bus is needed (an island has no slack)")
    if len(set(dgs)) != len(dgs):
        raise NetworkFileError(f"{source}: two DGs on one bus in {list(dg_buses)}")
    dropped: list[str] = []
    for table in ("ext_grid", "trafo", "trafo3w", "sgen", "gen", "storage", "shunt", "ward"):
        frame = getattr(pp_net, table, None)
        if frame is not None and len(frame):
            dropped.append(f"{len(frame)} {table} element(s) (islanded; the DGs replace them)")
    switches = pp_net.switch
    bus_bus = switches[switches["et"] == "b"] if len(switches) else switches
    if len(bus_bus):
        raise NetworkFileError(
            f"{source}: bus-bus switches {bus_bus.index.tolist()} are not supported; merge the "
            "buses they join (or remove open ones) before islanding"
        )
    lines = pp_net.line[pp_net.line["in_service"].astype(bool)]
    if len(lines) < len(pp_net.line):
        dropped.append(f"{len(pp_net.line) - len(lines)} out-of-service line(s)")
    if len(switches):
        open_lines = set(
            switches[(switches["et"] == "l") & ~switches["closed"].astype(bool)]["element"]
        )
        if open_lines:
            dropped.append(f"line(s) {sorted(open_lines)} behind open switches")
            lines = lines[~lines.index.isin(open_lines)]
    neighbours: dict[int, list[tuple[int, int]]] = {}
    for index, a, b in zip(lines.index, lines.from_bus, lines.to_bus, strict=True):
        neighbours.setdefault(int(a), []).append((int(b), int(index)))
        neighbours.setdefault(int(b), []).append((int(a), int(index)))
    # Breadth-first from the first DG: the island, its order, and each line's orientation.
    order, parent_line = [dgs[0]], {dgs[0]: -1}
    frontier, ends = [dgs[0]], []
    while frontier:
        bus = frontier.pop(0)
        for other, line in sorted(neighbours.get(bus, [])):
            if other not in parent_line:
                parent_line[other] = line
                order.append(other)
                ends.append((bus, other, line))
                frontier.append(other)
    missing = [dg_buses[k] for k, bus in enumerate(dgs) if bus not in parent_line]
    if missing:
        raise NetworkFileError(
            f"{source}: DG bus(es) {missing} are not connected to DG bus {dg_buses[0]!r} once "
            "the upstream grid is dropped"
        )
    island_lines = lines[lines.from_bus.isin(order) & lines.to_bus.isin(order)]
    if len(island_lines) != len(order) - 1:
        raise NetworkFileError(
            f"{source}: the island of {len(order)} buses has {len(island_lines)} lines: it is "
            "meshed, and the OPF's linear network model (LinDistFlow) needs a radial feeder"
        )
    others = sorted(set(pp_net.bus.index) - set(order))
    if others:
        dropped.append(f"{len(others)} bus(es) not connected to a DG: {others}")
    levels = pp_net.bus.loc[order, "vn_kv"].astype(float)
    wrong = levels[levels != v_base_kv]
    if len(wrong):
        raise NetworkFileError(
            f"{source}: bus {int(wrong.index[0])} has vn_kv = {wrong.iloc[0]} kV; every island "
            f"bus must be at the voltage base {v_base_kv} kV (bases.v_base_v)"
        )
    position = {bus: k for k, bus in enumerate(order)}
    z_base_ohm = v_base_kv**2 / (s_base_kva / 1000.0)
    chosen = lines.loc[[line for _, _, line in ends]]
    r_ohm = (chosen["r_ohm_per_km"] * chosen["length_km"] / chosen["parallel"]).to_numpy(float)
    x_ohm = (chosen["x_ohm_per_km"] * chosen["length_km"] / chosen["parallel"]).to_numpy(float)
    zero = [int(i) for i, r, x in zip(chosen.index, r_ohm, x_ohm, strict=True) if r <= 0 or x <= 0]
    if zero:
        raise NetworkFileError(
            f"{source}: line(s) {zero} have zero resistance or reactance; the droop power flow "
            "and the OPF need a positive impedance on every line (merge their buses instead)"
        )
    if "c_nf_per_km" in chosen and (chosen["c_nf_per_km"] > 0).any():
        dropped.append("the line capacitances (c_nf_per_km; neglected, as for the CIGRE feeder)")
    x_ohm = x_ohm * f_base_hz / float(pp_net.f_hz)

    p_load = np.zeros(len(order))
    q_load = np.zeros(len(order))
    if loads_kw_kvar is None:
        loads = pp_net.load[pp_net.load["in_service"].astype(bool)]
        outside = sorted(set(loads.bus.astype(int)) - set(order))
        if outside:
            dropped.append(f"the loads on bus(es) {outside}, outside the island")
        for bus, p_mw, q_mvar, scaling in zip(
            loads.bus, loads.p_mw, loads.q_mvar, loads.scaling, strict=True
        ):
            if int(bus) in position:
                p_load[position[int(bus)]] += 1000.0 * p_mw * scaling / s_base_kva
                q_load[position[int(bus)]] += 1000.0 * q_mvar * scaling / s_base_kva
    else:
        for bus, (p_kw, q_kvar) in loads_kw_kvar.items():
            index = _pandapower_bus(pp_net, bus, "load bus", source)
            if index not in position:
                raise NetworkFileError(f"{source}: load bus {bus!r} is not in the island")
            p_load[position[index]] += p_kw / s_base_kva
            q_load[position[index]] += q_kvar / s_base_kva
    if np.any(p_load < 0) or np.any(q_load < 0):
        raise NetworkFileError(f"{source}: a negative load (generation as load is not supported)")
    names = [str(pp_net.bus.at[bus, "name"]) for bus in order]
    if len(set(names)) != len(names) or any(not n or n == "None" for n in names):
        names = [f"bus {bus}" for bus in order]  # pandapower does not require unique names
    network = Network(
        bus_names=tuple(names),
        from_bus=np.array([position[a] for a, _, _ in ends], dtype=np.int64),
        to_bus=np.array([position[b] for _, b, _ in ends], dtype=np.int64),
        r_pu=r_ohm / z_base_ohm,
        x_pu=x_ohm / z_base_ohm,
        p_load_rated_pu=p_load,
        q_load_rated_pu=q_load,
        dg_bus=np.array([position[bus] for bus in dgs], dtype=np.int64),
        s_base_kva=s_base_kva,
        v_base_kv=v_base_kv,
        f_base_hz=f_base_hz,
        bus_numbers=tuple(order),
    )
    return network, dropped


def _orient_from_root(ends: list[tuple[int, int]], n_bus: int) -> tuple[np.ndarray, np.ndarray]:
    """Orient every line from the parent (bus-0 side) to the child, by breadth-first search.

    pandapower's line table happens to list the parent first; orienting explicitly keeps the
    ``Network`` invariant independent of that.
    """
    neighbours: dict[int, list[tuple[int, int]]] = {bus: [] for bus in range(n_bus)}
    for line, (a, b) in enumerate(ends):
        neighbours[a].append((b, line))
        neighbours[b].append((a, line))
    from_bus = np.full(len(ends), -1, dtype=np.int64)
    to_bus = np.full(len(ends), -1, dtype=np.int64)
    visited = {0}
    frontier = [0]
    while frontier:
        bus = frontier.pop(0)
        for other, line in neighbours[bus]:
            if other not in visited:
                visited.add(other)
                from_bus[line], to_bus[line] = bus, other
                frontier.append(other)
    if len(visited) != n_bus:
        raise ValueError(f"buses {sorted(set(range(n_bus)) - visited)} are not connected")
    return from_bus, to_bus


def to_pandapower(
    net: Network,
    f_pu: float = 1.0,
    *,
    p_load_pu: np.ndarray | None = None,
    q_load_pu: np.ndarray | None = None,
    load_scale: float = 1.0,
) -> pandapowerNet:
    """Build a fresh pandapower network of the same buses and lines, at frequency ``f_pu``.

    Each line becomes a 1 km line with the ``Network``'s impedance in ohm and no
    capacitance; its reactance is multiplied by ``f_pu`` (pandapower's own ``f_hz`` only
    scales capacitances). Loads are constant PQ. No source is added: the caller places an
    ``ext_grid`` (slack) and ``sgen`` as the operating point requires.

    Parameters
    ----------
    net : Network
        The network.
    f_pu : float
        Frequency at which the reactances are evaluated [p.u.].
    p_load_pu, q_load_pu : numpy.ndarray, optional
        Load of each bus [p.u.]; default ``load_scale`` times the rated loads.
    load_scale : float
        Multiplier of the rated loads when ``p_load_pu``/``q_load_pu`` are not given [-].

    Returns
    -------
    pandapowerNet
        Buses named as ``net.bus_names``, pandapower bus index ``k`` = our bus ``k``; one
        load per bus with a non-zero load.
    """
    import pandapower as pp

    p_load = net.p_load_rated_pu * load_scale if p_load_pu is None else np.asarray(p_load_pu)
    q_load = net.q_load_rated_pu * load_scale if q_load_pu is None else np.asarray(q_load_pu)
    s_base_mva = net.s_base_kva / 1000.0

    pp_net = pp.create_empty_network(f_hz=net.f_base_hz, sn_mva=s_base_mva)
    # The vectorised create_* functions: one call per table instead of one per element.
    pp.create_buses(
        pp_net,
        nr_buses=net.n_bus,
        vn_kv=net.v_base_kv,
        name=list(net.bus_names),
        index=list(range(net.n_bus)),
    )
    pp.create_lines_from_parameters(
        pp_net,
        from_buses=net.from_bus.tolist(),
        to_buses=net.to_bus.tolist(),
        length_km=1.0,
        r_ohm_per_km=(net.r_pu * net.z_base_ohm).tolist(),
        x_ohm_per_km=(net.x_pu * net.z_base_ohm * f_pu).tolist(),
        c_nf_per_km=0.0,
        max_i_ka=1.0,
        name=[
            f"Line {net.bus_names[a]}-{net.bus_names[b]}"
            for a, b in zip(net.from_bus, net.to_bus, strict=True)
        ],
    )
    loaded = np.flatnonzero((p_load != 0) | (q_load != 0))
    if loaded.size:
        pp.create_loads(
            pp_net,
            buses=loaded.tolist(),
            p_mw=(p_load[loaded] * s_base_mva).tolist(),
            q_mvar=(q_load[loaded] * s_base_mva).tolist(),
        )
    return pp_net


def network_to_dict(net: Network) -> dict[str, object]:
    """Plain data of a network (JSON-able), for jobs that should not import pandapower."""
    return {
        "bus_names": list(net.bus_names),
        "from_bus": net.from_bus.tolist(),
        "to_bus": net.to_bus.tolist(),
        "r_pu": net.r_pu.tolist(),
        "x_pu": net.x_pu.tolist(),
        "p_load_rated_pu": net.p_load_rated_pu.tolist(),
        "q_load_rated_pu": net.q_load_rated_pu.tolist(),
        "dg_bus": net.dg_bus.tolist(),
        "s_base_kva": net.s_base_kva,
        "v_base_kv": net.v_base_kv,
        "f_base_hz": net.f_base_hz,
        "bus_numbers": list(net.bus_numbers),
    }


def network_from_dict(data: Mapping[str, object]) -> Network:
    """The inverse of :func:`network_to_dict` (validated like any ``Network``)."""
    return Network(**data)
