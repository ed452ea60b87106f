"""Tests of nnems.grid.network: the islanded CIGRE LV residential feeder."""

import numpy as np
import pandapower.networks as pn
import pytest

from nnems.grid.network import (
    Network,
    cigre_lv_microgrid,
    downstream_buses,
    incidence,
    parent_of,
    path_lines,
    to_pandapower,
)


@pytest.fixture(scope="module")
def net() -> Network:
    return cigre_lv_microgrid()


def test_has_18_buses_and_17_lines(net: Network) -> None:
    assert (net.n_bus, net.n_line) == (18, 17)


def test_bus_names_are_r1_to_r18(net: Network) -> None:
    assert net.bus_names == tuple(f"R{k}" for k in range(1, 19))


def test_dgs_sit_on_buses_1_14_18(net: Network) -> None:
    np.testing.assert_array_equal(net.dg_bus, [0, 13, 17])
    assert net.n_dg == 3


def test_total_rated_load_is_about_33_kw(net: Network) -> None:
    assert net.total_rated_load_kw == pytest.approx(32.99, abs=1e-9)


def test_loads_sit_on_the_papers_buses(net: Network) -> None:
    loaded = np.flatnonzero(net.p_load_rated_pu) + 1
    np.testing.assert_array_equal(loaded, [11, 15, 16, 17, 18])
    assert net.q_load_rated_pu[14] * net.s_base_kva == pytest.approx(10.01)


def test_every_bus_reaches_bus_1_through_its_parents(net: Network) -> None:
    parent = parent_of(net)
    assert parent[0] == -1
    for bus in range(1, net.n_bus):
        node, steps = bus, 0
        while node != 0 and steps <= net.n_bus:
            node, steps = int(parent[node]), steps + 1
        assert node == 0


def test_lines_run_from_parent_to_child(net: Network) -> None:
    np.testing.assert_array_equal(parent_of(net)[net.to_bus], net.from_bus)


def test_impedances_are_positive(net: Network) -> None:
    assert np.all(net.r_pu > 0) and np.all(net.x_pu > 0)


def test_impedance_of_line_r4_r12_matches_pandapower_by_hand(net: Network) -> None:
    benchmark = pn.create_cigre_network_lv()
    row = benchmark.line.set_index("name").loc["Line R4-R12"]
    assert row["std_type"] == "UG3"
    line = int(np.flatnonzero((net.from_bus == 3) & (net.to_bus == 11))[0])
    z_base_ohm = 0.4**2 / 0.1  # 1.6 ohm
    # UG3: 0.822 ohm/km and 0.0847 ohm/km, 35 m.
    assert net.r_pu[line] == pytest.approx(0.822 * 0.035 / z_base_ohm)
    assert net.x_pu[line] == pytest.approx(0.0847 * 0.035 / z_base_ohm)
    assert net.r_pu[line] == pytest.approx(row["r_ohm_per_km"] * row["length_km"] / z_base_ohm)


def test_z_base_is_1_6_ohm(net: Network) -> None:
    assert net.z_base_ohm == pytest.approx(1.6)


def test_incidence_columns_have_one_plus_and_one_minus(net: Network) -> None:
    matrix = incidence(net)
    assert matrix.shape == (18, 17)
    np.testing.assert_array_equal(matrix.sum(axis=0), np.zeros(17))
    np.testing.assert_array_equal(np.abs(matrix).sum(axis=0), np.full(17, 2.0))
    assert matrix[3, 10] == 1.0 and matrix[11, 10] == -1.0


def test_path_to_bus_15_runs_through_the_r4_lateral(net: Network) -> None:
    path = path_lines(net)[14]
    buses_on_path = [0, *net.to_bus[path].tolist()]
    assert buses_on_path == [0, 1, 2, 3, 11, 12, 13, 14]


def test_downstream_of_bus_9_holds_buses_9_10_17_18(net: Network) -> None:
    np.testing.assert_array_equal(downstream_buses(net)[8], [8, 9, 16, 17])


def test_downstream_of_bus_1_is_everything(net: Network) -> None:
    np.testing.assert_array_equal(downstream_buses(net)[0], np.arange(18))


def test_unknown_load_bus_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown load bus"):
        cigre_lv_microgrid(loads_kw_kvar={19: (1.0, 0.5)})


def test_unknown_dg_bus_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown DG bus"):
        cigre_lv_microgrid(dg_buses=[0, 14])


def test_negative_load_is_rejected() -> None:
    with pytest.raises(ValueError, match="negative"):
        cigre_lv_microgrid(loads_kw_kvar={15: (-1.0, 0.5)})


def test_a_cycle_is_rejected(net: Network) -> None:
    to_bus = net.to_bus.copy()
    to_bus[0], to_bus[1] = 2, 1  # R1-R3 and R2-R2: bus 2 no longer reaches the root
    with pytest.raises(ValueError, match="cycle"):
        Network(
            bus_names=net.bus_names,
            from_bus=net.from_bus,
            to_bus=to_bus,
            r_pu=net.r_pu,
            x_pu=net.x_pu,
            p_load_rated_pu=net.p_load_rated_pu,
            q_load_rated_pu=net.q_load_rated_pu,
            dg_bus=net.dg_bus,
        )


def test_network_arrays_are_read_only(net: Network) -> None:
    with pytest.raises(ValueError):
        net.r_pu[0] = 1.0


def test_to_pandapower_scales_reactances_with_frequency(net: Network) -> None:
    pp_net = to_pandapower(net, 1.02, load_scale=1.5)
    np.testing.assert_allclose(pp_net.line.x_ohm_per_km, net.x_pu * net.z_base_ohm * 1.02)
    np.testing.assert_allclose(pp_net.line.r_ohm_per_km, net.r_pu * net.z_base_ohm)
    assert pp_net.load.p_mw.sum() * 1000 == pytest.approx(1.5 * 32.99)
