"""Shared fixtures: the repository root and the default configuration."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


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
