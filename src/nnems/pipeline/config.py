"""Configuration: validation, scenarios and hashing.

The pipeline's configuration is ``config.yaml`` plus, per scenario, a mapping of overrides in
the scenarios file. Every scenario's merged configuration is checked twice: against the JSON
schema (unknown keys, types, ranges) and by the cross-field rules below (f_min < f_max, a gain
range inside (0, 2], ...). Both raise :class:`ConfigError` whose message names the key, so a
misspelt or impossible value stops the run before any job starts.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
from collections.abc import Callable, Iterable, Iterator, Mapping
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

if TYPE_CHECKING:
    import jsonschema

SCHEMA_PATH = Path(__file__).resolve().parents[3] / "workflow" / "schemas" / "config.schema.yaml"


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or physically impossible."""


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; an empty file is an empty mapping."""
    with open(path, encoding="utf-8") as handle:
        data = yaml.safe_load(handle)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def deep_merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``base`` with ``overrides`` merged in; mappings merge, everything else replaces."""
    merged = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _key_path(parts: Iterator[Any] | list[Any]) -> str:
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "<top level>"


@functools.lru_cache(maxsize=4)
def _schema_validator(schema_path: str) -> jsonschema.Draft202012Validator:
    # Parsed once per process: the Snakefile validates every scenario, every job again.
    # Imported here: a job reads its scenario's configuration and never validates it, and
    # jsonschema's import (about 80 ms) was part of every job's start.
    import jsonschema

    return jsonschema.Draft202012Validator(load_yaml(schema_path))


def validate_schema(config: Mapping[str, Any], schema_path: str | Path = SCHEMA_PATH) -> None:
    """Check ``config`` against the JSON schema; the first error names its key."""
    validator = _schema_validator(str(schema_path))
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if not errors:
        return
    messages = []
    for error in errors:
        where = _key_path(list(error.absolute_path))
        if error.validator == "additionalProperties":
            known = sorted(error.schema.get("properties", {}))
            messages.append(f"{where}: {error.message} (known keys: {', '.join(known)})")
        else:
            messages.append(f"{where}: {error.message}")
    raise ConfigError("invalid configuration:\n  " + "\n  ".join(messages))


_STAGE_NEEDS = {"opf": ["inputs"], "learning": ["opf"], "simulation": ["learning"]}

# Each rule: (key named in the error, predicate on the config, explanation).
_CrossCheck = tuple[str, Callable[[Mapping[str, Any]], bool], str]

# The formulations that see the SoC (nnems.learning.formulations; not imported here, so that
# reading a configuration does not load torch).
SOC_AWARE_FORMULATIONS = (
    "central-soc",
    "central-load",
    "decentral-soc",
    "decentral-soc-f",
    "decentral-soc-fn",
)
#: The closed-loop controllers that run them (simulation.controllers.models).
SOC_AWARE_CONTROLLERS = {
    "nn_central_soc": "central-soc",
    "nn_central_load": "central-load",
    "nn_decentral_soc": "decentral-soc",
}

# What the fixed-point study and the loop-gain bound read of the learning section
# (nnems.stages.learning.find_fixed_point, certify_loop_gain), and no more: their Snakemake
# params, so that another formulation in learning.formulations or in
# learning.small_deviation_formulations than those they study does not run them again. The
# day-blocked split that find_fixed_point trains reads the training keys
# (nnems.learning.dataset.training_config).
FIXED_POINT_LEARNING_KEYS = (
    "physics", "fixed_point", "exclude", "split", "optimiser", "max_epochs", "max_fail",
)  # fmt: skip
CERTIFY_LEARNING_KEYS = ("exclude", "seeds", "fixed_point")


def fixed_point_learning(learning: Mapping[str, Any], studied: Iterable[str]) -> dict[str, Any]:
    """find_fixed_point's slice of ``learning``: :data:`FIXED_POINT_LEARNING_KEYS`, and
    ``small_deviation_formulations`` restricted to the ``studied`` formulations."""
    studied = set(studied)
    return {
        **{key: learning[key] for key in FIXED_POINT_LEARNING_KEYS},
        "small_deviation_formulations": [
            f for f in learning["small_deviation_formulations"] if f in studied
        ],
    }


