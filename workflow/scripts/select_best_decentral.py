from nnems.pipeline.job import Job
from nnems.stages.learning import select_best_decentral

if __name__ == "__main__":
    select_best_decentral(
        ablation=snakemake.input.ablation,
        models=list(snakemake.input.models),
        steps=int(snakemake.params.steps),
        out_model=snakemake.output.model,
        out_card=snakemake.output.card,
        out_selection=snakemake.output.selection,
        job=Job.from_snakemake(snakemake),
    )
