"""Design optimisation, the paths over the speed map (paths.png): the branch map
interpolated between its nodes (:func:`branch_surface`) with its stability boundary
and margin, the grid, every start's iterates and the optimum; and what both of the
optimisation's figures read from the history (:func:`start_color`,
:func:`step_events`). The progress of each start (progress.png):
:mod:`inerjax.plots.progress`."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.patheffects import withStroke

from inerjax.plots import figure

_NO_GAIT = "0.85"
_MARGIN_COLOR = "#ff2bd5"  # magenta: visible on every colour of viridis


class BranchSurface(NamedTuple):
    """A branch map's ``speed`` and ``floquet_max`` on a fine grid (arrays indexed
    ``[iK, iB]``, NaN where the map says nothing): interpolated between the map's nodes
    and extended by one node past the branch's last stable nodes, so that the margin
    ``floquet_max = margin`` and the stability boundary ``floquet_max = 1`` are
    contours of it located between nodes (see :func:`branch_surface`)."""

    K: np.ndarray  # (nK_fine,) [N/m]
    B: np.ndarray  # (nB_fine,) [kg]
    speed: np.ndarray  # (nK_fine, nB_fine) [m/s]
    floquet_max: np.ndarray
    filled: np.ndarray  # (nK, nB) bool: map nodes off the branch given an estimate
    bridged: np.ndarray  # (nK, nB) bool: of those, nodes between two stable nodes


def _estimate_node(f, v, on, i, j) -> tuple[float, float, bool] | None:
    """Estimates of ``floquet_max`` and speed at the off-branch node ``(i, j)`` from its
    stable neighbours along the grid lines: interpolated where a grid line has stable
    nodes on both sides (the node is bridged), else extrapolated linearly from two
    stable nodes in a row, else (one stable neighbour, no slope) put so that
    ``floquet_max = 1`` falls halfway. A node that is not bridged is off the branch, so
    its estimate is at least 1: an extrapolation below 1 falls back to halfway.
    ``(floquet, speed, bridged)``, or None without a stable neighbour."""
    shape = on.shape
    inside = lambda a, b: 0 <= a < shape[0] and 0 <= b < shape[1] and on[a, b]
    bridge, line, near = [], [], []
    for di, dj in ((1, 0), (0, 1)):
        sides = [(i - s * di, j - s * dj) for s in (1, -1)]
        if all(inside(*n) for n in sides):
            bridge.append([(f[n], v[n]) for n in sides])
        for s in (1, -1):
            a, b = (i - s * di, j - s * dj), (i - 2 * s * di, j - 2 * s * dj)
            if inside(*a):
                near.append((f[a], v[a]))
                if inside(*b):
                    line.append((2 * f[a] - f[b], 2 * v[a] - v[b]))
    if bridge:
        est = np.mean([np.mean(pair, axis=0) for pair in bridge], axis=0)
        return float(est[0]), float(est[1]), True
    if not near:
        return None
    halfway = (2.0 - np.mean([n[0] for n in near]), np.mean([n[1] for n in near]))
    if line:
        fl, vl = np.mean(line, axis=0)
        return (float(fl), float(vl), False) if fl >= 1.0 else (*halfway, False)
    return float(halfway[0]), float(halfway[1]), False


def _fill_nodes(f, v, on):
    """The map's nodes with estimates at the off-branch nodes next to the branch
    (:func:`_estimate_node`), then at each remaining node that completes a cell with
    three estimated corners (the plane through them), so that the contour of
    ``floquet_max = 1`` closes around the corners of the branch."""
    f, v = np.where(on, f, np.nan), np.where(on, v, np.nan)
    filled, bridged = np.zeros(on.shape, bool), np.zeros(on.shape, bool)
    for i, j in zip(*np.nonzero(~on)):
        est = _estimate_node(f, v, on, i, j)
        if est is not None:
            filled[i, j], bridged[i, j] = True, est[2]
            f[i, j], v[i, j] = est[0], est[1]
    corners = []
    for i in range(on.shape[0] - 1):
        for j in range(on.shape[1] - 1):
            cell = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
            missing = [k for k, n in enumerate(cell) if np.isnan(f[n])]
            if len(missing) == 1:
                m = missing[0]
                opposite, sides = cell[(m + 2) % 4], (cell[(m + 1) % 4], cell[(m + 3) % 4])
                corners.append((cell[m], [sum(x[n] for n in sides) - x[opposite] for x in (f, v)]))
    for node in {n for n, _ in corners}:
        est = np.mean([e for n, e in corners if n == node], axis=0)
        f[node], v[node], filled[node] = est[0], est[1], True
    return f, v, filled, bridged


def _refine(x: np.ndarray, values: np.ndarray, n: int, axis: int):
    """Linear interpolation along ``axis`` onto ``n`` points per cell (NaN where a
    cell has a NaN end; a node keeps its own value)."""
    t = np.arange((len(x) - 1) * n + 1) / n
    i0 = np.minimum(np.floor(t).astype(int), len(x) - 2)
    w = t - i0
    a, b = np.take(values, i0, axis=axis), np.take(values, i0 + 1, axis=axis)
    w = w.reshape([-1 if k == axis else 1 for k in range(values.ndim)])
    with np.errstate(invalid="ignore"):
        out = np.where(w == 0.0, a, (1.0 - w) * a + w * b)
    return np.interp(t, np.arange(len(x)), x), out


def branch_surface(branch, refine: int | None = None) -> BranchSurface:
    """``branch`` (a continuation :class:`inerjax.design.GridResult`, at least 2 x 2)
    on a grid ``refine`` times finer (default: about 160 points an axis), bilinear
    between the map's nodes. The nodes off the branch next to it are first given
    estimates (:func:`_fill_nodes`): interpolated across a node that lies between two
    stable nodes (its solve left the branch: another gait, a failed continuation),
    otherwise extrapolated along the grid lines, at least 1 (the node is off the
    branch), so that ``floquet_max = 1`` is located between the last stable node and
    the first unstable one (halfway where no slope is known). Along every grid line
    between two stable nodes the fine field is their linear interpolation, so a
    contour at the margin crosses each grid line where the linear interpolation of the
    map's values does."""
    K, B = np.asarray(branch.K, float), np.asarray(branch.B, float)
    if len(K) < 2 or len(B) < 2:
        raise ValueError("branch_surface needs a map of at least 2 x 2 nodes")
    on = np.isfinite(branch.floquet_max) & np.isfinite(branch.speed)
    f, v, filled, bridged = _fill_nodes(branch.floquet_max, branch.speed, on)
    n = refine or max(2, int(np.ceil(160 / (max(len(K), len(B)) - 1))))
    fields = np.stack([f, v])
    K_fine, fields = _refine(K, fields, n, axis=1)
    B_fine, fields = _refine(B, fields, n, axis=2)
    return BranchSurface(K_fine, B_fine, fields[1], fields[0], filled, bridged)


