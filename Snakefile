# nnems: from a month of PV and load data to a neural-network EMS proven in closed loop.
#
#   snakemake -c2 all                 everything, for every scenario in run.names
#   snakemake -c2 results/paper/figures/fig_pv_fit.png    one figure
#
# The stages, in order, one rules file each under workflow/rules/.


configfile: "config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/targets.smk"
include: "workflow/rules/tracking.smk"
include: "workflow/rules/inputs.smk"
include: "workflow/rules/opf.smk"
include: "workflow/rules/learning.smk"
include: "workflow/rules/simulation.smk"
include: "workflow/rules/sweeps.smk"


rule all:
    input:
        all_outputs(),
        sweep_targets(),
    default_target: True


rule opf:
    input:
        stage_targets("opf"),


rule train:
    input:
        stage_targets("learning"),


rule simulate:
    input:
        stage_targets("simulation"),


rule compare:
    input:
        sweep_targets(),
