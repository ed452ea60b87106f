from nnems.pipeline.job import Job
from nnems.stages.simulation import plot_sim_case

if __name__ == "__main__":
    plot_sim_case(
        case=snakemake.wildcards.case,
        fixed=snakemake.input.fixed,
        ems=snakemake.input.ems,
        ems_label=snakemake.params.ems_label,
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