def certify_learning(learning: Mapping[str, Any]) -> dict[str, Any]:
    """certify_loop_gain's slice of ``learning``: :data:`CERTIFY_LEARNING_KEYS`."""
    return {key: learning[key] for key in CERTIFY_LEARNING_KEYS}


_CROSS_CHECKS: list[_CrossCheck] = [
    (
        "profiles.gains",
        lambda c: 0 < c["profiles"]["gains"]["low"] <= c["profiles"]["gains"]["high"] <= 2,
        "the gain range must satisfy 0 < low <= high <= 2",
    ),
    (
        "profiles.load.rescale_pu",
        lambda c: (
            c["profiles"]["load"]["rescale_pu"] is None
            or c["profiles"]["load"]["rescale_pu"][0] < c["profiles"]["load"]["rescale_pu"][1]
        ),
        "the load's minimum must lie below its peak",
    ),
    (
        "battery.soc_min_pct",
        lambda c: c["battery"]["soc_min_pct"] < c["battery"]["soc_max_pct"],
        "soc_min_pct must lie below soc_max_pct",
    ),
    (
        "battery.soc_initial_pct",
        lambda c: all(
            c["battery"]["soc_min_pct"] <= s <= c["battery"]["soc_max_pct"]
            for s in _values(c["battery"]["soc_initial_pct"])
        ),
        "every initial SoC must lie within [soc_min_pct, soc_max_pct]",
    ),
    (
        "opf.penalties.sharing_excess_per_kw",
        lambda c: (
            c["opf"]["penalties"]["sharing_excess_per_kw"]
            < c["opf"]["penalties"]["shedding_per_kw"]
        ),
        "must lie below shedding_per_kw: otherwise the OPF sheds load that the other batteries "
        "could serve rather than let a DG's sharing give way",
    ),
    (
        "opf.f_min_pu",
        lambda c: c["opf"]["f_min_pu"] < c["opf"]["f_max_pu"],
        "f_min_pu must lie below f_max_pu",
    ),
    (
        "opf.v_min_pu",
        lambda c: c["opf"]["v_min_pu"] < c["opf"]["v_max_pu"],
        "v_min_pu must lie below v_max_pu",
    ),
    (
        "opf.envelope.load_pu",
        lambda c: c["opf"]["envelope"]["load_pu"][0] < c["opf"]["envelope"]["load_pu"][1],
        "the envelope's load range must be [low, high] with low < high",
    ),
    (
        "learning.envelope",
        lambda c: not c["learning"]["envelope"] or c["opf"]["envelope"]["samples"] > 0,
        "learning.envelope is true but opf.envelope.samples is 0; set learning.envelope: false "
        "to train on the month alone",
    ),
    (
        "opf.envelope.soc_pct",
        lambda c: (
            c["battery"]["soc_min_pct"]
            < c["opf"]["envelope"]["soc_pct"]
            < c["battery"]["soc_max_pct"]
        ),
        "the envelope's SoC must lie strictly within [soc_min_pct, soc_max_pct]",
    ),
    (
        "opf.fn_band.low_pu",
        lambda c: c["opf"]["fn_band"]["low_pu"] < c["opf"]["fn_band"]["high_pu"],
        "the f_n band's low_pu must lie below its high_pu",
    ),
    (
        "opf.fn_band",
        lambda c: (
            c["opf"]["f_min_pu"] <= c["opf"]["fn_band"]["low_pu"]
            and c["opf"]["fn_band"]["high_pu"] <= c["opf"]["f_max_pu"] + 0.05
        ),
        "the f_n band must not start below f_min_pu (no f_n there could give an f in band)",
    ),
    (
        "figures.opf_steps",
        lambda c: set(c["figures"]["opf_steps"]) <= set(c["opf"]["fn_band"]["steps"]),
        "every K drawn must be one of opf.fn_band.steps",
    ),
    (
        "profiles.plausibility.load_pu_median_range",
        lambda c: (
            c["profiles"]["plausibility"]["load_pu_median_range"][0]
            < c["profiles"]["plausibility"]["load_pu_median_range"][1]
        ),
        "the range must be [low, high] with low < high",
    ),
    (
        "learning.split",
        lambda c: abs(sum(c["learning"]["split"]) - 1.0) < 1e-9,
        "the train, validation and test fractions must sum to 1",
    ),
    (
        "learning.split",
        lambda c: len(c["learning"]["split"]) == 3 and all(x > 0 for x in c["learning"]["split"]),
        "three fractions (train, validation, test), each above 0: early stopping needs a "
        "validation set and the reported metrics a test set",
    ),
    (
        "learning.paper_variant",
        lambda c: (
            c["learning"]["paper_variant"]["K"] in c["opf"]["fn_band"]["steps"]
            and c["learning"]["paper_variant"]["hidden"] in c["learning"]["hidden"]
            and c["learning"]["paper_variant"]["seed"] in c["learning"]["seeds"]
            and "central" in c["learning"]["formulations"]
        ),
        "the paper variant must be in the ablation grid (K in opf.fn_band.steps, hidden in "
        "learning.hidden, seed in learning.seeds, formulation central trained)",
    ),
    (
        "learning.best_decentral_K",
        lambda c: c["learning"]["best_decentral_K"] in c["opf"]["fn_band"]["steps"],
        "best_decentral_K must be one of opf.fn_band.steps",
    ),
    (
        "stages",
        lambda c: all(
            need in c["stages"]
            for stage, needs in _STAGE_NEEDS.items()
            if stage in c["stages"]
            for need in needs
        ),
        "a stage needs the stages before it (opf needs inputs, learning needs opf, "
        "simulation needs learning)",
    ),
    (
        "period.start",
        lambda c: _timestamp(c["period"]["start"], "period.start") is not None,
        "",
    ),
    (
        "period.end",
        lambda c: _timestamp(c["period"]["end"], "period.end") is not None,
        "",
    ),
    (
        "period.end",
        lambda c: _period_is_ordered(c["period"]),
        "the period must end after it starts",
    ),
    (
        "opf.imbalance.days",
        lambda c: (
            _period_days(c["period"]) is None
            or c["opf"]["imbalance"]["days"] <= _period_days(c["period"])
        ),
        "more days from the perturbed starts than the period has",
    ),
    (
        "profiles.irradiance.timezone",
        lambda c: _known_zone(c["profiles"]["irradiance"]["timezone"], "profiles.irradiance"),
        "",
    ),
    (
        "profiles.load.timezone",
        lambda c: _known_zone(c["profiles"]["load"]["timezone"], "profiles.load"),
        "",
    ),
]


