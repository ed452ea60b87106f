"""Infrastructure of the pipeline: configuration and its validation, sweeps, experiment
tracking, atomic outputs and the context of one Snakemake job."""
