"""What a learned controller sees and learns: the input vocabulary and the formulations.

Every exported controller lists its inputs and outputs by name, from one vocabulary
(docs/model/learned_controller.md, "Inputs by name"):

==============  ==========  ============================================================
name            unit        what
==============  ==========  ============================================================
``P_pv_i``      kW          PV power DG i uses (its MPPT output)
``f``           p.u.        the measured frequency (a DG's own frequency when run locally)
``SoC_dev_i``   pp          DG i's state of charge minus the mean over the DGs
``SoC_i``       %           DG i's state of charge
``P_inv_i``     kW          DG i's measured inverter active power
``P_load``      kW          the measured total load
``fn_lower``    p.u.        the lower bound of the f_n band the EMS sets for the measured load
``f_n_i``       p.u.        output: DG i's no-load frequency set-point
==============  ==========  ============================================================

A formulation fixes the structure (one central network, or one network per DG on its local
inputs), what the network learns (``f_n`` or the droop power set-point) and its inputs:

- ``central``, ``decentral``, ``central-pset``, ``decentral-pset``: the paper's
  ``(P_pv_i, f) -> f_n_i`` and its set-point forms;
- ``central-soc``: ``(P_pv_1..N, SoC_dev_1..N, f) -> f_n_1..N``, the paper's network with
  the SoC balance it is asked to restore as an input. It learns the droop power set-point
  (like ``central-pset``; ``f`` last, which the conversion back needs): the labels with
  imbalance spread the set-points by tens of kW, and learned as f_n those spreads are
  differences of about 1e-4 p.u. between nearly equal outputs, so the loss that fits them
  left the small spreads of equal SoCs about 1e-5 p.u. off, enough to spread P_bat by about
  a kW in the discharging case (docs/model/learned_controller.md, "Formulations");
- ``central-load``: ``(P_pv_1..N, P_load, fn_lower, SoC_dev_1..N) -> f_n_1..N``,
  loop-conditioned: with the measured load and its band in place of f no input passes back
  through the network's own output, so the loop f -> NN -> f_n -> f has no gain to settle.
  The band's lower bound is an input because the band rule makes f_n a step function of the
  load (K jumps), which f carries for the paper's network and a smooth network of the load
  alone cannot fit; the EMS knows the band, since it sets it (:func:`band_lower_pu`, with the
  rule the exported model carries);
- ``decentral-soc``: per DG ``(P_pv_i, SoC_dev_i) -> f_n_i``, its own PV power and SoC
  plus one broadcast value, the mean SoC (``SoC_dev_i = SoC_i - mean``). It learns the
  battery share (:mod:`nnems.learning.models`): DG i's battery power beyond its rated share
  of the batteries' total, with ``f_n_i = f_ref + m_p,i (P_pv_i + share_i) / S_base``. The
  droop law then gives every battery its rated share of the total plus the learned share,
  whatever the PV and the load, and f does not pass back through the output. A local map
  of ``(P_pv_i, f)`` cannot learn that from the OPF's labels: their common level follows the
  band of the total load, and what equal battery powers need of DG i, ``P_pv_i`` against
  the other DGs' PV, is not local; the labels are therefore converted to the controller's
  frame (:func:`battery_share_labels`), which keeps their dispatch and moves only the
  common frequency;
- ``decentral-soc-f``: ``decentral-soc`` with the frequency as an input as well, in the
  battery-share frame, where it reads the batteries' total power (a loop again, though of
  small gain); not trained by default;
- ``decentral-soc-fn``: per DG ``(P_pv_i, f, SoC_dev_i) -> f_n_i`` learned as f_n, the
  formulation ``decentral-soc`` had before (kept for the ablation; not trained by default).

Training rows come from OPF datasets: ``SoC_dev_i`` is computed from the SoC the step
started from (``SoC_prev_i``), which is what a controller measures when it decides. The
datasets' ``SoC_i`` and ``P_inv_i`` columns are the step's results, not measurements taken
before it, so a formulation with ``SoC_i`` or ``P_inv_i`` inputs is refused for training
rather than trained on its own answer.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd

__all__ = [
    "BAND_RULE_KEYS",
    "FORMULATIONS",
    "VOCABULARY",
    "Formulation",
    "InputVector",
    "add_input_columns",
    "band_lower_pu",
    "band_rule",
    "battery_share_labels",
    "expand_names",
    "input_units",
    "local_positions",
    "output_names",
]

#: Input kind -> (unit, meaning). ``_i`` kinds have one value per DG.
VOCABULARY: dict[str, tuple[str, str]] = {
    "P_pv_i": ("kW", "PV power used by DG i"),
    "f": ("p.u.", "measured frequency"),
    "SoC_dev_i": ("pp", "state of charge of DG i minus the mean over the DGs"),
    "SoC_i": ("%", "state of charge of DG i"),
    "P_inv_i": ("kW", "measured inverter active power of DG i"),
    "P_load": ("kW", "measured total load"),
    "fn_lower": ("p.u.", "lower bound of the f_n band the EMS sets for the measured load"),
}
OUTPUT_KIND = "f_n_i"
OUTPUT_UNIT = "p.u."


@dataclass(frozen=True)
class Formulation:
    """One way to learn the EMS.

    Attributes
    ----------
    name : str
        The configuration's name (``learning.formulations``), the variant's prefix.
    kind : {"central", "decentral"}
        One network for all DGs, or one per DG on its local inputs.
    target : {"f_n", "power_setpoint", "battery_share"}
        What the network learns (:class:`nnems.learning.models.ScaledMLP`).
    inputs : tuple of str
        Input kinds from :data:`VOCABULARY`, in the module's order.
    communication : str
        What the controller needs to be sent, for the model card.
    """

    name: str
    kind: Literal["central", "decentral"]
    target: Literal["f_n", "power_setpoint", "battery_share"]
    inputs: tuple[str, ...]
    communication: str

    @property
    def soc_aware(self) -> bool:
        """The formulation sees the SoC (it trains on labels with imbalance)."""
        return any(kind.startswith("SoC") for kind in self.inputs)


_PAPER_INPUTS = ("P_pv_i", "f")
_CENTRAL_LINK = "every DG's P_pv and the frequency to the EMS, every f_n back"

FORMULATIONS: dict[str, Formulation] = {
    f.name: f
    for f in (
        Formulation("central", "central", "f_n", _PAPER_INPUTS, _CENTRAL_LINK),
        Formulation("decentral", "decentral", "f_n", _PAPER_INPUTS, "none (local P_pv and f)"),
        Formulation("central-pset", "central", "power_setpoint", _PAPER_INPUTS, _CENTRAL_LINK),
        Formulation(
            "decentral-pset", "decentral", "power_setpoint", _PAPER_INPUTS,
            "none (local P_pv and f)",
        ),
        Formulation(
            "central-soc", "central", "power_setpoint", ("P_pv_i", "SoC_dev_i", "f"),
            "every DG's P_pv and SoC and the frequency to the EMS, every f_n back",
        ),
        Formulation(
            "central-load", "central", "f_n", ("P_pv_i", "P_load", "fn_lower", "SoC_dev_i"),
            "every DG's P_pv and SoC and the total load to the EMS (which sets the f_n band "
            "from it), every f_n back",
        ),
        Formulation(
            "decentral-soc", "decentral", "battery_share", ("P_pv_i", "SoC_dev_i"),
            "one broadcast value, the mean SoC (from each DG's SoC); otherwise local (its "
            "own PV power and SoC)",
        ),
        Formulation(
            "decentral-soc-f", "decentral", "battery_share", ("P_pv_i", "SoC_dev_i", "f"),
            "one broadcast value, the mean SoC (from each DG's SoC); otherwise local",
        ),
        Formulation(
            "decentral-soc-fn", "decentral", "f_n", ("P_pv_i", "f", "SoC_dev_i"),
            "one broadcast value, the mean SoC (from each DG's SoC); otherwise local",
        ),
    )
}  # fmt: skip


def expand_names(kinds: Sequence[str], n_dg: int) -> list[str]:
    """Input names in order: ``_i`` kinds expand to ``_1 .. _N``.

    Raises
    ------
    ValueError
        A kind outside :data:`VOCABULARY`.
    """
    names: list[str] = []
    for kind in kinds:
        if kind not in VOCABULARY:
            raise ValueError(f"unknown input {kind!r}; the vocabulary is {sorted(VOCABULARY)}")
        if kind.endswith("_i"):
            names += [f"{kind[:-2]}_{i}" for i in range(1, n_dg + 1)]
        else:
            names.append(kind)
    return names


def output_names(n_dg: int) -> list[str]:
    """``f_n_1 .. f_n_N``."""
    return [f"f_n_{i}" for i in range(1, n_dg + 1)]


@functools.cache  # parsed at every controller call on the closed loop's hot path
def split_name(name: str) -> tuple[str, int | None]:
    """``"SoC_dev_2" -> ("SoC_dev_i", 2)``, ``"f" -> ("f", None)``.

    Raises
    ------
    ValueError
        A name that is not in the vocabulary.
    """
    match = re.fullmatch(r"(.+)_(\d+)", name)
    if match and f"{match.group(1)}_i" in VOCABULARY:
        return f"{match.group(1)}_i", int(match.group(2))
    if name in VOCABULARY and not name.endswith("_i"):
        return name, None
    raise ValueError(f"input {name!r} is not in the vocabulary {sorted(VOCABULARY)}")


def input_units(names: Sequence[str]) -> list[tuple[str, str]]:
    """``(name, unit)`` of every input, for the model card."""
    return [(name, VOCABULARY[split_name(name)[0]][0]) for name in names]


def local_positions(names: Sequence[str], n_dg: int) -> list[list[int]]:
    """Per DG, the positions of its local inputs in ``names``: its own per-DG inputs and
    every network-wide one (``f``, ``P_load``, ``fn_lower``), in ``names``' order.

    Raises
    ------
    ValueError
        The DGs would see different numbers of inputs (a per-DG kind not given for all).
    """
    positions: list[list[int]] = [[] for _ in range(n_dg)]
    for k, name in enumerate(names):
        _, dg = split_name(name)
        for i in range(n_dg):
            if dg is None or dg == i + 1:
                positions[i].append(k)
    if len({len(p) for p in positions}) != 1:
        raise ValueError(f"the DGs' local inputs differ in number: {names}")
    return positions


def add_input_columns(frame: pd.DataFrame, names: Sequence[str]) -> pd.DataFrame:
    """The frame with every input column a formulation needs, computed where derived.

    ``SoC_dev_i`` is computed from ``SoC_prev_i`` (the SoC the step started from); the
    other names must be columns already.

    Raises
    ------
    ValueError
        ``SoC_i`` or ``P_inv_i`` requested from an OPF dataset (its columns are the step's
        results, not the measurements the controller decides on), or a missing column,
        named.
    """
    out = frame
    needs_dev = [n for n in names if split_name(n)[0] == "SoC_dev_i"]
    if needs_dev:
        previous = sorted(
            (c for c in frame.columns if re.fullmatch(r"SoC_prev_\d+", str(c))),
            key=lambda c: int(str(c).rsplit("_", 1)[1]),
        )
        if not previous:
            raise ValueError(
                f"inputs {needs_dev} need the SoC each step started from (SoC_prev_i columns); "
                "the dataset has none (it predates them: rebuild the OPF datasets)"
            )
        soc = frame[previous].to_numpy(float)
        dev = soc - soc.mean(axis=1, keepdims=True)
        out = frame.assign(**{f"SoC_dev_{i + 1}": dev[:, i] for i in range(len(previous))})
    for name in names:
        kind, _ = split_name(name)
        if kind in ("SoC_i", "P_inv_i"):
            raise ValueError(
                f"input {name}: an OPF dataset's {name} column is the step's result, not a "
                "measurement before the decision; no formulation may train on it"
            )
        if name not in out.columns:
            raise ValueError(f"input {name} is not a column of the training rows")
    return out


def battery_share_labels(
    frame: pd.DataFrame,
    *,
    m_p: float | Sequence[float],
    s_base_kva: float,
    f_ref: float,
) -> pd.DataFrame:
    """The OPF's labels in a battery-share controller's frame (:mod:`nnems.learning.models`).

    A label's battery powers follow from its own droop lines, ``P_bat_i = (f_n_i - f)
    S_base / m_p,i - P_pv_i`` [kW]. Its share is what DG i's battery gives beyond its rated
    part of the total, ``share_i = P_bat_i - w_i sum_j P_bat_j`` with ``w_i = (1 / m_p,i) /
    sum_j (1 / m_p,j)``, and the label in the controller's frame is
    ``f_n_i = f_ref + m_p,i (P_pv_i + share_i) / S_base``. Through the droop law it gives
    the same ``P_inv_i`` and ``P_bat_i`` (``P_bat > 0`` discharges) as the OPF's label, at the
    frequency ``f = f_ref - m_p,i w_i sum_j P_bat_j / S_base`` instead of the label's: only the
    common frequency moves (by up to about 1e-2 p.u., the label's f_n band against f_ref), and
    with it the lines' reactances (``X f``), which shifts the losses by watts.

    Parameters
    ----------
    frame : pandas.DataFrame
        Rows with ``P_pv_1..N`` [kW], ``f`` [p.u.] and ``f_n_1..N`` [p.u.].
    m_p : float or sequence of float
        The droop slopes, one or one per DG [p.u./p.u.].
    s_base_kva : float
        Power base [kVA].
    f_ref : float
        The controller's frequency of no battery power in total [p.u.].

    Returns
    -------
    pandas.DataFrame
        The frame with ``f_n_1..N`` and ``f`` in the controller's frame (``f`` where the
        converted droop lines meet, without the losses' shift), the OPF's kept as
        ``f_n_opf_1..N`` and ``f_opf``, and the shares as ``P_bat_share_1..N`` [kW].

    Raises
    ------
    ValueError
        The rows lack a column, a slope is not positive, or the rows are converted already
        (their ``f_n_opf_i`` or ``f_opf`` columns would be overwritten by converted labels).
    """
    converted = [c for c in frame.columns if c == "f_opf" or re.fullmatch(r"f_n_opf_\d+", str(c))]
    if converted:
        raise ValueError(
            f"the rows are in the battery-share frame already (columns {converted}); "
            "converting them again would lose the OPF's labels"
        )
    n_dg = sum(1 for c in frame.columns if re.fullmatch(r"f_n_\d+", str(c)))
    if n_dg == 0:
        raise ValueError("the rows have no f_n_i labels to convert")
    f_n_cols = [f"f_n_{i}" for i in range(1, n_dg + 1)]
    pv_cols = [f"P_pv_{i}" for i in range(1, n_dg + 1)]
    missing = [c for c in [*pv_cols, "f"] if c not in frame.columns]
    if missing:
        raise ValueError(f"the labels' battery shares need the columns {missing}")
    slopes = np.broadcast_to(np.asarray(m_p, dtype=float), (n_dg,))
    if not np.all(slopes > 0):
        raise ValueError(f"the droop slopes must be positive, got {slopes.tolist()}")
    f_n = frame[f_n_cols].to_numpy(float)
    p_pv = frame[pv_cols].to_numpy(float)
    f = frame["f"].to_numpy(float)[:, None]
    p_bat = (f_n - f) * s_base_kva / slopes - p_pv
    weight = (1.0 / slopes) / (1.0 / slopes).sum()
    share = p_bat - weight * p_bat.sum(axis=1, keepdims=True)
    equivalent = f_ref + slopes * (p_pv + share) / s_base_kva
    # The droop lines of every DG meet there: (f_ref - f) S_base / m_p,i = w_i sum_j P_bat_j.
    f_frame = f_ref - p_bat.sum(axis=1) / (s_base_kva * (1.0 / slopes).sum())
    return frame.assign(
        **{f"f_n_opf_{i + 1}": f_n[:, i] for i in range(n_dg)},
        **{f"P_bat_share_{i + 1}": share[:, i] for i in range(n_dg)},
        **{f_n_cols[i]: equivalent[:, i] for i in range(n_dg)},
        f_opf=f[:, 0],
        f=f_frame,
    )


class InputVector:
    """The input vector in ``names``' order from measured values, the names parsed once.

    A learned controller in the loop builds its vector at every evaluation, several times a
    step and about a hundred thousand times a month; parsing each name there cost more than
    the network. The vector is
    assembled by index arrays, each entry the same value (``SoC_dev_i`` the same
    ``SoC_i - mean``) as filling it name by name.

    Parameters
    ----------
    names : sequence of str
        Input names (:func:`expand_names`).

    Raises
    ------
    ValueError
        A name that is not in the vocabulary.
    """

    def __init__(self, names: Sequence[str]) -> None:
        parsed = [split_name(name) for name in names]
        self.names = list(names)

        def where(kind: str) -> tuple[np.ndarray, np.ndarray]:
            at = [k for k, (each, _) in enumerate(parsed) if each == kind]
            dgs = [(parsed[k][1] or 1) - 1 for k in at]
            return np.array(at, dtype=np.intp), np.array(dgs, dtype=np.intp)

        self._per_dg = {kind: where(kind) for kind in ("P_pv_i", "SoC_dev_i", "SoC_i", "P_inv_i")}
        # The DG count the names imply: SoC_dev_i is a deviation from the mean over exactly
        # these DGs, so a measurement of another count must not reach it.
        self._n_dg = max((dg for _, dg in parsed if dg is not None), default=0)
        #: Positions of ``f`` (a decentralised row replaces them with the DG's own frequency).
        self.f_positions = where("f")[0]
        self._fn_lower = where("fn_lower")[0]
        self._load = where("P_load")[0]

    def __call__(
        self,
        *,
        p_pv_kw: np.ndarray,
        f: float,
        soc_pct: np.ndarray,
        p_inv_kw: np.ndarray,
        p_load_kw: float | None,
        fn_lower_pu: float | None = None,
    ) -> np.ndarray:
        """The vector, shape (len(names),).

        Parameters
        ----------
        p_pv_kw, soc_pct, p_inv_kw : numpy.ndarray
            Per DG [kW], [%], [kW].
        f : float
            The frequency the controller measures [p.u.].
        p_load_kw : float or None
            Measured total load [kW]; None where the controller has no load measurement.
        fn_lower_pu : float or None
            The lower bound of the f_n band for the measured load [p.u.]
            (:func:`band_lower_pu`); None where the controller has no band rule.

        Raises
        ------
        ValueError
            ``P_load`` requested without a load measurement, or ``fn_lower`` without a band.
        """
        values = np.empty(len(self.names))
        at, dg = self._per_dg["P_pv_i"]
        values[at] = np.asarray(p_pv_kw, dtype=float)[dg]
        values[self.f_positions] = f
        soc = np.asarray(soc_pct, dtype=float)
        at, dg = self._per_dg["SoC_dev_i"]
        if at.size:
            if soc.size != self._n_dg:
                raise ValueError(
                    f"SoC_dev_i is the deviation from the mean over {self._n_dg} DGs; "
                    f"{soc.size} SoCs measured"
                )
            # sum / n is numpy's mean to the bit.
            values[at] = soc[dg] - float(soc.sum() / soc.size)
        at, dg = self._per_dg["SoC_i"]
        values[at] = soc[dg]
        at, dg = self._per_dg["P_inv_i"]
        values[at] = np.asarray(p_inv_kw, dtype=float)[dg]
        if self._fn_lower.size:
            if fn_lower_pu is None:
                raise ValueError("input fn_lower needs the f_n band rule; the controller has none")
            values[self._fn_lower] = fn_lower_pu
        if self._load.size:
            if p_load_kw is None:
                raise ValueError("input P_load needs a load measurement; the plant gives none")
            values[self._load] = p_load_kw
        return values


def local_values(names: Sequence[str], **measured: Any) -> np.ndarray:
    """The input vector in ``names``' order from measured values, once: :class:`InputVector`
    (which a loop builds once and calls at every evaluation) with its call's keywords."""
    return InputVector(names)(**measured)


#: The keys of a band rule (:func:`band_rule`), as an exported model's interface carries it.
BAND_RULE_KEYS = ("steps", "low_pu", "high_pu", "higher_load_lower_band", "load_norm_pu")


def band_rule(
    steps: int, band: Mapping[str, Any], load_norm_pu: float
) -> dict[str, float | int | bool]:
    """The f_n band rule the labels were solved with: K, the ``opf.fn_band`` range and
    direction, and the load that maps to the top band (the month's largest load) [p.u.]."""
    if not load_norm_pu > 0:
        raise ValueError(f"the band rule's load_norm_pu must be positive, got {load_norm_pu}")
    return {
        "steps": int(steps),
        "low_pu": float(band["low_pu"]),
        "high_pu": float(band["high_pu"]),
        "higher_load_lower_band": bool(band["higher_load_lower_band"]),
        "load_norm_pu": float(load_norm_pu),
    }


def band_lower_pu(load_pu: float, rule: Mapping[str, Any]) -> float:
    """The lower bound of the f_n band for a load [p.u. of the rated total], by ``rule``
    (:func:`band_rule`): the OPF's own band map, :func:`nnems.opf.bands.step_bands`."""
    from nnems.opf.bands import step_bands

    missing = [key for key in BAND_RULE_KEYS if key not in rule]
    if missing:
        raise ValueError(f"band rule {dict(rule)} lacks {missing}")
    lower, _ = step_bands(
        np.array([float(load_pu)]), int(rule["steps"]), rule, float(rule["load_norm_pu"])
    )
    return float(lower[0])
