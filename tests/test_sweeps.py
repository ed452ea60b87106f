"""Sweeps expand a grid into named, valid scenarios."""

from __future__ import annotations

import json
import logging
import re

import pandas as pd
import pytest
import yaml
from checkout import clean_checkout, snakemake

from nnems.pipeline.config import ConfigError, deep_merge, validate_config
from nnems.pipeline.job import Job
from nnems.pipeline.sweeps import (
    MAX_NAME_LENGTH,
    comparison_rows,
    estimate_jobs,
    expand_sweep,
    load_sweeps,
    log_plan,
    nested,
    plan_report,
    sweep_points,
    sweep_scenarios,
)
from nnems.pipeline.tracking import flatten_params
from nnems.stages.sweeps import compare_sweep, sweep_table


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


# --- injective names (issue 10, item 2) ----------------------------------------------------


def _run_wildcard(repo) -> re.Pattern:
    """The `run` wildcard's constraint, read from the rules (names must match it)."""
    text = (repo / "workflow/rules/common.smk").read_text()
    return re.compile(re.search(r'\brun="([^"]+)"', text).group(1))


def test_mappings_with_the_same_values_in_swapped_key_order_are_one_configuration():
    swapped = [{"low": 1.0, "high": 1.1}, {"high": 1.1, "low": 1.0}]
    both = (
        r'one configuration twice: the points \(profiles\.gains=\{"low": 1\.0, "high": 1\.1\}\) '
        r'and \(profiles\.gains=\{"high": 1\.1, "low": 1\.0\}\)'
    )
    with pytest.raises(ConfigError, match=both):
        expand_sweep({"name": "g", "grid": {"profiles.gains": swapped}})


def test_mappings_with_different_assignments_are_different_scenarios():
    # Both print "1_100" without their keys: the old label made them one scenario.
    penalties = [
        {"curtailment_per_kw": 1, "shedding_per_kw": 100},
        {"shedding_per_kw": 1, "curtailment_per_kw": 100},
    ]
    scenarios = expand_sweep({"name": "p", "grid": {"opf.penalties": penalties}})
    assert len(scenarios) == 2
    assert [s["opf"]["penalties"] for s in scenarios.values()] == penalties
    first, second = scenarios
    assert first.startswith("p-penalties1_100_") and second.startswith("p-penalties1_100_")
    assert first != second


def test_paths_that_print_alike_are_three_scenarios(repo):
    paths = ["irr a.csv", "irr/a.csv", "irr_a.csv"]
    scenarios = expand_sweep({"name": "i", "grid": {"profiles.irradiance.path": paths}})
    assert len(scenarios) == 3
    assert [s["profiles"]["irradiance"]["path"] for s in scenarios.values()] == paths
    wildcard = _run_wildcard(repo)
    for name in scenarios:
        assert name.startswith("i-pathirr_a.csv_") and wildcard.fullmatch(name)


def test_a_unique_label_stays_readable():
    # One lossy label alone in its key still names one value: no digest is needed.
    (name,) = expand_sweep({"name": "i", "grid": {"profiles.irradiance.path": ["irr a.csv"]}})
    assert name == "i-pathirr_a.csv"


def test_points_that_print_alike_across_keys_get_a_point_digest():
    # (x="1-y2", y=3) and (x="1", y="2-y3") both read "s-x1-y2-y3".
    grid = {"a.x": ["1-y2", "1"], "a.y": [3, "2-y3"]}
    names = list(expand_sweep({"name": "s", "grid": grid}))
    assert len(names) == len(set(names)) == 4
    assert sum(name.startswith("s-x1-y2-y3-") for name in names) == 2


THIRTEEN_KEYS = {
    "battery.v_bat_v": [550.0, 600.0],
    "battery.capacity_ah": [4500.0],
    "battery.soc_min_pct": [10.0],
    "battery.soc_max_pct": [90.0],
    "battery.dsoc_max_pct": [10.0],
    "battery.eta_charge": [0.95],
    "battery.eta_discharge": [0.95],
    "battery.p_max_kw": [100.0],
    "opf.f_min_pu": [0.98],
    "opf.f_max_pu": [1.02],
    "opf.v_min_pu": [0.95],
    "opf.sharing_error_max_pct": [60.0],
    "opf.loss_max_frac_rated_load": [0.1],
}


