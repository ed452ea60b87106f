"""Pipeline stages: read a job's inputs, call the models, write its outputs, track it.

One function per Snakemake rule; ``workflow/scripts/<rule>.py`` is a thin adapter that calls
it with keyword arguments. Everything here runs without Snakemake (tests call it directly).
"""
