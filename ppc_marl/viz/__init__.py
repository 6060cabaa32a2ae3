"""Figures and frames: the paper's plots, evaluation figures, rendered episodes (matplotlib)."""
