"""Design optimisation, the progress of each start (progress.png): the speed and
floquet_max of the accepted iterates against the iteration, the rejected trials, the
margin, the optimum and the fall of speed that the markers do not explain. The paths
over the speed map (paths.png): :mod:`inerjax.plots.optimise`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

from inerjax.plots import figure
from inerjax.plots.optimise import legend_below, start_color, step_events


def _strip_height(n: int) -> float:
    # The foot strip of rejected trials: start n's crosses at this height (axes fraction).
    return 0.03 + 0.035 * n


def _largest_drop(problem, per_start_rows):
    """The fall of speed between consecutive accepted iterates of a start that the
    figure explains in words: the largest from a feasible iterate, if it is more than
    2% of the range of speeds (a fall after an infeasible iterate is the restoration
    that the open circle announces), else the largest. ``(start, previous row, row,
    event)`` or None."""
    speeds = [r.speed for acc in per_start_rows.values() for r in acc]
    falls = []
    for start, acc in per_start_rows.items():
        for (prev, r), ev in zip(zip(acc[:-1], acc[1:]), step_events(problem, acc)[1:]):
            drop = prev.speed - r.speed
            if np.isfinite(drop) and drop > 0:
                falls.append((drop, start, prev, r, ev))
    if not falls:
        return None
    least = 0.02 * (np.nanmax(speeds) - np.nanmin(speeds))
    unexplained = [f for f in falls if f[2].feasible and f[0] > least]
    return max(unexplained or falls, key=lambda fall: fall[0])[1:]


def _drop_text(start, prev, r, event) -> str:
    head = f"start {start}, iteration {r.iteration}: {prev.speed:.3f} -> {r.speed:.3f} m/s"
    kind, where = event
    if kind == "bound":
        return (
            f"{head}: the step reached {where}, was\nclipped there and its other part "
            f"taken in full, off\nthe margin (floquet_max {r.floquet_max:.4f}), "
            "where the speed is lower"
        )
    if kind == "restoration":
        return (
            f"{head}: the restoration\nfrom an infeasible iterate (floquet_max "
            f"{prev.floquet_max:.4f})\novershoots into the interior (floquet_max "
            f"{r.floquet_max:.4f})"
        )
    return f"{head}:\nan Rprop step off the margin (floquet_max {r.floquet_max:.4f})"


def _columns(left: list, right: list) -> list:
    # fig.legend fills its columns top to bottom: pad both lists to one length.
    blank = Line2D([], [], linestyle="", label=" ")
    n = max(len(left), len(right))
    return left + [blank] * (n - len(left)) + right + [blank] * (n - len(right))


def _draw_rejected(top, rows, n: int, color: str) -> None:
    """The rejected trials of the ``n``-th start (its history ``rows``) as crosses in
    its line of the strip at the foot of the speed panel ``top``."""
    rej = np.array([r.iteration for r in rows if not r.accepted])
    if not rej.size:
        return
    top.plot(
        rej,
        np.full(rej.size, _strip_height(n)),
        "x",
        color=color,
        markersize=5,
        markeredgewidth=1.2,
        transform=top.get_xaxis_transform(),  # x in data, y in axes fractions
        clip_on=False,
    )


def _draw_iterates(top, bottom, problem, acc, color: str) -> None:
    """One start's accepted iterates ``acc``: speed on ``top``, floquet_max on
    ``bottom``, joined; feasible filled, infeasible open, diamonds where the step
    reached a bound."""
    k = np.array([r.iteration for r in acc])
    feas = np.array([r.feasible for r in acc])
    bound = np.array([e[0] == "bound" for e in step_events(problem, acc)])
    for ax, y in ((top, [r.speed for r in acc]), (bottom, [r.floquet_max for r in acc])):
        y = np.array(y)
        ax.plot(k, y, "-", color=color, linewidth=1.0)
        ax.plot(k[feas], y[feas], "o", color=color, markersize=3)
        ax.plot(k[~feas], y[~feas], "o", color=color, markersize=4.5, markerfacecolor="w")
        ax.plot(
            k[bound],
            y[bound],
            "D",
            color=color,
            markersize=7,
            markerfacecolor="none",
            markeredgewidth=1.3,
        )


def _draw_starts(top, bottom, result):
    """Every start's rejected trials and accepted iterates; ``(accepted rows by start,
    the starts' legend handles)``."""
    per_start, handles = {}, []
    for n, s in enumerate(result.per_start):
        rows = [r for r in result.history if r.start == s.start]
        acc = [r for r in rows if r.accepted]
        color = start_color(s.start)
        handles.append(
            Line2D([], [], color=color, marker="o", markersize=3, label=f"start {s.start}")
        )
        _draw_rejected(top, rows, n, color)
        if acc:
            per_start[s.start] = acc
            _draw_iterates(top, bottom, result.problem, acc, color)
    return per_start, handles


