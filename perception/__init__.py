"""Perception networks trained on the simulator's ground truth: the estimated modalities."""