def _timestamp(text: str, key: str):  # noqa: ANN202 - pandas is imported lazily: parse speed
    """The tz-aware timestamp of ``text``; a ConfigError naming ``key`` when it is not one."""
    import pandas as pd

    try:
        # fromisoformat first: pandas alone would read "June" as a date of the current year.
        stamp = pd.Timestamp(datetime.fromisoformat(str(text)))
    except (ValueError, TypeError) as error:
        raise ConfigError(
            f"{key}: {text!r} is not an ISO 8601 timestamp (e.g. 2020-05-01T00:00:00+00:00): "
            f"{error}"
        ) from None
    if stamp is pd.NaT:
        raise ConfigError(f"{key}: {text!r} is not a timestamp")
    if stamp.tzinfo is None:
        raise ConfigError(f"{key}: timestamp {text!r} needs an explicit UTC offset")
    return stamp


def _period_is_ordered(period: Mapping[str, Any]) -> bool:
    """start < end; True when either does not parse (its own check names it)."""
    try:
        start = _timestamp(period["start"], "period.start")
        end = _timestamp(period["end"], "period.end")
    except ConfigError:
        return True
    return start < end


def _period_days(period: Mapping[str, Any]) -> float | None:
    """The period's length [days]; None when it does not parse (its own check names it)."""
    try:
        start = _timestamp(period["start"], "period.start")
        end = _timestamp(period["end"], "period.end")
    except ConfigError:
        return None
    return (end - start).total_seconds() / 86400.0


