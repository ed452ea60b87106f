"""OPF labels over the microgrid's operating envelope, not only along the month.

The month's optimal operation covers the (P_pv, load) pairs that the month happens to
visit. With the stand-in month (pvlib irradiance, BDEW H0 load) PV near 40 kW per DG never
meets a load below 1.09 p.u., and load never exceeds 1.5 p.u., while the paper's charging
case runs at 600 W/m2 and 1 p.u. and its discharging case at 1.66 p.u. A network trained on
the month alone sees such points for the first time in closed loop; its answer there is an
extrapolation, which is different for every seed (README, "Closed loop").

The envelope dataset fills the box the microgrid can operate in: the common irradiance,
the per-DG gains of ``profiles.gains`` and the load are drawn by a Latin hypercube
(seeded), and every point is one independent step OPF from equal SoC (mid-range, away from
the SoC limits, so that the label is the balanced dispatch: the SoC terms of the objective
are then differences of equal SoC changes). The f_n band follows the month's rule: load
normalised by the month's peak, capped at 1 (loads above the peak get the peak load's band).
The rows have the month dataset's columns, with ``time`` empty and ``source`` =
``"envelope"``; their labels are checked against the exact droop power flow like the
month's.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import qmc

from nnems.data.pv import array_power_kw
from nnems.opf.bands import step_bands
from nnems.opf.days import step_row
from nnems.opf.step import OpfInfeasible, OpfSolverFailure, StepInputs, StepSolver

logger = logging.getLogger(__name__)


class EnvelopeSampleFailed(RuntimeError):
    """An envelope point could not be solved; the message names the point and the reason."""


@dataclass(frozen=True)
class EnvelopeSpec:
    """The box the envelope samples (``opf.envelope``).

    Parameters
    ----------
    samples : int
        Points per band count K (0: no envelope).
    seed : int
        Seed of the Latin hypercube.
    load_pu : (float, float)
        Load range [p.u. of the rated total load].
    irradiance_max_w_m2 : float or None
        Largest common irradiance [W/m2]; None: the month's largest per-DG irradiance over
        the gains' upper bound, so that no DG sees more than the month's peak.
    soc_pct : float
        The mean starting SoC of every point [%].
    soc_deviation_pp : float
        Largest draw of each DG's SoC deviation from the mean [percentage points]; 0 (the
        default, the balanced envelope) starts every point from equal SoC. Above 0 each
        point draws ``u_i`` in ``[-soc_deviation_pp, soc_deviation_pp]`` per DG and starts
        from ``soc_pct + u_i - mean(u)``: the mean stays ``soc_pct`` and the pairwise
        differences reach ``2 soc_deviation_pp`` (beyond the pairwise SoC limit, which the
        OPF then exceeds through its flagged slack).
    soc_deviation_min_pp : float or None
        None (the default): the draws ``u_i`` are uniform, as above, and pairwise differences
        below about 0.1 pp are nearly absent (none of the 4096 points at the configured seed).
        A value in ``(0, soc_deviation_pp)``: each point draws a scale ``s`` log-uniformly in
        ``[soc_deviation_min_pp, soc_deviation_pp]`` (one more dimension of the hypercube)
        and ``u_i`` in ``[-s, s]``, so every decade of deviation gets its share of the
        points. Why: a step OPF closes what deviation it can within its step, so its label
        spreads the DGs' powers in proportion to a deviation only up to where the sharing and
        voltage limits saturate it; the proportional part lies at hundredths of a point for
        the month's batteries, where the closed loop from equal SoCs lives.
    """

    samples: int
    seed: int
    load_pu: tuple[float, float]
    irradiance_max_w_m2: float | None
    soc_pct: float
    soc_deviation_pp: float = 0.0
    soc_deviation_min_pp: float | None = None

    def __post_init__(self) -> None:
        if self.samples < 0:
            raise ValueError(f"opf.envelope.samples must be >= 0, got {self.samples}")
        low, high = self.load_pu
        if not 0.0 < low < high:
            raise ValueError(
                f"opf.envelope.load_pu must satisfy 0 < low < high, got {self.load_pu}"
            )
        if self.irradiance_max_w_m2 is not None and self.irradiance_max_w_m2 <= 0.0:
            raise ValueError(
                "opf.envelope.irradiance_max_w_m2 must be > 0 or null, got "
                f"{self.irradiance_max_w_m2}"
            )
        if self.soc_deviation_pp < 0.0:
            raise ValueError(f"the SoC deviation must be >= 0 pp, got {self.soc_deviation_pp}")
        if self.soc_deviation_min_pp is not None and not (
            0.0 < self.soc_deviation_min_pp < self.soc_deviation_pp
        ):
            raise ValueError(
                "opf.imbalance.small_deviations.soc_deviation_min_pp must lie in (0, "
                f"opf.imbalance.envelope.soc_deviation_pp = {self.soc_deviation_pp}), got "
                f"{self.soc_deviation_min_pp}"
            )

    @classmethod
    def with_soc_deviation(
        cls, envelope: Mapping[str, object], soc_envelope: Mapping[str, object]
    ) -> EnvelopeSpec:
        """The SoC-deviation envelope: ``opf.envelope``'s box with ``soc_envelope``'s
        (``opf.imbalance.envelope``) samples, seed and deviation."""
        base = cls.from_config({**envelope, "samples": soc_envelope["samples"]})
        return cls(
            samples=int(soc_envelope["samples"]),  # type: ignore[arg-type]
            seed=int(soc_envelope["seed"]),  # type: ignore[arg-type]
            load_pu=base.load_pu,
            irradiance_max_w_m2=base.irradiance_max_w_m2,
            soc_pct=base.soc_pct,
            soc_deviation_pp=float(soc_envelope["soc_deviation_pp"]),  # type: ignore[arg-type]
        )

    @classmethod
    def with_small_deviations(
        cls, box: Mapping[str, object], soc_deviation_pp: float, small: Mapping[str, object]
    ) -> EnvelopeSpec:
        """The labels at small deviations (``opf.imbalance.small_deviations``): ``box``, the
        envelope's load range, irradiance and mean SoC (``opf.envelope`` without its samples
        and seed), the largest deviation ``soc_deviation_pp`` (``opf.imbalance.envelope``'s),
        ``small``'s samples and seed, and deviation scales drawn log-uniformly from its
        ``soc_deviation_min_pp``."""
        return dataclasses.replace(
            cls.from_config({**box, "samples": small["samples"], "seed": small["seed"]}),
            soc_deviation_pp=float(soc_deviation_pp),
            soc_deviation_min_pp=float(small["soc_deviation_min_pp"]),  # type: ignore[arg-type]
        )

    @classmethod
    def from_config(cls, envelope: Mapping[str, object]) -> EnvelopeSpec:
        irr_max = envelope["irradiance_max_w_m2"]
        return cls(
            samples=int(envelope["samples"]),
            seed=int(envelope["seed"]),
            load_pu=tuple(float(x) for x in envelope["load_pu"]),  # type: ignore[arg-type]
            irradiance_max_w_m2=None if irr_max is None else float(irr_max),
            soc_pct=float(envelope["soc_pct"]),
        )


def sample_envelope(
    spec: EnvelopeSpec,
    *,
    n_dg: int,
    gains: Mapping[str, float],
    c1: float,
    c2: float,
    n_panels: int,
    month_irradiance_max_w_m2: float,
) -> pd.DataFrame:
    """The envelope's operating points: ``irr_i`` [W/m2], ``P_pv_i`` [kW], ``load_pu`` [-],
    ``SoC_prev_i`` [%].

    A Latin hypercube in ``1 + n_dg + 1`` dimensions: the common irradiance
    ``G in [0, G_max]``, the gains ``g_i in [low, high]`` (``irr_i = G g_i``, as the profiles
    draw them) and the load; with ``spec.soc_deviation_pp > 0``, ``n_dg`` more for the SoC
    deviations (:class:`EnvelopeSpec`). ``P_pv_i`` is the fitted panel line times
    ``n_panels``, as in the profiles.
    """
    low, high = float(gains["low"]), float(gains["high"])
    g_max = (
        spec.irradiance_max_w_m2
        if spec.irradiance_max_w_m2 is not None
        else month_irradiance_max_w_m2 / high
    )
    imbalanced = spec.soc_deviation_pp > 0.0
    log_scaled = imbalanced and spec.soc_deviation_min_pp is not None
    # The balanced envelope keeps its n_dg + 2 dimensions, so its points stay as they were;
    # so do the uniform deviations' n_dg more.
    dims = n_dg + 2 + (n_dg if imbalanced else 0) + (1 if log_scaled else 0)
    unit = qmc.LatinHypercube(d=dims, seed=spec.seed).random(spec.samples)
    common = unit[:, :1] * g_max
    irr = common * (low + unit[:, 1 : 1 + n_dg] * (high - low))
    load = spec.load_pu[0] + unit[:, 1 + n_dg] * (spec.load_pu[1] - spec.load_pu[0])
    soc = np.full((spec.samples, n_dg), spec.soc_pct)
    if imbalanced:
        scale = np.full((spec.samples, 1), spec.soc_deviation_pp)
        if log_scaled:
            ratio = spec.soc_deviation_min_pp / spec.soc_deviation_pp
            scale = spec.soc_deviation_pp * ratio ** unit[:, -1:]
        draw = (2.0 * unit[:, 2 + n_dg : 2 + 2 * n_dg] - 1.0) * scale
        soc = soc + draw - draw.mean(axis=1, keepdims=True)
    frame = {f"irr_{i + 1}": irr[:, i] for i in range(n_dg)}
    for i in range(n_dg):
        frame[f"P_pv_{i + 1}"] = np.asarray(array_power_kw(irr[:, i], c1, c2, n_panels))
    frame["load_pu"] = load
    for i in range(n_dg):
        frame[f"SoC_prev_{i + 1}"] = soc[:, i]
    return pd.DataFrame(frame)


def solve_envelope(
    solver: StepSolver,
    points: pd.DataFrame,
    *,
    steps: int,
    band: Mapping[str, float | bool],
    load_norm_pu: float,
    progress_every: int = 1024,
) -> pd.DataFrame:
    """One independent step OPF per point, from its SoC; the month dataset's columns.

    Parameters
    ----------
    solver : StepSolver
        The month's step OPF (its step length and capacity).
    points : pandas.DataFrame
        From :func:`sample_envelope` (``SoC_prev_i``: each point's starting SoC [%]).
    steps : int
        K, the band count.
    band : mapping
        ``opf.fn_band`` (``low_pu``, ``high_pu``, ``higher_load_lower_band``).
    load_norm_pu : float
        The month's peak load: the band's load normalisation [p.u.].

    Raises
    ------
    EnvelopeSampleFailed
        Naming the point (index, irradiance, load) and what failed.
    """
    net = solver.net
    n_dg, s_base = net.n_dg, net.s_base_kva
    load = points["load_pu"].to_numpy(float)
    lower, upper = step_bands(load, steps, band, load_norm_pu)
    p_pv = points[[f"P_pv_{i + 1}" for i in range(n_dg)]].to_numpy(float) / s_base
    irr = points[[f"irr_{i + 1}" for i in range(n_dg)]].to_numpy(float)
    soc = points[[f"SoC_prev_{i + 1}" for i in range(n_dg)]].to_numpy(float)
    rows = []
    started = time.perf_counter()
    for k in range(len(points)):
        inputs = StepInputs(
            p_pv_avail=p_pv[k],
            load_pu=float(load[k]),
            soc_prev=soc[k],
            fn_lower=float(lower[k]),
            fn_upper=float(upper[k]),
        )
        try:
            # From the band's centre, not the last point: every label depends on its point only.
            result = solver.solve(inputs, None)
        except (OpfInfeasible, OpfSolverFailure) as error:
            raise EnvelopeSampleFailed(
                f"envelope point {k} (irradiance {np.round(irr[k], 1)} W/m2, load "
                f"{load[k]:.3f} p.u., SoC {np.round(soc[k], 3)} %): "
                f"{type(error).__name__}: {error}"
            ) from None
        rows.append(step_row(pd.NaT, irr[k], inputs, result, net))
        if progress_every and (k + 1) % progress_every == 0:
            rate = (k + 1) / (time.perf_counter() - started)
            logger.info(
                "envelope K=%d: %d/%d points, %.0f points/s", steps, k + 1, len(points), rate
            )
    frame = pd.DataFrame(rows)
    frame.insert(1, "K", steps)
    frame["source"] = "envelope"
    return frame


def label_envelope(
    spec: EnvelopeSpec,
    solver: StepSolver,
    *,
    month: pd.DataFrame,
    pv_line: Mapping[str, float],
    gains: Mapping[str, float],
    n_panels: int,
    steps: int,
    band: Mapping[str, float | bool],
) -> pd.DataFrame:
    """The envelope's labels for one K: sample the box the month spans, solve every point.

    Parameters
    ----------
    spec : EnvelopeSpec
        ``opf.envelope``; ``samples`` must be positive.
    solver : StepSolver
        The month's step OPF.
    month : pandas.DataFrame
        The month's profiles: their peak per-DG irradiance bounds the box (unless the spec
        sets it) and their peak load normalises the bands.
    pv_line : mapping
        The fitted panel line, ``c1`` [W per W/m2] and ``c2`` [W].
    gains : mapping
        ``profiles.gains`` (``low``, ``high``).
    n_panels : int
        Panels per DG.
    steps : int
        K, the band count.
    band : mapping
        ``opf.fn_band``.

    Raises
    ------
    ValueError
        ``spec.samples`` is 0 (no envelope to label).
    EnvelopeSampleFailed
        A point that cannot be solved, named.
    """
    if spec.samples == 0:
        raise ValueError("opf.envelope.samples is 0: there is no envelope to label")
    n_dg = solver.net.n_dg
    irr_max = float(month[[f"irr_{i + 1}" for i in range(n_dg)]].to_numpy(float).max())
    points = sample_envelope(
        spec,
        n_dg=n_dg,
        gains=gains,
        c1=float(pv_line["c1"]),
        c2=float(pv_line["c2"]),
        n_panels=n_panels,
        month_irradiance_max_w_m2=irr_max,
    )
    return solve_envelope(
        solver,
        points,
        steps=steps,
        band=band,
        load_norm_pu=float(month["load_pu"].max()),
    )
