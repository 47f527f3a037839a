"""Design optimisation: the paths over the speed map, the progress of each start."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from inerjax.plots import figure


def plot_optimisation_paths(
    result, path: str | Path, branch=None, grid=None, title: str | None = None
) -> Path:
    """The optimisation paths over a speed map of ``(K, B)``.

    ``result`` is an :class:`inerjax.optimise.OptimisationResult`. ``branch``
    (optional) is a continuation :class:`~inerjax.optimise.GridResult`, drawn as the
    speed map of the stable branch (one cell per node), grey where the branch has no
    stable gait, with the stability boundary (the edge of the stable branch, to the
    map's resolution) and the margin ``floquet_max = margin`` as lines. ``grid``
    (optional) is the fresh grid: its feasible points as dots (any branch) and the best
    of them as a square. Accepted iterates are joined per start (open circle: the
    start), rejected trials are crosses, the best design a star. Writes a PNG."""
    from matplotlib.patheffects import withStroke

    pb = result.problem
    fig = figure.new_figure((7.0, 6.6))
    ax = fig.add_subplot()
    ax.set_facecolor("0.85")
    handles = []
    if branch is not None and np.any(np.isfinite(branch.speed)):
        KK, BB = np.meshgrid(branch.K, branch.B * figure.GRAMS, indexing="ij")
        mesh = ax.pcolormesh(KK, BB, np.ma.masked_invalid(branch.speed), shading="nearest",
                             cmap="viridis")  # fmt: skip
        fig.colorbar(mesh, ax=ax, label="speed of the stable branch's gait [m/s]", shrink=0.8)
        if len(branch.K) > 1 and len(branch.B) > 1:
            on = np.isfinite(branch.floquet_max).astype(float)
            if 0 < on.sum() < on.size:
                ax.contour(KK, BB, on, levels=[0.5], colors="k", linewidths=1.6)
                handles.append(Line2D([], [], color="k", linewidth=1.6,
                                      label="stability boundary: edge of the stable branch"))  # fmt: skip
            ax.contour(KK, BB, np.ma.masked_invalid(branch.floquet_max), levels=[pb.margin],
                       colors="w", linestyles="--", linewidths=1.4)  # fmt: skip
            handles.append(Line2D([], [], color="w", linestyle="--", linewidth=1.4,
                                  path_effects=[withStroke(linewidth=3, foreground="0.3")],
                                  label=f"margin: floquet_max = {pb.margin:g}"))  # fmt: skip
        handles.append(Patch(facecolor="0.85", edgecolor="0.6",
                             label="no stable gait on the branch"))  # fmt: skip
    if grid is not None:
        KK, BB = np.meshgrid(grid.K, grid.B * figure.GRAMS, indexing="ij")
        f = grid.feasible
        ax.plot(KK[f], BB[f], ".", color="k", markersize=5)
        ax.plot(KK[~f], BB[~f], ".", color="0.55", markersize=3)
        handles.append(Line2D([], [], color="k", marker=".", linestyle="",
                              label="grid from the paper's initial state: feasible (grey: not)"))  # fmt: skip
        bf = grid.best_feasible()
        if bf is not None:
            ax.plot(bf[0], bf[1] * figure.GRAMS, "s", markerfacecolor="none", markeredgecolor="C3",
                    markersize=10, markeredgewidth=1.8)  # fmt: skip
            handles.append(Line2D([], [], color="C3", marker="s", linestyle="",
                                  markerfacecolor="none", markeredgewidth=1.8,
                                  label=f"best feasible grid point: {bf[2]:.3f} m/s"))  # fmt: skip
    for s in result.per_start:
        rows = [r for r in result.history if r.start == s.start]
        acc = [r for r in rows if r.accepted]
        rej = [r for r in rows if not r.accepted]
        color = _start_color(s.start)
        ax.plot(s.K0, s.B0 * figure.GRAMS, "o", markerfacecolor="none", markeredgecolor=color,
                markersize=9, markeredgewidth=1.6)  # fmt: skip
        if acc:
            ax.plot([r.K for r in acc], [r.B * figure.GRAMS for r in acc], "-o", color=color,
                    markersize=2.5, linewidth=1.2)  # fmt: skip
        if rej:
            ax.plot([r.K for r in rej], [r.B * figure.GRAMS for r in rej], "x", color=color,
                    markersize=6, markeredgewidth=1.4)  # fmt: skip
        handles.append(Line2D([], [], color=color, marker="o", markersize=3,
                              label=f"start {s.start} ({s.status}, {s.evaluations} evaluations)"))  # fmt: skip
    best = result.best
    if best is not None:
        ax.plot(
            best.K, best.B * figure.GRAMS, "*", color="gold", markeredgecolor="k", markersize=18
        )
        handles.append(Line2D([], [], color="gold", marker="*", markeredgecolor="k",
                              linestyle="", markersize=12,
                              label=f"optimum: {best.speed:.3f} m/s, K = {best.K:.1f} N/m, "
                              f"B = {best.B * figure.GRAMS:.2f} g"))  # fmt: skip
    handles += [
        Line2D([], [], color="0.3", marker="o", markerfacecolor="none", linestyle="",
               label="start"),
        Line2D([], [], color="0.3", marker="x", linestyle="", label="rejected trial"),
    ]  # fmt: skip
    pad_K = 0.02 * max(pb.K_range[1] - pb.K_range[0], 1.0)
    pad_B = 0.02 * max(pb.B_range[1] - pb.B_range[0], 1e-6) * figure.GRAMS
    ax.set_xlim(pb.K_range[0] - pad_K, pb.K_range[1] + pad_K)
    ax.set_ylim(pb.B_range[0] * figure.GRAMS - pad_B, pb.B_range[1] * figure.GRAMS + pad_B)
    ax.set_xlabel("spring constant $K$ [N/m]")
    ax.set_ylabel("inerter constant $B$ [g]")
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize="x-small",
               frameon=False)  # fmt: skip
    ax.set_title(title or "Design optimisation: paths over the speed map")
    return figure.save(fig, path)


def _start_color(i: int) -> str:
    # C3 (red) is kept for the grid's best point.
    return ("C0", "C1", "C2", "C9", "C4", "C5", "C6", "C8", "C7")[i % 9]


def plot_optimisation_progress(result, path: str | Path, title: str | None = None) -> Path:
    """Speed (top) and floquet_max (bottom) of every start's accepted iterates against
    the iteration, feasible iterates filled, infeasible open; the margin as a line and
    the best feasible speed dotted. Writes a PNG at ``path``."""
    pb = result.problem
    fig = figure.new_figure((6.4, 5.6))
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    for s in result.per_start:
        acc = [r for r in result.history if r.start == s.start and r.accepted]
        if not acc:
            continue
        color = _start_color(s.start)
        k = np.array([r.iteration for r in acc])
        v = np.array([r.speed for r in acc])
        f = np.array([r.floquet_max for r in acc])
        feas = np.array([r.feasible for r in acc])
        top.plot(k, v, "-", color=color, linewidth=1.0, label=f"start {s.start}")
        top.plot(k[feas], v[feas], "o", color=color, markersize=3)
        top.plot(k[~feas], v[~feas], "o", color=color, markersize=4, markerfacecolor="none")
        bottom.plot(k, f, "-o", color=color, linewidth=1.0, markersize=2.5)
    if result.best is not None:
        top.axhline(result.best.speed, color="0.3", linestyle=":", linewidth=1.0,
                    label=f"optimum {result.best.speed:.4f} m/s")  # fmt: skip
    bottom.axhline(pb.margin, color="C3", linestyle="--", linewidth=1.0,
                   label=f"margin {pb.margin:g}")  # fmt: skip
    top.set_ylabel("speed [m/s]")
    bottom.set_ylabel("floquet_max")
    bottom.set_xlabel("iteration (evaluation of each start)")
    for a in (top, bottom):
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="x-small")
    top.set_title(title or "Speed against iteration (open: infeasible)")
    fig.align_ylabels((top, bottom))
    return figure.save(fig, path)