def _known_zone(zone: str | None, key: str) -> bool:
    """True for None or an IANA zone the machine's tz database knows; else a named error."""
    if zone is None:
        return True
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        ZoneInfo(zone)
    except (ZoneInfoNotFoundError, ValueError):
        raise ConfigError(
            f"{key}.timezone: {zone!r} is not an IANA time zone (e.g. Europe/Oslo, UTC)"
        ) from None
    return True


def _values(value: Any) -> list[Any]:
    """A per-DG value as a list (one value stands for every DG)."""
    return list(value) if isinstance(value, list | tuple) else [value]


#: Keys that take one value for every DG or one value per DG (network.dg_buses).
PER_DG_KEYS = (
    ("network", "dg_rating_kva"),
    ("battery", "capacity_ah"),
    ("battery", "v_bat_v"),
    ("battery", "p_max_kw"),
    ("battery", "soc_initial_pct"),
)
#: The CIGRE feeder's bus numbers (the paper's 1..18).
CIGRE_BUSES = range(1, 19)


def _microgrid_failures(config: Mapping[str, Any]) -> list[str]:
    """Per-DG lists of the wrong length, unknown DGs and buses, named by key.

    Every per-DG value is checked against the DG count of ``network.dg_buses`` when the
    configuration is read, so that a four-DG microgrid with three-DG cases stops here rather
    than after its OPF and training.
    """
    n_dg = len(config["network"]["dg_buses"])
    failures = []

    def per_dg(key: str, value: Any) -> None:
        if isinstance(value, list | tuple) and len(value) != n_dg:
            failures.append(
                f"{key}: {len(value)} values for {n_dg} DGs (network.dg_buses); give one value "
                f"for every DG or one per DG"
            )

    for section, key in PER_DG_KEYS:
        per_dg(f"{section}.{key}", config[section][key])
    network = config["network"]
    cigre = network["source"] == "cigre_lv_residential"
    if network["source"] == "pandapower_json" and not network["pandapower_json"]:
        failures.append("network.pandapower_json: the path of the network file is needed")
    if cigre:
        for bus in network["dg_buses"]:
            if bus not in CIGRE_BUSES:
                failures.append(f"network.dg_buses: {bus!r} is not a bus of the feeder (1..18)")
        for k, load in enumerate(network["loads"] or []):
            if load["bus"] not in CIGRE_BUSES:
                failures.append(f"network.loads[{k}].bus: {load['bus']!r} is not a bus (1..18)")
        if network["loads"] is None:
            failures.append("network.loads: the CIGRE feeder needs its rated loads (the paper's)")
    imbalance = config["opf"]["imbalance"]
    battery = config["battery"]
    for k, start in enumerate(imbalance["starts"]):
        key = f"opf.imbalance.starts[{k}]"
        if len(start) != n_dg:
            failures.append(f"{key}: {len(start)} SoC values for {n_dg} DGs (network.dg_buses)")
        if not all(battery["soc_min_pct"] <= s <= battery["soc_max_pct"] for s in start):
            failures.append(
                f"{key}: {start} leaves [battery.soc_min_pct, battery.soc_max_pct] = "
                f"[{battery['soc_min_pct']}, {battery['soc_max_pct']}]"
            )
    for k, capacities in enumerate(imbalance["study"]["capacity_ah"]):
        if len(capacities) != n_dg:
            failures.append(
                f"opf.imbalance.study.capacity_ah[{k}]: {len(capacities)} values for {n_dg} DGs"
            )
    missing_k = sorted(set(imbalance["steps"]) - set(config["opf"]["fn_band"]["steps"]))
    if missing_k:
        failures.append(
            f"opf.imbalance.steps: K {missing_k} not in opf.fn_band.steps (no month labels there)"
        )
    soc_aware = [f for f in config["learning"]["formulations"] if f in SOC_AWARE_FORMULATIONS]
    if soc_aware and not imbalance["steps"] and "learning" in config["stages"]:
        failures.append(
            f"learning.formulations: {soc_aware} need labels with imbalance, but "
            "opf.imbalance.steps is empty"
        )
    small = imbalance["small_deviations"]
    small_users = config["learning"]["small_deviation_formulations"]
    untrained_small = [f for f in small_users if f not in config["learning"]["formulations"]]
    if untrained_small:
        failures.append(
            f"learning.small_deviation_formulations: {untrained_small} are not in "
            "learning.formulations"
        )
    if small_users and small["samples"] == 0:
        failures.append(
            f"learning.small_deviation_formulations: {small_users} train on the labels at small "
            "deviations, but opf.imbalance.small_deviations.samples is 0"
        )
    if small["soc_deviation_min_pp"] >= imbalance["envelope"]["soc_deviation_pp"]:
        failures.append(
            f"opf.imbalance.small_deviations.soc_deviation_min_pp ({small['soc_deviation_min_pp']}"
            f" pp) must be below opf.imbalance.envelope.soc_deviation_pp "
            f"({imbalance['envelope']['soc_deviation_pp']} pp)"
        )
    studied = config["learning"]["fixed_point"]["formulations"]
    untrained = [f for f in studied if f not in config["learning"]["formulations"]]
    if untrained:
        failures.append(
            f"learning.fixed_point.formulations: {untrained} are not in learning.formulations"
        )
    paper_k = config["learning"]["paper_variant"]["K"]
    unlabelled = [
        f for f in studied if f in SOC_AWARE_FORMULATIONS and paper_k not in imbalance["steps"]
    ]
    if unlabelled and "learning" in config["stages"]:
        failures.append(
            f"learning.fixed_point.formulations: {unlabelled} are trained only at the K of "
            f"opf.imbalance.steps {imbalance['steps']}, not at the paper variant's K {paper_k}"
        )
    models = config["simulation"]["controllers"]["models"]
    for controller, formulation in SOC_AWARE_CONTROLLERS.items():
        variant = str(models[controller])
        if not variant.startswith(f"{formulation}_K"):
            failures.append(
                f"simulation.controllers.models.{controller}: {variant!r} is not a "
                f"{formulation} variant ({formulation}_K<K>_h<hidden>_s<seed>)"
            )
            continue
        used = (
            any(
                controller in case["controllers"] for case in config["simulation"]["cases"].values()
            )
            or controller in config["simulation"]["month"]["controllers"]
        )
        if used and formulation not in config["learning"]["formulations"]:
            failures.append(
                f"simulation.controllers.models.{controller}: {formulation} is not in "
                "learning.formulations, so no such model is trained"
            )
    for name, start in config["simulation"]["month"]["starts"].items():
        key = f"simulation.month.starts.{name}"
        if len(start) != n_dg:
            failures.append(f"{key}: {len(start)} SoC values for {n_dg} DGs (network.dg_buses)")
        if not all(battery["soc_min_pct"] <= s <= battery["soc_max_pct"] for s in start):
            failures.append(f"{key}: {start} leaves the battery's SoC limits")
    for name, case in config["simulation"]["cases"].items():
        where = f"simulation.cases.{name}"
        for key in ("irr_w_m2", "soc_pct", "capacity_ah"):
            per_dg(f"{where}.{key}", case[key])
        if case["ems"] not in case["controllers"]:
            failures.append(
                f"{where}.ems: {case['ems']!r} is not one of the case's controllers "
                f"{case['controllers']} (the case's figure draws it)"
            )
        if not any(event["kind"] == "enable" for event in case["events"]):
            failures.append(
                f"{where}.events: no enable event; the balancing metrics compare the spread "
                "before and after the controller takes over"
            )
        for k, event in enumerate(case["events"]):
            if event["kind"] == "irradiation" and not 1 <= event["dg"] <= n_dg:
                failures.append(
                    f"{where}.events[{k}].dg: DG {event['dg']} does not exist (DGs 1..{n_dg})"
                )
            if event["kind"] == "load" and cigre and event["bus"] not in CIGRE_BUSES:
                failures.append(f"{where}.events[{k}].bus: {event['bus']!r} is not a bus (1..18)")
    return failures


