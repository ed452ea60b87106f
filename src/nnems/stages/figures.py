"""Figure jobs: read a dataset, draw, save, log the figure to the job's run."""

from __future__ import annotations

import pandas as pd

from nnems.figures.opf import plot_droop_effect, plot_fn_surface, plot_opf_month
from nnems.stages.job import Job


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
