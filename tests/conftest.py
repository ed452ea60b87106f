"""Shared fixtures: the repository root, the default configuration, the paper's microgrid."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _step_model_cache(tmp_path_factory: pytest.TempPathFactory):
    """The compiled step OPF (nnems.opf.step_model_cache) in a folder of the test session,
    not the user's cache; the subprocesses and pipelines the tests start inherit it."""
    import os

    folder = tmp_path_factory.mktemp("nnems_cache")
    before = os.environ.get("NNEMS_CACHE_DIR")
    os.environ["NNEMS_CACHE_DIR"] = str(folder)
    yield folder
    if before is None:
        os.environ.pop("NNEMS_CACHE_DIR", None)
    else:
        os.environ["NNEMS_CACHE_DIR"] = before


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def _default_config() -> dict:
    with open(REPO / "config.yaml") as handle:
        return yaml.safe_load(handle)


@pytest.fixture
def default_config(_default_config: dict) -> dict:
    """A fresh copy of config.yaml that a test may change."""
    config = copy.deepcopy(_default_config)
    config["run"]["scenarios_file"] = str(REPO / config["run"]["scenarios_file"])
    return config


@pytest.fixture(scope="session")
def paper_config(_default_config: dict) -> dict:
    """The validated configuration of scenario ``paper`` (config.yaml itself)."""
    from nnems.pipeline.config import validate_all_scenarios

    config = copy.deepcopy(_default_config)
    config["run"]["scenarios_file"] = str(REPO / config["run"]["scenarios_file"])
    return validate_all_scenarios(config)["paper"]


@pytest.fixture(scope="session")
def network():
    """The paper's islanded CIGRE LV feeder (tests/paper_microgrid.py)."""
    from paper_microgrid import paper_network

    return paper_network()


@pytest.fixture(scope="session")
def droop():
    """The paper's droop slopes in p.u."""
    from paper_microgrid import DROOP

    return DROOP


@pytest.fixture(scope="session")
def microgrid():
    """The paper's microgrid: its feeder, droop, batteries, equal ratings."""
    from paper_microgrid import paper_microgrid

    return paper_microgrid()


@pytest.fixture(scope="session")
def network_file(tmp_path_factory, network):
    """The paper's network as the rule build_network writes it (network.json)."""
    import json

    from nnems.grid.network import network_to_dict

    path = tmp_path_factory.mktemp("network") / "network.json"
    path.write_text(json.dumps(network_to_dict(network)))
    return path
