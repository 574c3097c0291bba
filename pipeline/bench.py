"""``python -m pipeline bench NAME``: benchmarks that print figures, the last line one JSON object.

Modules register benchmarks with :func:`benchmark`; ``BENCH_MODULES`` lists where they live.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable

from pipeline.cli import add_profile_args
from pipeline.errors import UserError

BENCHMARKS: dict[str, Callable] = {}
BENCH_MODULES = [
    "pipeline.sim.bench",
    "pipeline.rollouts.bench",
    "pipeline.speech.bench",
    "featurize.bench",
    "perception.bench",
    "train.bench",
]


def benchmark(name: str):
    def wrap(fn):
        BENCHMARKS[name] = fn
        return fn

    return wrap


def _load() -> None:
    for m in BENCH_MODULES:
        importlib.import_module(m)


def register(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark; prints one JSON object of figures last")
    p.add_argument("name", help="benchmark name (`bench list` lists them)")
    add_profile_args(p)
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="training runs per setting, seeds 0 to N-1 (benchmarks that train)")  # fmt: skip
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    _load()
    if args.name == "list":
        print("\n".join(sorted(BENCHMARKS)))
        return 0
    if args.name not in BENCHMARKS:
        raise UserError(f"unknown benchmark {args.name!r}; valid: {sorted(BENCHMARKS)}")
    figures = BENCHMARKS[args.name](args)
    print(json.dumps(figures))
    return 0
