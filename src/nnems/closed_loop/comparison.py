"""Every controller on the same cases, in one table: the 40 s cases, the month from the
default start and from each other start, the loop's stability (docs/stages/closed_loop.md).

The rows are controllers; the columns come from the summaries the closed-loop rules write
(``sim/cases_summary.json``, ``sim/month/summary.json``, ``sim/month/start-*/summary.json``)
and, where given, the learning stage's fixed-point study and the loop-gain certificates. A
controller that did not run a case has an empty cell there, never a zero.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "COLUMNS",
    "START_COLUMNS",
    "WITHIN_LIMITS_ROW",
    "comparison_markdown",
    "controller_comparison",
]

#: Per month start, column suffix -> what it is (the column is ``{start}_{suffix}``).
START_COLUMNS: dict[str, str] = {
    "rebalancing_h": "month from that start: hours until the spread < threshold",
    "vs_opf": "... over the OPF's hours from the same start [-]",
    "after_max_diff_pp": "... then the largest |spread - OPF spread| [pp]",
    "after_max_excess_pp": "... then the largest spread - OPF spread [pp] (above the OPF's)",
    "v_excess_pu": "... largest voltage above the ceiling [p.u.]",
    "sharing_beyond_steps": "... steps beyond the sharing limit",
    "within_limits": "... 1 if both limits were kept (simulation.soc_droop_gain_study.limits), "
    "0 if not",
}

#: The row of the SoC-adaptive droop at the fastest gain within the limits (the gain study).
WITHIN_LIMITS_ROW = "soc_adaptive_droop_within_limits"

#: Column -> what it is, for the Markdown table's legend.
COLUMNS: dict[str, str] = {
    "charging_cut_pct": "charging: P_bat spread cut against fixed droop [%]",
    "discharging_cut_pct": "discharging, before the load step: cut [%]",
    "discharging_after_step_cut_pct": "discharging, after the load step: cut [%]",
    "settling_s": "charging: settling time after enable [s]",
    "imbalanced_soc_dif_slope_pct_per_s": "charging_imbalanced: slope of SoC_dif after enable "
    "[%/s] (negative: the spread falls)",
    "month_spread_max_pp": "month from the default start: SoC spread max [pp]",
    "month_gain_max": "month: loop gain max [-]",
    "month_v_excess_pu": "month: largest voltage above the ceiling [p.u.]",
    "month_sharing_beyond_steps": "month: steps beyond the sharing limit",
    "certified_gain_bound": "sound bound of the loop gain over the whole input box [-]",
    "certified_contractive_share": "share of the box's cells certified contractive [-]",
}


def _get(data: Mapping[str, Any] | None, *keys: str) -> Any:
    for key in keys:
        if not isinstance(data, Mapping) or key not in data:
            return None
        data = data[key]
    return data


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) else np.nan


def controller_comparison(
    cases: Mapping[str, Any],
    month: Mapping[str, Any],
    starts: Mapping[str, Mapping[str, Any]],
    *,
    certificates: Mapping[str, Any] | None = None,
    controllers: list[str] | None = None,
    gain_study: Mapping[str, Any] | None = None,
) -> pd.DataFrame:
    """One row per controller: the columns of :data:`COLUMNS`, then for every month start
    those of :data:`START_COLUMNS`.

    Parameters
    ----------
    cases : mapping
        ``sim/cases_summary.json``.
    month : mapping
        ``sim/month/summary.json``.
    starts : mapping
        Start name -> its ``sim/month/start-{name}/summary.json``.
    certificates : mapping, optional
        Controller name -> ``{"gain_abs_bound": .., "contractive_share": ..}`` (the entries
        of ``models/loop_certificates_K*.json``).
    controllers : list of str, optional
        Row order; default every controller seen, in order of appearance.
    gain_study : mapping, optional
        ``sim/soc_droop_gain_study.json``: every controller's months judged by its limits
        (``<start>_within_limits``), and a last row, :data:`WITHIN_LIMITS_ROW`, for the SoC
        droop at the fastest gain within them (none where no gain kept them).
    """
    case_results = cases.get("cases", {})
    names: list[str] = list(controllers or [])
    for source in (
        *(case_results.get(c, {}) for c in case_results),
        month.get("controllers", {}),
        *(s.get("controllers", {}) for s in starts.values()),
    ):
        names += [n for n in source if n not in names]
    rows = []
    for name in names:
        charging = _get(case_results, "charging", name)
        discharging = _get(case_results, "discharging", name)
        month_m = _get(month, "controllers", name)
        cert = (certificates or {}).get(name, {})
        per_start = {}
        for start, summary in starts.items():
            m = _get(summary, "controllers", name)
            per_start.update(
                {
                    f"{start}_rebalancing_h": _number(_get(m, "rebalancing", "time_h")),
                    f"{start}_vs_opf": _number(_get(m, "rebalancing_vs_reference", "time_ratio")),
                    f"{start}_after_max_diff_pp": _number(
                        _get(m, "rebalancing_vs_reference", "max_abs_diff_after_pp")
                    ),
                    f"{start}_after_max_excess_pp": _number(
                        _get(m, "rebalancing_vs_reference", "max_excess_after_pp")
                    ),
                    f"{start}_v_excess_pu": _number(_get(m, "limits", "v_excess_max_pu")),
                    f"{start}_sharing_beyond_steps": _number(
                        _get(m, "limits", "sharing_beyond_limit_steps")
                    ),
                    f"{start}_within_limits": _number(
                        _get(gain_study, "starts", start, "controllers", name, "within_limits")
                    ),
                }
            )
        rows.append(
            {
                "controller": name,
                "charging_cut_pct": _number(_get(charging, "reduction_vs_fixed_pct")),
                "discharging_cut_pct": _number(_get(discharging, "reduction_vs_fixed_pct")),
                "discharging_after_step_cut_pct": _number(
                    _get(discharging, "reduction_vs_fixed_after_load_step_pct")
                ),
                "settling_s": _number(_get(charging, "settling_time_s")),
                "imbalanced_soc_dif_slope_pct_per_s": _number(
                    _get(case_results, "charging_imbalanced", name, "soc_dif_slope_after_pct_per_s")
                ),
                "month_spread_max_pp": _number(_get(month_m, "soc_spread_pct", "max")),
                "month_gain_max": _number(_get(month_m, "loop", "gain_max")),
                "month_v_excess_pu": _number(_get(month_m, "limits", "v_excess_max_pu")),
                "month_sharing_beyond_steps": _number(
                    _get(month_m, "limits", "sharing_beyond_limit_steps")
                ),
                "certified_gain_bound": _number(cert.get("gain_abs_bound")),
                "certified_contractive_share": _number(cert.get("contractive_share")),
                **per_start,
            }
        )
    if gain_study is not None and gain_study.get("fastest_gain_within_limits") is not None:
        rows.append(_within_limits_row(gain_study, starts))
    start_columns = [f"{s}_{suffix}" for s in starts for suffix in START_COLUMNS]
    return pd.DataFrame(rows, columns=["controller", *COLUMNS, *start_columns])


def _within_limits_row(
    gain_study: Mapping[str, Any], starts: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """The SoC droop at the study's fastest gain within the limits: its months from every
    start (it ran no case and no month from the default start: empty cells there)."""
    row: dict[str, Any] = {"controller": WITHIN_LIMITS_ROW}
    for start, summary in starts.items():
        chosen = _get(gain_study, "starts", start, "chosen")
        if chosen is None:
            raise ValueError(f"the gain study chose a gain but has no month from start {start!r}")
        hours = chosen["rebalancing_h"]
        opf_hours = _get(summary, "controllers", "opf", "rebalancing", "time_h")
        row.update(
            {
                f"{start}_rebalancing_h": _number(hours),
                f"{start}_vs_opf": _number(hours / opf_hours if hours and opf_hours else None),
                f"{start}_after_max_diff_pp": _number(chosen.get("after_max_diff_pp")),
                f"{start}_after_max_excess_pp": _number(chosen.get("after_max_excess_pp")),
                f"{start}_v_excess_pu": _number(chosen["v_excess_max_pu"]),
                f"{start}_sharing_beyond_steps": _number(chosen["sharing_beyond_limit_steps"]),
                f"{start}_within_limits": _number(chosen["within_limits"]),
            }
        )
    return row


def comparison_markdown(table: pd.DataFrame) -> str:
    """The table as Markdown, empty cells where a controller did not run, and its legend."""

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return "" if np.isnan(value) else f"{value:.4g}"
        return str(value)

    header = "| " + " | ".join(table.columns) + " |"
    rule = "|" + "|".join("---" for _ in table.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in table.itertuples(False)]
    legend = [f"- `{key}`: {text}" for key, text in COLUMNS.items()]
    legend += [f"- `<start>_{key}`: {text}" for key, text in START_COLUMNS.items()]
    return "\n".join([header, rule, *body, "", *legend]) + "\n"
