"""``inerjax sweep``: the periodic gaits over a K x B grid, by continuation, and the
stability boundary (Section V, Figs 7-15)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import jax

from inerjax import columns, runs, sweep
from inerjax.cli import common
from inerjax.robot import PAPER_VALUES, PARAM_FIELDS

_MAP_MIN_VALUES = 4


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep",
        **common.examples("inerjax sweep --K 1500 1525 1550 --B 0:0.004:41 --out runs/sweep"),
        help="Section V, Figs 7-15: gaits over a K x B grid, continuation, stability boundary",
        description=(
            "Find the periodic gaits of every design of the grid K x B (other Params "
            "fields fixed), batched with vmap in chunks of K lines and sharded over the "
            "local JAX devices. Along each K line the sweep follows the branch that starts "
            "at the B = 0 gait (reached by continuation in K from the anchor design "
            "K = --anchor-K, B = 0), predicting each gait from its neighbour with the "
            "implicit tangent dz*/dB; a fold or failure ends the branch and is reported. "
            "Where floquet_max crosses 1 the crossing is located to --resolution kg. "
            "Writes config.json, sweep.csv (one row a design), boundary.csv (per K: the "
            "stability boundary and the end of the branch, with the reason), and "
            "speed.png, step_length.png, step_time.png, floquet_max.png (one curve per K, "
            "solid where stable, dashed where unstable) and, when K and B both take at "
            f"least {_MAP_MIN_VALUES} values, speed_map.png, and columns.csv (each CSV "
            "column's unit and meaning). Progress goes to stderr. "
            "The state is saved after every B column: rerunning the same command resumes "
            "a killed sweep; different arguments into the same --out are refused. "
            "Exit status 0 when the sweep ran (failed designs are results), 2 for a bad "
            "argument, a folder holding another sweep or that cannot be used, or a job "
            "estimated over 24 h or the machine's memory (--force runs it); 1 if writing "
            "the folder failed (the result is printed all the same), 130 when interrupted."
        ),
    )
    parser.add_argument(
        "--K",
        nargs="+",
        required=True,
        metavar="K",
        help="spring constants [N/m]: values and/or START:STOP:N ranges (N values, inclusive)",
    )
    parser.add_argument(
        "--B",
        nargs="+",
        required=True,
        metavar="B",
        help="inertances [kg], increasing: START:STOP:N (N evenly spaced values from START "
        "to STOP inclusive, N >= 1) and/or values, e.g. 0:0.004:41",
    )
    common.add_output_options(parser, "runs/sweep")
    common.add_force_option(parser)
    common.add_param_options(parser, exclude=("K", "B"))
    parser.add_argument(
        "--anchor-K",
        type=float,
        default=PAPER_VALUES["K"],
        metavar="K",
        help="K [N/m] of the B = 0 design whose gait (from the paper's initial state) starts "
        f"the branch (default: {PAPER_VALUES['K']:g}, the paper's)",
    )
    parser.add_argument(
        "--max-dK",
        type=float,
        default=10.0,
        metavar="DK",
        help="largest continuation step in K [N/m] (default: 10)",
    )
    parser.add_argument(
        "--max-dB",
        type=float,
        default=None,
        metavar="DB",
        help="largest continuation step in B [kg] (default: the grid spacing)",
    )
    parser.add_argument(
        "--resolution",
        type=float,
        default=1e-6,
        metavar="KG",
        help="precision of branch ends and stability boundaries [kg] (default: 1e-6)",
    )
    parser.add_argument(
        "--chunk",
        type=common.positive_int,
        default=32,
        metavar="N",
        help="K lines solved together in one batch (default: 32; memory grows with it)",
    )
    parser.add_argument("--no-figures", action="store_true", help="write no PNG figures")
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize() first (one process per host; see README)",
    )
    parser.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="with --distributed: the coordinator's address",
    )
    parser.add_argument(
        "--num-processes",
        type=common.positive_int,
        default=None,
        metavar="N",
        help="with --distributed: the number of processes",
    )
    parser.add_argument(
        "--process-id",
        type=int,
        default=None,
        metavar="I",
        help="with --distributed: this process's index, 0 ... N-1",
    )
    parser.set_defaults(handler=run)


def progress(info: dict[str, Any]) -> None:
    rate, eta = info["rate"], info["eta"]
    timing = (
        f", {rate:.3g} designs/s, about {eta:.0f} s left"
        if rate == rate
        else f", {info['elapsed']:.0f} s elapsed"
    )
    print(
        f"sweep: {info['done']}/{info['total']} designs ({info['message']}){timing}",
        file=sys.stderr,
        flush=True,
    )


_SWEEP_FIGURES = ("speed.png", "step_length.png", "step_time.png", "floquet_max.png")
_SWEEP_FILES = (
    "config.json",
    "sweep.csv",
    "boundary.csv",
    "state/",
    *_SWEEP_FIGURES,
    "speed_map.png",
    runs.COLUMNS_FILE,
)


def _sweep_figure_names(result) -> list[str]:
    names = list(_SWEEP_FIGURES)
    if len(result.K) >= _MAP_MIN_VALUES and len(result.B) >= _MAP_MIN_VALUES:
        names.append("speed_map.png")
    return names


def _sweep_figures(run: runs.RunFolder, result) -> None:
    from inerjax import plots  # matplotlib only when figures are drawn

    for quantity in ("speed", "step_length", "step_time"):
        run.write_with(
            f"{quantity}.png", lambda p, q=quantity: plots.plot_sweep_quantity(result, q, p)
        )
    run.write_with("floquet_max.png", lambda p: plots.plot_sweep_floquet(result, p))
    if "speed_map.png" in _sweep_figure_names(result):
        run.write_with("speed_map.png", lambda p: plots.plot_sweep_map(result, p))


def _print_sweep(result, summary: dict[str, Any]) -> None:
    print(
        f"sweep: {summary['converged']} of {summary['designs']} designs on the branch, "
        f"{summary['stable']} stable ({len(result.K)} K x {len(result.B)} B)"
    )
    if result.anchor:
        print(
            f"anchor gait (K = {result.spec.anchor_K:g}, B = 0): {result.anchor['status']}, "
            f"speed {result.anchor['speed']:.4f} m/s, floquet_max {result.anchor['floquet_max']:.4f}"
        )
    width = max([len("kind")] + [len(str(r.get("boundary_kind", ""))) for r in result.boundary])
    print(f"{'K [N/m]':>8}  {'stability boundary B [kg]':<26} {'kind':<{width}}  branch end")
    for row in result.boundary:
        b = row.get("B_boundary", "")
        b_text = f"{b:.7f} +- {row['B_boundary_error']:.1e}" if b != "" else "-"
        end = row.get("branch_end_B", "")
        end_text = (
            f"after B = {end:.7f}: {row['branch_end_reason']}"
            if end != ""
            else row.get("branch_end_reason", "")
        )
        print(f"{row['K']:>8g}  {b_text:<26} {row.get('boundary_kind', ''):<{width}}  {end_text}")


def _spec(args: argparse.Namespace) -> sweep.SweepSpec:
    """The sweep's spec from the options, refused (``budget``) if the job is too large."""
    # The grid's size from the tokens, before building it: an absurd grid is refused
    # before its arrays exist; then the continuation's step rule on the built grid.
    sizes = (sweep.grid_count(args.K, "K"), sweep.grid_count(args.B, "B"))
    counted = runs.sweep_estimate(*sizes, None, None, None, chunk=args.chunk)
    runs.check("sweep", counted, args.force, quiet=True)
    K = sweep.parse_grid(args.K, "K")
    B = sweep.parse_grid(args.B, "B")
    params = tuple(
        (f, getattr(args, f))
        for f in PARAM_FIELDS
        if f not in ("K", "B") and getattr(args, f) is not None
    )
    spec = sweep.SweepSpec(
        K=tuple(K),
        B=tuple(B),
        params=params,
        anchor_K=args.anchor_K,
        max_dK=args.max_dK,
        max_dB=args.max_dB,
        resolution=args.resolution,
        chunk=args.chunk,
    )
    estimate = runs.sweep_estimate(
        spec.K, spec.B, spec.anchor_K, spec.max_dK, spec.step_B, spec.chunk
    )
    runs.check("sweep", estimate, args.force)
    return spec


