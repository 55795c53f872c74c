"""Procedural potted plants with ground truth, and the eight presets of the paper."""
