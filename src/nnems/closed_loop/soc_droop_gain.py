"""The SoC-adaptive droop at other gains: how fast a communication-free droop rebalances the
batteries while it keeps the limits the OPF keeps (docs/stages/closed_loop.md).

The SoC-adaptive droop (:class:`~nnems.closed_loop.controllers.SocAdaptiveDroop`) moves
``k / m_p`` p.u. of power (``k S_base / m_p`` kW, 6.3 kW at the configured 1e-4 p.u./%) between
two DGs per % of SoC difference, whatever the load. Its configured gain
rebalances a 10 pp spread within hours, but it exceeds the voltage ceiling and the
power-sharing limit on the way: it knows neither. A learned EMS that rebalances more slowly
while it keeps both is not beaten by that, so the baseline it is judged against is the fastest
gain that keeps them too. The study runs the month from every start of
``simulation.month.starts`` at every gain of ``simulation.soc_droop_gain_study``, and judges
each month, and every controller's month from the same start, by the same
:class:`ControlLimits`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "ControlLimits",
    "fastest_gain_within_limits",
    "gain_study_summary",
    "gain_study_table",
]


@dataclass(frozen=True)
class ControlLimits:
    """The limits a rebalancing month must keep to count.

    Attributes
    ----------
    v_excess_tol_pu : float
        How far the largest bus voltage may rise above ``opf.v_max_pu`` [p.u.]. The OPF's
        labels pass through an exact power flow that their linearised network model matches
        to about 1e-6 p.u., and a learned controller's fixed point sits a little off its labels;
        a tolerance of a few 1e-4 p.u. admits that, not a controller that ignores the ceiling.
    sharing_beyond_steps_max : int
        Steps whose power-sharing error exceeds ``opf.sharing_error_max_pct`` that are allowed.
    """

    v_excess_tol_pu: float
    sharing_beyond_steps_max: int

    def __post_init__(self) -> None:
        if not self.v_excess_tol_pu >= 0:
            raise ValueError(f"v_excess_tol_pu must be >= 0, got {self.v_excess_tol_pu}")
        if self.sharing_beyond_steps_max < 0:
            raise ValueError(
                f"sharing_beyond_steps_max must be >= 0, got {self.sharing_beyond_steps_max}"
            )

    @classmethod
    def from_config(cls, limits: Mapping[str, Any]) -> ControlLimits:
        """From ``simulation.soc_droop_gain_study.limits``."""
        return cls(
            v_excess_tol_pu=float(limits["v_excess_tol_pu"]),
            sharing_beyond_steps_max=int(limits["sharing_beyond_steps_max"]),
        )

    def kept(self, metrics: Mapping[str, Any]) -> bool:
        """Whether a month (:func:`~nnems.closed_loop.month.month_metrics`) kept both limits.

        A month with a step whose power flow failed did not: that step has no voltage or
        sharing to judge. A month whose sharing steps were not counted (no sharing limit
        given) is refused: it cannot be judged, and a silent "kept" would be the worst answer.
        """
        if "power_flow_failed_steps" not in metrics:
            # A summary written before the count existed (Snakemake does not rerun a job for a
            # change in the package it imports): its failed steps are unknown, not zero.
            raise ValueError(
                "the month's summary has no power_flow_failed_steps (written by an older "
                "release): rerun its summary, e.g. `snakemake -c2 -R summarise_sim_month "
                "summarise_sim_month_from_start -- all`"
            )
        limits = metrics["limits"]
        beyond = limits["sharing_beyond_limit_steps"]
        if beyond is None:
            raise ValueError("the month's sharing-limit steps were not counted (no limit given)")
        return bool(
            metrics["power_flow_failed_steps"] == 0
            and limits["v_excess_max_pu"] <= self.v_excess_tol_pu
            and beyond <= self.sharing_beyond_steps_max
        )


def _gain_row(k: float, metrics: Mapping[str, Any], limits: ControlLimits) -> dict[str, Any]:
    return {
        "k_soc_pu_per_pct": float(k),
        "rebalancing_h": metrics["rebalancing"]["time_h"],
        # Against the OPF's month from the same start, where the study had it (else None).
        "after_max_diff_pp": metrics.get("rebalancing_vs_reference", {}).get(
            "max_abs_diff_after_pp"
        ),
        "after_max_excess_pp": metrics.get("rebalancing_vs_reference", {}).get(
            "max_excess_after_pp"
        ),
        "soc_spread_max_pp": metrics["soc_spread_pct"]["max"],
        "v_excess_max_pu": metrics["limits"]["v_excess_max_pu"],
        "sharing_beyond_limit_steps": metrics["limits"]["sharing_beyond_limit_steps"],
        "sharing_excess_max_pct": metrics["limits"]["sharing_excess_max_pct"],
        "power_flow_failed_steps": metrics["power_flow_failed_steps"],
        "within_limits": limits.kept(metrics),
    }


def fastest_gain_within_limits(
    per_start: Mapping[str, Sequence[Mapping[str, Any]]],
) -> float | None:
    """The gain that rebalances fastest while its months keep the limits from every start
    (``None``: no gain kept them everywhere).

    One controller has one gain, so it is chosen over all starts together: among the gains
    kept at every start, the one whose slowest start rebalances first (a month that never
    rebalances counts as infinitely slow; a tie goes to the larger gain). ``per_start`` maps
    each start to its rows (``k_soc_pu_per_pct``, ``within_limits``, ``rebalancing_h``), the
    same gains at every start.
    """
    by_start = {
        start: {float(r["k_soc_pu_per_pct"]): r for r in rows} for start, rows in per_start.items()
    }
    gain_sets = {start: set(rows) for start, rows in by_start.items()}
    first = next(iter(gain_sets.values()), set())
    for start, gains in gain_sets.items():
        if gains != first:
            raise ValueError(
                f"start {start!r} was studied at gains {sorted(gains)}, another start at "
                f"{sorted(first)}"
            )
    kept = [k for k in first if all(rows[k]["within_limits"] for rows in by_start.values())]
    if not kept:
        return None

    def slowest_h(k: float) -> float:
        times = [rows[k]["rebalancing_h"] for rows in by_start.values()]
        return max(np.inf if t is None else float(t) for t in times)

    return min(kept, key=lambda k: (slowest_h(k), -k))


def gain_study_summary(
    per_start_metrics: Mapping[str, Mapping[float, Mapping[str, Any]]],
    start_summaries: Mapping[str, Mapping[str, Any]],
    limits: ControlLimits,
) -> dict[str, Any]:
    """The study's summary: every gain's month from every start, the fastest gain within the
    limits, and every controller's month from the same starts judged by the same limits.

    Parameters
    ----------
    per_start_metrics : mapping
        Start -> gain -> the SoC droop's month metrics at that gain.
    start_summaries : mapping
        Start -> its ``sim/month/start-{name}/summary.json`` (every configured controller).
    limits : ControlLimits
        What a month must keep.
    """
    if set(per_start_metrics) != set(start_summaries):
        raise ValueError(
            f"the study's starts {sorted(per_start_metrics)} are not the months' starts "
            f"{sorted(start_summaries)}"
        )
    rows = {
        start: [_gain_row(k, m, limits) for k, m in sorted(by_gain.items(), reverse=True)]
        for start, by_gain in per_start_metrics.items()
    }
    chosen = fastest_gain_within_limits(rows)
    starts: dict[str, Any] = {}
    for start, summary in start_summaries.items():
        controllers = {
            name: {
                "rebalancing_h": m["rebalancing"]["time_h"],
                "v_excess_max_pu": m["limits"]["v_excess_max_pu"],
                "sharing_beyond_limit_steps": m["limits"]["sharing_beyond_limit_steps"],
                "power_flow_failed_steps": m["power_flow_failed_steps"],
                "within_limits": limits.kept(m),
            }
            for name, m in summary["controllers"].items()
        }
        at_chosen = next(
            (r for r in rows[start] if chosen is not None and r["k_soc_pu_per_pct"] == chosen),
            None,
        )
        starts[start] = {"gains": rows[start], "controllers": controllers, "chosen": at_chosen}
    return {
        "limits": {
            "v_excess_tol_pu": limits.v_excess_tol_pu,
            "sharing_beyond_steps_max": limits.sharing_beyond_steps_max,
        },
        "fastest_gain_within_limits": chosen,
        "starts": starts,
    }


def gain_study_table(summary: Mapping[str, Any]) -> pd.DataFrame:
    """One row per start and gain (the SoC droop's months), then one per start and
    controller of the months (``controller`` names it, ``k_soc_pu_per_pct`` is empty)."""
    rows = []
    for start, entry in summary["starts"].items():
        for row in entry["gains"]:
            rows.append({"start": start, "controller": "soc_adaptive_droop", **row})
        for name, m in entry["controllers"].items():
            rows.append({"start": start, "controller": name, "k_soc_pu_per_pct": np.nan, **m})
    table = pd.DataFrame(rows)
    table["chosen"] = table["k_soc_pu_per_pct"] == summary["fastest_gain_within_limits"]
    return table
