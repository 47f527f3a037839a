"""Section V: sweeps over the inertance B and the spring constant K (Figs 7-15) and the
stability boundary."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from inerjax.plots import figure
from inerjax.results import Result

#: Axis labels of the swept quantities (sweep.csv columns, SI units).
SWEEP_LABELS = {
    "speed": "running speed [m/s]",
    "step_length": "step length [m]",
    "step_time": "step time [s]",
    "stance_time": "stance time [s]",
    "flight_time": "flight time [s]",
    "max_compression": "maximum leg compression [m]",
    "floquet_max": r"largest Floquet multiplier $|\lambda|_{\max}$",
}


def _boundary_value(row: dict, key: str) -> float:
    v = row.get(key, "")
    return float(v) if v not in ("", None) else float("nan")


def _sweep_segments(B, y, on, stable, b_star, y_star=float("nan")):
    """Pieces of one K line as (x, y, stable) runs: consecutive on-branch points, split
    at the stability boundary ``b_star`` where it falls between, at ``y_star`` there (the
    boundary's own value: |lambda| = 1 for floquet_max; linear interpolation without
    one), so that no stable piece runs past the boundary's value."""
    pieces = []
    for i in range(len(B) - 1):
        if not (on[i] and on[i + 1]):
            continue
        xa, xb, ya, yb = B[i], B[i + 1], y[i], y[i + 1]
        if np.isfinite(b_star) and xa < b_star < xb and stable[i] != stable[i + 1]:
            ys = y_star if np.isfinite(y_star) else ya + (yb - ya) * (b_star - xa) / (xb - xa)
            pieces.append(([xa, b_star], [ya, ys], bool(stable[i])))
            pieces.append(([b_star, xb], [ys, yb], bool(stable[i + 1])))
        else:
            pieces.append(([xa, xb], [ya, yb], bool(stable[i] and stable[i + 1])))
    return pieces


def _draw_sweep_line(
    ax, result, i: int, quantity: str, color, label: str, mark_boundary: bool = True
):
    B = np.asarray(result.B) * figure.GRAMS
    y = np.asarray(result.values[quantity][i], float)
    on = np.asarray(result.status[i] == Result.CONVERGED.message)
    stable = np.asarray(result.values["stable"][i], bool)
    row = result.boundary[i] if i < len(result.boundary) else {}
    b_star = _boundary_value(row, "B_boundary") * figure.GRAMS
    y_star = _boundary_y(row, quantity, b_star, B, y, on)
    for xs, ys, st in _sweep_segments(B, y, on, stable, b_star, y_star):
        ax.plot(xs, ys, color=color, linestyle="-" if st else "--", linewidth=1.6)
    ax.plot(B[on & stable], y[on & stable], "o", color=color, markersize=3.2)
    ax.plot(
        B[on & ~stable], y[on & ~stable], "o", color=color, markersize=3.2, markerfacecolor="white"
    )
    ax.plot([], [], color=color, linewidth=1.6, label=label)
    fold = str(row.get("boundary_kind", "")).startswith("fold")
    if on.any() and not on[-1] and not fold:
        last = np.flatnonzero(on)[-1]
        ax.plot(B[last], y[last], "x", color=color, markersize=8, markeredgewidth=2)
    if mark_boundary and np.isfinite(b_star) and on.any():
        ax.plot(
            b_star,
            y_star,
            "*",
            color=color,
            markersize=12,
            markeredgecolor="k",
            markeredgewidth=0.6,
        )


def _boundary_y(row: dict, quantity: str, b_star: float, B, y, on) -> float:
    """``quantity`` at the stability boundary: boundary.csv's speed and multiplier there,
    interpolated between the grid's gaits for the others (NaN without a boundary)."""
    if not (np.isfinite(b_star) and on.any()):
        return float("nan")
    return {
        "speed": _boundary_value(row, "speed_at_boundary"),
        "floquet_max": abs(complex(row.get("boundary_multiplier") or "nan")),
    }.get(quantity, float(np.interp(b_star, B[on], y[on])))


