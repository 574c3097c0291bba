"""Featurize: per-frame RGB, segmentation, depth and region tensors, cached once."""
