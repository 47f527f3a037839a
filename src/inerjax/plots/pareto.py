"""The speed-robustness front (``inerjax pareto``): top speed against the gait
sensitivity norm of a step down or against the step-down tolerance."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from inerjax.design import fastest_within, in_front, is_verified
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
    title: str | None = None,
) -> Path:
    """The front's designs (``records`` of :func:`inerjax.design.pareto_front`: the
    verified ones, for "step-down" the non-dominated among them, joined; the others
    drawn hollow, grey where not verified), speed against
    ``robustness``, with the ``references`` (``paper_design``, ``fast_optimum``: their
    ``speed`` and robustness) marked, under ``title`` (default: the count of front
    designs). A front design on a bound of the box (``at_bounds``) is ringed, and the
    legend names the bounds with their counts (:func:`bound_counts`)."""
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
    bounded = [r for r in on if bound_counts([r])]
    if bounded:
        ax.plot([r[key] for r in bounded], [r["speed"] for r in bounded], "o", ms=11,
                mfc="none", color="k", label="at a bound of the box: " + bound_counts(bounded))  # fmt: skip
    marks = {
        "paper_design": ("s", "C3", "paper design"),
        "fast_optimum": ("*", "C1", "optimum"),
        "robust_end": ("D", "C2", "robust end (least GSN)"),
    }
    mark_references(ax, key, references, marks, 11)
    ax.set_title(title or f"the speed-robustness front: {len(on)} front designs", fontsize="medium")
    ax.set_xlabel(label)
    ax.set_ylabel("speed [m/s]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    return figure.save(fig, path)


def bound_counts(records: Sequence[Mapping[str, Any]]) -> str:
    """The box bounds the designs are on (``at_bounds``), each with how many: "B:upper
    (9), KP1:lower (2)"."""
    counts: dict[str, int] = {}
    for r in records:
        for bound in (r.get("at_bounds") or "").split():
            if bound != "none":
                counts[bound] = counts.get(bound, 0) + 1
    return ", ".join(f"{b} ({n})" for b, n in counts.items())


def mark_references(ax, key: str, references, marks, size: float) -> None:
    """The ``references`` that have a value of ``key``, each drawn as ``marks[name] =
    (marker, color, label)`` at (its ``key``, its speed)."""
    for name, (marker, color, text) in marks.items():
        ref = (references or {}).get(name)
        if ref is not None and ref.get(key) is not None:
            ax.plot(ref[key], ref["speed"], marker, color=color, ms=size, label=text, zorder=3)


def _staircase(records: Sequence[Mapping[str, Any]]) -> tuple[list[float], list[float]]:
    """The front as what it answers: at each GSN, the fastest verified design at most
    as sensitive (a step function of the GSN, through the designs that set it)."""
    xs, ys = [], []
    for g in sorted(r["gsn_step_down"] for r in records if is_verified(r)):
        v = fastest_within(records, g, verified_only=True)["speed"]
        if not ys or v > ys[-1]:
            xs.append(g)
            ys.append(v)
    return xs, ys


def plot_fronts(
    fronts: Mapping[str, Sequence[Mapping[str, Any]]],
    path: str | Path,
    references: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Several fronts (label -> records of :func:`inerjax.design.pareto_front` or a
    ``pareto.csv`` read back) side by side: speed against the GSN of a step down (left:
    each front's staircase, the fastest verified design at most as sensitive as each
    GSN) and against the step-down tolerance (right: the designs alone; a triangle is a
    design that survived every size checked, so its tolerance is at least that). A filled
    marker is a verified design (it re-solves to the same gait from the paper's initial
    state and passes the first step down), a hollow one a design that is not;
    ``references`` (``paper_design``, ``fast_optimum``) are marked on both panels."""
    fig = figure.new_figure((11.0, 4.6))
    axes = fig.subplots(1, 2, sharey=True)
    for k, (label, records) in enumerate(fronts.items()):
        color = f"C{k}"
        found = [r for r in records if r["found"]]
        xs, ys = _staircase(found)
        axes[0].plot(xs, ys, "-", color=color, drawstyle="steps-post", lw=1.2)
        for verified in (True, False):
            sel = [r for r in found if is_verified(r) == verified]
            style = dict(color=color, mfc=color if verified else "white", ls="none")
            text = f"{label}: {'verified' if verified else 'not verified'}"
            axes[0].plot([r["gsn_step_down"] for r in sel], [r["speed"] for r in sel], "o",
                         label=text if sel else None, **style)  # fmt: skip
            for censored, marker in ((False, "o"), (True, "^")):
                part = [r for r in sel if (r.get("step_down_first_failure") is None) == censored]
                x = [r["step_down_tolerance"] for r in part]
                axes[1].plot(x, [r["speed"] for r in part], marker, **style)
    axes[1].plot([], [], "^", color="0.3", mfc="white", ls="none",
                 label="survived every step down checked (at least)")  # fmt: skip
    marks = {
        "paper_design": ("s", "C3", "paper design"),
        "fast_optimum": ("*", "k", "K, B optimum"),
    }
    for ax, (key, _) in zip(axes, AXES.values()):
        mark_references(ax, key, references, marks, 10)
    titles = (
        "speed against the GSN: the fastest design at most this sensitive",
        "speed against the nonlinear step-down tolerance",
    )
    for ax, (_, label), title in zip(axes, AXES.values(), titles):
        ax.set_xlabel(label)
        ax.set_title(title, fontsize="medium")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("speed [m/s]")
    axes[0].legend(loc="lower right", fontsize="small")
    axes[1].legend(loc="best", fontsize="small")
    return figure.save(fig, path)
