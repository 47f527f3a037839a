"""The design problem's options, shared by ``inerjax optimise`` and ``inerjax pareto``:
the variables and their boxes, the stability margin and the compression limit, and the
problem built from them, its errors said with the options' names."""

from __future__ import annotations

import argparse
import contextlib
import re

from inerjax.cli import common
from inerjax.design import DEFAULT_RANGES, VARIABLES, DesignProblem
from inerjax.robot import UNITS


def add_design_options(parser: argparse.ArgumentParser) -> None:
    """``--vars``, ``--range``, ``--margin`` and ``--max-compression``."""
    parser.add_argument(
        "--vars",
        nargs="+",
        default=None,
        metavar="NAME",
        help="the design variables, any float Params leaves (default: K B), e.g. "
        "--vars K B KP1 KD1 KP2 KD2; each starts at its --NAME value (the paper's by default)",
    )
    parser.add_argument(
        "--range",
        nargs=3,
        action="append",
        default=None,
        metavar=("NAME", "LO", "HI"),
        help="the box of a variable, in its units (repeatable); defaults: "
        + ", ".join(f"{n} {lo:g} {hi:g} {UNITS[n]}" for n, (lo, hi) in DEFAULT_RANGES.items()),
    )
    parser.add_argument(
        "--margin",
        type=float,
        default=0.99,
        help="stability margin: floquet_max <= MARGIN (default: 0.99)",
    )
    parser.add_argument(
        "--max-compression",
        type=float,
        default=0.2,
        metavar="M",
        help="limit on the leg's maximum compression [m] (default: 0.2)",
    )


def add_reachable_option(parser: argparse.ArgumentParser, default: bool) -> None:
    """``--reachable`` / ``--no-reachable`` (``OptimiserSettings.reachable``)."""
    parser.add_argument(
        "--reachable",
        action=argparse.BooleanOptionalAction,
        default=default,
        help="solve every trial design from the paper's initial state, as inerjax gait "
        "does, and keep it only where that gait is the one the optimiser follows, so that "
        "every design is one a robot started in the paper's state runs into (default: "
        + ("on" if default else "off: trials warm from the last iterate's gait")
        + ")",
    )


#: The library's names in its errors, and the options that set them.
_OPTION_NAMES = (
    (re.compile(r"\b([KB])_range\b"), r"--\1-range"),
    (re.compile(r"\brange of (\w+)"), r"--range \1"),
    (re.compile(r"ranges\['(\w+)'\]"), r"--range \1 LO HI"),
    (re.compile(r"^(variable|the design needs)"), r"--vars: \1"),
    (re.compile(r"^max_compression\b"), "--max-compression"),
    (re.compile(r"^margin\b"), "--margin"),
    (re.compile(r"^max_gsn\b"), "--max-gsn"),
    (re.compile(r"^min_step_down\b"), "--min-step-down"),
    (re.compile(r"^the start: (\w+) ="), lambda m: f"the start ({_start_option(m[1])}): {m[1]} ="),
)


def _start_option(name: str) -> str:
    return f"--{name}0 or --{name}" if name in ("K", "B") else f"--{name}"


@contextlib.contextmanager
def named_options():
    """A ValueError of the design problem, said with the options' names."""
    try:
        yield
    except ValueError as err:
        message = str(err)
        for pattern, option in _OPTION_NAMES:
            message = pattern.sub(option, message)
        raise ValueError(message) from None


def design_problem(args: argparse.Namespace, **fields) -> DesignProblem:
    """The design problem of ``add_design_options`` and the parameter options, with
    ``fields`` (the command's own, e.g. ``max_gsn``); its errors name the options."""
    ranges = {}
    for name, lo, hi in args.range or []:
        if name in ranges:
            raise ValueError(f"--range {name} is given twice: give each variable's box once")
        try:
            ranges[name] = (float(lo), float(hi))
        except ValueError:
            raise ValueError(f"--range {name} needs two numbers LO HI, got {lo!r} {hi!r}") from None
    with named_options():
        return DesignProblem(
            variables=tuple(args.vars) if args.vars else VARIABLES,
            ranges=ranges,
            margin=args.margin,
            max_compression=args.max_compression,
            base=common.params_from_args(args),
            **fields,
        )