def test_a_thirteen_key_sweep_has_short_unique_valid_names(repo, default_config):
    spec = {"name": "thirteen_keys", "grid": THIRTEEN_KEYS}
    members = sweep_scenarios(spec)
    names = [member.name for member in members]
    assert len(names) == len(set(names)) == 2
    wildcard = _run_wildcard(repo)
    for member in members:
        assert len(member.name) <= MAX_NAME_LENGTH
        assert wildcard.fullmatch(member.name)
        assert member.name.startswith("thirteen_keys-v_bat_v")
        # The full point is kept, and every value reaches the parent run's params.
        assert member.point == {key: member.point[key] for key in THIRTEEN_KEYS}
        params = flatten_params(deep_merge(default_config, member.overrides))
        for key, value in member.point.items():
            assert params[key] == json.dumps(value)
    assert {m.point["battery.v_bat_v"] for m in members} == {550.0, 600.0}


def test_sweep_points_record_every_key_and_value(tmp_path):
    path = tmp_path / "thirteen.yaml"
    path.write_text(yaml.safe_dump({"name": "t", "grid": THIRTEEN_KEYS}, sort_keys=False))
    points = sweep_points([path])
    assert len(points) == 2
    for record in points.values():
        assert record["name"] == "t" and list(record["point"]) == list(THIRTEEN_KEYS)


def test_a_repeated_value_is_refused_naming_both_points():
    with pytest.raises(ConfigError, match=r"battery\.capacity_ah=2250.*battery\.capacity_ah=2250"):
        expand_sweep({"name": "x", "grid": {"battery.capacity_ah": [2250, 4500, 2250]}})


def test_a_name_repeated_by_two_sweep_files_is_refused_naming_both(tmp_path):
    # Sweep "s-x" and sweep "s" with a value holding the separator both yield this name.
    first, second = tmp_path / "first.yaml", tmp_path / "second.yaml"
    first.write_text("name: s-x\ngrid: {battery.capacity_ah: [2250]}\n")
    second.write_text("name: s\ngrid: {a.x: ['-capacity_ah2250']}\n")
    with pytest.raises(
        ConfigError,
        match=r"'s-x-capacity_ah2250' is defined twice: by .*first\.yaml \(battery\.capacity_ah="
        r'2250\) and by .*second\.yaml \(a\.x="-capacity_ah2250"\)',
    ):
        load_sweeps([first, second])


def test_two_files_of_one_sweep_name_are_refused(tmp_path):
    first, second = tmp_path / "first.yaml", tmp_path / "second.yaml"
    first.write_text("name: s\ngrid: {battery.capacity_ah: [2250]}\n")
    second.write_text("name: s\ngrid: {opf.sharing_error_max_pct: [20]}\n")
    with pytest.raises(ConfigError, match=r"first\.yaml and .*second\.yaml are both sweep 's'"):
        load_sweeps([first, second])


@pytest.mark.parametrize("name", ["-lead", "_lead", "a b", "x" * 65])
def test_a_sweep_name_that_is_no_scenario_prefix_is_refused(name):
    with pytest.raises(ConfigError, match="sweep name"):
        expand_sweep({"name": name, "grid": {"battery.capacity_ah": [2250]}})


# --- the comparison at the scenario's K (item 3) --------------------------------------------


def _member_configs(default_config, spec):
    members = sweep_scenarios(spec)
    return members, {m.name: deep_merge(default_config, m.overrides) for m in members}


def test_the_comparison_takes_k_from_each_scenario(default_config):
    spec = {
        "name": "k10",
        "base": {"stages": ["inputs", "opf"], "opf": {"fn_band": {"steps": [10]}}},
        "grid": {"battery.capacity_ah": [2250, 4500]},
    }
    rows = comparison_rows(*_member_configs(default_config, spec))
    assert [(row["scenario"], row["K"]) for row in rows] == [
        ("k10-capacity_ah2250", 10),
        ("k10-capacity_ah4500", 10),
    ]
    assert rows[0]["point"] == {"battery.capacity_ah": 2250}


