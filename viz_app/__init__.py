"""Visualisation: Rerun streaming, projections, Dash dashboard."""
