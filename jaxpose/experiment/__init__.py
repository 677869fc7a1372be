"""Experiments: evaluate runs against ground truth, run whole experiments from one config."""
