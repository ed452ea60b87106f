"""The training rows: which OPF rows a network learns from, and their train / val / test split.

Plain numpy and pandas, without torch, so that the jobs which only need a variant's split
(the fixed-point study, the ablation's table) do not import the training stack.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = [
    "OPTIMAL_STATUSES",
    "day_blocked_indices",
    "dg_count",
    "input_columns",
    "output_columns",
    "select_optimal",
    "split_indices",
    "split_positions",
]

OPTIMAL_STATUSES: tuple[str, ...] = ("optimal",)  # cvxpy's status string for a solved MILP


def dg_count(frame: pd.DataFrame) -> int:
    """Number of DGs, from the ``P_pv_<i>`` columns of an OPF dataset."""
    n = sum(bool(re.fullmatch(r"P_pv_\d+", str(c))) for c in frame.columns)
    if n == 0:
        raise ValueError("frame has no P_pv_<i> columns")
    return n


def input_columns(n_dg: int) -> list[str]:
    """Controller inputs in order: ``P_pv_1..N`` [kW], ``f`` [p.u.]."""
    return [f"P_pv_{i}" for i in range(1, n_dg + 1)] + ["f"]


def output_columns(n_dg: int) -> list[str]:
    """Controller outputs in order: ``f_n_1..N`` [p.u.]."""
    return [f"f_n_{i}" for i in range(1, n_dg + 1)]


def select_optimal(
    frame: pd.DataFrame, statuses: Sequence[str] = OPTIMAL_STATUSES
) -> tuple[np.ndarray, int]:
    """Row positions whose ``status`` is optimal, and how many rows were left out.

    Parameters
    ----------
    frame : pandas.DataFrame
        OPF dataset; without a ``status`` column every row counts as optimal.
    statuses : sequence of str
        Status values accepted as optimal.

    Returns
    -------
    positions : numpy.ndarray
        ``iloc`` positions of the kept rows.
    n_excluded : int
    """
    if "status" not in frame.columns:
        return np.arange(len(frame)), 0
    keep = frame["status"].isin(list(statuses)).to_numpy()
    return np.flatnonzero(keep), int((~keep).sum())


def split_positions(
    frame: pd.DataFrame,
    split: Sequence[float],
    seed: int,
    statuses: Sequence[str] = OPTIMAL_STATUSES,
    scheme: str = "random",
) -> tuple[dict[str, np.ndarray], int]:
    """The train / val / test ``iloc`` positions of the optimal rows, and the rows left out.

    Depends on the rows and the seed only (not on the hidden size or the formulation), so
    every variant of one seed, and its baselines, share one split. ``scheme="day_blocked"``
    draws whole days (:func:`day_blocked_indices`).
    """
    kept, n_excluded = select_optimal(frame, statuses)
    if scheme == "day_blocked":
        train, val, test = day_blocked_indices(frame["time"].iloc[kept], tuple(split), seed)
    elif scheme == "random":
        train, val, test = split_indices(kept.size, tuple(split), seed)
    else:
        raise ValueError(f"unknown split scheme {scheme!r}")
    return {"train": kept[train], "val": kept[val], "test": kept[test]}, n_excluded


def day_blocked_indices(
    times: pd.Series, split: tuple[float, float, float], seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Train / validation / test positions drawn by whole UTC days.

    The days of the rows with a time are permuted (seeded) and split by the fractions (the
    validation and test day counts rounded); rows without a time (``NaT``: envelope points)
    are split at random with :func:`split_indices`. Positions refer to ``times``.

    Raises
    ------
    ValueError
        Fewer than three days (no day left for one of the parts).
    """
    stamps = pd.DatetimeIndex(pd.to_datetime(times.to_numpy()))
    timed = ~stamps.isna()
    days = np.asarray(stamps[timed].tz_convert("UTC").strftime("%Y-%m-%d")) if timed.any() else []
    unique = np.array(sorted(set(days)))
    if unique.size < 3:
        raise ValueError(f"a day-blocked split needs at least 3 days, the rows span {unique.size}")
    order = np.random.default_rng(seed).permutation(unique.size)
    n_val = max(1, round(split[1] * unique.size))
    n_test = max(1, round(split[2] * unique.size))
    n_train = unique.size - n_val - n_test
    part_of_day = {}
    for rank, index in enumerate(order):
        part_of_day[unique[index]] = 0 if rank < n_train else (1 if rank < n_train + n_val else 2)
    positions = np.arange(len(times))
    timed_positions = positions[timed]
    parts = np.array([part_of_day[d] for d in days], dtype=int)
    untimed = positions[~timed]
    u_train, u_val, u_test = split_indices(untimed.size, split, seed)
    return tuple(
        np.sort(np.concatenate([timed_positions[parts == k], untimed[u]]))
        for k, u in ((0, u_train), (1, u_val), (2, u_test))
    )  # type: ignore[return-value]


def split_indices(
    n: int, split: tuple[float, float, float] = (0.8, 0.1, 0.1), seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random train / validation / test positions, deterministic by seed.

    Parameters
    ----------
    n : int
        Number of rows.
    split : tuple of float
        Fractions; the validation and test sizes are rounded, the rest is training.
    seed : int

    Returns
    -------
    train, val, test : numpy.ndarray
        Disjoint, sorted positions covering ``range(n)``.
    """
    order = np.random.default_rng(seed).permutation(n)
    n_val = round(split[1] * n)
    n_test = round(split[2] * n)
    n_train = n - n_val - n_test
    return (
        np.sort(order[:n_train]),
        np.sort(order[n_train : n_train + n_val]),
        np.sort(order[n_train + n_val :]),
    )