def _draw_contours(ax, KK, BB, f, margin: float) -> list:
    """The stability boundary ``floquet_max = 1`` and the margin as contours of the
    interpolated ``f``, each where it crosses the map; their legend handles."""
    handles = []
    outline = [withStroke(linewidth=3.2, foreground="w")]
    if np.any(f >= 1.0) and np.any(f < 1.0):
        ax.contour(KK, BB, f, levels=[1.0], colors="k", linewidths=1.6)
        handles.append(
            Line2D(
                [],
                [],
                color="k",
                linewidth=1.6,
                label="stability boundary, floquet_max = 1 (extrapolated between map nodes)",
            )
        )
    if np.any(f >= margin) and np.any(f < margin):
        ax.contour(
            KK, BB, f, levels=[margin], colors=_MARGIN_COLOR, linestyles="--", linewidths=1.8
        ).set(path_effects=outline)
        handles.append(
            Line2D(
                [],
                [],
                color=_MARGIN_COLOR,
                linestyle="--",
                linewidth=1.8,
                path_effects=outline,
                label=f"margin, floquet_max = {margin:g} (interpolated)",
            )
        )
    return handles


def _draw_bridged(ax, branch, bridged) -> list:
    """The map's nodes off the branch between stable nodes, as open diamonds; their
    legend handle (none without such nodes)."""
    if not bridged.any():
        return []
    kb, bb = np.nonzero(bridged)
    ax.plot(
        branch.K[kb],
        branch.B[bb] * figure.GRAMS,
        "D",
        markersize=5,
        markerfacecolor="none",
        markeredgecolor="w",
        markeredgewidth=1.2,
    )
    return [
        Line2D(
            [],
            [],
            color="0.3",
            marker="D",
            markerfacecolor="none",
            linestyle="",
            markersize=5,
            label="map node off the branch between stable nodes (interpolated)",
        )
    ]


