"""Sections II-III and V: the running model: a step's time histories, the speed per
step, and the stick-figure animation (an 800 x 440 px GIF with a length scale)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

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


def plot_step_trajectory(
    traj, params, path: str | Path, title: str | None = None, xlabel: str | None = None
) -> Path:
    """Leg angle, leg length, body angle, normal ground force and hip height against time
    for the steps of ``traj`` (a :class:`inerjax.robot.StepTrajectory`, one step or
    stacked over steps), stance intervals shaded; ``xlabel`` names the time axis
    (default: the time since the start of the run). Writes a PNG at ``path``."""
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
    axes[-1].set_xlabel(xlabel or "time since the start of the run $t$ [s]")
    axes[-1].set_xlim(float(t[0]), float(t[-1]))
    handles = [
        Patch(facecolor=_STANCE_SHADE["color"], label="stance (foot on the ground)"),
        Line2D([], [], color="C3", linestyle="--", linewidth=0.9, label=f"$l_0$ = {l0:g} m"),
    ]
    fig.legend(
        handles=handles, loc="outside lower center", ncols=2, fontsize="small", frameon=False
    )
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
        top.axhline(
            reference,
            color="C3",
            linestyle="--",
            linewidth=1.0,
            label=f"paper, Section V: {reference:g} m/s",
        )
    top.axhline(
        v[-1], color="0.4", linestyle=":", linewidth=1.0, label=f"step {v.size}: {v[-1]:.4f} m/s"
    )
    top.set_ylabel("speed [m/s]")
    top.grid(True, alpha=0.3)
    top.legend(loc="upper right", fontsize="small")
    if title:
        top.set_title(title)
    if v.size > 20:  # the approach after the first steps' transient, zoomed in
        _zoom_speed(top, k, v, reference)
    if v.size > 1:
        change = np.abs(np.diff(v))
        bottom.semilogy(
            k[1:],
            np.where(change > 0, change, np.nan),
            marker="o",
            markersize=2.5,
            linewidth=1.0,
            color="C2",
        )
    bottom.set_ylabel(r"$|v_k - v_{k-1}|$ [m/s]")
    bottom.set_xlabel("step $k$")
    bottom.grid(True, which="both", alpha=0.3)
    bottom.set_xlim(0.5, max(v.size, 1) + 0.5)
    bottom.xaxis.set_major_locator(MaxNLocator(integer=True))  # steps are whole numbers
    fig.align_ylabels((top, bottom))
    return figure.save(fig, path)


def _zoom_speed(top, k, v, reference) -> None:
    """An inset of the speed from step 10 on, where the early transient (which sets
    the main panel's range) would hide the approach to the periodic gait."""
    first = 10
    ins = top.inset_axes((0.36, 0.3, 0.6, 0.4))
    ins.plot(k[first - 1 :], v[first - 1 :], marker="o", markersize=1.5, linewidth=0.8)
    values = list(v[first - 1 :])
    if reference is not None:
        ins.axhline(reference, color="C3", linestyle="--", linewidth=0.8)
        values.append(reference)
    ins.axhline(v[-1], color="0.4", linestyle=":", linewidth=0.8)
    low, high = min(values), max(values)
    pad = 0.05 * (high - low) if high > low else 0.01
    ins.set_ylim(low - pad, high + pad)
    ins.set_title(f"from step {first}", fontsize="x-small")
    ins.tick_params(labelsize="x-small")
    ins.grid(True, alpha=0.3)


def _to_world(x, z, slope: float):
    """Slope-frame (x along the slope, downhill; z normal) to world (X, Z up)."""
    c, s = np.cos(slope), np.sin(slope)
    return x * c + z * s, -x * s + z * c


#: The animation's size: 8 x 4.4 in at 100 dpi, 800 x 440 px.
_ANIMATION_SIZE, _ANIMATION_DPI = (8.0, 4.4), 100
#: The widest stretch of ground [m] shown with a fixed camera (wider: it follows the hip).
_FIXED_CAMERA_WIDTH = 4.0
#: The length scale bar [m].
_SCALE_BAR = 0.2


def _frame_plan(duration: float, frames: int | None, fps: float, slow_motion: float):
    """The number of frames (default: ``duration * slow_motion * fps``, kept within
    100-200), the delay between frames [ms] (a multiple of 10 ms, GIF's unit, at least
    20 ms) and the slow-motion factor that these give (the one reported)."""
    if frames is None:
        frames = int(np.clip(round(duration * slow_motion * fps), 100, 200))
    delay = max(20, 10 * round(100 * duration * slow_motion / frames))
    return frames, delay, frames * delay / 1e3 / max(duration, 1e-12)


def _robot_path(traj, tf, slope: float, radius: float) -> dict:
    """The drawn points at the frame times ``tf``: foot, hip and the flywheel's spoke
    (world coordinates [m], from the first foot point of the shown steps)."""
    d = _flatten_steps(traj)
    t, q = d["t"], d["q"]
    # Positions are continuous over the impacts, so interpolation across steps is safe.
    th1, th2, l1, x1, z1 = (np.interp(tf, t, q[:, i]) for i in range(5))
    origin = float(q[0, 3])
    x1 = x1 - origin
    hx, hz = x1 + l1 * np.sin(th1), z1 + l1 * np.cos(th1)
    trail_x, trail_z = _hip_path(q)
    return {
        "foot": _to_world(x1, z1, slope),
        "hip": _to_world(hx, hz, slope),
        "spoke": _to_world(hx + radius * np.sin(th2), hz + radius * np.cos(th2), slope),
        "trail": _to_world(trail_x - origin, trail_z, slope),
        "x1": x1 + origin,
        "stance": np.interp(tf, t, d["stance"].astype(float)) > 0.5,
    }


def _scene(ax, path: dict, slope: float):
    """The ground along the slope (ticks every 0.2 m), the hip's path and a length
    scale bar; the robot's artists (leg, foot, body disc, spoke, label), still empty."""
    from matplotlib.patches import Circle
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    x = path["foot"][0]
    xg = np.arange(np.floor(x.min()) - 3.0, x.max() + 3.0, 0.2)
    ax.plot(*_to_world(xg[[0, -1]], np.zeros(2), slope), color="0.25", linewidth=1.5)
    for xt in xg:
        ax.plot(
            *_to_world(np.array([xt, xt - 0.04]), np.array([0.0, -0.05]), slope),
            color="0.45",
            linewidth=0.8,
        )
    ax.plot(*path["trail"], color="C0", alpha=0.35, linewidth=0.9)
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            _SCALE_BAR,
            f"{_SCALE_BAR:g} m",
            loc="upper right",
            frameon=False,
            size_vertical=0.012,
            color="k",
            fontproperties={"size": 9},
        )
    )
    (leg,) = ax.plot([], [], color="0.15", linewidth=2.6, solid_capstyle="round")
    (foot,) = ax.plot([], [], "o", color="C3", markersize=6)
    body = Circle((0.0, 0.0), 1.0, facecolor="C0", edgecolor="0.15", linewidth=1.0)
    ax.add_patch(body)
    (spoke,) = ax.plot([], [], color="w", linewidth=2.2)
    label = ax.text(
        0.01, 0.97, "", transform=ax.transAxes, va="top", family="monospace", fontsize=9
    )
    return leg, foot, body, spoke, label


