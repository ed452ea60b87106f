"""The OPF day jobs' modelling overhead within their solving loop, from a finished run.

Usage::

    python benchmarks/opf_loop_overhead.py [--run paper] [ROOT]

For every job of rule ``solve_opf_days`` under ``ROOT/results/{run}`` (default: the working
directory), reads from its log the time from the job's first line about its days ("from the
assumed SoC") to its last progress line ("steps/s"), which is its solving loop, and from its day
file the summed ``solve_time_s`` (HiGHS's own run time over the steps), and prints per job and
over all of them the loop's time beside HiGHS's against HiGHS's, ``(loop - HiGHS) / HiGHS``, with
the job's wall from its benchmark file. The loop leaves out the job's start (interpreter,
imports) and its writing; the job's wall does not, which is what
``benchmarks/bench_opf_month.py`` measures.
"""

from __future__ import annotations

import argparse
import datetime as dt
import re
from pathlib import Path

import pandas as pd

_STAMP = re.compile(r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")


def loop_seconds(log: Path) -> float:
    """The solving loop's time in one day job's log [s].

    Raises
    ------
    ValueError
        The log lacks the line that starts the days or any progress line.
    """
    start = end = None
    for line in log.read_text().splitlines():
        match = _STAMP.match(line)
        if not match:
            continue
        stamp = dt.datetime.strptime(match.group(1), "%Y-%m-%d %H:%M:%S,%f")
        if start is None and "from the assumed SoC" in line:
            start = stamp
        if "steps/s" in line:
            end = stamp
    if start is None or end is None:
        raise ValueError(f"{log}: no start of the days or no progress line")
    return (end - start).total_seconds()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", nargs="?", default=".")
    parser.add_argument("--run", default="paper")
    args = parser.parse_args()
    results = Path(args.root) / "results" / args.run
    logs = sorted((results / "logs" / "solve_opf_days").glob("K*_*.log"))
    if not logs:
        parser.error(f"no solve_opf_days logs under {results}")
    total_loop = total_highs = 0.0
    for log in logs:
        name = log.stem
        steps, days = name.split("_", 1)
        frame = pd.read_parquet(results / "opf" / steps / "days" / f"{days}.parquet")
        highs = float(frame["solve_time_s"].sum())
        bench = results / "benchmarks" / "solve_opf_days" / f"{name}.tsv"
        wall = float(pd.read_csv(bench, sep="\t")["s"].iloc[0]) if bench.exists() else float("nan")
        loop = loop_seconds(log)
        total_loop, total_highs = total_loop + loop, total_highs + highs
        print(
            f"{name}: job {wall:.2f} s, loop {loop:.2f} s, HiGHS {highs:.2f} s "
            f"({len(frame)} steps): beside HiGHS {(loop - highs) / highs:.2f} times HiGHS"
        )
    print(
        f"all {len(logs)} jobs: loop {total_loop:.1f} s, HiGHS {total_highs:.1f} s: beside HiGHS "
        f"{(total_loop - total_highs) / total_highs:.2f} times HiGHS"
    )


if __name__ == "__main__":
    main()