def _sweep_style_legend(ax, boundary: bool, ended: bool):
    handles = [
        Line2D(
            [],
            [],
            color="0.3",
            linestyle="-",
            marker="o",
            markersize=3.2,
            label=r"stable ($|\lambda|_{\max} < 1$)",
        ),
        Line2D(
            [],
            [],
            color="0.3",
            linestyle="--",
            marker="o",
            markersize=3.2,
            markerfacecolor="white",
            label="unstable",
        ),
    ]
    if boundary:
        handles.append(
            Line2D(
                [],
                [],
                color="0.6",
                marker="*",
                linestyle="",
                markersize=11,
                markeredgecolor="k",
                label="stability boundary (boundary.csv; at a fold, the branch end)",
            )
        )
    if ended:
        handles.append(
            Line2D(
                [],
                [],
                color="0.3",
                marker="x",
                linestyle="",
                markersize=8,
                markeredgewidth=2,
                label="last gait before the branch ends",
            )
        )
    return handles


def plot_sweep_quantity(
    result,
    quantity: str,
    path: str | Path,
    title: str | None = None,
    lines: Sequence[int] | None = None,
) -> Path:
    """``quantity`` (a sweep.csv column: speed, step_length, step_time, ...) against the
    inertance B, one curve per K, in the style of the paper's Figs 7-15: solid where
    the gait is stable, dashed where it is unstable, a star at the stability boundary
    (boundary.csv) and a cross at the last gait of a branch that ends. ``result`` is a
    :class:`inerjax.sweep.SweepResult`; ``lines`` picks K lines (default all). Writes
    a PNG."""
    fig = figure.new_figure()
    ax = fig.add_subplot()
    lines = range(len(result.K)) if lines is None else lines
    any_boundary = any_end = False
    for n, i in enumerate(lines):
        _draw_sweep_line(ax, result, i, quantity, f"C{n % 10}", f"$K$ = {result.K[i]:g} N/m")
        on = result.status[i] == Result.CONVERGED.message
        fold = str(result.boundary[i].get("boundary_kind", "")).startswith("fold")
        any_end |= bool(on.any() and not on[-1] and not fold)
        any_boundary |= np.isfinite(_boundary_value(result.boundary[i], "B_boundary"))
    if quantity == "floquet_max":
        ax.axhline(1.0, color="C3", linewidth=0.9, linestyle=":")
        _floquet_range(ax, result, lines)
    ax.set_xlabel(figure.B_LABEL)
    ax.set_ylabel(SWEEP_LABELS.get(quantity, quantity))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.legend(
        handles=_sweep_style_legend(ax, any_boundary, any_end),
        loc="outside lower center",
        ncols=2,
        fontsize="small",
        frameon=False,
    )
    ax.set_title(title or f"{SWEEP_LABELS.get(quantity, quantity).split(' [')[0]} against $B$")
    return figure.save(fig, path)


#: The least top of the floquet_max axis, above |lambda| = 1: the unstable branch may
#: run far above it, and the stable gaits and the boundary are what the figure is for.
_FLOQUET_TOP = 1.2


def _floquet_range(ax, result, lines) -> None:
    """The floquet_max axis up to a little above the stable gaits and |lambda| = 1 (the
    unstable branch, which may run far higher, leaves the axes at the top)."""
    v = np.asarray(result.values["floquet_max"], float)[list(lines)]
    on = np.asarray(result.status == Result.CONVERGED.message)[list(lines)]
    stable = on & np.asarray(result.values["stable"], bool)[list(lines)]
    top = max(_FLOQUET_TOP, 1.05 * float(np.max(v[stable], initial=0.0)))
    if np.any(on) and float(np.nanmax(np.where(on, v, np.nan))) > top:
        ax.set_ylim(top=top)


def plot_sweep_floquet(result, path: str | Path, title: str | None = None) -> Path:
    """The largest Floquet multiplier modulus against B, one curve per K, with the
    line |lambda| = 1 and the boundaries marked. Writes a PNG."""
    return plot_sweep_quantity(
        result,
        "floquet_max",
        path,
        title or r"Stability: largest Floquet multiplier $|\lambda|_{\max}$ against $B$",
    )


