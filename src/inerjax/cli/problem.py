"""The design problem's options, shared by ``inerjax optimise`` and ``inerjax pareto``:
the variables and their boxes, the stability margin and the compression limit, and the
problem built from them, its errors said with the options' names."""

from __future__ import annotations

import argparse
import contextlib
import re

from inerjax.cli import common
from inerjax.design import DEFAULT_RANGES, VARIABLES, DesignProblem, FieldError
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


def option_text(field: str) -> tuple[str, str]:
    """The one table of the design problem's fields (``FieldError.fields``) and the
    options that set them: (what the library's message says, what the command line
    says)."""
    found = re.fullmatch(r"start:(\w+)|range of (\w+)|ranges\['(\w+)'\]", field)
    name = next((g for g in found.groups() if g), "") if found else ""
    table = {
        "variables": ("", "--vars: "),
        "margin": ("margin", "--margin"),
        "max_compression": ("max_compression", "--max-compression"),
        "max_gsn": ("max_gsn", "--max-gsn"),
        "min_step_down": ("min_step_down", "--min-step-down"),
        f"range of {name}": (f"range of {name}", f"--range {name}"),
        f"ranges[{name!r}]": (f"ranges[{name!r}]", f"--range {name} LO HI"),
        f"start:{name}": (f"the start: {name} =", f"the start (--{name}): {name} ="),
    }
    return table[field]


@contextlib.contextmanager
def named_options():
    """A FieldError of the design problem, said with the options' names."""
    try:
        yield
    except FieldError as err:
        message = str(err)
        for field in err.fields:
            library, option = option_text(field)
            message = option + message if not library else message.replace(library, option, 1)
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
