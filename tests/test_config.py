"""Configuration validation: unknown keys, wrong types and impossible values are named."""

from __future__ import annotations

import pytest

from nnems.pipeline.config import (
    ConfigError,
    config_hash,
    deep_merge,
    scenario_config,
    validate_all_scenarios,
    validate_config,
)


def test_default_config_is_valid(default_config):
    validate_config(default_config)


def test_default_scenario_is_paper(default_config):
    assert default_config["run"]["names"] == ["paper"]
    assert list(validate_all_scenarios(default_config)) == ["paper"]


def test_unknown_key_is_named(default_config):
    default_config["battery"]["capacity_Ah"] = 4500
    with pytest.raises(ConfigError, match=r"battery: .*'capacity_Ah'"):
        validate_config(default_config)


def test_unknown_top_level_section_is_named(default_config):
    default_config["optimisation"] = {}
    with pytest.raises(ConfigError, match="optimisation"):
        validate_config(default_config)


def test_wrong_type_is_named(default_config):
    default_config["pv"]["n_panels"] = "232"
    with pytest.raises(ConfigError, match=r"pv\.n_panels: '232' is not of type 'integer'"):
        validate_config(default_config)


def test_negative_capacity_is_rejected(default_config):
    default_config["battery"]["capacity_ah"] = -4500.0
    with pytest.raises(ConfigError, match=r"battery\.capacity_ah"):
        validate_config(default_config)


@pytest.mark.parametrize(("low", "high"), [(0.0, 1.14), (1.2, 1.1), (1.0, 2.5), (-1.0, 1.0)])
def test_gain_range_outside_zero_two_is_rejected(default_config, low, high):
    default_config["profiles"]["gains"] = {"low": low, "high": high}
    with pytest.raises(ConfigError, match=r"profiles\.gains"):
        validate_config(default_config)


def test_soc_limits_must_be_ordered(default_config):
    default_config["battery"]["soc_min_pct"] = 95.0
    with pytest.raises(ConfigError, match=r"battery\.soc_min_pct"):
        validate_config(default_config)


def test_one_initial_soc_per_dg(default_config):
    default_config["battery"]["soc_initial_pct"] = [50.0, 50.0]
    with pytest.raises(ConfigError, match=r"battery\.soc_initial_pct: 2 values for 3 DGs"):
        validate_config(default_config)


@pytest.mark.parametrize(
    ("path", "value", "key"),
    [
        (("battery", "capacity_ah"), [4000.0, 4500.0], "battery.capacity_ah"),
        (("network", "dg_rating_kva"), [100.0] * 4, "network.dg_rating_kva"),
        (
            ("simulation", "cases", "charging", "irr_w_m2"),
            [600.0] * 2,
            "simulation.cases.charging.irr_w_m2",
        ),
        (
            ("simulation", "cases", "discharging", "soc_pct"),
            [31.0] * 4,
            "simulation.cases.discharging.soc_pct",
        ),
    ],
)
def test_a_per_dg_list_of_the_wrong_length_is_named_when_read(default_config, path, value, key):
    section = default_config
    for part in path[:-1]:
        section = section[part]
    section[path[-1]] = value
    with pytest.raises(ConfigError, match=rf"{key}: {len(value)} values for 3 DGs"):
        validate_config(default_config)


def test_a_four_dg_network_with_three_dg_cases_stops_when_read(default_config):
    """The failure the issue found mid-run: four DGs, the cases written for three."""
    default_config["network"]["dg_buses"] = [1, 14, 18, 11]
    default_config["battery"]["soc_initial_pct"] = 50.0
    default_config["simulation"]["cases"]["charging"]["irr_w_m2"] = [600.0, 600.0, 600.0]
    with pytest.raises(ConfigError, match=r"simulation\.cases\.charging\.irr_w_m2: 3 values for 4"):
        validate_config(default_config)


def test_an_event_for_a_dg_that_does_not_exist_is_named(default_config):
    default_config["simulation"]["cases"]["charging"]["events"][0]["dg"] = 4
    with pytest.raises(ConfigError, match=r"charging\.events\[0\]\.dg: DG 4 does not exist"):
        validate_config(default_config)


def test_a_bus_the_cigre_feeder_does_not_have_is_named(default_config):
    default_config["network"]["dg_buses"] = [1, 14, 19]
    with pytest.raises(ConfigError, match=r"network\.dg_buses: 19 is not a bus of the feeder"):
        validate_config(default_config)


def test_period_needs_an_offset(default_config):
    default_config["period"]["start"] = "2020-05-01T00:00:00"
    with pytest.raises(ConfigError, match="explicit UTC offset"):
        validate_config(default_config)


def test_unknown_scenario_is_named(default_config):
    with pytest.raises(ConfigError, match="'nosuch' is not defined"):
        scenario_config(default_config, "nosuch", scenarios={"paper": {}})


