from nnems.pipeline.job import Job
from nnems.stages.inputs import build_profiles

if __name__ == "__main__":
    build_profiles(
        irradiance=snakemake.input.irradiance,
        load=snakemake.input.load,
        pv_fit=snakemake.input.pv_fit,
        period=snakemake.params.period,
        profiles=snakemake.params.profiles,
        n_panels=snakemake.params.n_panels,
        n_dg=snakemake.params.n_dg,
        seed=snakemake.params.seed,
        out=snakemake.output.profiles,
        job=Job.from_snakemake(snakemake),
    )
