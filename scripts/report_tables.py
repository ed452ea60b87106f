"""The Markdown tables the README and docs/stages/ publish, read from a finished run.

    python scripts/report_tables.py results/paper [--k 20] > tables.md

Every number in the published tables comes from the run's own files: the OPF summaries, the
ablation, the fixed-point study, the certificates, the closed-loop summaries and the rules'
benchmark files. A table whose files are missing is left out, with a line saying which file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def _fmt(value: object, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if value == 0.0:
            return "0"
        if abs(value) >= 1e4 or abs(value) < 1e-2:
            return f"{value:.{digits - 1}e}"
        return f"{value:.{digits}g}"
    return str(value)


def _table(header: list[str], rows: list[list[object]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def opf_tables(base: Path, k: int) -> list[str]:
    out = []
    summary = _json(base / f"opf/K{k}/summary.json")
    if summary is None:
        return [f"(no {base}/opf/K{k}/summary.json)"]
    p_bat = summary["p_bat_kW"]
    rows = [
        ["P_bat max / min [kW]", f"{p_bat['max']:.2f} / {p_bat['min']:.2f}"],
        ["power-sharing error mean / max [%]",
         f"{summary['sharing_error_pct']['mean']:.2f} / {summary['sharing_error_pct']['max']:.2f}"],
        ["SoC spread max [pp]", _fmt(summary["soc_spread_pct"]["max"])],
        ["steps with the batteries charging", f"{100 * summary['charging_share']:.1f} %"],
        ["load shed [kWh] (steps)",
         f"{summary['shedding']['energy_kWh']:.0f} ({summary['shedding']['steps_flagged']})"],
        ["PV curtailed [kWh] (steps)",
         f"{summary['curtailment']['energy_kWh']:.0f} ({summary['curtailment']['steps_flagged']})"],
        ["pairwise-SoC slack used [steps]", _fmt(summary["dsoc_limit_excess"]["steps_flagged"])],
        ["sharing slack used [steps]", _fmt(summary["sharing_limit_excess"]["steps_flagged"])],
        ["SoC range [%]", " .. ".join(f"{v:.1f}" for v in summary["soc_range_pct"])],
        ["days kept / shifted / solved again",
         "{days_kept} / {days_shifted} / {days_resolved}".format(**summary["reconciliation"])],
    ]  # fmt: skip
    out.append(
        f"**The OPF month, K = {k}** (`opf/K{k}/summary.json`)\n\n" + _table(["", "nnems"], rows)
    )
    checks = []
    for path in sorted(base.glob("opf/K*/summary.json"), key=lambda p: int(p.parent.name[1:])):
        s = json.loads(path.read_text())["label_check"]
        checks.append(
            [path.parent.name[1:],
             f"{s['p_inv_abs_err_kW']['p50']:.1e} / {s['p_inv_abs_err_kW']['p99']:.1e} / "
             f"{s['p_inv_abs_err_kW']['max']:.1e}",
             f"{s['f_abs_err_pu']['p50']:.1e} / {s['f_abs_err_pu']['p99']:.1e} / "
             f"{s['f_abs_err_pu']['max']:.1e}",
             f"{100 * s['share_within_both']:.0f} %"]
        )  # fmt: skip
    out.append(
        "**Every label against the exact droop power flow**\n\n"
        + _table(
            ["K", "|P_inv - P_inv_exact| p50 / p99 / max [kW]",
             "|f - f_exact| p50 / p99 / max [p.u.]", "within 0.05 kW and 1e-6 p.u."],
            checks,
        )
    )  # fmt: skip
    imbalance = _json(base / f"opf/K{k}/imbalance_summary.json")
    study = _json(base / f"opf/K{k}/rebalancing.json")
    if study is not None:
        rows = [
            [r["run"], f"{r['v_max_pu']:g}", r["spread_initial_pp"], r["time_h"],
             r["spread_max_after_pp"], r["shed_kWh"], r["curtail_kWh"], r["sharing_excess_steps"],
             r["dsoc_excess_steps"], r["v_max_exact_pu"]]
            for r in study["runs"]
        ]  # fmt: skip
        out.append(
            f"**The OPF from unequal starts** (`opf/K{k}/rebalancing.json`; `scenario` is the "
            "scenario's own physics)\n\n"
            + _table(
                ["run", "V_max [p.u.]", "spread at start [pp]", "below 1 pp after [h]",
                 "spread after [pp]", "shed [kWh]", "curtailed [kWh]", "sharing slack [steps]",
                 "pairwise slack [steps]", "V max exact [p.u.]"],
                rows,
            )
        )  # fmt: skip
    if imbalance is not None:
        env = imbalance["envelope_soc"]
        labels = env["labels"]
        out.append(
            f"SoC-deviation envelope: {labels.get('points', 0)} points, labels within tolerance "
            f"{_fmt(labels.get('label_within_tolerance_pct'))} %, pairwise slack used at "
            f"{env['dsoc_excess_rows']} points; perturbed starts: "
            f"{imbalance['perturbed']['labels']['points']} rows, labels within tolerance "
            f"{_fmt(imbalance['perturbed']['labels']['label_within_tolerance_pct'])} %."
        )
    return out


def learning_tables(base: Path, k: int) -> list[str]:
    out = []
    path = base / "models/ablation.csv"
    if not path.is_file():
        return [f"(no {path})"]
    table = pd.read_csv(path)
    at = table[(table["K"] == k) & (table["hidden"] == 10)]
    columns = {
        "test_month_mse_pu2": "test MSE, month rows [p.u.^2]",
        "test_envelope_mse_pu2": "test MSE, envelope rows [p.u.^2]",
        "test_envelope_soc_mse_pu2": "test MSE, SoC-deviation envelope rows [p.u.^2]",
        "test_perturbed_mse_pu2": "test MSE, perturbed-start rows [p.u.^2]",
        "test_envelope_soc_small_mse_pu2": "test MSE, small-deviation rows [p.u.^2]",
        "test_month_rmse_mHz": "RMSE, month rows [mHz]",
        "test_month_r": "R, month rows",
        "phys_p_bat_spread_pred_mean_kW": "P_bat spread through the physics [kW]",
        "phys_p_bat_spread_label_mean_kW": "... of the labels [kW]",
        "phys_p_bat_abs_err_mean_kW": "mean |P_bat - label| [kW]",
        "viol_pred_v_gt_1eps": "V-band violations > eps",
        "linear_test_mse_pu2": "linear baseline test MSE",
        "knn5_test_mse_pu2": "5-NN baseline test MSE",
        "train_seconds": "training time per fit [s]",
    }
    medians = at.groupby("formulation")[[c for c in columns if c in at]].median()
    order = [f for f in ("central", "decentral", "decentral-pset", "central-soc", "central-load",
                         "decentral-soc") if f in medians.index]  # fmt: skip
    rows = [[label] + [medians.loc[f, c] if c in medians else None for f in order]
            for c, label in columns.items()]  # fmt: skip
    out.append(
        f"**The learned EMS, K = {k}, 10 hidden neurons, median of the seeds** "
        "(`models/ablation.csv`)\n\n" + _table([""] + order, rows)
    )
    fixed = _json(base / f"models/fixed_point_K{k}.json")
    if fixed is not None:
        rows = []
        for variant, study in [(fixed["variant"], fixed), *fixed.get("variants", {}).items()]:
            for start, s in study["starts"].items():
                rows.append(
                    [variant, start, s["fraction_converged"], s["loop_gain"]["median"],
                     s["loop_gain"]["max"], s["samples_to_settle"]["no_delay"]["max"],
                     s["samples_to_settle"]["with_delay"]["max"]]
                )  # fmt: skip
            env = study["loop_gain_at_envelope_labels"]
            rows.append([variant, "envelope labels", None, env["median"], env["max"], None, None])
        out.append(
            f"**The loop f -> NN -> f_n -> f at the month's test rows** "
            f"(`models/fixed_point_K{k}.json`, delay {fixed['delay_samples']} samples; "
            f"converged within {fixed['max_iter']} plain iterations)\n\n"
            + _table(
                ["variant", "start", "converged", "gain median", "gain max",
                 "samples to settle, max", "with the delay, max"],
                rows,
            )
        )  # fmt: skip
        split = fixed.get("split_comparison", {})
        if split:
            rows = [
                [scheme, s.get("test_month_rows"), s.get("test_days"), s.get("test_month_mse_pu2"),
                 s.get("test_month_rmse_mHz"), s.get("skipped")]
                for scheme, s in split.items()
            ]  # fmt: skip
            out.append(
                "**The paper variant's month test score, random against day-blocked split**\n\n"
                + _table(
                    ["split", "test rows", "test days", "MSE [p.u.^2]", "RMSE [mHz]", "note"], rows
                )  # fmt: skip
            )
    certificates = _json(base / f"models/loop_certificates_K{k}.json")
    if certificates is not None:
        rows = [
            [v, e.get("gain_abs_bound"), e.get("contractive_share"), e.get("unique_share"),
             (e.get("sampled_gain") or {}).get("max"),
             (e.get("sampled_gain") or {}).get("share_above_1"), e.get("note", "")]
            for v, e in certificates["variants"].items()
        ]  # fmt: skip
        out.append(
            f"**Certified loop gain over the whole input box** (`models/loop_certificates_K{k}."
            "json`)\n\n"
            + _table(
                [
                    "variant",
                    "sound bound of |g|",
                    "certified share (volume)",
                    "unique fixed point (volume)",
                    "sampled max |g|",
                    "sampled share >= 1",
                    "note",
                ],
                rows,
            )  # fmt: skip
        )
    return out


def closed_loop_tables(base: Path) -> list[str]:
    out = []
    comparison = base / "sim/controller_comparison.csv"
    if comparison.is_file():
        table = pd.read_csv(comparison)
        keep = ["controller", "charging_cut_pct", "discharging_cut_pct",
                "discharging_after_step_cut_pct", "settling_s",
                "imbalanced_soc_dif_slope_pct_per_s", "month_spread_max_pp", "month_gain_max",
                "month_v_excess_pu", "certified_gain_bound"]  # fmt: skip
        keep += [c for c in table.columns if c.endswith(("_rebalancing_h", "_vs_opf",
                                                         "_after_max_diff_pp",
                                                         "_after_max_excess_pp",
                                                         "_within_limits"))]  # fmt: skip
        out.append(
            "**Every controller on the same cases** (`sim/controller_comparison.csv`)\n\n"
            + _table(keep, table[keep].values.tolist())
        )
    study = _json(base / "sim/soc_droop_gain_study.json")
    if study is not None:
        columns = ["k_soc_pu_per_pct", "rebalancing_h", "after_max_diff_pp", "v_excess_max_pu",
                   "sharing_beyond_limit_steps", "sharing_excess_max_pct",
                   "within_limits"]  # fmt: skip
        rows = [[start] + [row[c] for c in columns]
                for start, entry in study["starts"].items() for row in entry["gains"]]  # fmt: skip
        out.append(
            "**The SoC-adaptive droop at each gain** (`sim/soc_droop_gain_study.json`; the "
            f"fastest within the limits: {study['fastest_gain_within_limits']})\n\n"
            + _table(["start", *columns], rows)
        )
    for folder in [base / "sim/month", *sorted((base / "sim/month").glob("start-*"))]:
        month = _json(folder / "summary.json")
        if month is None:
            continue
        rows = []
        for name, m in month["controllers"].items():
            rows.append(
                [name,
                 f"{m['soc_spread_pct']['max']:.3g} / {m['soc_spread_pct']['mean']:.3g} / "
                 f"{m['soc_spread_pct']['final']:.3g}",
                 m["rebalancing"]["time_h"], m["time_at_soc_limits"]["hours_any_at_limit"],
                 m["shed_kWh"], m["curtailed_kWh"], m["sharing_error_pct"]["mean"],
                 m["limits"]["sharing_beyond_limit_steps"], m["violations"]["v_steps"],
                 m["limits"]["v_excess_max_pu"], m["loop"]["gain_max"], m.get("wall_s")]
            )  # fmt: skip
        out.append(
            f"**The month in closed loop, {folder.name}** (`{folder.relative_to(base)}/"
            "summary.json`)\n\n"
            + _table(
                [
                    "controller",
                    "SoC spread max / mean / final [pp]",
                    "below 1 pp after [h]",
                    "at an SoC limit [h]",
                    "shed [kWh]",
                    "curtailed [kWh]",
                    "sharing error mean [%]",
                    "beyond the sharing limit [steps]",
                    "V violations [steps]",
                    "V above the ceiling, max [p.u.]",
                    "loop gain max",
                    "wall [s]",
                ],
                rows,
            )  # fmt: skip
        )
    return out


def timing_table(base: Path) -> list[str]:
    rows = []
    root = base / "benchmarks"
    if not root.is_dir():
        return [f"(no {root})"]
    groups: dict[str, list[float]] = {}
    for path in root.rglob("*.tsv"):
        rule = path.parent.name if path.parent != root else path.stem
        frame = pd.read_csv(path, sep="\t")
        groups.setdefault(rule, []).append(float(frame["s"].iloc[-1]))
    for rule, seconds in sorted(groups.items(), key=lambda kv: -sum(kv[1])):
        rows.append([rule, len(seconds), sum(seconds), max(seconds)])
    return [
        "**Job wall time per rule** (`benchmarks/`, Snakemake's benchmark files)\n\n"
        + _table(["rule", "jobs", "sum of job wall [s]", "longest job [s]"], rows)
    ]


def _bench(root: Path, pattern: str) -> dict[str, float]:
    """Job wall time [s] of each benchmark file matching ``pattern`` under ``root``."""
    return {
        path.stem: float(pd.read_csv(path, sep="\t")["s"].iloc[-1])
        for path in sorted(root.glob(pattern))
    }


def target_table(base: Path) -> list[str]:
    """The stage times the performance targets are about, from the benchmark files."""
    root = base / "benchmarks"
    if not root.is_dir():
        return []
    rows = []
    for summary in sorted(base.glob("opf/K*/summary.json"), key=lambda p: int(p.parent.name[1:])):
        k = summary.parent.name
        days = _bench(root, f"solve_opf_days/{k}_*.tsv")
        assemble = _bench(root, f"assemble_opf_dataset/{k}.tsv")
        highs = float(pd.read_parquet(summary.parent / "dataset.parquet")["solve_time_s"].sum())
        wall = sum(days.values()) + sum(assemble.values())
        rows.append(
            [f"OPF month {k}: {len(days)} OPF day jobs + assembly, job wall summed [s]", wall,
             f"HiGHS {highs:.1f} s; job wall / HiGHS {wall / highs:.1f}"]
        )  # fmt: skip
    train = _bench(root, "train_models/*.tsv")
    if train:
        rows.append([f"learning: {len(train)} train_models jobs, summed [s]", sum(train.values()),
                     f"longest {max(train.values()):.0f} s"])  # fmt: skip
    # The fits alone (each variant's train_seconds): at -c2 half of this is the learning
    # stage's least wall time, whatever the rest of its jobs does.
    fits = [_json(path) for path in sorted(base.glob("models/*/metrics.json"))]
    fit_seconds = [np.sum(m["train_seconds"]) for m in fits if m and "train_seconds" in m]
    if fit_seconds:
        rows.append([f"learning: the {len(fit_seconds)} variants' fits, summed [s]",
                     float(np.sum(fit_seconds)), "train_seconds of each metrics.json"])  # fmt: skip
    cases = _bench(root, "simulate_case/*.tsv")
    if cases:
        rows.append([f"40 s cases: {len(cases)} jobs, longest [s]", max(cases.values()),
                     f"median {np.median(list(cases.values())):.1f} s"])  # fmt: skip
    months = _bench(root, "simulate_month/*.tsv")
    if months:
        worst = max(months, key=months.get)
        rows.append([f"months: {len(months)} jobs, longest [s]", months[worst], worst])
    return [
        "**The stage times of the performance targets** (job wall from the benchmark files; "
        "summed job wall is CPU-side work, `-c2` runs two at once)\n\n"
        + _table(["what", "seconds", "note"], rows)
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="results/{run}")
    parser.add_argument("--k", type=int, default=20)
    args = parser.parse_args(argv)
    if not args.base.is_dir():
        print(f"{args.base} is not a run's results folder", file=sys.stderr)
        return 1
    parts = opf_tables(args.base, args.k) + learning_tables(args.base, args.k)
    parts += closed_loop_tables(args.base) + target_table(args.base) + timing_table(args.base)
    print("\n\n".join(parts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