def validate_cross_fields(config: Mapping[str, Any]) -> None:
    """Apply the physical cross-field rules; raise naming the first key that breaks one."""
    failures = _microgrid_failures(config)
    for key, predicate, explanation in _CROSS_CHECKS:
        try:
            ok = predicate(config)
        except ConfigError as error:
            failures.append(str(error))
            continue
        except (ValueError, TypeError) as error:
            failures.append(f"{key}: cannot be checked ({error})")
            continue
        if not ok:
            failures.append(f"{key}: {explanation}")
    if failures:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(failures))


def validate_config(config: Mapping[str, Any], schema_path: str | Path = SCHEMA_PATH) -> None:
    """Validate one (merged) configuration: schema first, then the cross-field rules."""
    validate_schema(config, schema_path)
    validate_cross_fields(config)


def scenario_config(
    config: Mapping[str, Any], run: str, scenarios: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The configuration of scenario ``run``: ``config`` with its overrides merged in.

    Parameters
    ----------
    config : mapping
        The base configuration (``config.yaml`` as Snakemake loaded it).
    run : str
        Scenario name, one of ``config["run"]["names"]``.
    scenarios : mapping, optional
        Scenario overrides; read from ``config["run"]["scenarios_file"]`` when omitted.
    """
    if scenarios is None:
        from nnems.pipeline.sweeps import load_sweeps

        scenarios = {
            **load_scenarios(config["run"]["scenarios_file"]),
            **load_sweeps(config["run"].get("sweeps", [])),
        }
    if run not in scenarios:
        raise ConfigError(
            f"run.names: scenario {run!r} is not defined in {config['run']['scenarios_file']} "
            f"(defined: {', '.join(sorted(scenarios)) or 'none'})"
        )
    overrides = scenarios[run] or {}
    if "run" in overrides:
        raise ConfigError(f"scenario {run!r}: the 'run' section cannot be overridden per scenario")
    return deep_merge(config, overrides)


def load_scenarios(path: str | Path) -> dict[str, Any]:
    """Read the scenarios file (a mapping of scenario name to overrides)."""
    if not Path(path).exists():
        raise ConfigError(f"run.scenarios_file: {path} does not exist")
    scenarios = load_yaml(path)
    for name, overrides in scenarios.items():
        if overrides is not None and not isinstance(overrides, dict):
            raise ConfigError(f"{path}: scenario {name!r} must map to overrides, got {overrides!r}")
    return scenarios


def validate_all_scenarios(config: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Validate the base configuration and every selected scenario; return the scenarios."""
    from nnems.pipeline.sweeps import load_sweeps

    validate_config(config)
    scenarios = load_scenarios(config["run"]["scenarios_file"])
    swept = load_sweeps(config["run"]["sweeps"])
    clash = sorted(set(swept) & set(scenarios))
    if clash:
        raise ConfigError(f"run.sweeps: scenarios {clash} are also in the scenarios file")
    scenarios = {**scenarios, **swept}
    names = list(dict.fromkeys([*config["run"]["names"], *swept]))
    if not names:
        raise ConfigError("run.names: no scenario selected (and no sweep)")
    resolved = {}
    for run in names:
        merged = scenario_config(config, run, scenarios)
        try:
            validate_config(merged)
        except ConfigError as error:
            raise ConfigError(f"scenario {run!r}: {error}") from None
        resolved[run] = merged
    return resolved


def config_hash(config: Mapping[str, Any]) -> str:
    """A short, order-independent hash of a configuration (or any JSON-able slice of one)."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]
