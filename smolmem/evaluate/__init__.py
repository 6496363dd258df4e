"""Evaluation of checkpoints on the twins: parallel rollouts, confidence intervals, plots, results tables."""