def _draw_best(top, best) -> list:
    """The best feasible speed as a dotted line; its legend handle (none without)."""
    if best is None:
        return []
    top.axhline(best.speed, color="0.3", linestyle=":", linewidth=1.0)
    return [
        Line2D(
            [],
            [],
            color="0.3",
            linestyle=":",
            linewidth=1.0,
            label=f"optimum {best.speed:.4f} m/s",
        )
    ]


def _make_room(top, n_starts: int) -> float:
    """Lowers the speed panel's foot for the strip of rejected trials under the lowest
    iterate, shaded and labelled, with no speed ticks in it (a trial's height there is
    its start, not a speed); the strip's height (axes fraction)."""
    room = _strip_height(n_starts)
    lo, hi = top.get_ylim()
    top.set_ylim(lo - (hi - lo) * room / (1.0 - room), hi)
    ticks = [t for t in top.get_yticks() if lo <= t <= hi]
    top.set_yticks(ticks)
    top.set_ylim(lo - (hi - lo) * room / (1.0 - room), hi)
    strip = Rectangle((0.0, 0.0), 1.0, room, transform=top.transAxes, color="0.93", zorder=0)
    top.add_patch(strip)
    top.text(0.005, room - 0.004, "rejected trials (a row a start)", transform=top.transAxes,
             fontsize="xx-small", color="0.35", va="top")  # fmt: skip
    return room


def _annotate_drop(top, problem, per_start, room: float) -> None:
    """The fall of speed that the markers do not explain (:func:`_largest_drop`),
    annotated with its cause above the strip, if there is a fall."""
    drop = _largest_drop(problem, per_start)
    if drop is None:
        return
    start, prev, r, event = drop
    top.annotate(
        _drop_text(start, prev, r, event),
        xy=(r.iteration, r.speed),
        xytext=(0.98, room + 0.04),
        textcoords="axes fraction",
        ha="right",
        va="bottom",
        fontsize="x-small",
        color="0.15",
        bbox=dict(boxstyle="round", facecolor="w", edgecolor="0.7", alpha=0.9),
        arrowprops=dict(arrowstyle="->", color="0.3", shrinkB=5),
    )


def _marker_key(margin: float) -> list:
    """The legend handles of the kinds of marker and the margin line."""
    return [
        Line2D(
            [], [], color="0.3", marker="o", linestyle="", markersize=3, label="feasible iterate"
        ),
        Line2D(
            [],
            [],
            color="0.3",
            marker="o",
            linestyle="",
            markersize=4.5,
            markerfacecolor="w",
            label="infeasible iterate: the next step restores the margin",
        ),
        Line2D(
            [],
            [],
            color="0.3",
            marker="D",
            linestyle="",
            markersize=7,
            markerfacecolor="none",
            label="the step reached a bound (clipped there)",
        ),
        Line2D(
            [],
            [],
            color="0.3",
            marker="x",
            linestyle="",
            label="rejected trial (foot strip): start stays, step halved",
        ),
        Line2D(
            [],
            [],
            color="C3",
            linestyle="--",
            linewidth=1.0,
            label=f"margin: floquet_max = {margin:g}",
        ),
    ]


def _label_axes(top, bottom) -> None:
    """The panels' labels, grids and integer iterations."""
    top.set_ylabel("speed [m/s]")
    bottom.set_ylabel("floquet_max")
    bottom.set_xlabel("iteration (one trial of each running start)")
    for a in (top, bottom):
        a.grid(True, alpha=0.3)
    bottom.xaxis.set_major_locator(MaxNLocator(integer=True))


def plot_optimisation_progress(result, path: str | Path, title: str | None = None) -> Path:
    """Speed (top) and floquet_max (bottom) of every start's accepted iterates against
    the iteration: feasible iterates filled, infeasible open (the next step restores
    the margin and can overshoot into the interior), iterates where the step reached a
    bound (:func:`~inerjax.plots.optimise.step_events`) as diamonds; the rejected
    trials (not iterates: the start stays where it was and its step is halved) as
    crosses in a strip at the foot of the speed panel; the fall of speed the markers do
    not explain annotated with its cause. The margin as a line and the best feasible
    speed dotted. Writes a PNG."""
    pb = result.problem
    fig = figure.new_figure((7.0, 7.4))
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    per_start, starts = _draw_starts(top, bottom, result)
    starts += _draw_best(top, result.best)
    bottom.axhline(pb.margin, color="C3", linestyle="--", linewidth=1.0)
    room = _make_room(top, len(result.per_start))
    _annotate_drop(top, pb, per_start, room)
    _label_axes(top, bottom)
    legend_below(fig, _columns(starts, _marker_key(pb.margin)))
    top.set_title(title or "Speed and floquet_max of the accepted iterates")
    fig.align_ylabels((top, bottom))
    return figure.save(fig, path)
