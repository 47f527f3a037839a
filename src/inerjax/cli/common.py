"""What every subcommand shares: the argument parser, the error and exit-status rules,
the options for the run folder and the model's parameters, and the run folder's
staging (``rundir``)."""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from inerjax import columns, runs
from inerjax.robot import DESCRIPTIONS, PAPER_VALUES, PARAM_FIELDS, UNITS, Params

EXIT_USAGE = 2
"""Exit status for a bad argument or invalid parameters (as argparse uses)."""

EXIT_FAILURE = 1

#: What argparse must read as a negative number (a value), not as an option: as well as
#: "-5" and "-0.5", exponents ("-1e5"), infinity and NaN ("-inf"; the validation then
#: refuses what is bad, with its reason).
NEGATIVE_NUMBER = re.compile(
    r"^-(?:(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?|inf|infinity|nan)$", re.IGNORECASE
)


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but an error is one line on stderr (no usage block) and exit status 2,
    and every negative number is a value."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # argparse's own pattern takes "-inf" and "-1e5" for options ("expected one
        # argument"); subparsers are built with this class, so they share the fix.
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, except that lines of the description or epilog indented by
    two spaces (the examples) are kept as they are, not wrapped."""

    def _fill_text(self, text, width, indent):
        blocks, out = text.split("\n"), []
        for line in blocks:
            keep = line.startswith("  ")
            out.append(indent + line if keep else super()._fill_text(line, width, indent))
        return "\n".join(out)


def examples(*commands: str) -> dict:
    """The keyword arguments of ``subparsers.add_parser`` that end a subcommand's help
    with its examples (each an ``inerjax ...`` line)."""
    return {"epilog": "examples:\n" + "\n".join(f"  {c}" for c in commands),
            "formatter_class": HelpFormatter}  # fmt: skip


class _Deprecated(argparse.Action):
    """An old spelling of an option: stores the value and says so on stderr."""

    def __init__(self, *args, instead: str, **kwargs):
        self.instead = instead
        super().__init__(*args, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog}: {option_string} is deprecated, use {self.instead}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_deprecated(parser, old: str, instead: str, **kwargs) -> None:
    """``old``, kept for one release as a deprecated spelling of the option ``instead``
    (the same ``dest``): it works and says so on stderr."""
    parser.add_argument(old, action=_Deprecated, instead=instead,
                        help=f"deprecated spelling of {instead} (kept for one release)",
                        **kwargs)  # fmt: skip


def add_iterations_option(parser, what: str) -> None:
    """``--iterations M`` (default 40), the optimiser's trial steps per start of ``what``,
    with ``--steps M`` as its deprecated spelling (``args.steps`` either way)."""
    parser.add_argument(
        "--iterations",
        dest="steps",
        type=positive_int,
        default=40,
        metavar="M",
        help=f"largest number of optimiser iterations (trial steps) per start {what} (default: 40)",
    )
    add_deprecated(parser, "--steps", "--iterations", dest="steps", type=positive_int, metavar="M")


def print_json(obj: dict) -> None:
    """``--json``'s output: ``obj`` as one strict JSON line, ``schema_version`` first
    (:func:`inerjax.runs.versioned`), flushed (a drawing may follow)."""
    print(runs.json_text(runs.versioned(obj)), flush=True)


def fail(message: str, status: int = EXIT_USAGE) -> int:
    print(f"inerjax: error: {message}", file=sys.stderr)
    return status


#: The exit status of a run interrupted by Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130


def guarded(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run a subcommand; a ``ValueError`` (parameter validation, a job too large) or a
    run folder that cannot be used becomes one stderr line and exit status 2, a failure
    to write status 1, Ctrl-C one line and status 130 (a run folder this run created and
    left empty is removed; a file is only ever renamed into place whole, so what a run
    finished stays; where it kept its calls, :mod:`inerjax.runs`, the line says
    that a rerun resumes)."""
    out = getattr(args, "out", None)
    existed = out is None or Path(out).exists()
    try:
        return handler(args)
    except KeyboardInterrupt:
        if not existed:
            with contextlib.suppress(OSError):
                Path(out).rmdir()  # only if empty
        kept = out is not None and (Path(out) / runs.CALLS_FOLDER).is_dir()
        resume = f"; what finished is kept in {out}: rerun the same command to resume"
        print("inerjax: interrupted" + (resume if kept else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, runs.RunFolderError) as err:
        return fail(str(err))
    except runs.WriteError as err:
        return fail(str(err), EXIT_FAILURE)
    except OSError as err:
        where = f": {err.filename}" if err.filename else ""
        return fail(f"{err.strerror or err}{where}", EXIT_FAILURE)


def run_config(args: argparse.Namespace, **extra) -> dict:
    """What ``config.json`` records for any subcommand: the parsed arguments and the
    run's provenance (versions, the package's commit or source hash; ``rundir``)."""
    return runs.run_record(vars(args), **extra)


def add_output_options(parser: argparse.ArgumentParser, default_out: str) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(default_out),
        metavar="DIR",
        help=f"run folder for figures and results, created if missing (default: {default_out})",
    )
    add_no_write_option(parser)
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object to stdout instead of a table"
    )


def add_no_write_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--no-write", action="store_true", help="compute and print only; write no run folder"
    )


def add_force_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--force",
        action="store_true",
        help="run even a job estimated to take more than 24 h or more memory than the "
        "machine has (refused otherwise)",
    )


def run_folder(args: argparse.Namespace, names: Sequence[str]) -> runs.RunFolder | None:
    """The run folder (``--out``), created and checked before any computation (a folder
    that cannot be written, or that holds another kind of run, is an error, exit status
    2); None with ``--no-write``."""
    if args.no_write:
        return None
    return runs.RunFolder(args.out, names, kind=args.command, describe=columns.describe)


def save_run(folder: runs.RunFolder | None, stage, expected=None):
    """Write the run's files (``stage(folder)`` stages them); return the names written
    and the error, if any (then some or none were written: the error says which)."""
    if folder is None:
        return [], None
    try:
        return folder.save(stage, expected), None
    except runs.WriteError as err:
        return err.written, err


def finish(error: runs.WriteError | None) -> int:
    """The exit status after the result has been printed: 1 (and the error's one line)
    if the run folder could not be written."""
    return 0 if error is None else fail(str(error), EXIT_FAILURE)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def add_param_options(parser: argparse.ArgumentParser, exclude: tuple[str, ...] = ()) -> None:
    """``--<field>`` for every Params field not in ``exclude``, defaulting to the paper's
    values; the help is the field's description and unit (``params``)."""
    for name in PARAM_FIELDS:
        if name in exclude:
            continue
        parser.add_argument(
            f"--{name}",
            type=float,
            default=None,
            metavar="VALUE",
            help=f"{DESCRIPTIONS[name]} [{UNITS[name]}] (default: {PAPER_VALUES[name]:g})",
        )


def params_from_args(args: argparse.Namespace) -> Params:
    """Params from the ``--<field>`` options (validated: a bad value is a ValueError)."""
    return Params(**{f: getattr(args, f) for f in PARAM_FIELDS if getattr(args, f) is not None})


def print_written(written: Sequence[str], out) -> None:
    """The last line of a run that wrote its folder."""
    if written:
        print(f"wrote {out}/: {' '.join(written)}")
