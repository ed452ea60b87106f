"""Parameter sweeps: a grid of configuration values expanded into named scenarios.

A sweep file (``config/sweeps/<name>.yaml``) holds::

    name: sharing_capacity
    base:                      # overrides shared by every point (optional)
      opf: {fn_band: {steps: [20]}}
    grid:                      # dotted keys of config.yaml -> the values to try
      opf.sharing_error_max_pct: [30, 60]
      battery.capacity_ah: [2250, 4500]

and expands into one scenario per point of the Cartesian product, each an ordinary scenario:
its own ``results/{run}/`` and its own MLflow parent run.

Names. A point is named ``<name>-<leaf><value>-...``
(``sharing_capacity-sharing_error_max_pct30-capacity_ah2250``), and the name is injective:

- The readable label of a value is its text (a mapping's or a list's values joined by ``_``)
  with characters other than ``A-Za-z0-9_.-`` replaced by ``_``. It is kept when no other
  value of the same grid key has the same label. Values of one key whose labels clash
  (``irr a.csv``, ``irr/a.csv`` and ``irr_a.csv``; ``{a: 1, b: 2}`` and ``{a: 2, b: 1}`` of a
  label that drops the keys) each get ``_`` and :data:`DIGEST_HEX` hex digits of the SHA-256 of
  the value's canonical JSON (keys sorted) appended.
- Two points whose names still coincide (labels joined by ``-`` can be read two ways when a
  string value holds a ``-``) get a digest of the whole point appended.
- A name longer than :data:`MAX_NAME_LENGTH` keeps a readable prefix plus ``-`` and a digest of
  the whole point. The full values are in the scenario's configuration (logged as the MLflow
  parent run's params) and in :func:`sweep_points`.

Two points are the same configuration when their overrides (base merged with the point) have
the same canonical JSON: mappings are compared by key -> value, so ``{low: 1, high: 2}`` and
``{high: 2, low: 1}`` are one configuration, ``{low: 1, high: 2}`` and ``{low: 2, high: 1}`` are
two. A sweep that holds the same configuration twice, or that yields one name twice, is refused
with a :class:`~nnems.pipeline.config.ConfigError` naming both points.

A name depends on the other values of its grid key only where two of them print alike: adding
such a value renames the older one (its results are then rebuilt under the new name).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import re
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nnems.pipeline.config import ConfigError, deep_merge, load_yaml

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")
# The `run` wildcard's constraint (workflow/rules/common.smk) and run.names' schema pattern.
SCENARIO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")

MAX_NAME_LENGTH = 100  # [characters] of a scenario name: a directory, a wildcard, a run name
MAX_SWEEP_NAME_LENGTH = 64  # [characters] of a sweep's own name (comparison files are named by it)
DIGEST_HEX = 8  # hex digits of the digests that tell apart values or points printing alike

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SweepScenario:
    """One point of a sweep.

    Attributes
    ----------
    name : str
        The scenario name (a valid ``run`` wildcard, at most :data:`MAX_NAME_LENGTH` long).
    sweep : str
        The sweep's name.
    point : dict
        Dotted key of ``config.yaml`` -> the value of this point, in grid order.
    overrides : dict
        The scenario's overrides: the sweep's base merged with the point.
    """

    name: str
    sweep: str
    point: dict[str, Any]
    overrides: dict[str, Any]


def nested(dotted: str, value: Any) -> dict[str, Any]:
    """``"a.b.c", 1`` -> ``{"a": {"b": {"c": 1}}}``."""
    keys = dotted.split(".")
    out: dict[str, Any] = {keys[-1]: value}
    for key in reversed(keys[:-1]):
        out = {key: out}
    return out


def canonical_json(value: Any) -> str:
    """The value as JSON with sorted keys: equal for equal configurations, whatever the order."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def digest(value: Any) -> str:
    """:data:`DIGEST_HEX` hex digits of the SHA-256 of the value's canonical JSON."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()[:DIGEST_HEX]


def _label(dotted: str, value: Any) -> str:
    """The readable label ``<leaf><value>``; it may be lossy (see the module docstring)."""
    if isinstance(value, Mapping):
        text = "_".join(str(v) for v in value.values())
    elif isinstance(value, list | tuple):
        text = "_".join(str(v) for v in value)
    else:
        text = str(value)
    return _UNSAFE.sub("_", f"{dotted.rsplit('.', 1)[-1]}{text}")


def _value_labels(dotted: str, values: Sequence[Any]) -> list[str]:
    """One label per value of a grid key; a label shared by different values gets a digest."""
    labels = [_label(dotted, value) for value in values]
    canonical_by_label: dict[str, set[str]] = {}
    for label, value in zip(labels, values, strict=True):
        canonical_by_label.setdefault(label, set()).add(canonical_json(value))
    return [
        f"{label}_{digest(value)}" if len(canonical_by_label[label]) > 1 else label
        for label, value in zip(labels, values, strict=True)
    ]


def _capped(name: str, point: Mapping[str, Any]) -> str:
    """``name``, or a readable prefix of it plus ``-`` and the point's digest when too long."""
    if len(name) <= MAX_NAME_LENGTH:
        return name
    prefix = name[: MAX_NAME_LENGTH - DIGEST_HEX - 1].rstrip("-_.")
    return f"{prefix}-{digest(point)}"