def run(args: argparse.Namespace) -> int:
    if args.distributed:
        jax.distributed.initialize(
            coordinator_address=args.coordinator,
            num_processes=args.num_processes,
            process_id=args.process_id,
        )
    spec = _spec(args)
    out: Path | None = None if args.no_write else args.out
    writer = out is not None and jax.process_index() == 0
    folder = (
        runs.RunFolder(out, _SWEEP_FILES, kind="sweep", describe=columns.describe)
        if writer
        else None
    )
    devices = jax.devices()
    config = common.run_config(
        args,
        command="sweep",
        devices={
            "count": len(devices),
            "platform": devices[0].platform,
            "processes": jax.process_count(),
        },
        dtype="float64",
        sweep_csv_units=sweep.SWEEP_COLUMNS,
        boundary_csv_units=sweep.BOUNDARY_COLUMNS,
    )
    try:
        result = sweep.run_sweep(spec, out=out, progress=progress, config=config)
    except KeyboardInterrupt:
        print(
            "inerjax: interrupted; the finished columns are saved: rerun the same command "
            "to resume",
            file=sys.stderr,
        )
        return common.EXIT_INTERRUPTED
    summary = sweep.summary(result)
    figures = [] if args.no_figures else _sweep_figure_names(result)

    def stage(run: runs.RunFolder) -> None:
        # run_sweep wrote config.json, the state, sweep.csv and boundary.csv.
        if not args.no_figures:
            _sweep_figures(run, result)
        run.columns(["sweep.csv", "boundary.csv"])

    saved, error = common.save_run(folder, stage, [*figures, runs.COLUMNS_FILE])
    by_sweep = ["config.json", "sweep.csv", "boundary.csv"]
    if error is not None:
        error = error.also_written([*by_sweep, "state/"])
    written = [] if folder is None or error else [*by_sweep, *saved]
    if args.json:
        common.print_json(summary)
    else:
        _print_sweep(result, summary)
        common.print_written(written, out)
    return common.finish(error)
