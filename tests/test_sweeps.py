"""Sweeps expand a grid into named, valid scenarios."""

from __future__ import annotations

import pytest

from nnems.config import ConfigError, deep_merge, validate_config
from nnems.sweeps import expand_sweep, load_sweeps, nested


def test_grid_expands_to_the_cartesian_product():
    scenarios = expand_sweep(
        {
            "name": "sc",
            "base": {"opf": {"fn_band": {"steps": [20]}}},
            "grid": {"opf.sharing_error_max_pct": [30, 60], "battery.capacity_ah": [2250, 4500]},
        }
    )
    assert list(scenarios) == [
        "sc-sharing_error_max_pct30-capacity_ah2250",
        "sc-sharing_error_max_pct30-capacity_ah4500",
        "sc-sharing_error_max_pct60-capacity_ah2250",
        "sc-sharing_error_max_pct60-capacity_ah4500",
    ]
    point = scenarios["sc-sharing_error_max_pct60-capacity_ah2250"]
    assert point == {
        "opf": {"fn_band": {"steps": [20]}, "sharing_error_max_pct": 60},
        "battery": {"capacity_ah": 2250},
    }


def test_list_values_get_a_safe_name():
    scenarios = expand_sweep({"name": "g", "grid": {"profiles.gains": [{"low": 1, "high": 2}]}})
    (name,) = scenarios
    assert name.startswith("g-gains") and " " not in name and "{" not in name


def test_every_point_of_the_shipped_sweeps_is_a_valid_scenario(repo, default_config):
    paths = sorted((repo / "config/sweeps").glob("*.yaml"))
    assert len(paths) >= 2
    for name, overrides in load_sweeps(paths).items():
        validate_config(deep_merge(default_config, overrides))
        assert name


def test_a_grid_key_must_be_a_list():
    with pytest.raises(ConfigError, match=r"grid\.battery\.capacity_ah must be a non-empty list"):
        expand_sweep({"name": "x", "grid": {"battery.capacity_ah": 4500}})


def test_a_misspelt_grid_key_is_caught_by_validation(default_config):
    (overrides,) = expand_sweep({"name": "x", "grid": {"battery.capacity": [1.0]}}).values()
    with pytest.raises(ConfigError, match=r"battery: .*'capacity'"):
        validate_config(deep_merge(default_config, overrides))


def test_nested_builds_the_path():
    assert nested("a.b.c", 1) == {"a": {"b": {"c": 1}}}