def _describe(point: Mapping[str, Any]) -> str:
    return ", ".join(f"{key}={json.dumps(value, default=str)}" for key, value in point.items())


def _check_spec(spec: Mapping[str, Any], source: str) -> None:
    for key in ("name", "grid"):
        if key not in spec:
            raise ConfigError(f"{source}: a sweep needs '{key}'")
    unknown = set(spec) - {"name", "base", "grid"}
    if unknown:
        raise ConfigError(f"{source}: unknown keys {sorted(unknown)} (known: name, base, grid)")
    name = str(spec["name"])
    if not SCENARIO_NAME.fullmatch(name):
        raise ConfigError(
            f"{source}: sweep name {name!r} must start with a letter or digit and use letters, "
            "digits, _ . - only"
        )
    if len(name) > MAX_SWEEP_NAME_LENGTH:
        raise ConfigError(
            f"{source}: sweep name {name!r} is {len(name)} characters long "
            f"(at most {MAX_SWEEP_NAME_LENGTH})"
        )
    grid = spec["grid"]
    if not isinstance(grid, Mapping) or not grid:
        raise ConfigError(f"{source}: 'grid' must map dotted keys to lists of values")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{source}: grid.{key} must be a non-empty list of values")


def sweep_scenarios(spec: Mapping[str, Any], source: str = "<sweep>") -> list[SweepScenario]:
    """The points of one sweep, in grid order, with injective names.

    Parameters
    ----------
    spec : mapping
        The sweep file's content (``name``, optional ``base``, ``grid``).
    source : str
        Where the spec comes from, for the error messages.

    Raises
    ------
    ConfigError
        A malformed spec, two points of the same configuration, or a name yielded twice; the
        message names both points.
    """
    _check_spec(spec, source)
    name = str(spec["name"])
    grid = spec["grid"]
    base = spec.get("base") or {}
    keys = list(grid)
    labels = {key: _value_labels(key, grid[key]) for key in keys}
    points, overrides, readable = [], [], []
    for indices in itertools.product(*(range(len(grid[key])) for key in keys)):
        point = {key: grid[key][i] for key, i in zip(keys, indices, strict=True)}
        merged = dict(base)
        for key, value in point.items():
            merged = deep_merge(merged, nested(key, value))
        points.append(point)
        overrides.append(merged)
        label = "-".join(labels[key][i] for key, i in zip(keys, indices, strict=True))
        readable.append(f"{name}-{label}")

    seen: dict[str, int] = {}
    for index, merged in enumerate(overrides):
        first = seen.setdefault(canonical_json(merged), index)
        if first != index:
            raise ConfigError(
                f"{source}: sweep {name!r} holds one configuration twice: the points "
                f"({_describe(points[first])}) and ({_describe(points[index])}) give the same "
                "overrides (mappings are compared key by key); remove one of the values"
            )
    # Different points can still print alike across keys ("a-b" holds the separator).
    shared = {text for text, count in Counter(readable).items() if count > 1}
    names = [
        _capped(f"{text}-{digest(point)}" if text in shared else text, point)
        for text, point in zip(readable, points, strict=True)
    ]
    owner: dict[str, int] = {}
    for index, scenario_name in enumerate(names):
        first = owner.setdefault(scenario_name, index)
        if first != index:
            raise ConfigError(
                f"{source}: sweep {name!r} names two points {scenario_name!r}: "
                f"({_describe(points[first])}) and ({_describe(points[index])})"
            )
    return [
        SweepScenario(name=n, sweep=name, point=p, overrides=o)
        for n, p, o in zip(names, points, overrides, strict=True)
    ]