def test_the_comparison_takes_every_k_of_a_scenario(default_config):
    spec = {"name": "ks", "grid": {"opf.fn_band.steps": [[5], [10, 40]]}}
    rows = comparison_rows(*_member_configs(default_config, spec))
    assert [(row["scenario"], row["K"]) for row in rows] == [
        ("ks-steps5", 5),
        ("ks-steps10_40", 10),
        ("ks-steps10_40", 40),
    ]


def test_a_scenario_without_the_opf_stage_cannot_be_compared(default_config):
    spec = {"name": "n", "base": {"stages": ["inputs"]}, "grid": {"battery.capacity_ah": [1.0]}}
    with pytest.raises(ConfigError, match=r"'n-capacity_ah1.0' does not build the opf stage"):
        comparison_rows(*_member_configs(default_config, spec))


def _summary(path, steps, shed_kwh):
    summary = {
        "K": steps,
        "p_bat_kW": {"min": -60.0, "max": 50.0},
        "sharing_error_pct": {"mean": 1.5, "max": 30.0},
        "soc_spread_pct": {"max": 0.2, "mean": 0.1},
        "shedding": {"energy_kWh": shed_kwh},
        "curtailment": {"energy_kWh": 5.0},
        "soc_rebalancing": {"time_h": None if steps == 1 else 4.5},
    }
    path.write_text(json.dumps(summary))
    return str(path)


def test_the_comparison_table_has_a_k_column(tmp_path):
    rows = [
        {
            "scenario": "s-gains1.0_1.1",
            "K": 10,
            "point": {"profiles.gains": {"low": 1.0, "high": 1.1}},
        },
        {
            "scenario": "s-gains1.0_1.1",
            "K": 40,
            "point": {"profiles.gains": {"low": 1.0, "high": 1.1}},
        },
    ]
    summaries = [_summary(tmp_path / "a.json", 10, 7.0), _summary(tmp_path / "b.json", 40, 9.0)]
    table = sweep_table(rows, summaries)
    assert list(table.columns[:3]) == ["profiles.gains", "scenario", "K"]
    assert table["K"].tolist() == [10, 40]
    assert table["shed_kWh"].tolist() == [7.0, 9.0]
    assert table["profiles.gains"].iloc[0] == '{"low": 1.0, "high": 1.1}'


def test_a_summary_of_another_k_is_refused(tmp_path):
    rows = [{"scenario": "s", "K": 10, "point": {"battery.capacity_ah": 1.0}}]
    with pytest.raises(ValueError, match=r"summary of K = 20, expected K = 10"):
        sweep_table(rows, [_summary(tmp_path / "a.json", 20, 1.0)])


def test_compare_sweep_writes_the_table_with_k_and_the_figure(tmp_path):
    rows = [
        {"scenario": f"s-capacity_ah{c}", "K": k, "point": {"battery.capacity_ah": c}}
        for c in (2250, 4500)
        for k in (10, 20)
    ]
    summaries = [_summary(tmp_path / f"{i}.json", row["K"], float(i)) for i, row in enumerate(rows)]
    table, figure = tmp_path / "s.csv", tmp_path / "fig_s.png"
    compare_sweep(
        rows=rows,
        summaries=summaries,
        name="s",
        out_table=str(table),
        out_figure=str(figure),
        job=Job(rule="compare_sweep", log=str(tmp_path / "s.log")),
    )
    written = pd.read_csv(table)
    assert written[["battery.capacity_ah", "K"]].values.tolist() == [
        [2250, 10],
        [2250, 20],
        [4500, 10],
        [4500, 20],
    ]
    assert figure.stat().st_size > 0


# --- the size of a run (item 13) -------------------------------------------------------------


