"""Replays of trained checkpoints: per-step traces of units, roles, clusters and attention."""