def expand_sweep(spec: Mapping[str, Any], source: str = "<sweep>") -> dict[str, dict[str, Any]]:
    """The scenarios of one sweep: name -> overrides (base merged with the grid point)."""
    return {member.name: member.overrides for member in sweep_scenarios(spec, source)}


def load_sweep_scenarios(paths: Sequence[str | Path]) -> list[SweepScenario]:
    """The points of every sweep file, in file and grid order.

    A sweep name or a scenario name repeated by two files is an error naming both.
    """
    members: list[SweepScenario] = []
    where: dict[str, tuple[str, SweepScenario]] = {}
    sweep_files: dict[str, str] = {}
    for path in paths:
        if not Path(path).exists():
            raise ConfigError(f"run.sweeps: {path} does not exist")
        spec = load_yaml(path)
        points = sweep_scenarios(spec, str(path))
        sweep = str(spec["name"])
        if sweep in sweep_files:
            # One name, one comparison table: the second file's points would join the first's.
            raise ConfigError(
                f"run.sweeps: {sweep_files[sweep]} and {path} are both sweep {sweep!r}"
            )
        sweep_files[sweep] = str(path)
        for member in points:
            if member.name in where:
                other_path, other = where[member.name]
                raise ConfigError(
                    f"run.sweeps: scenario {member.name!r} is defined twice: by {other_path} "
                    f"({_describe(other.point)}) and by {path} ({_describe(member.point)})"
                )
            where[member.name] = (str(path), member)
            members.append(member)
    return members


def load_sweeps(paths: Sequence[str | Path]) -> dict[str, dict[str, Any]]:
    """Scenarios of every sweep file, in file and grid order; a repeated name is an error."""
    return {member.name: member.overrides for member in load_sweep_scenarios(paths)}


def sweep_points(paths: Sequence[str | Path]) -> dict[str, dict[str, Any]]:
    """Scenario -> ``{"name": sweep, "point": {dotted key: value}}``, for tracking.

    A capped name no longer spells its values: this mapping (logged with the scenario's parent
    run) does, key by key.
    """
    return {m.name: {"name": m.sweep, "point": m.point} for m in load_sweep_scenarios(paths)}


# --- the comparison -------------------------------------------------------------------------


