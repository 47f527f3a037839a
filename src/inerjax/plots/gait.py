"""The periodic gait: its Floquet multipliers on the unit circle, a comparison of
gaits (one step of each, and their multipliers), and the gait repeated over several
steps for the animation."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from inerjax.plots import figure

_MARKERS = ("o", "s", "^", "D", "v", "P")
_STANCE_SHADE = {"alpha": 0.10, "linewidth": 0}


def repeat_step(traj, steps: int, step_time: float, step_length: float):
    """One step of a periodic gait (a :class:`inerjax.robot.StepTrajectory` of the
    step from the fixed point z*) as ``steps`` identical steps, stacked as
    :func:`inerjax.robot.rollout_trajectory` stacks them: step ``k`` (0-based) is
    shifted by ``k * step_time`` [s] in time and by ``k * step_length`` [m] in the foot
    position x1. Exact for a periodic gait, whose step from z* ends at z* (NumPy
    arrays; for figures)."""
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    k = np.arange(steps, dtype=float)
    tile = lambda a: np.repeat(np.asarray(a)[None], steps, axis=0)
    q = tile(traj.q)
    q[..., 3] += k[:, None] * step_length
    return traj._replace(
        t=tile(traj.t) + k[:, None] * step_time,
        q=q,
        qdot=tile(traj.qdot),
        F_z=tile(traj.F_z),
        hip_height=tile(traj.hip_height),
        stance=tile(traj.stance),
        status=tile(traj.status),
    )


def _as_sets(multipliers) -> dict[str, np.ndarray]:
    if isinstance(multipliers, Mapping):
        return {label: np.asarray(m, complex).ravel() for label, m in multipliers.items()}
    return {"gait": np.asarray(multipliers, complex).ravel()}


def _circles(ax, margin: float | None) -> None:
    phi = np.linspace(0.0, 2.0 * np.pi, 2001)
    ax.plot(
        np.cos(phi),
        np.sin(phi),
        color="k",
        linewidth=1.2,
        label=r"unit circle $|\lambda| = 1$: the stability boundary",
    )
    if margin is not None:
        ax.plot(
            margin * np.cos(phi),
            margin * np.sin(phi),
            color="C3",
            linestyle="--",
            linewidth=1.0,
            label=rf"margin $|\lambda| = {margin:g}$",
        )
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    ax.axvline(0.0, color="0.6", linewidth=0.6)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)


def _floquet_axes(plane, zoom, sets: dict[str, np.ndarray], margin: float | None) -> None:
    """The multipliers in the complex plane with the unit circle (and the margin
    circle), and ``zoom``: the same around the largest multipliers, near the circle."""
    for ax in (plane, zoom):
        _circles(ax, margin)
        for i, (label, lam) in enumerate(sets.items()):
            mods = ", ".join(f"{m:.4f}" for m in np.sort(np.abs(lam))[::-1])
            ax.plot(
                lam.real,
                lam.imag,
                _MARKERS[i % len(_MARKERS)],
                color=f"C{i}",
                markersize=7,
                markerfacecolor="none",
                markeredgewidth=1.6,
                label=rf"{label}: $|\lambda|$ = {mods}",
            )
        ax.set_xlabel(r"Re $\lambda$ [-]")
    plane.set_ylabel(r"Im $\lambda$ [-]")
    plane.set_xlim(-1.2, 1.2)
    plane.set_ylim(-1.2, 1.2)
    xc, yc, half = _zoom_window(sets)
    zoom.set_xlim(xc - half, xc + half)
    zoom.set_ylim(yc - half, yc + half)
    zoom.set_title("near the largest multipliers", fontsize="medium")
    plane.indicate_inset((xc - half, yc - half, 2 * half, 2 * half), zoom, edgecolor="0.4")


def _zoom_window(sets: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """Centre and half-width of a square around each gait's largest multiplier (the
    one with Im >= 0 of a complex pair) and the unit circle beside it."""
    tops = []
    for lam in sets.values():
        lam = lam[np.isfinite(lam)]
        if lam.size:
            top = lam[np.argmax(np.abs(lam) + 1e-9 * np.sign(lam.imag))]
            tops.append(top)
    if not tops:
        return 1.0, 0.0, 0.1
    tops = np.asarray(tops)
    rim = tops / np.abs(tops)  # the unit circle beside them
    pts = np.concatenate([tops, rim])
    xc, yc = float(np.mean(pts.real)), float(np.mean(pts.imag))
    spread = float(np.max(np.abs(pts - (xc + 1j * yc))))
    return xc, yc, max(0.02, 1.3 * spread)


def plot_floquet(
    multipliers, path: str | Path, margin: float | None = None, title: str | None = None
) -> Path:
    """The Floquet multipliers (eigenvalues of dP/dz at the fixed point, complex,
    dimensionless) in the complex plane with the unit circle, the stability boundary:
    the gait is stable when every multiplier is inside it. ``multipliers`` is one
    gait's array, or a mapping from a label to each gait's array (drawn together);
    ``margin`` draws the circle ``|lambda| = margin`` dashed (e.g. the optimiser's
    0.99). Beside the plane, a zoom on the largest multipliers and the circle; the
    legend lists each gait's moduli. Writes a PNG at ``path``."""
    sets = _as_sets(multipliers)
    fig = figure.new_figure((10.0, 5.9))
    plane, zoom = fig.subplots(1, 2, width_ratios=(1.5, 1.0))
    _floquet_axes(plane, zoom, sets, margin)
    handles, _ = plane.get_legend_handles_labels()
    fig.legend(handles=handles, loc="outside lower center", fontsize="small", frameon=False)
    fig.suptitle(title or "Floquet multipliers of the periodic gait")
    return figure.save(fig, path)