_NO_GAIT = "0.82"
#: The unstable gaits' cells: one light grey (a one-colour map), lighter than no gait.
_UNSTABLE_GREY = "0.94"
_UNSTABLE_FILL = ListedColormap([_UNSTABLE_GREY])
_UNSTABLE_DOT = dict(
    marker="o",
    linestyle="",
    markersize=3.5,
    markerfacecolor="w",
    markeredgecolor="k",
    markeredgewidth=0.6,
)


def _draw_map_boundary(ax, rows: list[dict], K: np.ndarray) -> None:
    """The stability boundary of each K line (squares at folds, stars at period
    doublings, diamonds otherwise) and the branch ends (crosses), K on x, B on y."""
    b_star = np.array([_boundary_value(r, "B_boundary") for r in rows]) * figure.GRAMS
    kinds = [str(r.get("boundary_kind", "")) for r in rows]
    fold = np.array([k.startswith("fold") for k in kinds])
    flip = np.array([k.startswith("period") for k in kinds])
    other = np.isfinite(b_star) & ~fold & ~flip
    ax.plot(K, b_star, color="0.1", linewidth=1.2)
    marks = (
        (fold, "s", 5, "stability boundary: fold (multiplier +1)", True),
        (flip, "*", 9, "stability boundary: period doubling (-1)", True),
        (other, "D", 5, "stability boundary: other", other.any()),  # only where there is one
    )
    for where, marker, size, label, drawn in marks:
        if drawn:
            ax.plot(
                K[where],
                b_star[where],
                marker,
                color="w",
                markeredgecolor="k",
                markersize=size,
                label=label,
            )
    end = np.array([_boundary_value(r, "branch_end_B") for r in rows]) * figure.GRAMS
    ends = np.isfinite(end) & ~fold
    if ends.any():
        ax.plot(
            K[ends], end[ends], "x", color="C3", markersize=7, markeredgewidth=2, label="branch end"
        )


def plot_sweep_map(
    result, path: str | Path, quantity: str = "speed", title: str | None = None
) -> Path:
    """A map of ``quantity`` over (K, B), K on x as the optimiser's maps have it: the
    stable gaits coloured, the unstable ones light grey and dotted (the colours are the
    stable gaits' alone), grey where no gait of the branch exists, with the stability
    boundary (boundary.csv; squares at folds, stars at period doublings) and the branch
    ends (crosses) drawn on it. Writes a PNG."""
    K = np.asarray(result.K, float)
    order = np.argsort(K)
    K = K[order]
    B = np.asarray(result.B, float) * figure.GRAMS
    on = np.asarray(result.status == Result.CONVERGED.message)[order]
    unstable = on & ~np.asarray(result.values["stable"], bool)[order]
    v = np.where(on & ~unstable, np.asarray(result.values[quantity], float)[order], np.nan)
    fig = figure.new_figure((7.0, 5.0))
    ax = fig.add_subplot()
    mesh = ax.pcolormesh(K, B, np.ma.masked_invalid(v.T), shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=SWEEP_LABELS.get(quantity, quantity) + " (stable gaits)")
    grey = np.where(unstable, 1.0, np.nan).T
    ax.pcolormesh(K, B, np.ma.masked_invalid(grey), shading="nearest", cmap=_UNSTABLE_FILL)
    kk, bb = np.meshgrid(K, B)
    # Where the branch has no gait the axes show through, in the legend's grey.
    ax.set_facecolor(_NO_GAIT)
    ax.plot(kk[unstable.T], bb[unstable.T], **_UNSTABLE_DOT)
    _draw_map_boundary(ax, [result.boundary[i] for i in order], K)
    handles, _ = ax.get_legend_handles_labels()
    if unstable.any():
        handles.append(Patch(facecolor=_UNSTABLE_GREY, edgecolor="0.5", label="unstable gait"))
    if not on.all():
        handles.append(Patch(facecolor=_NO_GAIT, edgecolor="0.5", label="no gait on the branch"))
    ax.set_xlabel("spring constant $K$ [N/m]")
    ax.set_ylabel(figure.B_LABEL)
    ax.set_ylim(B[0] - 0.5 * (B[1] - B[0]) if B.size > 1 else B[0] - 0.5, None)
    ax.legend(handles=handles, loc="upper left", fontsize="small", framealpha=0.85)
    ax.set_title(title or f"{SWEEP_LABELS.get(quantity, quantity).split(' [')[0]} over ($K$, $B$)")
    return figure.save(fig, path)