def comparison_rows(
    members: Sequence[SweepScenario], configs: Mapping[str, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """The rows of a sweep's comparison: one per scenario and band count K.

    Every K of the scenario's ``opf.fn_band.steps`` is compared (no K is preferred: a sweep may
    set the steps in its base or sweep them), in the order the steps are listed.

    Parameters
    ----------
    members : sequence of SweepScenario
        The sweep's points.
    configs : mapping
        Scenario name -> its merged configuration.

    Returns
    -------
    list of dict
        ``{"scenario": name, "K": band count [-], "point": {dotted key: value}}``.

    Raises
    ------
    ConfigError
        A scenario that does not build the OPF stage (the comparison reads its summaries).
    """
    rows = []
    for member in members:
        config = configs[member.name]
        if "opf" not in config["stages"]:
            raise ConfigError(
                f"sweep {member.sweep!r}: scenario {member.name!r} does not build the opf stage "
                f"(stages: {config['stages']}), whose summaries the comparison reads"
            )
        rows += [
            {"scenario": member.name, "K": int(steps), "point": dict(member.point)}
            for steps in config["opf"]["fn_band"]["steps"]
        ]
    return rows


# --- the size of a run ------------------------------------------------------------------------


def estimate_jobs(config: Mapping[str, Any], n_days: int) -> int:
    """An estimate of the jobs that build one scenario's stages in full (``snakemake all``).

    Counted per rule family from the configuration, the way ``workflow/rules/*.smk`` fan out:
    the OPF one job per K and ``run.opf_days_per_job`` days; training one per K and
    formulation; the simulation one per case and controller and one per month controller;
    plus the per-K, per-figure and per-scenario jobs. The inputs shared between scenarios are
    not counted (see :func:`plan_report`). An estimate: ``snakemake -n`` counts the jobs of a
    target exactly.

    Parameters
    ----------
    config : mapping
        The scenario's merged configuration.
    n_days : int
        The UTC days of its period [-].
    """
    from nnems.pipeline.config import SOC_AWARE_FORMULATIONS

    stages = config["stages"]
    steps = config["opf"]["fn_band"]["steps"]
    imbalance_steps = config["opf"]["imbalance"]["steps"]
    learning = config["learning"]
    envelope = "learning" in stages and bool(learning["envelope"])
    jobs = 3  # start_tracking, link_shared_inputs, plot_pv_fit
    if "opf" in stages:
        per_job = config.get("run", {}).get("opf_days_per_job", 1)
        day_jobs = -(-n_days // per_job)
        jobs += 1 + len(steps) * (day_jobs + 2 + envelope)  # plan, days, assemble, summarise
        jobs += len(config["figures"]["opf_steps"]) * (3 + envelope)
        jobs += 2 * len(imbalance_steps)  # the labels with imbalance and the study
    if "learning" in stages:
        formulations = learning["formulations"]
        soc_aware = sum(f in SOC_AWARE_FORMULATIONS for f in formulations)
        jobs += len(steps) * (len(formulations) - soc_aware) + len(imbalance_steps) * soc_aware
        jobs += 5  # ablation, fixed point, certificates, 2 plots
        jobs += any(f in ("decentral", "decentral-pset") for f in formulations)
        # The labels at small deviations, solved where a listed formulation trains on them.
        jobs += len(imbalance_steps) * bool(learning["small_deviation_formulations"])
    if "simulation" in stages:
        cases = config["simulation"]["cases"]
        month = config["simulation"]["month"]
        jobs += sum(len(spec["controllers"]) for spec in cases.values()) + 1 + len(cases)
        jobs += (1 + len(month["starts"])) * (len(month["controllers"]) + 2)
        # The SoC droop's gain study, a job per start, and its summary.
        jobs += len(month["starts"]) + bool(month["starts"])
        jobs += 1  # the comparison of every controller
    return jobs


def plan_report(
    configs: Mapping[str, Mapping[str, Any]],
    *,
    days: Callable[[str], Sequence[Any]],
    input_sets: int,
    sweeps: Mapping[str, Sequence[str]],
    warn_scenarios: int,
) -> tuple[str, str | None]:
    """The size of a run, as a message, and a warning when it holds many scenarios.

    Parameters
    ----------
    configs : mapping
        Scenario name -> merged configuration, every scenario of the run.
    days : callable
        Scenario name -> its UTC days (``run.opf_days_per_job`` to an OPF job).
    input_sets : int
        Distinct input slices [-]; each is built once by 3 shared jobs (PV fit, profiles,
        network).
    sweeps : mapping
        Sweep name -> its scenario names.
    warn_scenarios : int
        ``run.sweep_warn_scenarios``: above this many scenarios the run is worth a warning.

    Returns
    -------
    tuple of str and (str or None)
        The message, and the warning (``None`` at or below ``warn_scenarios``).
    """
    swept = sum(len(names) for names in sweeps.values())
    jobs = sum(estimate_jobs(config, len(days(run))) for run, config in configs.items())
    # The shared inputs, one comparison per sweep and the target rule itself (all, compare).
    jobs += 3 * input_sets + len(sweeps) + 1
    opf_solves = sum(
        len(days(run)) * len(config["opf"]["fn_band"]["steps"])
        for run, config in configs.items()
        if "opf" in config["stages"]
    )
    origin = ""
    if sweeps:
        origin = f", {swept} of them from {len(sweeps)} sweep(s) ({', '.join(sweeps)})"
    message = (
        f"nnems: {len(configs)} scenario(s){origin}; about {jobs} jobs to build them all "
        f"(estimated from the configurations; {opf_solves} OPF days to solve in them; "
        "`snakemake -n <target>` counts a target's jobs exactly)"
    )
    warning = None
    if len(configs) > warn_scenarios:
        warning = (
            f"nnems: this run holds {len(configs)} scenarios, more than "
            f"run.sweep_warn_scenarios = {warn_scenarios}; about {jobs} jobs. Check the sweep "
            "grids (every key multiplies the points) or raise run.sweep_warn_scenarios."
        )
    return message, warning


def log_plan(log: logging.Logger = logger, **kwargs: Any) -> None:
    """Log :func:`plan_report` (info, and the warning if any) to ``log``."""
    message, warning = plan_report(**kwargs)
    log.info(message)
    if warning is not None:
        log.warning(warning)
