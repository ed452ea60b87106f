"""Figure jobs: read a dataset, draw, save, log the figure to the job's run."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from nnems.figures.opf import (
    case_operating_points,
    plot_droop_effect,
    plot_envelope_coverage,
    plot_fn_surface,
    plot_opf_month,
)
from nnems.pipeline.job import Job


def plot_opf_month_figure(*, dataset: str, steps: int, out: str, job: Job) -> None:
    with job.tracked() as run:
        plot_opf_month(pd.read_parquet(dataset), out=out, title=f"OPF month, K = {steps}")
        run.log_artifact(out)


def plot_droop_effect_figure(*, dataset: str, steps: int, out: str, job: Job) -> None:
    with job.tracked() as run:
        plot_droop_effect(pd.read_parquet(dataset), steps=steps, out=out)
        run.log_artifact(out)


def plot_fn_surface_figure(*, dataset: str, steps: int, out: str, job: Job) -> None:
    with job.tracked() as run:
        plot_fn_surface(pd.read_parquet(dataset), steps=steps, out=out)
        run.log_artifact(out)


def plot_envelope_coverage_figure(
    *,
    dataset: str,
    envelope: str,
    pv_fit: str,
    steps: int,
    cases: Mapping[str, Any],
    n_panels: int,
    out: str,
    job: Job,
) -> None:
    """The month's and the envelope's labels in (P_pv, load), with the cases' points."""
    with job.tracked() as run:
        month = pd.read_parquet(dataset)
        fit = json.loads(Path(pv_fit).read_text())
        rated_load_kw = float((month["P_load"] / month["load_pu"]).median())
        points = case_operating_points(
            dict(cases),
            c1=float(fit["c1"]),
            c2=float(fit["c2"]),
            n_panels=n_panels,
            rated_load_kw=rated_load_kw,
        )
        plot_envelope_coverage(
            month, pd.read_parquet(envelope), steps=steps, case_points=points, out=out
        )
        run.log_artifact(out)
