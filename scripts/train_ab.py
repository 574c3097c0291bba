"""Training env steps/s of this checkout's rollout against an earlier revision's, side by side.

    python scripts/train_ab.py --base 65dd803 --learner savn [--rounds 8]

The earlier ``train/learners.py`` (``git show BASE:train/learners.py``) is loaded as a module of
its own and its ``rollout`` swapped in for the "base" runs; their dropout is ``nn.Dropout``'s
(``F.dropout``), the path before ``train.processors.ReLUDropout``. Everything else (model,
caches, optimiser, the paper's shapes, 256 episodes an update) is this checkout's and
``bench train``'s. The four runs (base / this, float32 / bfloat16) take one update each per
round, so a busy machine slows them alike; prints one JSON object of env steps/s.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the git revision to compare against")
    ap.add_argument("--learner", choices=("a3c", "savn"), default="a3c")
    ap.add_argument("--rounds", type=int, default=8, help="timed rounds (after 2 warm-up ones)")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (bench train: 2)")
    args = ap.parse_args()

    import torch
    import torch.nn.functional as F

    import train.learners as learners
    from pipeline.config import load_config
    from train.bench import rates_in_turns, timed_run
    from train.processors import ReLUDropout

    source = subprocess.run(["git", "show", f"{args.base}:train/learners.py"], cwd=REPO,
                            check=True, capture_output=True, text=True).stdout  # fmt: skip
    path = Path(tempfile.mkdtemp()) / "base_learners.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("base_learners", path)
    base = importlib.util.module_from_spec(spec)
    sys.modules["base_learners"] = base
    spec.loader.exec_module(base)

    class BaseDropout(ReLUDropout):
        def forward(self, x):
            if not self.training or self.dropped == 0:
                return F.relu(x)
            return F.dropout(F.relu(x), self.p, True)

    torch.set_num_threads(args.threads)
    cfg = load_config(args.profile, str(REPO / "params.yaml"))
    this_rollout, runs = learners.rollout, {}
    for precision in ("float32", "bfloat16"):
        for kind in ("base", "this"):
            torch.manual_seed(0)
            runs[precision, kind] = timed_run(cfg, args.learner, 256, "cpu", precision)
            if kind == "base":
                for m in runs[precision, kind][2].modules():
                    if type(m) is ReLUDropout:
                        m.__class__ = BaseDropout

    def swap(key) -> None:
        learners.rollout = base.rollout if key[1] == "base" else this_rollout

    rates = rates_in_turns(runs, 2, args.rounds, "cpu", before=swap)
    learners.rollout = this_rollout
    out = {f"{args.learner}_{p}_{k}": round(rates[p, k], 1) for p, k in runs}
    for p in ("float32", "bfloat16"):
        out[f"{args.learner}_{p}_speedup"] = round(out[f"{args.learner}_{p}_this"]
                                                   / out[f"{args.learner}_{p}_base"], 3)  # fmt: skip
    out["base"], out["threads"] = args.base, torch.get_num_threads()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
