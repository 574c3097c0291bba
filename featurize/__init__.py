"""Featurize: per-frame tensors of every modality, cached once.

``registry`` (what a modality is, found by name), ``modalities`` (one module per modality:
settings, encoders, cache layout, training inputs), ``config`` (the ``featurize`` section),
``encoders`` (what every encoder shares), ``frames`` (rollout and simulator frame sources),
``stage`` (sharded, resumable, atomic), ``cache`` (the contract training reads), ``commands``
(``python -m pipeline featurize``), ``bench``.
"""