def _camera(hip_x, width: float):
    """The centre of the view per frame and the view's width [m]: fixed on the middle
    of the run when all of it (with 0.6 m either side) fits in
    :data:`_FIXED_CAMERA_WIDTH` (only the robot moves, so each GIF frame stores only
    what changed: a small file), else following the hip with ``width``."""
    lo, hi = float(hip_x.min()), float(hip_x.max())
    if hi - lo + 1.2 <= _FIXED_CAMERA_WIDTH:
        return np.full_like(hip_x, 0.5 * (lo + hi)), max(width, hi - lo + 1.2)
    return hip_x, width


def _palette(rgb: np.ndarray, colors: int = 64) -> np.ndarray:
    """A ``colors`` x 3 palette for the GIF from a frame (median cut), with the entry
    nearest to white made white (median cut averages the background with the
    anti-aliased edges: a grey tint otherwise)."""
    from PIL import Image

    image = Image.fromarray(rgb).quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    entries = np.asarray(image.getpalette()[: 3 * colors], int).reshape(-1, 3)
    entries[np.argmin(np.sum((255 - entries) ** 2, axis=1))] = 255
    return entries


def _indexed(rgb: np.ndarray, palette: np.ndarray):
    """The frame as a palette image, each colour mapped to its nearest palette entry
    (exactly: Pillow's own mapping is approximate, and tints the white background)."""
    from PIL import Image

    r, g, b = (rgb[..., c].astype(np.int32) for c in range(3))
    packed = (r << 16) | (g << 8) | b
    colours, inverse = np.unique(packed.ravel(), return_inverse=True)
    channels = np.stack([colours >> 16, (colours >> 8) & 255, colours & 255], axis=1)
    nearest = np.argmin(((channels[:, None, :] - palette[None]) ** 2).sum(axis=2), axis=1)
    image = Image.fromarray(nearest[inverse].reshape(rgb.shape[:2]).astype(np.uint8), "P")
    image.putpalette(palette.astype(np.uint8).ravel().tolist())
    return image


