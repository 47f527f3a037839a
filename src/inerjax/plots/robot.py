"""The robot drawn with its coordinates: the model of :mod:`inerjax.robot` as a schematic
(the docs' model page)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.patches import Arc, Circle, Polygon

from inerjax.plots.figure import new_figure, save


def _rotate(points, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.asarray(points, float) @ np.array([[c, s], [-s, c]])


def _spring(start, end, offset, turns: int = 7, width: float = 0.025) -> np.ndarray:
    """A zigzag from ``start`` to ``end`` (2,), shifted sideways by ``offset``."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    normal = np.array([-axis[1], axis[0]]) / np.linalg.norm(axis)
    s = np.linspace(0.15, 0.85, 2 * turns + 1)
    side = np.zeros_like(s)
    side[1:-1:2], side[2:-1:2] = width, -width
    inner = start + np.outer(s, axis) + np.outer(side + offset, normal)
    ends = [start + offset * normal, end + offset * normal]
    return np.vstack([ends[0], inner, ends[1]])


def _along(angle: float) -> np.ndarray:
    """The unit vector at ``angle`` from the slope normal (slope frame)."""
    return np.array([np.sin(angle), np.cos(angle)])


def _ground_and_angles(ax, world, slope, foot, hip, th1, th2) -> None:
    """The ground, the horizontal and ``phi``; the slope normals at the foot and the
    hip, the angles ``th1`` and ``th2`` from them, and the body's line."""
    ground = world([[-0.4, 0.0], [0.8, 0.0]])
    ax.plot(*ground.T, color="0.3", lw=2)
    ax.plot([-0.4, 0.8], [0.0, 0.0], color="0.6", lw=0.8, ls=":")
    ax.add_patch(Arc(ground[0], 2.1, 2.1, theta1=-np.degrees(slope), theta2=0, color="0.4"))
    ax.text(ground[0, 0] + 1.07, ground[0, 1] - 0.055, r"$\phi$", fontsize=11, color="0.3")
    up = 90 - np.degrees(slope)  # the slope normal's direction in the figure [deg]
    for base, angle, length, r, colour, label in (
        (foot, th1, 0.78, 0.42, "C0", r"$\theta_1$"),
        (hip, th2, 0.36, 0.3, "C3", r"$\theta_2$"),
    ):
        normal = np.array([base, base + world(_along(0.0))[0] * length])
        ax.plot(*normal.T, color="0.5", lw=0.8, ls="--")
        ax.add_patch(Arc(base, r, r, theta1=up - np.degrees(angle), theta2=up, color=colour))
        where = base + world(_along(angle / 2))[0] * (r / 2 + 0.03)
        ax.text(*where, label, color=colour, fontsize=12, ha="center", va="bottom")
    body = np.array([hip, hip + world(_along(th2))[0] * 0.3])
    ax.plot(*body.T, color="C3", lw=2.5)


def _leg(ax, foot, hip) -> None:
    """The spring ``K`` and the inerter ``B`` side by side from the foot to the hip,
    and the leg length ``l1``."""
    u = (hip - foot) / np.linalg.norm(hip - foot)  # along the leg
    n = np.array([u[1], -u[0]])  # across it, toward +x
    w, dark = 0.035, dict(color="0.2", lw=1.4)
    for end in (foot + 0.06 * u, hip - 0.06 * u):
        ax.plot(*np.array([end - w * n, end + w * n]).T, **dark)
    ax.plot(*np.array([foot, foot + 0.06 * u]).T, **dark)
    ax.plot(*np.array([hip - 0.06 * u, hip]).T, **dark)
    spring = _spring(foot + 0.06 * u, hip - 0.06 * u, w, width=0.02)  # on the -n side
    ax.plot(*spring.T, color="C2", lw=1.4)
    a, b = foot + 0.06 * u + w * n, hip - 0.06 * u + w * n
    mid = (a + b) / 2
    ax.plot(*np.array([a, mid - 0.07 * u]).T, color="C1", lw=1.4)
    ax.plot(*np.array([mid + 0.07 * u, b]).T, color="C1", lw=1.4)
    corners = [(-0.07, -0.018), (0.07, -0.018), (0.07, 0.018), (-0.07, 0.018)]
    box = np.array([mid + i * u + j * n for i, j in corners])
    ax.add_patch(Polygon(box, closed=True, fill=False, color="C1", lw=1.4))
    ax.add_patch(Circle(mid, 0.014, fill=False, color="C1", lw=1.2))
    ax.text(*(mid + 0.05 * n), "$B$", color="C1", fontsize=12, va="center")
    ax.text(*(mid - 0.1 * n + 0.2 * u), "$K$", color="C2", fontsize=12, va="center", ha="right")
    arrow = dict(arrowstyle="<->", color="0.2", lw=0.8)
    ax.annotate("", xy=hip - 0.1 * n, xytext=foot - 0.1 * n, arrowprops=arrow)
    ax.text(*(foot + 0.75 * (hip - foot) - 0.15 * n), "$l_1$", fontsize=12, ha="center")


def _masses_and_axes(ax, world, foot, hip) -> None:
    ax.add_patch(Circle(hip, 0.07, color="C3", alpha=0.25))
    ax.add_patch(Circle(hip, 0.07, color="C3", fill=False, lw=1.5))
    ax.text(hip[0] + 0.09, hip[1] - 0.02, "$m_2$, $I$ (body, flywheel)", fontsize=10)
    ax.add_patch(Circle(foot, 0.022, color="0.15", zorder=3))
    ax.text(foot[0] + 0.03, foot[1] - 0.09, "$m_1$ (foot) at $(x_1, z_1)$", fontsize=10)
    origin = world([[-0.38, 0.0]])[0]
    for vec, label in (([0.2, 0.0], "$x$ (downhill)"), ([0.0, 0.2], "$z$")):
        end = origin + world(vec)[0]
        ax.annotate("", xy=end, xytext=origin, arrowprops=dict(arrowstyle="->", lw=1.2))
        ax.text(end[0] - 0.02, end[1] + 0.02, label, fontsize=10)


def plot_robot(path: str | Path, th1: float = 0.3, th2: float = 0.25, l1: float = 0.65,
               slope: float = 0.08) -> Path:  # fmt: skip
    """The robot of Fig. 2 in a stance posture, with the coordinates
    ``q = [th1, th2, l1, x1, z1]`` (``x`` along the slope, positive downhill; ``z`` along
    its normal; ``th1`` and ``th2`` from the slope normal, positive with the hip ahead of
    the foot), the slope ``phi`` (exaggerated), the foot mass ``m1``, the body ``m2, I``
    and the leg's spring ``K`` beside its inerter ``B``. Returns the path written."""
    fig = new_figure((6.4, 5.6))
    ax = fig.add_subplot()
    world = lambda p: _rotate(np.atleast_2d(p), -slope)  # the slope frame, turned down by phi
    foot = np.zeros(2)
    hip = world(l1 * _along(th1))[0]
    _ground_and_angles(ax, world, slope, foot, hip, th1, th2)
    _leg(ax, foot, hip)
    _masses_and_axes(ax, world, foot, hip)
    ax.set_aspect("equal")
    ax.set_xlim(-0.45, 0.85)
    ax.set_ylim(-0.15, 0.98)
    ax.axis("off")
    ax.set_title(
        "The robot (Fig. 2): $q = [\\theta_1, \\theta_2, l_1, x_1, z_1]$, "
        "angles from the slope normal (slope exaggerated)",
        fontsize=9,
    )
    return save(fig, path)
