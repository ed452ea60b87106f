"""Run the workflow in a fresh copy of its files, as a clean clone would."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
COPIED = ("Snakefile", "config.yaml", "config", "workflow", "data", "environment.lock")

#: A small run: two days, K = 20 only, the labels with imbalance on one day and a few envelope
#: points (the workflow tests' configuration; each adds what it needs).
SMALL = {
    "period": {"start": "2020-05-01T00:00:00+00:00", "end": "2020-05-03T00:00:00+00:00"},
    "opf": {
        "fn_band": {"steps": [20]},
        "imbalance": {
            "days": 1,
            "envelope": {"samples": 16},
            "study": {"v_max_pu": [1.0], "capacity_ah": []},
        },
    },
    "figures": {"opf_steps": [20]},
}


def clean_checkout(repo: Path, where: Path) -> Path:
    """Copy what the workflow needs (not results/, not .snakemake/) into ``where``."""
    for name in COPIED:
        source = repo / name
        if source.is_dir():
            shutil.copytree(source, where / name)
        else:
            shutil.copy2(source, where / name)
    return where


def snakemake(workdir: Path, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [SNAKEMAKE, *args], cwd=workdir, capture_output=True, text=True, timeout=timeout
    )
