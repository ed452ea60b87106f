"""Figure jobs: read a dataset, draw, save, log the figure to the job's run."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from nnems.figures import opf as opf_figures
from nnems.pipeline.job import Job


def plot_opf_month(*, dataset: str, steps: int, out: str, job: Job) -> None:
    with job.tracked() as run:
        opf_figures.plot_opf_month(
            pd.read_parquet(dataset), out=out, title=f"OPF month, K = {steps}"
        )
        run.log_artifact(out)


def plot_droop_effect(*, dataset: str, steps: int, out: str, job: Job) -> None:
    with job.tracked() as run:
        opf_figures.plot_droop_effect(pd.read_parquet(dataset), steps=steps, out=out)
        run.log_artifact(out)


def plot_fn_surface(*, dataset: str, steps: int, out: str, job: Job) -> None:
    with job.tracked() as run:
        opf_figures.plot_fn_surface(pd.read_parquet(dataset), steps=steps, out=out)
        run.log_artifact(out)


def plot_envelope_coverage(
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
        points = opf_figures.case_operating_points(
            dict(cases),
            n_dg=sum(1 for c in month.columns if c.startswith("P_pv_avail_")),
            c1=float(fit["c1"]),
            c2=float(fit["c2"]),
            n_panels=n_panels,
            rated_load_kw=rated_load_kw,
        )
        opf_figures.plot_envelope_coverage(
            month, pd.read_parquet(envelope), steps=steps, case_points=points, out=out
        )
        run.log_artifact(out)
