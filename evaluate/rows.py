"""Table II rows over seeds: each row's mean with an interval over seeds and episodes, and its
paired difference to the baseline on the same episodes (``evaluate.stats``).

An evaluation folder holds one run (a variant trained with one seed, ``pipeline.runs``); the
rows group runs by variant. Every run of every row must have played the same episodes, so a
difference between two rows is measured on identical episodes; a mismatch is an error.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from evaluate.paper import PAPER_TABLE_II
from evaluate.stats import Interval, aligned, paired_difference, row_interval
from pipeline.errors import UserError
from pipeline.protocol import REFERENCE_AGENTS, is_hard, spl_terms
from pipeline.runs import parse_run_name

BASELINE = "baseline"
# The row of the MVV-IN paper's Table II (``evaluate.paper.PAPER_TABLE_II``) of each variant.
PAPER_ROW_OF = {
    "baseline": "Baseline - SAVN (RGB)",
    "segmentation": "Segmentation",
    "depth": "Depth",
    "region_feature": "Region (Feature)",
    "region_attention": "Region (Feature) with Self-Attention",
    "region_proposal": "Region (Proposal)",
    "segmentation_proposal": "Segmentation + Region (Proposal)",
    "segmentation_region": "Segmentation + Region (Feature)",
}
ESTIMATED = "est_"
"""Prefix of a row on estimated modalities (``est_segmentation``): its twin on the simulator's
exact channels is the same name without it (``segmentation``)."""
METRICS = ("success", "spl")


def twin_of(variant: str) -> str | None:
    """The ground-truth twin of a row on estimated modalities (None for any other row)."""
    return variant.removeprefix(ESTIMATED) if variant.startswith(ESTIMATED) else None


BUCKETS = ("all", "hard")


@dataclass(frozen=True)
class Row:
    """One Table II row: its runs' seeds, and per (metric, bucket) its interval and, when a
    baseline was evaluated, the paired difference to it."""

    variant: str
    seeds: tuple[int, ...]
    episodes: dict[str, int]
    value: dict[tuple[str, str], Interval]
    difference: dict[tuple[str, str], Interval]
    train_success: float | None = None
    """Success on the training scenes at the end of training (mean over seeds), when known."""
    vs_ground_truth: dict[tuple[str, str], Interval] | None = None
    """A row on estimated modalities: the paired difference to its ground-truth twin."""

    @property
    def twin(self) -> str | None:
        """The ground-truth row of a row on estimated modalities."""
        return twin_of(self.variant)

    @property
    def train_minus_test(self) -> float | None:
        """Training success minus test success (All): the generalisation gap."""
        if self.train_success is None or ("success", "all") not in self.value:
            return None
        return self.train_success - self.value[("success", "all")].mean

    def verdict(self, metric: str = "success", bucket: str = "all") -> str:
        d = self.difference.get((metric, bucket))
        if d is None:
            return "-"
        if d.low > 0:
            return "better"
        if d.high < 0:
            return "worse"
        return "not shown"


def runs_of(evals: Mapping[str, dict]) -> dict[str, dict[int, str]]:
    """variant -> seed -> evaluation name, for every policy evaluation in ``evals``."""
    out: dict[str, dict[int, str]] = {}
    for name, e in evals.items():
        if name in REFERENCE_AGENTS:
            continue
        m = e["metrics"]
        variant, seed = parse_run_name(name)
        variant, seed = m.get("variant", variant), int(m.get("train_seed", seed))
        if seed in out.setdefault(variant, {}):
            raise UserError(
                f"two evaluations of {variant} with seed {seed}: {out[variant][seed]} and {name}"
            )
        out[variant][seed] = name
    return out


def episode_values(episodes: list[dict], metric: str, bucket: str) -> dict[str, float]:
    """{episode_id: value} of one evaluation (``bucket`` hard: the L >= 5 episodes only)."""
    keep = [r for r in episodes if bucket == "all" or is_hard(r["optimal_length"])]
    if metric == "success":
        values = [float(r["success"]) for r in keep]
    else:
        values = spl_terms(
            np.array([r["success"] for r in keep], dtype=float),
            np.array([r["episode_length"] for r in keep]),
            np.array([r["optimal_length"] for r in keep]),
        ).tolist()
    return {r["episode_id"]: v for r, v in zip(keep, values, strict=True)}


def _matrix(evals, names: dict[int, str], metric: str, bucket: str, ids=None):
    per_seed = {s: episode_values(evals[n]["episodes"], metric, bucket) for s, n in names.items()}
    try:
        return aligned(per_seed, ids)
    except ValueError as e:
        raise UserError(
            f"{sorted(names.values())}: {e} (re-run their evaluations with the same episodes)"
        ) from None


def table_rows(
    evals: Mapping[str, dict], seed: int = 0, training: Mapping[str, float] | None = None
) -> list[Row]:
    """Every variant evaluated in ``evals`` as a Row, the baseline first; ``training``: each
    run's (evaluation name's) success on the training scenes, averaged over a row's seeds."""
    runs = runs_of(evals)
    training = training or {}

    def rank(v: str) -> tuple:
        base = v.removeprefix(ESTIMATED)
        return (v != BASELINE, list(PAPER_ROW_OF).index(base) if base in PAPER_ROW_OF else 99,
                base, v != base)  # fmt: skip

    rows = []
    for variant in sorted(runs, key=rank):
        value, difference, counts = {}, {}, {}
        twin = twin_of(variant)
        vs_twin = {} if twin in runs else None
        for metric in METRICS:
            for bucket in BUCKETS:
                ids, x = _matrix(evals, runs[variant], metric, bucket)
                counts[bucket] = len(ids)
                if not ids:
                    continue
                value[(metric, bucket)] = row_interval(x, seed=seed)
                if variant != BASELINE and BASELINE in runs:
                    _, base = _matrix(evals, runs[BASELINE], metric, bucket, ids)
                    difference[(metric, bucket)] = paired_difference(x, base, seed=seed)
                if vs_twin is not None:
                    _, exact = _matrix(evals, runs[twin], metric, bucket, ids)
                    vs_twin[(metric, bucket)] = paired_difference(x, exact, seed=seed)
        known = [training[n] for n in runs[variant].values() if n in training]
        train = float(np.mean(known)) if len(known) == len(runs[variant]) else None
        seeds = tuple(sorted(runs[variant]))
        rows.append(Row(variant, seeds, counts, value, difference, train, vs_twin))
    return rows


