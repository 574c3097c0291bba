"""A perception probe of cached features: does one frame's cache row tell whether a target is in
reach, in rooms the probe was not fitted on?

For every target class the probe is one linear detector run on each cell of the cached map
(a 1x1 convolution, as the policy's first layer is) and max-pooled over the grid; a vector
cache gets one linear score. Its label for a state is the episode's success test: would Done
succeed there for that class (an instance visible within ``visibility.max_distance``, the
env's ``visible`` table). Only scenes that hold the class count for it. The probe is fitted on
the training split's states, its epoch chosen by mean AUC on the validation split's, and scored
by ROC AUC per class on the states it was fitted on and on the test split's (rooms never seen).
So it says how much of what a policy needs to stop at a target its input shows in a room it has
never seen, apart from everything else a policy must learn (searching the room, above all).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.constants import TARGET_CLASSES


def average_ranks(x) -> np.ndarray:
    """1-based ranks of ``x``, tied values sharing the mean of their ranks."""
    x = np.asarray(x, np.float64)
    order = np.argsort(x, kind="stable")
    s = x[order]
    starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
    ends = np.r_[starts[1:], len(s)]
    ranks = np.empty(len(x))
    for a, b in zip(starts, ends, strict=True):
        ranks[order[a:b]] = (a + b + 1) / 2
    return ranks


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC of ``scores`` for bool ``labels`` (Mann-Whitney, ties counted half); NaN when
    either class is missing."""
    labels = np.asarray(labels, bool)
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0:
        return float("nan")
    ranks = average_ranks(scores)
    return float((ranks[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


def rank_correlation(a, b) -> float:
    """Spearman's rho: Pearson's correlation of the average ranks."""
    return float(np.corrcoef(average_ranks(a), average_ranks(b))[0, 1])


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Average precision of ``scores`` for bool ``labels``: the mean, over the positives, of
    the precision among the rows scored at least as high (tied rows all counted); NaN
    without positives. Chance is the positives' share, which AUC ignores: for a target in
    reach from a few states of a room, a high AUC can still mean a detector mostly wrong
    where it fires."""
    scores, labels = np.asarray(scores, np.float64), np.asarray(labels, bool)
    if not labels.any():
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    s, y = scores[order], labels[order]
    last = np.r_[np.flatnonzero(s[1:] != s[:-1]), len(s) - 1]  # the end of each tie group
    tp, seen = np.cumsum(y)[last], last + 1
    hits = np.diff(np.r_[0, tp])  # positives in each group
    return float((hits * tp / seen).sum() / y.sum())


class CellProbe(nn.Module):
    """Per class c: max over cells k of (w_c . x_k + b_c), on per-channel standardised
    features; (N, D, H, W) maps or (N, D) vectors -> (N, C) logits."""

    def __init__(self, dim: int, classes: int, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.linear = nn.Linear(dim, classes)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)
        self.register_buffer("mean", mean.float().flatten())
        self.register_buffer("std", std.float().flatten())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.float()
        cells = x.flatten(2).transpose(1, 2) if x.dim() == 4 else x[:, None]  # (N, K, D)
        y = self.linear((cells - self.mean) / self.std)  # (N, K, C)
        return y.amax(1)


def channel_stats(x: torch.Tensor, rows: int = 4096) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel mean and std (floored at 1e-3) over up to ``rows`` evenly spaced rows."""
    sub = x[:: max(1, len(x) // rows)].float()
    flat = sub.transpose(0, 1).flatten(1) if sub.dim() == 4 else sub.t()
    return flat.mean(1), flat.std(1).clamp(min=1e-3)


def fit_probe(
    x: torch.Tensor,
    labels: torch.Tensor,
    mask: torch.Tensor,
    epochs: int = 12,
    batch: int = 256,
    lr: float = 3e-3,
    weight_decay: float = 1e-4,
    seed: int = 0,
    val: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    progress=None,
) -> CellProbe:
    """Fit one probe on ``x`` (N, D, ...) with (N, C) bool ``labels``, counting class c of row
    n only where ``mask[n, c]`` (the scene holds the class). Positives are weighted by the
    negatives-to-positives ratio of their class, so rare targets count as much as common ones.
    With ``val`` (features, labels, mask of other scenes) the epoch of the highest mean AUC
    over ``val``'s classes is kept (early stopping); without it, the last."""
    if len(x) != len(labels) or labels.shape != mask.shape:
        raise ValueError(f"features {tuple(x.shape)}, labels {tuple(labels.shape)} and mask "
                         f"{tuple(mask.shape)} disagree")  # fmt: skip
    gen = torch.Generator().manual_seed(seed)
    mean, std = channel_stats(x)
    probe = CellProbe(x.shape[1], labels.shape[1], mean, std)
    y, m = labels.float(), mask.float()
    pos = (y * m).sum(0)
    pos_weight = ((m.sum(0) - pos) / pos.clamp(min=1)).clamp(min=1.0)
    opt = torch.optim.Adam(probe.parameters(), lr=lr, weight_decay=weight_decay)
    best = None
    for epoch in range(epochs):
        order = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), batch):
            rows = order[i : i + batch]
            logits = probe(x[rows])
            loss = F.binary_cross_entropy_with_logits(
                logits, y[rows], weight=m[rows], pos_weight=pos_weight, reduction="sum"
            ) / m[rows].sum().clamp(min=1)
            opt.zero_grad()
            loss.backward()
            opt.step()
        if val is not None:
            probe.eval()
            scores = probe_scores(probe, val[0])
            score = mean_auc(per_class_auc(scores, *(v.numpy() for v in val[1:])).values())
            probe.train()
            if best is None or score > best[0]:
                best = (score, {k: v.clone() for k, v in probe.state_dict().items()}, epoch + 1)
        if progress is not None:
            progress.update(1)
    probe.best_val_auc, probe.best_epoch = float("nan"), epochs
    if best is not None:
        probe.load_state_dict(best[1])
        probe.best_val_auc, probe.best_epoch = best[0], best[2]
    return probe.eval()


def mean_auc(results) -> float:
    """Mean AUC over ``per_class_auc``'s results (its dict's values) that could be scored."""
    aucs = [r["auc"] for r in results if np.isfinite(r["auc"])]
    return float(np.mean(aucs)) if aucs else float("nan")


@torch.no_grad()
def probe_scores(probe: CellProbe, x: torch.Tensor, batch: int = 1024) -> np.ndarray:
    return torch.cat([probe(x[i : i + batch]) for i in range(0, len(x), batch)]).numpy()


def per_class_auc(scores: np.ndarray, labels: np.ndarray, mask: np.ndarray) -> dict[str, dict]:
    """Per target class, over the rows whose scene holds it: AUC, average precision, and the
    positive and row counts (their ratio is the average precision of chance)."""
    out = {}
    for c, name in enumerate(TARGET_CLASSES[: scores.shape[1]]):
        rows = mask[:, c]
        sc, y = scores[rows, c], labels[rows, c]
        out[name] = {"auc": auc(sc, y), "average_precision": average_precision(sc, y),
                     "positives": int(y.sum()), "rows": int(rows.sum())}  # fmt: skip
    return out


def split_data(
    split, batch: int = 2048, states: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A ``train.policy.Split``'s (N, ...) features of its only cache (float16), (N, C) bool
    ``visible`` and (N, C) bool ``present`` (the state's scene holds the class) for the global
    ``states`` (N,), in their order; every state of the split by default. The features are
    read into one tensor a batch at a time (peak memory: the result, not twice it)."""
    (cache,) = split.store.modalities
    tables = split.env.tables
    states = torch.arange(tables.num_states) if states is None else torch.as_tensor(states)
    if len(states) == 0:
        raise ValueError("no states to read")
    x = None
    for i in range(0, len(states), batch):
        part = split.store.gather(states[i : i + batch], torch.float16)[cache]["features"]
        if x is None:
            x = torch.empty((len(states), *part.shape[1:]), dtype=part.dtype)
        x[i : i + len(part)] = part
    scene = torch.bucketize(states, tables.offset, right=True) - 1
    return x, tables.visible.bool()[states], tables.present[scene].bool()