def _draw_surface(ax, branch, margin: float):
    """A map of at least 2 x 2 nodes: the speed of :func:`branch_surface` where its
    floquet_max is below 1, the contours and the bridged nodes; ``(mesh, handles)``."""
    s = branch_surface(branch)
    KK, BB = np.meshgrid(s.K, s.B * figure.GRAMS, indexing="ij")
    with np.errstate(invalid="ignore"):
        stable = s.floquet_max < 1.0
    mesh = ax.pcolormesh(
        KK,
        BB,
        np.ma.masked_where(~stable, s.speed),
        shading="nearest",
        cmap="viridis",
        rasterized=True,
    )
    handles = _draw_contours(ax, KK, BB, np.ma.masked_invalid(s.floquet_max), margin)
    return mesh, handles + _draw_bridged(ax, branch, s.bridged)


def _draw_branch(fig, ax, branch, margin: float) -> list:
    """The branch map under the paths: its speed where the map's (interpolated)
    floquet_max is below 1, the stability boundary and the margin as contours; the
    legend handles."""
    # Grey where the map has no stable gait; the padding around the map stays white.
    K, B = branch.K, branch.B * figure.GRAMS
    ax.add_patch(
        Rectangle(
            (K[0], B[0]), K[-1] - K[0], B[-1] - B[0], facecolor=_NO_GAIT, edgecolor="none", zorder=0
        )
    )
    if len(branch.K) < 2 or len(branch.B) < 2:  # a line of designs: one cell a node
        ax.set_facecolor(_NO_GAIT)
        KK, BB = np.meshgrid(branch.K, branch.B * figure.GRAMS, indexing="ij")
        mesh = ax.pcolormesh(
            KK, BB, np.ma.masked_invalid(branch.speed), shading="nearest", cmap="viridis"
        )
        handles = []
    else:
        mesh, handles = _draw_surface(ax, branch, margin)
    fig.colorbar(mesh, ax=ax, label="speed of the stable branch's gait [m/s]", shrink=0.8)
    handles.append(
        Patch(
            facecolor=_NO_GAIT,
            edgecolor="0.6",
            label="no stable gait on the branch (or not mapped)",
        )
    )
    return handles


def _draw_grid(ax, grid) -> list:
    """The fresh grid's points (feasible black, the others grey) and its best feasible
    point as a red square; the legend handles."""
    KK, BB = np.meshgrid(grid.K, grid.B * figure.GRAMS, indexing="ij")
    f = grid.feasible
    ax.plot(KK[f], BB[f], ".", color="k", markersize=5)
    ax.plot(KK[~f], BB[~f], ".", color="0.55", markersize=3)
    handles = [
        Line2D(
            [],
            [],
            color="k",
            marker=".",
            linestyle="",
            label="grid solved from the paper's initial state: feasible (grey: not)",
        )
    ]
    bf = grid.best_feasible()
    if bf is None:
        return handles
    ax.plot(
        bf[0],
        bf[1] * figure.GRAMS,
        "s",
        markerfacecolor="none",
        markeredgecolor="C3",
        markersize=10,
        markeredgewidth=1.8,
    )
    handles.append(
        Line2D(
            [],
            [],
            color="C3",
            marker="s",
            linestyle="",
            markerfacecolor="none",
            markeredgewidth=1.8,
            label=f"best feasible grid point: {bf[2]:.3f} m/s",
        )
    )
    return handles


def _draw_path(ax, s, rows) -> Line2D:
    """One start ``s`` (a per-start summary) and its history ``rows``: the start as an
    open circle, the accepted iterates joined, the rejected trials as crosses; its
    legend handle."""
    acc = [r for r in rows if r.accepted]
    rej = [r for r in rows if not r.accepted]
    color = start_color(s.start)
    ax.plot(
        s.K0,
        s.B0 * figure.GRAMS,
        "o",
        markerfacecolor="none",
        markeredgecolor=color,
        markersize=9,
        markeredgewidth=1.6,
    )
    if acc:
        ax.plot(
            [r.K for r in acc],
            [r.B * figure.GRAMS for r in acc],
            "-o",
            color=color,
            markersize=2.5,
            linewidth=1.2,
        )
    if rej:
        ax.plot(
            [r.K for r in rej],
            [r.B * figure.GRAMS for r in rej],
            "x",
            color=color,
            markersize=6,
            markeredgewidth=1.4,
        )
    return Line2D(
        [],
        [],
        color=color,
        marker="o",
        markersize=3,
        label=f"start {s.start} ({s.status.message}, {s.evaluations} evaluations)",
    )


def _draw_best(ax, best) -> list:
    """The optimum as a gold star; its legend handle (none without an optimum)."""
    if best is None:
        return []
    ax.plot(best.K, best.B * figure.GRAMS, "*", color="gold", markeredgecolor="k", markersize=18)
    return [
        Line2D(
            [],
            [],
            color="gold",
            marker="*",
            markeredgecolor="k",
            linestyle="",
            markersize=12,
            label=f"optimum: {best.speed:.3f} m/s, K = {best.K:.1f} N/m, "
            f"B = {best.B * figure.GRAMS:.2f} g",
        )
    ]