def gain_kept(rows: list[Row], row: Row, metric: str = "success") -> float | None:
    """The share of its ground-truth twin's gain over the baseline that a row on estimated
    modalities keeps ((estimated - baseline) / (exact - baseline), point estimates); None
    without a twin or a baseline difference, or when the twin gains nothing."""
    twin = next((r for r in rows if r.variant == row.twin), None)
    key = (metric, "all")
    if twin is None or key not in twin.difference or key not in row.difference:
        return None
    gain = twin.difference[key].mean
    return row.difference[key].mean / gain if gain > 0 else None


def estimated_markdown(rows: list[Row]) -> list[str]:
    """Rows on estimated modalities beside their ground-truth twins, on the same episodes."""
    est = [r for r in rows if r.vs_ground_truth]
    if not est:
        return []
    by_name = {r.variant: r for r in rows}
    lines = [
        "| row | exact: success (All) | estimated: success (All) | estimated - exact (paired) "
        "| exact vs baseline | estimated vs baseline | share of the gain kept |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in est:
        twin = by_name[r.twin]
        kept = gain_kept(rows, r)
        kept_s = "- (the exact row gains nothing)" if kept is None else f"{100 * kept:.0f} %"
        lines.append(
            f"| {r.twin} | {_pct(twin.value.get(('success', 'all')))} | "
            f"{_pct(r.value.get(('success', 'all')))} | "
            f"{_pct(r.vs_ground_truth.get(('success', 'all')), True)} | "
            f"{_pct(twin.difference.get(('success', 'all')), True)} | "
            f"{_pct(r.difference.get(('success', 'all')), True)} | {kept_s} |"
        )
    return lines


def _pct(iv: Interval | None, signed: bool = False) -> str:
    if iv is None:
        return "-"
    f = "+.1f" if signed else ".1f"
    return f"{100 * iv.mean:{f}} [{100 * iv.low:{f}}, {100 * iv.high:{f}}]"


def markdown(rows: list[Row]) -> list[str]:
    """The rows table, then our ordering of the rows beside the paper's."""
    if not rows:
        return []
    lines = [
        "| row | seeds | episodes | Success (All) | SPL (All) | Success (L>=5) | "
        "Success vs baseline | SPL vs baseline | paired verdict | training rollouts' success "
        "(last 3 points) | training - test |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        train = "-" if r.train_success is None else f"{100 * r.train_success:.1f}"
        gap = "-" if r.train_minus_test is None else f"{100 * r.train_minus_test:+.1f}"
        lines.append(
            f"| {r.variant} | {len(r.seeds)} ({', '.join(map(str, r.seeds))}) | "
            f"{r.episodes['all']} | {_pct(r.value.get(('success', 'all')))} | "
            f"{_pct(r.value.get(('spl', 'all')))} | {_pct(r.value.get(('success', 'hard')))} | "
            f"{_pct(r.difference.get(('success', 'all')), True)} | "
            f"{_pct(r.difference.get(('spl', 'all')), True)} | {r.verdict()} | {train} | {gap} |"
        )
    ours = sorted(
        (r for r in rows if r.variant in PAPER_ROW_OF),
        key=lambda r: -r.value[("success", "all")].mean,
    )
    paper = sorted(
        (r for r in rows if r.variant in PAPER_ROW_OF), key=lambda r: -_paper_success(r.variant)
    )
    lines += [
        "",
        "Rows ordered by success (All), ours against the paper's Table II (same rows only):",
        "",
        "| rank | ours | success | paper | paper's success |",
        "|---|---|---|---|---|",
    ]
    for i in range(len(ours)):
        p = paper[i].variant if i < len(paper) else "-"
        ps = f"{_paper_success(p):.1f}" if p in PAPER_ROW_OF else "-"
        lines.append(
            f"| {i + 1} | {ours[i].variant} | {100 * ours[i].value[('success', 'all')].mean:.1f} "
            f"| {p} | {ps} |"
        )
    return lines


def _paper_success(variant: str) -> float:
    """The paper's success (All, percent) of ``variant``'s row."""
    return PAPER_TABLE_II[PAPER_ROW_OF[variant]][1]


def metrics(rows: list[Row]) -> dict[str, dict[str, float]]:
    """Numbers for DVC: per row, mean and interval of each figure and of its difference."""
    out = {}
    for r in rows:
        d: dict[str, float] = {"seeds": float(len(r.seeds))}
        if r.train_success is not None:
            d["train_success"] = round(100 * r.train_success, 2)
            if r.train_minus_test is not None:
                d["train_minus_test_success"] = round(100 * r.train_minus_test, 2)
        for (metric, bucket), iv in r.value.items():
            key = f"{metric}_{bucket}"
            d[key], d[f"{key}_low"], d[f"{key}_high"] = (round(100 * v, 2) for v in iv.as_list())
        for (metric, bucket), iv in r.difference.items():
            key = f"{metric}_{bucket}_vs_baseline"
            d[key], d[f"{key}_low"], d[f"{key}_high"] = (round(100 * v, 2) for v in iv.as_list())
        for (metric, bucket), iv in (r.vs_ground_truth or {}).items():
            key = f"{metric}_{bucket}_vs_ground_truth"
            d[key], d[f"{key}_low"], d[f"{key}_high"] = (round(100 * v, 2) for v in iv.as_list())
        kept = gain_kept(rows, r)
        if kept is not None:
            d["success_gain_kept"] = round(kept, 4)
        out[r.variant] = d
    return out
