"""Sections II-III and V: the running model: a step's time histories, the speed per
step, and the stick-figure animation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from inerjax.plots import figure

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
    fig = figure.new_figure((7.0, 8.6))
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
    return figure.save(fig, path)


def plot_speed(
    speed, path: str | Path, reference: float | None = None, title: str | None = None
) -> Path:
    """Running speed per step against the step number (1-based) and, below, the change
    from one step to the next on a log scale, showing the convergence to the periodic
    gait. ``speed`` holds the OK steps; ``reference`` draws a horizontal line (e.g. the
    paper's 0.89 m/s). Writes a PNG at ``path``."""
    v = np.asarray(speed, float)
    k = np.arange(1, v.size + 1)
    fig = figure.new_figure((6.4, 5.6))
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
    return figure.save(fig, path)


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
