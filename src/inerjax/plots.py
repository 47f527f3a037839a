"""Figures, one function per figure of the paper, drawn without pyplot.

Each function builds a :class:`matplotlib.figure.Figure` and saves it through the Agg
canvas, so importing or calling this module never changes the user's matplotlib backend
or opens a window. Sections below are ordered like the paper.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from inerjax.translational import ConditionResult, TranslationalAnalysis

__all__ = [
    "animate_steps",
    "plot_speed",
    "plot_step_trajectory",
    "plot_translational_conditions",
    "plot_translational_sweep",
]

DPI = 150
_LINESTYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1)))


def _new_figure(size: tuple[float, float] = (6.4, 4.8)) -> Figure:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


# -- Section IV: translational motion (Figs 5 and 6) -----------------------------------------


def _condition_label(r: ConditionResult, with_params: bool) -> str:
    label = r.name
    if with_params:
        p = r.params
        shown = [
            f"$M_1$={float(p.M1):g} kg",
            f"$K_1$={float(p.K1):g} N/m",
            f"$B_1$={float(p.B1):g} kg",
        ]
        if float(p.D1) != 0.0:
            shown.append(f"$D_1$={float(p.D1):g} N s/m")
        label += f" ({', '.join(shown)})"
    return label + f", $T_n$ = {r.characteristics.period:.3f} s"


def _plot_translational(
    t,
    results: Sequence[ConditionResult],
    title: str,
    with_params: bool,
    legend_columns: int,
    path: str | Path,
) -> Path:
    fig = _new_figure()
    ax = fig.add_subplot()
    for i, r in enumerate(results):
        label = _condition_label(r, with_params)
        ax.plot(t, r.z, linestyle=_LINESTYLES[i % len(_LINESTYLES)], linewidth=1.6, label=label)
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    ax.set_xlim(float(t[0]), float(t[-1]))
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel("leg displacement $z$ [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    # Below the axes: inside, the legend would hide the troughs of the slow motions.
    fig.legend(loc="outside lower center", ncols=legend_columns, fontsize="small", frameon=False)
    return _save(fig, path)


def plot_translational_conditions(result: TranslationalAnalysis, path: str | Path) -> Path:
    """The paper's Fig. 5: z(t) of eq (27) for the Normal, Mass, Spring and Inerter
    conditions (and any others in ``result.conditions``). Writes a PNG at ``path``."""
    return _plot_translational(
        result.t,
        result.conditions,
        "Fig. 5: telescopic motion under four conditions, eq. (27)",
        True,
        1,
        path,
    )


def plot_translational_sweep(result: TranslationalAnalysis, path: str | Path) -> Path:
    """The paper's Fig. 6: z(t) for the inerter sweep in ``result.sweep`` (M1 = 5 kg,
    K1 = 1500 N/m): the period grows with B1, the amplitude does not. Writes a PNG."""
    return _plot_translational(
        result.t,
        result.sweep,
        "Fig. 6: effect of the inerter constant $B_1$ [N/(m/s$^2$)], eq. (27)",
        False,
        2,
        path,
    )


# -- Sections II-III and V: the running model -------------------------------------------------

_STANCE_SHADE = {"color": "0.88", "linewidth": 0}


def _flatten_steps(traj):
    """A stacked StepTrajectory (steps, samples, ...) as NumPy arrays over all samples."""
    t = np.asarray(traj.t)
    lead = t.shape[:-1] if t.ndim > 1 else ()
    n = int(np.prod(lead)) if lead else 1
    flat = lambda a: np.asarray(a).reshape((n * t.shape[-1],) + np.shape(a)[t.ndim :])
    return {
        "t": flat(traj.t),
        "q": flat(traj.q),
        "F_z": flat(traj.F_z),
        "hip_height": flat(traj.hip_height),
        "stance": flat(traj.stance),
        "intervals": _stance_intervals(t.reshape(n, -1), np.asarray(traj.stance).reshape(n, -1)),
    }


def _stance_intervals(t, stance) -> list[tuple[float, float]]:
    return [(float(ts[s][0]), float(ts[s][-1])) for ts, s in zip(t, stance) if s.any()]


def plot_step_trajectory(traj, params, path: str | Path, title: str | None = None) -> Path:
    """Leg angle, leg length, body angle, normal ground force and hip height against time
    for the steps of ``traj`` (a :class:`inerjax.simulate.StepTrajectory`, one step or
    stacked over steps), stance intervals shaded. Writes a PNG at ``path``."""
    d = _flatten_steps(traj)
    t, q = d["t"], d["q"]
    fig = _new_figure((7.0, 8.6))
    axes = fig.subplots(5, 1, sharex=True)
    panels = (
        (q[:, 0], r"leg angle $\theta_1$ [rad]"),
        (q[:, 2], r"leg length $l_1$ [m]"),
        (q[:, 1], r"body angle $\theta_2$ [rad]"),
        (d["F_z"], r"ground force $F_z$ [N]"),
        (d["hip_height"], "hip height [m]"),
    )
    for ax, (y, label) in zip(axes, panels):
        for a, b in d["intervals"]:
            ax.axvspan(a, b, **_STANCE_SHADE)
        ax.plot(t, y, color="C0", linewidth=1.3)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in (axes[0], axes[2], axes[3]):
        ax.axhline(0.0, color="0.5", linewidth=0.6)
    l0 = float(params.l0)
    axes[1].axhline(l0, color="C3", linestyle="--", linewidth=0.9)
    axes[-1].set_xlabel("time since the start of the run $t$ [s]")
    axes[-1].set_xlim(float(t[0]), float(t[-1]))
    handles = [
        Patch(facecolor=_STANCE_SHADE["color"], label="stance (foot on the ground)"),
        Line2D([], [], color="C3", linestyle="--", linewidth=0.9, label=f"$l_0$ = {l0:g} m"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize="small",
               frameon=False)  # fmt: skip
    if title:
        axes[0].set_title(title)
    fig.align_ylabels(axes)
    return _save(fig, path)


def plot_speed(
    speed, path: str | Path, reference: float | None = None, title: str | None = None
) -> Path:
    """Running speed per step against the step number (1-based) and, below, the change
    from one step to the next on a log scale, showing the convergence to the periodic
    gait. ``speed`` holds the OK steps; ``reference`` draws a horizontal line (e.g. the
    paper's 0.89 m/s). Writes a PNG at ``path``."""
    v = np.asarray(speed, float)
    k = np.arange(1, v.size + 1)
    fig = _new_figure((6.4, 5.6))
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    top.plot(k, v, marker="o", markersize=2.5, linewidth=1.0, label="speed of step $k$")
    if reference is not None:
        top.axhline(reference, color="C3", linestyle="--", linewidth=1.0,
                    label=f"paper, Section V: {reference:g} m/s")  # fmt: skip
    top.axhline(v[-1], color="0.4", linestyle=":", linewidth=1.0,
                label=f"step {v.size}: {v[-1]:.4f} m/s")  # fmt: skip
    top.set_ylabel("speed [m/s]")
    top.grid(True, alpha=0.3)
    top.legend(loc="best", fontsize="small")
    if title:
        top.set_title(title)
    if v.size > 1:
        change = np.abs(np.diff(v))
        bottom.semilogy(k[1:], np.where(change > 0, change, np.nan), marker="o", markersize=2.5,
                        linewidth=1.0, color="C2")  # fmt: skip
    bottom.set_ylabel(r"$|v_k - v_{k-1}|$ [m/s]")
    bottom.set_xlabel("step $k$")
    bottom.grid(True, which="both", alpha=0.3)
    bottom.set_xlim(0.5, max(v.size, 1) + 0.5)
    fig.align_ylabels((top, bottom))
    return _save(fig, path)


def _to_world(x, z, slope: float):
    """Slope-frame (x along the slope, downhill; z normal) to world (X, Z up)."""
    c, s = np.cos(slope), np.sin(slope)
    return x * c + z * s, -x * s + z * c


def animate_steps(
    traj,
    params,
    path: str | Path,
    frames: int | None = None,
    fps: int = 20,
    slow_motion: float = 2.0,
    dpi: int = 72,
) -> Path:
    """An animated GIF of the robot over the steps of ``traj`` (a stacked
    :class:`inerjax.simulate.StepTrajectory`): the ground along the slope (ticks every
    0.2 m), the foot, the leg, the hip and the flywheel body (a disc of radius
    sqrt(2 I / m2) with a spoke at the body angle th2), the camera following the hip.
    Played ``slow_motion`` times slower than real time, with ``frames`` frames (default:
    that duration at ``fps``, kept within 100-200). Drawn with matplotlib.animation's
    PillowWriter."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle

    d = _flatten_steps(traj)
    t, q = d["t"], d["q"]
    slope = float(params.slope)
    radius = float(np.sqrt(2.0 * float(params.I) / float(params.m2)))
    duration = float(t[-1] - t[0])
    if frames is None:
        frames = int(np.clip(round(duration * slow_motion * fps), 100, 200))
    tf = np.linspace(t[0], t[-1], frames)
    # Positions are continuous over the impacts, so interpolation across steps is safe.
    th1, th2, l1, x1, z1 = (np.interp(tf, t, q[:, i]) for i in range(5))
    stance = np.interp(tf, t, d["stance"].astype(float)) > 0.5
    origin = float(q[0, 3])  # drawn from the first foot point of the shown steps
    x1 = x1 - origin
    hx, hz = x1 + l1 * np.sin(th1), z1 + l1 * np.cos(th1)
    foot = _to_world(x1, z1, slope)
    hip = _to_world(hx, hz, slope)
    spoke = _to_world(hx + radius * np.sin(th2), hz + radius * np.cos(th2), slope)
    trail_x, trail_z = _hip_path(q)
    trail = _to_world(trail_x - origin, trail_z, slope)

    # A fixed layout: a layout engine would rerun on every frame.
    fig = Figure(figsize=(6.0, 3.55))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.88))
    ax.set_aspect("equal")
    ax.set_axis_off()
    xg = np.arange(np.floor(x1.min()) - 2.0, x1.max() + 2.0, 0.2)
    ax.plot(*_to_world(xg[[0, -1]], np.zeros(2), slope), color="0.25", linewidth=1.5)
    for xt in xg:
        ax.plot(*_to_world(np.array([xt, xt - 0.04]), np.array([0.0, -0.05]), slope),
                color="0.45", linewidth=0.8)  # fmt: skip
    ax.plot(*trail, color="C0", alpha=0.3, linewidth=0.8)
    (leg,) = ax.plot([], [], color="0.15", linewidth=2.2, solid_capstyle="round")
    (foot_dot,) = ax.plot([], [], "o", color="C3", markersize=5)
    body = Circle((0.0, 0.0), radius, facecolor="C0", edgecolor="0.15", linewidth=1.0)
    ax.add_patch(body)
    (spoke_line,) = ax.plot([], [], color="w", linewidth=2.0)
    label = ax.text(0.01, 0.97, "", transform=ax.transAxes, va="top", family="monospace",
                    fontsize="small")  # fmt: skip
    fig.suptitle(
        f"slope {slope:g} rad, K = {float(params.K):g} N/m, B = {float(params.B):g} kg"
        f"  ({slow_motion:g}x slow motion)",
        fontsize="medium",
    )
    half = 1.1
    tan = np.tan(slope)

    def draw(i):
        leg.set_data([foot[0][i], hip[0][i]], [foot[1][i], hip[1][i]])
        foot_dot.set_data([foot[0][i]], [foot[1][i]])
        body.center = (hip[0][i], hip[1][i])
        spoke_line.set_data([hip[0][i], spoke[0][i]], [hip[1][i], spoke[1][i]])
        phase = "stance" if stance[i] else "flight"
        label.set_text(f"t = {tf[i]:7.3f} s  {phase:<6}\nfoot x1 = {x1[i] + origin:6.2f} m")
        xc = hip[0][i]
        ax.set_xlim(xc - half, xc + half)
        ax.set_ylim(-tan * xc - 0.12, -tan * xc + 1.05)
        return leg, foot_dot, body, spoke_line, label

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps), dpi=dpi)
    return path


def _hip_path(q):
    return q[:, 3] + q[:, 2] * np.sin(q[:, 0]), q[:, 4] + q[:, 2] * np.cos(q[:, 0])


# -- Section V: sweeps over the inertance B and the spring constant K (Figs 7-15) --------------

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
_B_LABEL = "inerter constant $B$ [g]"
_GRAMS = 1e3  # sweep results are in kg; the B axis is drawn in g (B acts at gram scale)


def _boundary_value(row: dict, key: str) -> float:
    v = row.get(key, "")
    return float(v) if v not in ("", None) else float("nan")


def _sweep_segments(B, y, on, stable, b_star):
    """Pieces of one K line as (x, y, stable) runs: consecutive on-branch points, split
    at the stability boundary ``b_star`` (linear interpolation) where it falls between."""
    pieces = []
    for i in range(len(B) - 1):
        if not (on[i] and on[i + 1]):
            continue
        xa, xb, ya, yb = B[i], B[i + 1], y[i], y[i + 1]
        if np.isfinite(b_star) and xa < b_star < xb and stable[i] != stable[i + 1]:
            ys = ya + (yb - ya) * (b_star - xa) / (xb - xa)
            pieces.append(([xa, b_star], [ya, ys], bool(stable[i])))
            pieces.append(([b_star, xb], [ys, yb], bool(stable[i + 1])))
        else:
            pieces.append(([xa, xb], [ya, yb], bool(stable[i] and stable[i + 1])))
    return pieces


def _draw_sweep_line(ax, result, i: int, quantity: str, color, label: str,
                     mark_boundary: bool = True):  # fmt: skip
    B = np.asarray(result.B) * _GRAMS
    y = np.asarray(result.values[quantity][i], float)
    on = np.asarray(result.status[i] == "converged")
    stable = np.asarray(result.values["stable"][i], bool)
    row = result.boundary[i] if i < len(result.boundary) else {}
    b_star = _boundary_value(row, "B_boundary") * _GRAMS
    for xs, ys, st in _sweep_segments(B, y, on, stable, b_star):
        ax.plot(xs, ys, color=color, linestyle="-" if st else "--", linewidth=1.6)
    ax.plot(B[on & stable], y[on & stable], "o", color=color, markersize=3.2)
    ax.plot(B[on & ~stable], y[on & ~stable], "o", color=color, markersize=3.2,
            markerfacecolor="white")  # fmt: skip
    ax.plot([], [], color=color, linewidth=1.6, label=label)
    fold = str(row.get("boundary_kind", "")).startswith("fold")
    if on.any() and not on[-1] and not fold:
        last = np.flatnonzero(on)[-1]
        ax.plot(B[last], y[last], "x", color=color, markersize=8, markeredgewidth=2)
    if mark_boundary and np.isfinite(b_star) and on.any():
        # At the boundary itself boundary.csv holds the speed and the multiplier.
        yb = {
            "speed": _boundary_value(row, "speed_at_boundary"),
            "floquet_max": abs(complex(row.get("boundary_multiplier") or "nan")),
        }.get(quantity, float(np.interp(b_star, B[on], y[on])))
        ax.plot(b_star, yb, "*", color=color, markersize=12, markeredgecolor="k",
                markeredgewidth=0.6)  # fmt: skip


def _sweep_style_legend(ax, boundary: bool, ended: bool):
    handles = [
        Line2D([], [], color="0.3", linestyle="-", marker="o", markersize=3.2,
               label=r"stable ($|\lambda|_{\max} < 1$)"),
        Line2D([], [], color="0.3", linestyle="--", marker="o", markersize=3.2,
               markerfacecolor="white", label="unstable"),
    ]  # fmt: skip
    if boundary:
        handles.append(Line2D([], [], color="0.6", marker="*", linestyle="", markersize=11,
                              markeredgecolor="k",
                              label="stability boundary (boundary.csv; at a fold, the branch end)"))  # fmt: skip
    if ended:
        handles.append(Line2D([], [], color="0.3", marker="x", linestyle="", markersize=8,
                              markeredgewidth=2, label="last gait before the branch ends"))  # fmt: skip
    return handles


def plot_sweep_quantity(result, quantity: str, path: str | Path, title: str | None = None,
                        lines: Sequence[int] | None = None) -> Path:  # fmt: skip
    """``quantity`` (a sweep.csv column: speed, step_length, step_time, ...) against the
    inertance B, one curve per K, in the style of the paper's Figs 7-15: solid where
    the gait is stable, dashed where it is unstable, a star at the stability boundary
    (boundary.csv) and a cross at the last gait of a branch that ends. ``result`` is a
    :class:`inerjax.sweep.SweepResult`; ``lines`` picks K lines (default all). Writes
    a PNG."""
    fig = _new_figure()
    ax = fig.add_subplot()
    lines = range(len(result.K)) if lines is None else lines
    any_boundary = any_end = False
    for n, i in enumerate(lines):
        _draw_sweep_line(ax, result, i, quantity, f"C{n % 10}", f"$K$ = {result.K[i]:g} N/m")
        on = result.status[i] == "converged"
        fold = str(result.boundary[i].get("boundary_kind", "")).startswith("fold")
        any_end |= bool(on.any() and not on[-1] and not fold)
        any_boundary |= np.isfinite(_boundary_value(result.boundary[i], "B_boundary"))
    if quantity == "floquet_max":
        ax.axhline(1.0, color="C3", linewidth=0.9, linestyle=":")
    ax.set_xlabel(_B_LABEL)
    ax.set_ylabel(SWEEP_LABELS.get(quantity, quantity))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.legend(handles=_sweep_style_legend(ax, any_boundary, any_end), loc="outside lower center",
               ncols=2, fontsize="small", frameon=False)  # fmt: skip
    ax.set_title(title or f"{SWEEP_LABELS.get(quantity, quantity).split(' [')[0]} against $B$")
    return _save(fig, path)


def plot_sweep_floquet(result, path: str | Path, title: str | None = None) -> Path:
    """The largest Floquet multiplier modulus against B, one curve per K, with the
    line |lambda| = 1 and the boundaries marked. Writes a PNG."""
    return plot_sweep_quantity(
        result, "floquet_max", path,
        title or r"Stability: largest Floquet multiplier $|\lambda|_{\max}$ against $B$",
    )  # fmt: skip


def plot_sweep_map(result, path: str | Path, quantity: str = "speed",
                   title: str | None = None) -> Path:  # fmt: skip
    """A map of ``quantity`` over (B, K), blank where no gait of the branch exists,
    with the stability boundary (boundary.csv; squares at folds, stars at period
    doublings) and the branch ends (crosses) drawn on it, and the unstable gaits
    dotted. Writes a PNG."""
    K = np.asarray(result.K, float)
    order = np.argsort(K)
    K = K[order]
    B = np.asarray(result.B, float) * _GRAMS
    on = np.asarray(result.status == "converged")[order]
    v = np.where(on, np.asarray(result.values[quantity], float)[order], np.nan)
    unstable = on & ~np.asarray(result.values["stable"], bool)[order]
    fig = _new_figure((7.0, 5.0))
    ax = fig.add_subplot()
    mesh = ax.pcolormesh(B, K, np.ma.masked_invalid(v), shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=SWEEP_LABELS.get(quantity, quantity))
    bb, kk = np.meshgrid(B, K)
    ax.plot(bb[unstable], kk[unstable], ".", color="w", alpha=0.8, markersize=3)
    rows = [result.boundary[i] for i in order]
    b_star = np.array([_boundary_value(r, "B_boundary") for r in rows]) * _GRAMS
    kinds = [str(r.get("boundary_kind", "")) for r in rows]
    fold = np.array([k.startswith("fold") for k in kinds])
    flip = np.array([k.startswith("period") for k in kinds])
    other = np.isfinite(b_star) & ~fold & ~flip
    ax.plot(b_star, K, color="0.1", linewidth=1.2)
    ax.plot(b_star[fold], K[fold], "s", color="w", markeredgecolor="k", markersize=5,
            label="stability boundary: fold (multiplier +1)")  # fmt: skip
    ax.plot(b_star[flip], K[flip], "*", color="w", markeredgecolor="k", markersize=9,
            label="stability boundary: period doubling (-1)")  # fmt: skip
    if other.any():
        ax.plot(b_star[other], K[other], "D", color="w", markeredgecolor="k", markersize=5,
                label="stability boundary: other")  # fmt: skip
    end = np.array([_boundary_value(r, "branch_end_B") for r in rows]) * _GRAMS
    ends = np.isfinite(end) & ~fold
    if ends.any():
        ax.plot(end[ends], K[ends], "x", color="C3", markersize=7, markeredgewidth=2,
                label="branch end")  # fmt: skip
    handles, _ = ax.get_legend_handles_labels()
    if unstable.any():
        handles.append(Line2D([], [], marker=".", color="0.4", linestyle="", label="unstable gait"))
    ax.set_xlabel(_B_LABEL)
    ax.set_ylabel("spring constant $K$ [N/m]")
    ax.set_xlim(B[0] - 0.5 * (B[1] - B[0]) if B.size > 1 else B[0] - 0.5, None)
    ax.legend(handles=handles, loc="upper left", fontsize="x-small", framealpha=0.8)
    ax.set_title(title or f"{SWEEP_LABELS.get(quantity, quantity).split(' [')[0]} over ($B$, $K$)")
    return _save(fig, path)


#: The paper's Figs 7-15: (figure number, K [N/m], quantity).
PAPER_SWEEP_FIGURES = (
    (7, 1500.0, "speed"), (8, 1500.0, "step_length"), (9, 1500.0, "step_time"),
    (10, 1525.0, "speed"), (11, 1525.0, "step_length"), (12, 1525.0, "step_time"),
    (13, 1550.0, "speed"), (14, 1550.0, "step_length"), (15, 1550.0, "step_time"),
)  # fmt: skip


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
        result, quantity, path, title=f"Fig. {number}: {name} against $B$ with $K$ = {K:g} N/m",
        lines=[int(matches[0])],
    )  # fmt: skip


def plot_stability_boundary(result, path: str | Path, title: str | None = None) -> Path:
    """The stability boundary over (K, B) from boundary.csv: the B where each K line
    loses stability, marked by its kind (a fold of the branch: multiplier +1; a period
    doubling: -1), the stable region below it shaded, and the K lines without a branch
    crossed out. Writes a PNG."""
    K = np.asarray(result.K, float)
    order = np.argsort(K)
    K = K[order]
    rows = [result.boundary[i] for i in order]
    b_star = np.array([_boundary_value(r, "B_boundary") for r in rows]) * _GRAMS
    kinds = [str(r.get("boundary_kind", "")) for r in rows]
    fold = np.array([k.startswith("fold") for k in kinds])
    flip = np.array([k.startswith("period") for k in kinds])
    none = np.array([k.startswith("no branch") for k in kinds])
    inside = np.array([k == "none in the grid" for k in kinds])
    B_max = float(np.max(result.B)) * _GRAMS
    fig = _new_figure()
    ax = fig.add_subplot()
    top = np.where(np.isfinite(b_star), b_star, np.where(inside, B_max, np.nan))
    ax.fill_between(K, 0.0, top, color="C2", alpha=0.15, linewidth=0,
                    label="stable gaits of the branch")  # fmt: skip
    ax.plot(K, b_star, color="0.3", linewidth=1.0)
    ax.plot(K[fold], b_star[fold], "s", color="C0", label="fold (multiplier +1)")
    ax.plot(K[flip], b_star[flip], "*", color="C3", markersize=10,
            label="period doubling (multiplier -1)")  # fmt: skip
    other = np.isfinite(b_star) & ~fold & ~flip
    if other.any():
        ax.plot(K[other], b_star[other], "D", color="C4", label="other crossing")
    if inside.any():
        ax.plot(K[inside], np.full(inside.sum(), B_max), "^", color="C2",
                label="stable up to the grid's last B")  # fmt: skip
    if none.any():
        ax.plot(K[none], np.zeros(none.sum()), "x", color="k", markersize=8,
                markeredgewidth=2, label="no branch at B = 0")  # fmt: skip
    ax.set_xlabel("spring constant $K$ [N/m]")
    ax.set_ylabel("stability boundary " + _B_LABEL)
    ax.set_ylim(0.0, B_max * 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or "Stability boundary of the branch from the B = 0 gait")
    return _save(fig, path)


__all__ += [  # noqa: PLE0605
    "plot_stability_boundary",
    "PAPER_SWEEP_FIGURES",
    "plot_paper_sweep_figure",
    "plot_sweep_floquet",
    "plot_sweep_map",
    "plot_sweep_quantity",
]


# -- design optimisation ---------------------------------------------------------------------

_GRAMS = 1e3  # B is drawn in grams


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
    fig = _new_figure((7.0, 6.6))
    ax = fig.add_subplot()
    ax.set_facecolor("0.85")
    handles = []
    if branch is not None and np.any(np.isfinite(branch.speed)):
        KK, BB = np.meshgrid(branch.K, branch.B * _GRAMS, indexing="ij")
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
        KK, BB = np.meshgrid(grid.K, grid.B * _GRAMS, indexing="ij")
        f = grid.feasible
        ax.plot(KK[f], BB[f], ".", color="k", markersize=5)
        ax.plot(KK[~f], BB[~f], ".", color="0.55", markersize=3)
        handles.append(Line2D([], [], color="k", marker=".", linestyle="",
                              label="grid from the paper's initial state: feasible (grey: not)"))  # fmt: skip
        bf = grid.best_feasible()
        if bf is not None:
            ax.plot(bf[0], bf[1] * _GRAMS, "s", markerfacecolor="none", markeredgecolor="C3",
                    markersize=10, markeredgewidth=1.8)  # fmt: skip
            handles.append(Line2D([], [], color="C3", marker="s", linestyle="",
                                  markerfacecolor="none", markeredgewidth=1.8,
                                  label=f"best feasible grid point: {bf[2]:.3f} m/s"))  # fmt: skip
    for s in result.per_start:
        rows = [r for r in result.history if r.start == s.start]
        acc = [r for r in rows if r.accepted]
        rej = [r for r in rows if not r.accepted]
        color = _start_color(s.start)
        ax.plot(s.K0, s.B0 * _GRAMS, "o", markerfacecolor="none", markeredgecolor=color,
                markersize=9, markeredgewidth=1.6)  # fmt: skip
        if acc:
            ax.plot([r.K for r in acc], [r.B * _GRAMS for r in acc], "-o", color=color,
                    markersize=2.5, linewidth=1.2)  # fmt: skip
        if rej:
            ax.plot([r.K for r in rej], [r.B * _GRAMS for r in rej], "x", color=color,
                    markersize=6, markeredgewidth=1.4)  # fmt: skip
        handles.append(Line2D([], [], color=color, marker="o", markersize=3,
                              label=f"start {s.start} ({s.status}, {s.evaluations} evaluations)"))  # fmt: skip
    best = result.best
    if best is not None:
        ax.plot(best.K, best.B * _GRAMS, "*", color="gold", markeredgecolor="k", markersize=18)
        handles.append(Line2D([], [], color="gold", marker="*", markeredgecolor="k",
                              linestyle="", markersize=12,
                              label=f"optimum: {best.speed:.3f} m/s, K = {best.K:.1f} N/m, "
                              f"B = {best.B * _GRAMS:.2f} g"))  # fmt: skip
    handles += [
        Line2D([], [], color="0.3", marker="o", markerfacecolor="none", linestyle="",
               label="start"),
        Line2D([], [], color="0.3", marker="x", linestyle="", label="rejected trial"),
    ]  # fmt: skip
    pad_K = 0.02 * max(pb.K_range[1] - pb.K_range[0], 1.0)
    pad_B = 0.02 * max(pb.B_range[1] - pb.B_range[0], 1e-6) * _GRAMS
    ax.set_xlim(pb.K_range[0] - pad_K, pb.K_range[1] + pad_K)
    ax.set_ylim(pb.B_range[0] * _GRAMS - pad_B, pb.B_range[1] * _GRAMS + pad_B)
    ax.set_xlabel("spring constant $K$ [N/m]")
    ax.set_ylabel("inerter constant $B$ [g]")
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize="x-small",
               frameon=False)  # fmt: skip
    ax.set_title(title or "Design optimisation: paths over the speed map")
    return _save(fig, path)


def _start_color(i: int) -> str:
    # C3 (red) is kept for the grid's best point.
    return ("C0", "C1", "C2", "C9", "C4", "C5", "C6", "C8", "C7")[i % 9]


def plot_optimisation_progress(result, path: str | Path, title: str | None = None) -> Path:
    """Speed (top) and floquet_max (bottom) of every start's accepted iterates against
    the iteration, feasible iterates filled, infeasible open; the margin as a line and
    the best feasible speed dotted. Writes a PNG at ``path``."""
    pb = result.problem
    fig = _new_figure((6.4, 5.6))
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
    return _save(fig, path)


__all__ += ["plot_optimisation_paths", "plot_optimisation_progress"]  # noqa: PLE0605
