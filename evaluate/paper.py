"""The published figures the report sets ours beside: the MVV-IN paper's Table II and SAVN's."""

from __future__ import annotations

# The MVV-IN paper's Table II and SAVN's paper (AI2-THOR, test, percent): SPL all, success all,
# SPL L>=5, success L>=5. Reported on AI2-THOR, not on our simulator: not directly comparable.
PAPER_TABLE_II = {
    "Baseline - SAVN (RGB)": (13.86, 40.20, 12.27, 25.25),
    "Segmentation": (15.52, 45.50, 12.46, 27.24),
    "Depth": (14.85, 43.40, 12.69, 26.41),
    "Region (Feature)": (15.26, 46.00, 12.03, 28.07),
    "Region (Feature) with Self-Attention": (16.04, 46.50, 12.02, 27.74),
    "Region (Proposal)": (15.55, 46.10, 13.83, 29.57),
    "Segmentation + Region (Proposal)": (17.04, 47.00, 14.86, 30.90),
    "Segmentation + Region (Feature)": (17.27, 48.70, 13.63, 30.90),
}
SAVN_PAPER = {
    "Non-adaptive A3C": (14.68, 33.04, 11.69, 21.44),
    "Scene Priors": (15.47, 35.13, 11.37, 22.25),
    "SAVN": (16.15, 40.86, 13.91, 28.70),
}
