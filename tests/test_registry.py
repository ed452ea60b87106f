"""The controller registry: the configuration's controller names are the registry's."""

from __future__ import annotations

import yaml

from nnems.closed_loop.registry import REGISTRY, controller_names


def _enum(schema: dict, node: dict) -> list[str]:
    """A node's enum, following a local ``$ref``."""
    if "$ref" in node:
        node = schema["$defs"][node["$ref"].removeprefix("#/$defs/")]
    return node["enum"]


def _enums(schema: dict) -> dict[str, list[str]]:
    sim = schema["properties"]["simulation"]["properties"]
    case = sim["cases"]["additionalProperties"]["properties"]
    month = sim["month"]["properties"]
    return {
        "simulation.cases.*.controllers": _enum(schema, case["controllers"]["items"]),
        "simulation.cases.*.ems": _enum(schema, case["ems"]),
        "simulation.month.controllers": _enum(schema, month["controllers"]["items"]),
        "simulation.controllers.models": list(
            sim["controllers"]["properties"]["models"]["properties"]
        ),
    }


def test_the_schemas_controller_names_are_the_registrys(repo):
    schema = yaml.safe_load((repo / "workflow/schemas/config.schema.yaml").read_text())
    enums = _enums(schema)
    names = set(controller_names())
    assert set(enums["simulation.cases.*.controllers"]) == names
    assert set(enums["simulation.month.controllers"]) == names
    # Every controller but fixed droop can be a case's EMS (the one drawn dotted).
    assert set(enums["simulation.cases.*.ems"]) == names - {"fixed_droop"}
    # The exported networks are named for exactly the controllers that need one.
    needs = {name for name, entry in REGISTRY.items() if entry.needs_model}
    assert set(enums["simulation.controllers.models"]) == needs


def test_every_entry_is_named_as_its_key():
    assert all(entry.name == name for name, entry in REGISTRY.items())
    assert all(entry.description for entry in REGISTRY.values())