#: The paper's Figs 7-15: (figure number, K [N/m], quantity).
PAPER_SWEEP_FIGURES = (
    (7, 1500.0, "speed"),
    (8, 1500.0, "step_length"),
    (9, 1500.0, "step_time"),
    (10, 1525.0, "speed"),
    (11, 1525.0, "step_length"),
    (12, 1525.0, "step_time"),
    (13, 1550.0, "speed"),
    (14, 1550.0, "step_length"),
    (15, 1550.0, "step_time"),
)


def plot_paper_sweep_figure(result, number: int, path: str | Path) -> Path:
    """One of the paper's Figs 7-15 (``PAPER_SWEEP_FIGURES``): one quantity against B
    at one K, from a sweep holding that K. Writes a PNG."""
    spec = {n: (k, q) for n, k, q in PAPER_SWEEP_FIGURES}
    if number not in spec:
        raise ValueError(f"the paper's sweep figures are Figs 7-15, got {number}")
    K, quantity = spec[number]
    matches = np.flatnonzero(np.isclose(np.asarray(result.K, float), K))
    if matches.size == 0:
        raise ValueError(f"Fig. {number} needs K = {K:g} N/m in the sweep")
    name = SWEEP_LABELS[quantity].split(" [")[0].capitalize()
    return plot_sweep_quantity(
        result,
        quantity,
        path,
        title=f"Fig. {number}: {name} against $B$ with $K$ = {K:g} N/m",
        lines=[int(matches[0])],
    )


def plot_stability_boundary(result, path: str | Path, title: str | None = None) -> Path:
    """The stability boundary over (K, B) from boundary.csv: the B where each K line
    loses stability, marked by its kind (a fold of the branch: multiplier +1; a period
    doubling: -1), the stable region below it shaded, and the K lines without a branch
    crossed out. Writes a PNG."""
    K = np.asarray(result.K, float)
    order = np.argsort(K)
    K = K[order]
    rows = [result.boundary[i] for i in order]
    b_star = np.array([_boundary_value(r, "B_boundary") for r in rows]) * figure.GRAMS
    kinds = [str(r.get("boundary_kind", "")) for r in rows]
    fold = np.array([k.startswith("fold") for k in kinds])
    flip = np.array([k.startswith("period") for k in kinds])
    none = np.array([k.startswith("no branch") for k in kinds])
    inside = np.array([k == "none in the grid" for k in kinds])
    B_max = float(np.max(result.B)) * figure.GRAMS
    fig = figure.new_figure()
    ax = fig.add_subplot()
    top = np.where(np.isfinite(b_star), b_star, np.where(inside, B_max, np.nan))
    ax.fill_between(
        K, 0.0, top, color="C2", alpha=0.15, linewidth=0, label="stable gaits of the branch"
    )
    ax.plot(K, b_star, color="0.3", linewidth=1.0)
    ax.plot(K[fold], b_star[fold], "s", color="C0", label="fold (multiplier +1)")
    ax.plot(
        K[flip],
        b_star[flip],
        "*",
        color="C3",
        markersize=10,
        label="period doubling (multiplier -1)",
    )
    other = np.isfinite(b_star) & ~fold & ~flip
    if other.any():
        ax.plot(K[other], b_star[other], "D", color="C4", label="other crossing")
    if inside.any():
        ax.plot(
            K[inside],
            np.full(inside.sum(), B_max),
            "^",
            color="C2",
            label="stable up to the grid's last B",
        )
    if none.any():
        ax.plot(
            K[none],
            np.zeros(none.sum()),
            "x",
            color="k",
            markersize=8,
            markeredgewidth=2,
            label="no branch at B = 0",
        )
    ax.set_xlabel("spring constant $K$ [N/m]")
    ax.set_ylabel("stability boundary " + figure.B_LABEL)
    ax.set_ylim(0.0, B_max * 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or "Stability boundary of the branch from the B = 0 gait")
    return figure.save(fig, path)
