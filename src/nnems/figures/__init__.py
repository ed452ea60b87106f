"""Figures of the paper, one module per figure, each drawn from the pipeline's files."""
