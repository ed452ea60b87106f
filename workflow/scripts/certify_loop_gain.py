from nnems.pipeline.job import Job
from nnems.stages.learning import certify_loop_gain

if __name__ == "__main__":
    certify_loop_gain(
        dataset=snakemake.input.dataset,
        envelope=snakemake.input.get("envelope"),
        network=snakemake.input.network,
        model_files=list(snakemake.input.models),
        variants=list(snakemake.params.variants),
        learning=snakemake.params.learning,
        model=snakemake.params.model,
        soc_deviation_pp=float(snakemake.params.soc_deviation_pp),
        load_pu=list(snakemake.params.load_pu),
        out_summary=snakemake.output.summary,
        out_cells=snakemake.output.cells,
        out_figure=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
