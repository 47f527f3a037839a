"""The ``inerjax`` command line: a thin layer over the library.

Each subcommand is registered by ``_add_<name>(subparsers)``, which sets the handler
``_run_<name>(args) -> int``; :func:`main` parses, turns float64 on, and runs the
handler through :func:`_guarded`, so every subcommand reports a bad argument the same
way: one line on stderr and exit status 2. To add a subcommand, write the pair and list
``_add_<name>`` in ``_SUBCOMMANDS``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn

import jax

EXIT_USAGE = 2
"""Exit status for a bad argument or invalid parameters (as argparse uses)."""

EXIT_FAILURE = 1


class _ArgumentParser(argparse.ArgumentParser):
    """argparse, but an error is one line on stderr (no usage block) and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _fail(message: str, status: int = EXIT_USAGE) -> int:
    print(f"inerjax: error: {message}", file=sys.stderr)
    return status


def _guarded(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run a subcommand; a ``ValueError`` (parameter validation) becomes one stderr line
    and exit status 2, a failure to write the run folder status 1."""
    try:
        return handler(args)
    except ValueError as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"{err.strerror or err}: {err.filename}", EXIT_FAILURE)


def _version() -> str:
    try:
        return metadata.version("inerjax")
    except metadata.PackageNotFoundError:
        return "unknown"


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=2) + "\n")


def _run_config(args: argparse.Namespace, **extra: Any) -> dict[str, Any]:
    """What ``config.json`` records for any subcommand: the parsed arguments, versions."""
    options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    options.pop("handler", None)
    return {
        **options,
        **extra,
        "inerjax_version": _version(),
        "jax_version": jax.__version__,
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
    }


def _add_output_options(parser: argparse.ArgumentParser, default_out: str) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(default_out),
        metavar="DIR",
        help=f"run folder for figures and results, created if missing (default: {default_out})",
    )
    parser.add_argument(
        "--no-write", action="store_true", help="compute and print only; write no run folder"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object to stdout instead of a table"
    )


# -- translational (Section IV, Figs 5 and 6) --------------------------------------------------

_TRANSLATIONAL_DEFAULTS = {"M1": 5.0, "K1": 1500.0, "B1": 0.0, "D1": 0.0}


def _add_translational(subparsers) -> None:
    parser = subparsers.add_parser(
        "translational",
        help="Section IV: the vertically fixed spring-damper-inerter (Figs 5 and 6)",
        description=(
            "Evaluate eq (26)/(27) for the paper's four conditions (Normal, Mass, Spring, "
            "Inerter) and the inerter sweep B1 = 0, 5, 10, 14.7, check each against a "
            "numerical integration of eq (22), and write fig5.png, fig6.png, config.json, "
            "results.json and trajectories.csv. Giving any of --M1/--K1/--B1/--D1 adds a "
            '"custom" condition (the others default to the Normal condition). '
            "The offset is the static equilibrium -M1 g/K1 (negative); only under-damped "
            "motion (zeta < 1) is covered."
        ),
    )
    _add_output_options(parser, "runs/translational")
    parser.add_argument("--t-end", type=float, default=1.5, help="end time [s] (default: 1.5)")
    parser.add_argument(
        "--dt", type=float, default=1e-3, help="sampling interval [s] (default: 0.001)"
    )
    parser.add_argument(
        "--substeps",
        type=int,
        default=4,
        help="Runge-Kutta steps per sampling interval (default: 4)",
    )
    units = {"M1": "kg", "K1": "N/m", "B1": "N/(m/s^2)", "D1": "N/(m/s)"}
    for name, unit in units.items():
        parser.add_argument(
            f"--{name}",
            type=float,
            default=None,
            help=f"custom condition: {name} [{unit}] (default {_TRANSLATIONAL_DEFAULTS[name]:g})",
        )
    parser.set_defaults(handler=_run_translational)


def _condition_record(r) -> dict[str, Any]:
    c = r.characteristics
    return {
        "name": r.name,
        **{f: float(getattr(r.params, f)) for f in ("M1", "K1", "B1", "D1", "g")},
        "period": c.period,
        "damped_period": c.damped_period,
        "zeta": c.zeta,
        "amplitude": c.amplitude,
        "offset": c.offset,
        "max_error_vs_numerical": r.max_error,
    }


def _print_table(results: dict[str, list[dict[str, Any]]]) -> None:
    header = (
        f"{'condition':<10} {'M1':>6} {'K1':>7} {'B1':>6} {'D1':>6} {'period [s]':>11} "
        f"{'amplitude [m]':>14} {'offset [m]':>11} {'max |err| [m]':>14}"
    )
    for title, rows in (("Fig. 5 conditions", results["conditions"]),
                        ("Fig. 6 inerter sweep", results["sweep"])):  # fmt: skip
        print(title)
        print(header)
        for row in rows:
            print(
                f"{row['name']:<10} {row['M1']:>6g} {row['K1']:>7g} {row['B1']:>6g} "
                f"{row['D1']:>6g} {row['period']:>11.4f} {row['amplitude']:>14.5f} "
                f"{row['offset']:>11.5f} {row['max_error_vs_numerical']:>14.1e}"
            )
        print()


def _write_trajectories(path: Path, analysis) -> None:
    rows = (*analysis.conditions, *analysis.sweep)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t_s", *(f"z_m[{r.name}]" for r in rows)])
        for i, t in enumerate(analysis.t):
            # "+ 0.0" turns the -0.0 of z(0) = offset * 0 into 0.
            writer.writerow([f"{t:.6g}", *(f"{float(r.z[i]) + 0.0:.17g}" for r in rows)])


def _run_translational(args: argparse.Namespace) -> int:
    from inerjax import plots
    from inerjax import translational as tr

    conditions = dict(tr.PAPER_CONDITIONS)
    custom = {k: getattr(args, k) for k in _TRANSLATIONAL_DEFAULTS}
    if any(v is not None for v in custom.values()):
        values = {k: (_TRANSLATIONAL_DEFAULTS[k] if v is None else v) for k, v in custom.items()}
        conditions["custom"] = tr.translational_params(**values)
    analysis = tr.analyse_translational(
        t_end=args.t_end, dt=args.dt, conditions=conditions, substeps=args.substeps
    )
    results = {
        "conditions": [_condition_record(r) for r in analysis.conditions],
        "sweep": [_condition_record(r) for r in analysis.sweep],
    }
    if not args.no_write:
        out: Path = args.out
        out.mkdir(parents=True, exist_ok=True)
        plots.plot_translational_conditions(analysis, out / "fig5.png")
        plots.plot_translational_sweep(analysis, out / "fig6.png")
        _write_json(out / "config.json", _run_config(args, command="translational"))
        _write_json(out / "results.json", results)
        _write_trajectories(out / "trajectories.csv", analysis)
    if args.json:
        print(json.dumps(results))
    else:
        _print_table(results)
        if not args.no_write:
            print(f"wrote {args.out}/: fig5.png fig6.png config.json results.json trajectories.csv")
    return 0


# -- entry point --------------------------------------------------------------------------------

_SUBCOMMANDS = (_add_translational,)


def build_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(
        prog="inerjax",
        description="Differentiable simulation of a running robot with a spring-inerter leg.",
    )
    parser.add_argument("--version", action="version", version=f"inerjax {_version()}")
    subparsers = parser.add_subparsers(title="commands", dest="command", required=True)
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); return the exit
    status (0 success, 2 bad argument or parameters, 1 other failure). float64 is turned
    on here, at the entry point."""
    jax.config.update("jax_enable_x64", True)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, --version, or a usage error already reported
        if exit_.code is None:
            return 0
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    return _guarded(args.handler, args)
