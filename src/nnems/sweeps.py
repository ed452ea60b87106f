"""Parameter sweeps: a grid of configuration values expanded into named scenarios.

A sweep file (``config/sweeps/<name>.yaml``) holds::

    name: sharing_capacity
    base:                      # overrides shared by every point (optional)
      opf: {fn_band: {steps: [20]}}
    grid:                      # dotted keys of config.yaml -> the values to try
      opf.sharing_error_max_pct: [30, 60]
      battery.capacity_ah: [2250, 4500]

and expands into one scenario per point of the Cartesian product, named
``<name>-<leaf><value>-...`` (``sharing_capacity-sharing_error_max_pct30-capacity_ah2250``),
each an ordinary scenario: its own ``results/{run}/`` and its own MLflow parent run.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nnems.config import ConfigError, deep_merge, load_yaml

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def nested(dotted: str, value: Any) -> dict[str, Any]:
    """``"a.b.c", 1`` -> ``{"a": {"b": {"c": 1}}}``."""
    keys = dotted.split(".")
    out: dict[str, Any] = {keys[-1]: value}
    for key in reversed(keys[:-1]):
        out = {key: out}
    return out


def _label(dotted: str, value: Any) -> str:
    if isinstance(value, Mapping):
        text = "_".join(str(v) for v in value.values())
    elif isinstance(value, list | tuple):
        text = "_".join(str(v) for v in value)
    else:
        text = str(value)
    return _UNSAFE.sub("_", f"{dotted.rsplit('.', 1)[-1]}{text}")


def expand_sweep(spec: Mapping[str, Any], source: str = "<sweep>") -> dict[str, dict[str, Any]]:
    """The scenarios of one sweep: name -> overrides (base merged with the grid point)."""
    for key in ("name", "grid"):
        if key not in spec:
            raise ConfigError(f"{source}: a sweep needs '{key}'")
    unknown = set(spec) - {"name", "base", "grid"}
    if unknown:
        raise ConfigError(f"{source}: unknown keys {sorted(unknown)} (known: name, base, grid)")
    name = str(spec["name"])
    if _UNSAFE.search(name):
        raise ConfigError(f"{source}: sweep name {name!r} may use letters, digits, _ . - only")
    grid = spec["grid"]
    if not isinstance(grid, Mapping) or not grid:
        raise ConfigError(f"{source}: 'grid' must map dotted keys to lists of values")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{source}: grid.{key} must be a non-empty list of values")
    base = spec.get("base") or {}
    scenarios = {}
    keys = list(grid)
    for point in itertools.product(*(grid[k] for k in keys)):
        overrides = dict(base)
        for key, value in zip(keys, point, strict=True):
            overrides = deep_merge(overrides, nested(key, value))
        label = "-".join(_label(k, v) for k, v in zip(keys, point, strict=True))
        scenarios[f"{name}-{label}"] = overrides
    return scenarios


def load_sweeps(paths: list[str | Path]) -> dict[str, dict[str, Any]]:
    """Scenarios of every sweep file, in file and grid order; a repeated name is an error."""
    scenarios: dict[str, dict[str, Any]] = {}
    for path in paths:
        if not Path(path).exists():
            raise ConfigError(f"run.sweeps: {path} does not exist")
        for name, overrides in expand_sweep(load_yaml(path), str(path)).items():
            if name in scenarios:
                raise ConfigError(f"run.sweeps: scenario {name!r} is defined twice")
            scenarios[name] = overrides
    return scenarios


def sweep_members(path: str | Path) -> list[str]:
    """Names of the scenarios a sweep file expands into."""
    return list(expand_sweep(load_yaml(path), str(path)))
