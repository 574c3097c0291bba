"""``python -m pipeline``: one entry point, sub-commands contributed by the stage packages.

Each module in ``COMMAND_MODULES`` has ``register(subparsers)``, adding its sub-commands with a
``func(args) -> int`` default. Errors a user can fix are printed as one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pipeline.errors import UserError

__all__ = ["UserError", "add_profile_args", "build_parser", "main"]

COMMAND_MODULES = [
    "pipeline.sim.commands",
    "pipeline.speech.commands",
    "pipeline.speech.keyword_commands",
    "pipeline.rollouts.commands",
    "perception.commands",
    "featurize.commands",
    "evaluate.commands",
    "train.commands",
    "pipeline.savn_import.commands",
    "pipeline.bench",
    "pipeline.dvcgen",
    "pipeline.estimate",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def add_profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--profile", default=None, help="profile in params.yaml (default: its `profile:`)"
    )
    p.add_argument("--params", default="params.yaml", help="path of params.yaml")


def main(argv: list[str] | None = None) -> int:
    from pipeline.config import ConfigError
    from pipeline.sim.graph import UnknownStateError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, ConfigError, UnknownStateError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
