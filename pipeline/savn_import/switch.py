"""Whether a profile reads SAVN's release: cheap checks the stages make before anything else."""

from __future__ import annotations

SOURCE = "savn"
"""``scenes.source`` of the release (``procedural``: this project's simulator)."""
RGB_FROM_RELEASE = {"source": "model", "encoder": "savn_resnet18", "weights": "savn_release"}
"""The ``featurize.rgb`` keys under which the rgb caches are the release's own feature maps."""


def uses_release(cfg) -> bool:
    """Whether the profile takes its scenes from SAVN's release (``scenes.source: savn``)."""
    return getattr(cfg.scenes, "source", "procedural") == SOURCE


def rgb_uses_release(cfg) -> bool:
    """Whether ``featurize.rgb`` asks for the release's feature maps (imported, not computed)."""
    rgb = cfg.section("featurize").get("rgb") or {}
    return all(rgb.get(k) == v for k, v in RGB_FROM_RELEASE.items())
