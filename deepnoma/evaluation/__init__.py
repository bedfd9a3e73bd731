"""Evaluation: the paper's test scenario, figures and comparison tables."""
