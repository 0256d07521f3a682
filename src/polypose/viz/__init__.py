"""Plots and overlays (matplotlib, headless)."""
