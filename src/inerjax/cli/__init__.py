"""The ``inerjax`` command line: a thin layer over the library.

One module a subcommand (``translational``, ``simulate``, ``gait``, ``sweep``,
``optimise``, ``pareto``), each with ``add_parser(subparsers)``, which registers its options and
sets the handler ``run(args) -> int``: argument parsing and printing around one library
call. :func:`main` parses, turns float64 and the compilation cache on, and runs the
handler through :func:`common.guarded`, so every subcommand reports a bad argument the
same way: one line on stderr and exit status 2. To add a subcommand, write its module
and list it in ``SUBCOMMANDS``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import jax

from inerjax import runs
from inerjax.cli import common, gait, optimise, pareto, simulate, sweep, translational
from inerjax.gait import enable_cache

SUBCOMMANDS = (translational, simulate, gait, sweep, optimise, pareto)


def build_parser() -> argparse.ArgumentParser:
    parser = common.ArgumentParser(
        prog="inerjax",
        description="Differentiable simulation of a running robot with a spring-inerter leg.",
    )
    version = runs.package_version()
    parser.add_argument("--version", action="version", version=f"inerjax {version}")
    subparsers = parser.add_subparsers(title="commands", dest="command", required=True)
    for command in SUBCOMMANDS:
        command.add_parser(subparsers)
    return parser


def _parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse; an option the subcommand does not know is reported by the subcommand's
    parser, which points to its own help (``inerjax gait --help``)."""
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        commands.choices[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); return the exit
    status (0 success, 2 bad argument or parameters, 1 other failure). float64 is turned
    on here, at the entry point."""
    jax.config.update("jax_enable_x64", True)
    enable_cache()
    parser = build_parser()
    try:
        args = _parse(parser, argv)
    except SystemExit as exit_:  # --help, --version, or a usage error already reported
        if exit_.code is None:
            return 0
        return exit_.code if isinstance(exit_.code, int) else common.EXIT_USAGE
    return common.guarded(args.handler, args)