def _step_numbers(traj) -> dict[str, float]:
    """Step time, step length and speed of a one-step trajectory (SI units)."""
    t, x1 = np.asarray(traj.t), np.asarray(traj.q)[:, 3]
    step_time, step_length = float(t[-1] - t[0]), float(x1[-1] - x1[0])
    stance = np.asarray(traj.stance)
    return {
        "step_time": step_time,
        "step_length": step_length,
        "speed": step_length / step_time,
        "stance_time": float(t[stance][-1] - t[0]),
    }


_COMPARED = (
    (0, r"leg angle $\theta_1$ [rad]"),
    (2, r"leg length $l_1$ [m]"),
    (1, r"body angle $\theta_2$ [rad]"),
    ("F_z", r"ground force $F_z$ [N]"),
    ("hip_height", "hip height [m]"),
)


def _comparison_panels(axes, gaits: Mapping, l0: float | None) -> list:
    """One step of each gait against the time since its touch-down, overlaid; each
    gait's stance shaded in its colour. Returns the legend handles."""
    handles = []
    for i, (label, (traj, _)) in enumerate(gaits.items()):
        t = np.asarray(traj.t) - float(np.asarray(traj.t)[0])
        n = _step_numbers(traj)
        style = {"color": f"C{i}", "linestyle": figure.LINESTYLES[i % 6], "linewidth": 1.4}
        for ax, (key, _) in zip(axes, _COMPARED):
            y = np.asarray(traj.q)[:, key] if isinstance(key, int) else getattr(traj, key)
            ax.axvspan(0.0, n["stance_time"], color=f"C{i}", **_STANCE_SHADE)
            ax.plot(t, np.asarray(y), **style)
        handles.append(Line2D([], [], **style, label=f"{label}: one step"))
        handles.append(Patch(facecolor=f"C{i}", alpha=0.2, label=f"{label}: stance"))
    for ax, (_, ylabel) in zip(axes, _COMPARED):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    if l0 is not None:
        axes[1].axhline(l0, color="0.3", linestyle=":", linewidth=1.0)
        handles.append(Line2D([], [], color="0.3", linestyle=":", label=f"$l_0$ = {l0:g} m"))
    axes[-1].set_xlabel("time since touch-down [s]")
    return handles


def _summary_table(ax, gaits: Mapping) -> None:
    """Speed, step length, step time and the largest multiplier's modulus of each gait."""
    rows = []
    for label, (traj, floquet) in gaits.items():
        n = _step_numbers(traj)
        rho = float(np.max(np.abs(np.asarray(floquet))))
        # a long label ("optimum (K = ..., B = ...)") on two lines of its cell
        numbers = (n["speed"], n["step_length"], n["step_time"], rho)
        rows.append([label.replace(" (", "\n(", 1), *(f"{x:.4f}" for x in numbers)])
    ax.set_axis_off()
    columns = [
        "gait",
        "speed\n[m/s]",
        "step length\n[m]",
        "step time\n[s]",
        "largest\n" r"$|\lambda|$",
    ]
    table = ax.table(
        cellText=rows,
        colLabels=columns,
        loc="lower center",
        colWidths=[0.44, 0.14, 0.14, 0.14, 0.14],
        cellLoc="center",
    )
    table.auto_set_font_size(False)
    table.set_fontsize(8.5)
    table.scale(1.0, 2.2)
    for i in range(len(rows)):
        table[i + 1, 0].get_text().set_color(f"C{i}")


def plot_gait_comparison(
    gaits: Mapping,
    path: str | Path,
    margin: float | None = None,
    l0: float | None = None,
    title: str | None = None,
) -> Path:
    """Periodic gaits side by side: ``gaits`` maps a label (e.g. "paper design") to
    ``(trajectory, floquet)``, the :class:`inerjax.robot.StepTrajectory` of one step
    from the gait's fixed point and its Floquet multipliers. Left: leg angle, leg
    length, body angle, ground force and hip height over one step of each gait,
    against the time since touch-down, overlaid (``l0``: the rest length, drawn on the
    leg length). Right: every gait's multipliers on one unit circle (``margin``: the
    dashed circle) with a zoom on the largest, and a table of speed, step length, step
    time and the largest multiplier's modulus. Writes a PNG at ``path``."""
    fig = figure.new_figure((14.0, 8.6))
    left, right = fig.add_gridspec(1, 2, width_ratios=(1.2, 1.0))
    axes = left.subgridspec(5, 1).subplots(sharex=True)
    handles = _comparison_panels(axes, gaits, l0)
    # column-major: one column a gait (its step, its stance), then l0
    axes[0].legend(
        handles=handles,
        loc="lower left",
        bbox_to_anchor=(0.0, 1.02),
        ncols=3,
        fontsize="x-small",
        frameon=False,
    )
    fig.align_ylabels(axes)
    grid = right.subgridspec(2, 2, width_ratios=(1.5, 1.0), height_ratios=(1.6, 1.0))
    plane, zoom = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    _floquet_axes(plane, zoom, {label: f for label, (_, f) in gaits.items()}, margin)
    plane.set_title("Floquet multipliers")
    below = fig.add_subplot(grid[1, :])
    marks, _ = plane.get_legend_handles_labels()
    below.legend(handles=marks, loc="upper center", fontsize="x-small", frameon=False)
    _summary_table(below, gaits)
    fig.suptitle(title or "Periodic gaits compared: one step each")
    return figure.save(fig, path)
