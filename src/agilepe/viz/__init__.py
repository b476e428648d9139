"""Figures: episode replays and payoff heatmaps (matplotlib, headless)."""
