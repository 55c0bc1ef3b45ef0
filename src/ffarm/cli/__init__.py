"""The ``ffarm`` command (also ``python -m ffarm``): ``ffarm score | compare | reproduce | train | seeds | tune | bench | report | dataset | check-task``.

Each subcommand lives in its own module, which defines ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMANDS = {
    "score": ("ffarm.cli.score", "evaluate policies on scenarios and print a leaderboard"),
    "compare": ("ffarm.cli.compare", "compare two policies of a scoring run per scenario, paired by seed"),
    "reproduce": ("ffarm.cli.reproduce", "reproduce the paper's Section 5 (figures and report)"),
    "train": (
        "ffarm.cli.train",
        "train an RL policy with Stable-Baselines3: a residual on a base controller "
        "(default dsc), or with --base none from scratch",
    ),
    "seeds": ("ffarm.cli.seeds", "select a training sweep's run on validation seeds, report every run on test seeds"),
    "tune": ("ffarm.cli.tune", "tune a baseline's gains or RL hyperparameters with Optuna on training seeds"),
    "bench": ("ffarm.cli.bench", "measure speed against peer environments"),
    "dataset": ("ffarm.cli.dataset", "record a policy's rollouts on training seeds as a Minari dataset"),
    "report": ("ffarm.cli.report", "build the static HTML report of a scoring run"),
    "check-task": ("ffarm.cli.check", "check that a scenario's target stays within the arm's reach"),
}


def comma_list(text: str | None) -> list[str] | None:
    """A comma-separated option as a list of its non-blank items; ``None`` when not given or empty (the default applies)."""
    return [item.strip() for item in text.split(",") if item.strip()] if text else None


def main(argv: list[str] | None = None) -> int:
    from ffarm import __version__

    parser = argparse.ArgumentParser(prog="ffarm", description="Free-floating space manipulator benchmark.")
    parser.add_argument("--version", action="version", version=f"ffarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    for name, (module, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        # Import a module only to build the parser of the subcommand being run (or for --help).
        if name in argv[:1] or not argv or argv[0] in ("-h", "--help"):
            importlib.import_module(module).add_arguments(sub_parser)
    args = parser.parse_args(argv)
    if os.getcwd() not in sys.path:  # module:attribute policies of the current folder, as `python -m` finds them
        sys.path.append(os.getcwd())  # last: an installed module of the same name wins
    return importlib.import_module(COMMANDS[args.command][0]).run(args)


if __name__ == "__main__":
    sys.exit(main())
