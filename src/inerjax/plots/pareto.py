"""The speed-robustness front (``inerjax pareto``): top speed against the gait
sensitivity norm of a step down or against the step-down tolerance."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from inerjax.fronts import in_front, is_verified
from inerjax.plots import figure

#: What the x axis shows for each robustness measure: the record's key and the label.
AXES = {
    "gsn": ("gsn_step_down", "gait sensitivity norm of a step down [m/m] (smaller: more robust)"),
    "step-down": ("step_down_tolerance", "step-down tolerance [m] (larger: more robust)"),
}


def plot_pareto_front(
    records: Sequence[Mapping[str, Any]],
    path: str | Path,
    robustness: str = "gsn",
    references: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """The front's designs (``records`` of :func:`inerjax.pareto.pareto_front`: the
    verified ones, for "step-down" the non-dominated among them, joined; the others
    drawn hollow, grey where not verified), speed against
    ``robustness``, with the ``references`` (``paper_design``, ``fast_optimum``: their
    ``speed`` and robustness) marked."""
    key, label = AXES[robustness]
    fig = figure.new_figure((6.4, 4.4))
    ax = fig.add_subplot()
    found = [r for r in records if r["found"] and r.get(key) is not None]
    on = sorted((r for r in found if in_front(r, robustness)), key=lambda r: r[key])
    ax.plot([r[key] for r in on], [r["speed"] for r in on], "o-", color="C0", label="front")
    for verified, text in ((False, "not verified"), (True, "dominated")):
        off = [r for r in found if r not in on and is_verified(r) == verified]
        if off:
            x, y = [r[key] for r in off], [r["speed"] for r in off]
            ax.plot(x, y, "o", mfc="none", color="C0" if verified else "C7", label=text)
    marks = {
        "paper_design": ("s", "C3", "paper design"),
        "fast_optimum": ("*", "C1", "optimum"),
        "robust_end": ("D", "C2", "robust end (least GSN)"),
    }
    mark_references(ax, key, references, marks, 11)
    ax.set_xlabel(label)
    ax.set_ylabel("speed [m/s]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return figure.save(fig, path)


def mark_references(ax, key: str, references, marks, size: float) -> None:
    """The ``references`` that have a value of ``key``, each drawn as ``marks[name] =
    (marker, color, label)`` at (its ``key``, its speed)."""
    for name, (marker, color, text) in marks.items():
        ref = (references or {}).get(name)
        if ref is not None and ref.get(key) is not None:
            ax.plot(ref[key], ref["speed"], marker, color=color, ms=size, label=text, zorder=3)


def plot_fronts(
    fronts: Mapping[str, Sequence[Mapping[str, Any]]],
    path: str | Path,
    references: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Several fronts (label -> records of :func:`inerjax.pareto.pareto_front` or a
    ``pareto.csv`` read back) side by side: speed against the GSN of a step down (left)
    and against the step-down tolerance (right). A filled marker is a design that
    re-solves to the same gait from the paper's initial state and passes the step-down
    test, a hollow one a design that does not; ``references`` (``paper_design``,
    ``fast_optimum``) are marked on both panels."""
    fig = figure.new_figure((10.0, 4.2))
    axes = fig.subplots(1, 2, sharey=True)
    for k, (label, records) in enumerate(fronts.items()):
        color = f"C{k}"
        found = sorted((r for r in records if r["found"]), key=lambda r: r["gsn_step_down"])
        for ax, (key, _) in zip(axes, AXES.values()):
            ax.plot([r[key] for r in found], [r["speed"] for r in found], "-", color=color)
            for verified in (True, False):
                sel = [r for r in found if is_verified(r) == verified]
                text = f"{label}: {'verified' if verified else 'not verified'}"
                ax.plot(
                    [r[key] for r in sel],
                    [r["speed"] for r in sel],
                    "o",
                    color=color,
                    mfc=color if verified else "white",
                    label=text if sel else None,
                )
    marks = {
        "paper_design": ("s", "C3", "paper design"),
        "fast_optimum": ("*", "k", "K, B optimum"),
    }
    for ax, (key, _) in zip(axes, AXES.values()):
        mark_references(ax, key, references, marks, 10)
    for ax, (_, label) in zip(axes, AXES.values()):
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("speed [m/s]")
    axes[1].legend(loc="best", fontsize="small")
    return figure.save(fig, path)
