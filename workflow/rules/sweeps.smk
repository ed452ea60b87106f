# Sweeps: compare the scenarios a sweep file expands into, at every K of each.


rule compare_sweep:
    input:
        summaries=sweep_summaries,
    output:
        table="results/comparison/{sweep}.csv",
        figure=report(
            "results/comparison/fig_{sweep}.png",
            caption="../report/fig_sweep.rst",
            category="Sweeps",
        ),
    log:
        "results/comparison/logs/{sweep}.log",
    benchmark:
        "results/comparison/benchmarks/{sweep}.tsv"
    params:
        rows=sweep_rows,
    message:
        "Comparing the scenarios of sweep {wildcards.sweep}"
    script:
        "../scripts/compare_sweep.py"
