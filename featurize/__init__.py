"""Featurize: per-frame RGB, segmentation, depth and region tensors, cached once.

``config`` (the ``featurize`` section), ``encoders`` (the registry), ``frames`` (rollout and
simulator frame sources), ``stage`` (sharded, resumable, atomic), ``cache`` (the contract
training reads), ``commands`` (``python -m pipeline featurize``), ``bench``.
"""
