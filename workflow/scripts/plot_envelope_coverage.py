from nnems.pipeline.job import Job
from nnems.stages.figures import plot_envelope_coverage

if __name__ == "__main__":
    plot_envelope_coverage(
        dataset=snakemake.input.dataset,
        envelope=snakemake.input.envelope,
        pv_fit=snakemake.input.pv_fit,
        steps=int(snakemake.wildcards.steps),
        cases=snakemake.params.cases,
        n_panels=snakemake.params.n_panels,
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