def _set_design_axes(ax, pb) -> None:
    """The problem's box of ``(K, B)`` with 2% padding, and the axis labels."""
    (K_lo, K_hi), (B_lo, B_hi) = pb.ranges["K"], pb.ranges["B"]
    pad_K = 0.02 * max(K_hi - K_lo, 1.0)
    pad_B = 0.02 * max(B_hi - B_lo, 1e-6) * figure.GRAMS
    ax.set_xlim(K_lo - pad_K, K_hi + pad_K)
    ax.set_ylim(B_lo * figure.GRAMS - pad_B, B_hi * figure.GRAMS + pad_B)
    ax.set_xlabel("spring constant $K$ [N/m]")
    ax.set_ylabel(figure.B_LABEL)


def legend_below(fig, handles: list) -> None:
    """The figure's legend in two columns under its axes (both optimisation figures)."""
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=2,
        fontsize="small",
        frameon=True,
        framealpha=1.0,
        edgecolor="0.7",
    )


def plot_optimisation_paths(
    result, path: str | Path, branch=None, grid=None, title: str | None = None
) -> Path:
    """The optimisation paths over a speed map of ``(K, B)``.

    ``result`` is an :class:`inerjax.design.OptimisationResult`. ``branch``
    (optional) is a continuation :class:`~inerjax.design.GridResult`, drawn as the
    speed of the stable branch interpolated between its nodes
    (:func:`branch_surface`), grey where the branch has no stable gait, with the
    stability boundary ``floquet_max = 1`` and the margin ``floquet_max = margin`` as
    contours located between the nodes. ``grid`` (optional) is the fresh grid: its
    feasible points as dots (any branch) and the best of them as a square. Accepted
    iterates are joined per start (open circle: the start), rejected trials are
    crosses, the best design a star. Writes a PNG."""
    pb = result.problem
    fig = figure.new_figure((7.2, 7.8))
    ax = fig.add_subplot()
    handles = []
    if branch is not None and np.any(np.isfinite(branch.speed)):
        handles += _draw_branch(fig, ax, branch, pb.margin)
    if grid is not None:
        handles += _draw_grid(ax, grid)
    for s in result.per_start:
        handles.append(_draw_path(ax, s, [r for r in result.history if r.start == s.start]))
    handles += _draw_best(ax, result.best)
    handles += [
        Line2D(
            [], [], color="0.3", marker="o", markerfacecolor="none", linestyle="", label="start"
        ),
        Line2D([], [], color="0.3", marker="x", linestyle="", label="rejected trial"),
    ]
    _set_design_axes(ax, pb)
    legend_below(fig, handles)
    ax.set_title(title or "Design optimisation: paths over the speed map")
    return figure.save(fig, path)


# -- what both figures read from the history --------------------------------------------


def start_color(i: int) -> str:
    """The colour of start ``i`` in both figures (C3, red, is kept for the grid's best
    point)."""
    return ("C0", "C1", "C2", "C9", "C4", "C5", "C6", "C8", "C7")[i % 9]


def _on_bound(problem, r) -> list[str]:
    """The bounds of the free variables K and B that the design of history row ``r``
    sits on ("K max", "B min", ...)."""
    names = []
    variables = getattr(problem, "variables", ("K", "B"))
    for j, var in enumerate(variables):
        if var not in ("K", "B") or not problem.free[j]:
            continue
        value, tol = getattr(r, var), 1e-12 * problem.span[j]
        if value <= problem.lower[j] + tol:
            names.append(f"{var} min")
        elif value >= problem.upper[j] - tol:
            names.append(f"{var} max")
    return names


def step_events(problem, accepted) -> list[tuple[str, str]]:
    """What brought each accepted iterate of one start (its rows in order) where it is,
    beyond an ordinary step: ``("bound", "B max")`` where the step reached a bound that
    the iterate before was not on (the step is clipped there and its other coordinate
    taken in full, which can leave the margin line), ``("restoration", "")`` after an
    infeasible iterate (the step restores the violated constraint, and can overshoot
    into the interior), else ``("", "")``."""
    events = [("", "")]
    for prev, r in zip(accepted[:-1], accepted[1:]):
        new = [b for b in _on_bound(problem, r) if b not in _on_bound(problem, prev)]
        if new:
            events.append(("bound", ", ".join(new)))
        elif not prev.feasible:
            events.append(("restoration", ""))
        else:
            events.append(("", ""))
    return events