def test_the_job_estimate_counts_an_opf_only_scenario(default_config):
    config = deep_merge(
        default_config,
        {
            "stages": ["inputs", "opf"],
            "opf": {"fn_band": {"steps": [20]}},
            "figures": {"opf_steps": [20]},
        },
    )
    # tracking, link, PV figure; plan; 31 days in 2 jobs of up to 16 + assemble + summarise;
    # 3 OPF figures; the labels with imbalance and the rebalancing study at K = 20.
    assert config["run"]["opf_days_per_job"] == 16
    assert estimate_jobs(config, n_days=31) == 3 + 1 + 4 + 3 + 2
    config["opf"]["imbalance"]["steps"] = []
    assert estimate_jobs(config, n_days=31) == 3 + 1 + 4 + 3
    config["run"]["opf_days_per_job"] = 1  # a job per day
    assert estimate_jobs(config, n_days=31) == 3 + 1 + 33 + 3
    config["run"]["opf_days_per_job"] = 31
    assert estimate_jobs(config, n_days=31) == 3 + 1 + 3 + 3


def _plan(default_config, n_scenarios, warn_scenarios):
    configs = {f"s{i}": default_config for i in range(n_scenarios)}
    return plan_report(
        configs,
        days=lambda run: range(31),
        input_sets=1,
        sweeps={"big": list(configs)},
        warn_scenarios=warn_scenarios,
    )


def test_a_large_run_is_warned_about(default_config):
    per_scenario = estimate_jobs(default_config, 31)
    message, warning = _plan(default_config, 51, warn_scenarios=50)
    assert "51 scenario(s), 51 of them from 1 sweep(s) (big)" in message
    assert f"about {51 * per_scenario + 3 + 1 + 1} jobs" in message
    assert f"{51 * 31 * 5} OPF days to solve" in message
    assert "estimated" in message
    assert warning is not None and "more than run.sweep_warn_scenarios = 50" in warning


def test_a_run_at_the_threshold_is_not_warned_about(default_config):
    _, warning = _plan(default_config, 50, warn_scenarios=50)
    assert warning is None


def test_log_plan_logs_the_size_and_the_warning(default_config, caplog):
    log = logging.getLogger("test_sweeps.plan")
    configs = {"a": default_config, "b": default_config}
    with caplog.at_level(logging.INFO, logger=log.name):
        log_plan(
            log,
            configs=configs,
            days=lambda run: range(2),
            input_sets=1,
            sweeps={},
            warn_scenarios=1,
        )
    levels = [record.levelno for record in caplog.records]
    assert levels == [logging.INFO, logging.WARNING]
    assert "2 scenario(s); about" in caplog.records[0].getMessage()


def test_the_warning_threshold_is_a_validated_config_key(default_config):
    assert default_config["run"]["sweep_warn_scenarios"] == 50
    default_config["run"]["sweep_warn_scenarios"] = 0
    with pytest.raises(ConfigError, match=r"run\.sweep_warn_scenarios"):
        validate_config(default_config)


@pytest.mark.parametrize("per_job", [0, 2.5, "16"])
def test_the_days_per_opf_job_must_be_a_positive_integer(default_config, per_job):
    default_config["run"]["opf_days_per_job"] = per_job
    with pytest.raises(ConfigError, match=r"run\.opf_days_per_job"):
        validate_config(default_config)


def test_the_dry_run_logs_the_size_and_warns_and_the_estimate_holds(repo, tmp_path):
    workdir = clean_checkout(repo, tmp_path)
    run = workdir / "run.yaml"
    run.write_text(
        "run:\n  sweeps: [config/sweeps/sharing_capacity.yaml, config/sweeps/pv_spread.yaml]\n"
        "  sweep_warn_scenarios: 7\n"
    )
    result = snakemake(workdir, "-n", "all", "--configfile", str(run))
    assert result.returncode == 0, result.stderr + result.stdout
    logged = result.stdout + result.stderr
    size = re.search(
        r"nnems: 8 scenario\(s\), 7 of them from 2 sweep\(s\).*about (\d+) jobs", logged
    )
    assert size, logged
    assert "more than run.sweep_warn_scenarios = 7" in logged
    total = int(re.search(r"^total\s+(\d+)$", result.stdout, re.MULTILINE).group(1))
    assert abs(int(size.group(1)) - total) <= 0.1 * total  # an estimate, within 10 %
