"""Evaluation: metrics with confidence intervals, matches between policies, league tables."""
