"""``python -m pipeline``: one entry point, sub-commands contributed by the stage packages.

Each module in ``COMMAND_MODULES`` has ``register(subparsers)``, adding its sub-commands with a
``func(args) -> int`` default. ``COMMANDS`` names the module of each sub-command, so that a run
imports only the module of the command it runs (a stage's code deps are then its own command's
imports, not every stage's); ``--help`` and an unknown command import them all. Errors a user
can fix are printed as one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pipeline.errors import UserError

__all__ = ["UserError", "add_profile_args", "build_parser", "main"]

COMMANDS: dict[str, str] = {
    **dict.fromkeys(
        ("generate", "scenes", "info", "render", "topdown", "export-savn", "episodes"),
        "pipeline.sim.commands",
    ),
    **dict.fromkeys(("speech", "say", "listen"), "pipeline.speech.commands"),
    "speech-keywords": "pipeline.speech.keyword_commands",
    **dict.fromkeys(("rollouts", "export-mcap"), "pipeline.rollouts.commands"),
    "perception": "perception.commands",
    "featurize": "featurize.commands",
    **dict.fromkeys(("evaluate", "commands", "export-eval-mcap", "report"), "evaluate.commands"),
    "train": "train.commands",
    "import-savn": "pipeline.savn_import.commands",
    "bench": "pipeline.bench",
    **dict.fromkeys(("dvc-yaml", "profile"), "pipeline.dvcgen"),
    "estimate": "pipeline.estimate",
}
"""Sub-command -> the module that registers it (a test checks it against ``register``)."""
COMMAND_MODULES = list(dict.fromkeys(COMMANDS.values()))


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every sub-command, or of ``command``'s module only."""
    parser = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = [COMMANDS[command]] if command in COMMANDS else COMMAND_MODULES
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


def _command(argv: list[str]) -> str | None:
    """The sub-command ``argv`` names (its first word that is not an option)."""
    return next((a for a in argv if not a.startswith("-")), None)


def add_profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--profile", default=None, help="profile in params.yaml (default: its `profile:`)"
    )
    p.add_argument("--params", default="params.yaml", help="path of params.yaml")


def main(argv: list[str] | None = None) -> int:
    from pipeline.config import ConfigError
    from pipeline.sim.graph import UnknownStateError

    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_command(argv)).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, ConfigError, UnknownStateError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
