from nnems.pipeline.job import Job
from nnems.stages.inputs import fit_pv_panel

if __name__ == "__main__":
    fit_pv_panel(
        table=snakemake.input.table,
        pv=snakemake.params.pv,
        out=snakemake.output.fit,
        job=Job.from_snakemake(snakemake),
    )
