"""The learning stage's data: which rows a network sees, how they are split, how variants
are named (docs/stages/learning.md).

A variant is ``{formulation}_K{K}_h{hidden}_s{seed}``, the formulation one of
:data:`nnems.learning.formulations.FORMULATIONS` (``central`` and ``decentral`` learn f_n,
the paper's formulation; ``-pset`` learns the droop power set-point
``(f_n - f) / m_p * S_base`` [kW] and converts back, as ``central-soc`` does; ``-soc`` and
``central-load`` see the SoC deviations). Rows with load shedding or PV curtailment are left
out of training and evaluation by default (``learning.exclude``): there the droop relation
between ``(P_pv, f)`` and f_n includes the unserved load or the unused PV, which are not inputs
of the network.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from nnems.learning.data_split import split_positions
from nnems.learning.formulations import FORMULATIONS

if TYPE_CHECKING:
    from nnems.learning.training import TrainingConfig

__all__ = [
    "ENVELOPE_SOURCES",
    "FORMULATIONS",
    "LABEL_SOURCES",
    "combine_training_data",
    "training_config",
    "training_rows",
    "variant_name",
    "variant_split",
]


#: Where a training row comes from (its ``source``): the month, the operating envelope, the
#: labels with imbalance (the SoC-deviation envelope, the perturbed starts) and the labels at
#: small deviations; the test fit is reported per source as well.
LABEL_SOURCES = ("month", "envelope", "envelope_soc", "envelope_soc_small", "perturbed")
#: The sources sampled over an operating envelope (not a time series): the balanced one, the
#: SoC-deviation one and the labels at small deviations.
ENVELOPE_SOURCES = ("envelope", "envelope_soc", "envelope_soc_small")


def combine_training_data(
    month: pd.DataFrame,
    envelope: pd.DataFrame | None,
    extra: Sequence[pd.DataFrame] = (),
) -> pd.DataFrame:
    """The month's rows (``source = "month"``), then the envelope's
    (:mod:`nnems.opf.envelope`), then each of ``extra`` (labels with imbalance,
    :mod:`nnems.opf.imbalance`), with the month's columns.

    Raises
    ------
    ValueError
        A frame lacks one of the month's columns or has no ``source``, named.
    """
    month = month.assign(source="month")
    frames = [month]
    for frame in ([envelope] if envelope is not None else []) + list(extra):
        if frame.empty:
            continue
        missing = sorted(set(month.columns) - set(frame.columns))
        if missing:
            name = frame["source"].iloc[0] if "source" in frame else "an extra"
            raise ValueError(f"the {name} dataset lacks the month dataset's columns {missing}")
        frames.append(frame[month.columns])
    return pd.concat(frames, ignore_index=True) if len(frames) > 1 else month


def variant_name(formulation: str, steps: int, hidden: int, seed: int) -> str:
    """``{formulation}_K{K}_h{hidden}_s{seed}``, e.g. ``decentral-pset_K20_h10_s0``."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r}; known: {sorted(FORMULATIONS)}")
    return f"{formulation}_K{steps}_h{hidden}_s{seed}"


def training_rows(
    frame: pd.DataFrame, exclude: Mapping[str, Any]
) -> tuple[pd.DataFrame, dict[str, int]]:
    """The rows a network is trained and evaluated on, and how many were left out.

    Parameters
    ----------
    frame : pandas.DataFrame
        An OPF dataset (``shed_kW``, ``curtail_kW`` [kW]).
    exclude : mapping
        ``learning.exclude``: ``shedding``, ``curtailment`` (bool), ``slack_tol_kw``.

    Returns
    -------
    kept : pandas.DataFrame
        The kept rows, index reset (split positions refer to it).
    counts : dict of str to int
        ``rows_total``, ``excluded_shedding``, ``excluded_curtailment`` (rows with the
        slack used, whether excluded or not: see ``excluded_total``), ``excluded_total``.
    """
    tol = float(exclude["slack_tol_kw"])
    shed = (
        frame["shed_kW"].to_numpy(float) > tol if "shed_kW" in frame else np.zeros(len(frame), bool)
    )
    curtail = (
        frame["curtail_kW"].to_numpy(float) > tol
        if "curtail_kW" in frame
        else np.zeros(len(frame), bool)
    )
    drop = np.zeros(len(frame), bool)
    if exclude["shedding"]:
        drop |= shed
    if exclude["curtailment"]:
        drop |= curtail
    counts = {
        "rows_total": len(frame),
        "rows_shedding": int(shed.sum()),
        "rows_curtailment": int(curtail.sum()),
        "excluded_total": int(drop.sum()),
    }
    return frame.loc[~drop].reset_index(drop=True), counts


def variant_split(kept: pd.DataFrame, split: Sequence[float], seed: int) -> dict[str, np.ndarray]:
    """The train / val / test positions :func:`nnems.learning.train_model` uses
    (:func:`nnems.learning.data_split.split_positions`)."""
    return split_positions(kept, split, seed)[0]


def training_config(
    learning: Mapping[str, Any], hidden: int, seed: int, threads: int
) -> TrainingConfig:
    """The :class:`~nnems.learning.training.TrainingConfig` of one variant of ``learning``."""
    from nnems.learning.training import TrainingConfig  # the training stack: torch

    return TrainingConfig(
        hidden=int(hidden),
        optimiser=learning["optimiser"],
        max_epochs=int(learning["max_epochs"]),
        max_fail=int(learning["max_fail"]),
        seed=int(seed),
        split=tuple(float(x) for x in learning["split"]),
        threads=int(threads),
    )
