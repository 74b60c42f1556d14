"""Experiments: protocols as data, run directories, comparisons, robustness, reports."""
