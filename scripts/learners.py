"""savn against a3c on the same test episodes: per row, each learner's success over its seeds and
the paired difference (savn minus a3c) with its two-level bootstrap interval.

    python scripts/learners.py --row baseline A3C_DIR... -- SAVN_DIR... \
        --row segmentation A3C_DIR... -- SAVN_DIR... --out docs/results/table2/learners.json

Each DIR is an evaluation folder (``datasets/eval/NAME``: its ``episodes.jsonl``), one per seed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluate.stats import aligned, paired_difference, row_interval  # noqa: E402


def successes(folder: str) -> dict[str, float]:
    with (Path(folder) / "episodes.jsonl").open() as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return {r["episode_id"]: float(r["success"]) for r in rows}


def learner(folders: list[str], ids: list[str] | None = None):
    return aligned({i: successes(f) for i, f in enumerate(folders)}, ids)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out_path = None
    if "--out" in argv:
        k = argv.index("--out")
        out_path, argv = Path(argv[k + 1]), argv[:k] + argv[k + 2 :]
    rows: list[tuple[str, list[str], list[str]]] = []
    while argv:
        if argv[0] != "--row" or "--" not in argv:
            raise SystemExit(__doc__)
        name, rest = argv[1], argv[2:]
        cut = rest.index("--")
        a3c, rest = rest[:cut], rest[cut + 1 :]
        nxt = rest.index("--row") if "--row" in rest else len(rest)
        rows.append((name, a3c, rest[:nxt]))
        argv = rest[nxt:]
    figures = {}
    for name, a3c_dirs, savn_dirs in rows:
        ids, a3c = learner(a3c_dirs)
        _, savn = learner(savn_dirs, ids)
        a, s = row_interval(a3c), row_interval(savn)
        d = paired_difference(savn, a3c)
        figures[name] = {
            "episodes": len(ids),
            "a3c_success": [round(100 * v, 2) for v in a.as_list()],
            "a3c_per_seed": [round(100 * v, 2) for v in a3c.mean(axis=1)],
            "savn_success": [round(100 * v, 2) for v in s.as_list()],
            "savn_per_seed": [round(100 * v, 2) for v in savn.mean(axis=1)],
            "savn_minus_a3c": [round(100 * v, 2) for v in d.as_list()],
        }
        verdict = "savn better" if d.low > 0 else "savn worse" if d.high < 0 else "not shown"
        print(
            f"{name}: a3c {100 * a.mean:.1f} [{100 * a.low:.1f}, {100 * a.high:.1f}], savn "
            f"{100 * s.mean:.1f} [{100 * s.low:.1f}, {100 * s.high:.1f}], savn - a3c "
            f"{100 * d.mean:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}] ({verdict})"
        )
    text = json.dumps(figures, indent=1, sort_keys=True) + "\n"
    if out_path:
        out_path.write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