def _write_gif(fig, draw, frames: int, path: Path, delay_ms: int) -> None:
    """Draw every frame on the Agg canvas and write the GIF with one palette for all
    frames, taken from the first (no dithering: flat colours, so unchanged regions stay
    identical and compress to nothing)."""
    images, palette = [], None
    for i in range(frames):
        draw(i)
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        palette = _palette(rgb) if palette is None else palette
        images.append(_indexed(rgb, palette))
    images[0].save(
        path, format="GIF", save_all=True, append_images=images[1:], duration=delay_ms, loop=0
    )


def animate_steps(
    traj,
    params,
    path: str | Path,
    frames: int | None = None,
    fps: float = 20,
    slow_motion: float = 2.0,
    title: str | None = None,
) -> Path:
    """An animated GIF (800 x 440 px) of the robot over the steps of ``traj`` (a stacked
    :class:`inerjax.robot.StepTrajectory`): the ground along the slope (ticks every
    0.2 m), a 0.2 m scale bar, the hip's path, the foot, the leg, the hip and the
    flywheel body (a disc of radius sqrt(2 I / m2) with a spoke at the body angle th2).
    The camera is fixed when the run fits in 4 m of ground (it follows the hip
    otherwise). About ``slow_motion`` times slower than real time with ``frames`` frames
    (default: that duration at ``fps``, kept within 100-200); the title states the
    slow-motion factor the frames and GIF's 10 ms delays give. ``title`` replaces the
    first part of the title (default: the slope, K and B)."""
    t = _flatten_steps(traj)["t"]
    slope = float(params.slope)
    radius = float(np.sqrt(2.0 * float(params.I) / float(params.m2)))
    frames, delay, factor = _frame_plan(float(t[-1] - t[0]), frames, fps, slow_motion)
    tf = np.linspace(t[0], t[-1], frames)
    p = _robot_path(traj, tf, slope, radius)
    # A fixed layout: a layout engine would rerun on every frame.
    fig = Figure(figsize=_ANIMATION_SIZE, dpi=_ANIMATION_DPI)
    FigureCanvasAgg(fig)
    box = (0.01, 0.01, 0.98, 0.9)
    ax = fig.add_axes(box)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_axis_off()
    leg, foot, body, spoke, label = _scene(ax, p, slope)
    body.set_radius(radius)
    head = title or (
        f"slope {slope:g} rad, K = {float(params.K):g} N/m, B = {float(params.B):g} kg"
    )
    fig.suptitle(f"{head}  ({factor:.3g}x slow motion)", fontsize=10)
    centre, width = _camera(p["hip"][0], 2.6)
    height = width * (box[3] * _ANIMATION_SIZE[1]) / (box[2] * _ANIMATION_SIZE[0])
    tan = np.tan(slope)

    def draw(i):
        fx, fz, hx, hz = p["foot"][0][i], p["foot"][1][i], p["hip"][0][i], p["hip"][1][i]
        leg.set_data([fx, hx], [fz, hz])
        foot.set_data([fx], [fz])
        body.center = (hx, hz)
        spoke.set_data([hx, p["spoke"][0][i]], [hz, p["spoke"][1][i]])
        phase = "stance" if p["stance"][i] else "flight"
        label.set_text(f"t = {tf[i]:6.3f} s  {phase:<6}\nfoot x1 = {p['x1'][i]:6.2f} m")
        xc = centre[i]
        ax.set_xlim(xc - 0.5 * width, xc + 0.5 * width)
        ax.set_ylim(-tan * xc - 0.12, -tan * xc - 0.12 + height)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_gif(fig, draw, frames, path, delay)
    return path


def _hip_path(q):
    return q[:, 3] + q[:, 2] * np.sin(q[:, 0]), q[:, 4] + q[:, 2] * np.cos(q[:, 0])