def test_scenario_override_is_validated(default_config, tmp_path):
    scenarios = tmp_path / "scenarios.yaml"
    scenarios.write_text("bad:\n  droop:\n    m_p_rad_s_per_kw: 0\n")
    default_config["run"] = {"names": ["bad"], "scenarios_file": str(scenarios), "sweeps": []}
    with pytest.raises(ConfigError, match=r"(?s)scenario .bad.*droop\.m_p_rad_s_per_kw"):
        validate_all_scenarios(default_config)


def test_deep_merge_replaces_leaves_and_keeps_siblings():
    merged = deep_merge({"a": {"b": 1, "c": [1, 2]}, "d": 3}, {"a": {"c": [9]}})
    assert merged == {"a": {"b": 1, "c": [9]}, "d": 3}


def test_config_hash_ignores_key_order():
    assert config_hash({"a": 1, "b": {"c": 2, "d": 3}}) == config_hash(
        {"b": {"d": 3, "c": 2}, "a": 1}
    )
    assert config_hash({"a": 1}) != config_hash({"a": 2})


def test_f_min_above_f_max_is_named(default_config):
    default_config["opf"]["f_min_pu"] = 1.03
    with pytest.raises(ConfigError, match=r"opf\.f_min_pu: f_min_pu must lie below f_max_pu"):
        validate_config(default_config)


def test_unknown_tie_break_is_rejected(default_config):
    default_config["opf"]["tie_break"]["kind"] = "centre"
    with pytest.raises(ConfigError, match=r"opf\.tie_break\.kind"):
        validate_config(default_config)


def test_sweeps_add_their_scenarios_to_the_runs(default_config, repo):
    default_config["run"]["sweeps"] = [str(repo / "config/sweeps/pv_spread.yaml")]
    runs = validate_all_scenarios(default_config)
    assert list(runs)[0] == "paper"
    assert "pv_spread-gains1.0_1.28" in runs
    assert runs["pv_spread-gains1.0_1.28"]["profiles"]["gains"]["high"] == 1.28
    assert runs["pv_spread-gains1.0_1.28"]["stages"] == ["inputs", "opf"]


def test_a_stage_without_the_one_before_is_rejected(default_config):
    default_config["stages"] = ["inputs", "learning"]
    with pytest.raises(ConfigError, match="learning needs opf"):
        validate_config(default_config)


@pytest.mark.parametrize("split", [[0.9, 0.1, 0.0], [1.0, 0.0, 0.0], [0.0, 0.5, 0.5]])
def test_split_needs_three_parts_above_zero(default_config, split):
    default_config["learning"]["split"] = split
    with pytest.raises(ConfigError, match=r"learning\.split: three fractions"):
        validate_config(default_config)


def test_unparseable_period_start_is_blamed_on_start(default_config):
    default_config["period"]["start"] = "first of May"
    with pytest.raises(ConfigError) as error:
        validate_config(default_config)
    message = str(error.value)
    assert "period.start: 'first of May' is not an ISO 8601 timestamp" in message
    assert "period.end" not in message


def test_unparseable_period_end_is_blamed_on_end(default_config):
    default_config["period"]["end"] = "June"
    with pytest.raises(ConfigError, match=r"period\.end: 'June' is not an ISO 8601"):
        validate_config(default_config)


@pytest.mark.parametrize("profile", ["irradiance", "load"])
def test_unknown_time_zone_is_named_at_parse_time(default_config, profile):
    default_config["profiles"][profile]["timezone"] = "Mars/Olympus"
    with pytest.raises(
        ConfigError, match=rf"profiles\.{profile}\.timezone: 'Mars/Olympus' is not an IANA"
    ):
        validate_config(default_config)


def test_known_time_zone_is_accepted(default_config):
    default_config["profiles"]["load"]["timezone"] = "Europe/Oslo"
    validate_config(default_config)


def test_a_cases_ems_must_be_one_of_its_controllers(default_config):
    default_config["simulation"]["cases"]["charging"]["ems"] = "opf"
    default_config["simulation"]["cases"]["charging"]["controllers"] = ["fixed_droop"]
    with pytest.raises(ConfigError, match=r"charging\.ems: 'opf' is not one of the case"):
        validate_config(default_config)


def test_a_case_needs_an_enable_event(default_config):
    events = default_config["simulation"]["cases"]["charging"]["events"]
    default_config["simulation"]["cases"]["charging"]["events"] = [
        e for e in events if e["kind"] != "enable"
    ]
    with pytest.raises(ConfigError, match=r"charging\.events: no enable event"):
        validate_config(default_config)


def test_every_committed_scenario_is_valid(default_config, repo, monkeypatch):
    """Every scenario of config/scenarios.yaml, as its run file would select it."""
    from nnems.pipeline.config import load_scenarios

    monkeypatch.chdir(repo)  # the scenarios refer to data/raw/ relative to the checkout
    names = list(load_scenarios(repo / "config/scenarios.yaml"))
    assert {"paper", "dark_month", "small_battery", "four_dg_unequal"} <= set(names)
    default_config["run"]["names"] = names
    resolved = validate_all_scenarios(default_config)
    assert resolved["small_battery"]["battery"]["capacity_ah"] == 900.0
