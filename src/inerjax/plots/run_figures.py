"""The figures of the commands' run folders, each as ``{file name: drawer}`` (a drawer
takes the path to write): the library writes the folder (``RunFolder.write_with``) and
the command line hands it these, so that nothing below ``cli`` and ``plots`` draws."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from inerjax.plots.gait import plot_floquet, plot_gait_comparison, repeat_step
from inerjax.plots.optimise import plot_optimisation_paths
from inerjax.plots.progress import plot_optimisation_progress
from inerjax.plots.running import animate_steps, plot_step_trajectory

Drawers = dict[str, Callable[[Path], Any]]


def gait_figures(
    traj,
    params,
    g,
    names: tuple[str, str, str],
    titles: tuple[str, str, str],
    *,
    steps: int,
    margin: float | None,
    label: str,
) -> Drawers:
    """One periodic gait's three figures: one step from touch-down (``traj``, a
    :class:`inerjax.robot.StepTrajectory`), the stick figure over ``steps`` periodic
    steps, and the Floquet multipliers of ``g`` (a :class:`inerjax.gait.Gait`, drawn as
    ``label``, with the stability ``margin``), under ``names`` and ``titles`` in that
    order (``inerjax gait``'s and ``inerjax optimise``'s)."""
    trajectory, animation, floquet = names
    shown = repeat_step(traj, steps, float(g.step_time), float(g.step_length))
    return {
        trajectory: partial(
            plot_step_trajectory, traj, params, title=titles[0], xlabel="time since touch-down [s]"
        ),
        animation: partial(animate_steps, shown, params, title=titles[1]),
        floquet: partial(plot_floquet, {label: g.floquet}, margin=margin, title=titles[2]),
    }


def _design_label(name: str, dg) -> str:
    what = "optimum" if name == "optimum" else "paper design"
    return f"{what} (K = {float(dg.params.K):.6g} N/m, B = {float(dg.params.B) * 1e3:.4g} g)"


def optimisation_figures(out) -> Drawers:
    """The figures of an ``inerjax optimise`` run (``out``, an
    :class:`inerjax.design.OptimisationRun`): paths.png (where K and B are the first
    two variables), progress.png and, where the optimum's one-step trajectory was
    computed, its gait (``GAIT_FIGURES``) beside the paper design's."""
    from inerjax import design

    result, grid, branch = out.result, out.grid, out.branch
    drawers: Drawers = {}
    if design.draws_paths(result.problem):
        drawers["paths.png"] = lambda p: plot_optimisation_paths(
            result, p, branch=branch, grid=grid
        )
    drawers["progress.png"] = lambda p: plot_optimisation_progress(result, p)
    best = (out.gaits or {}).get("optimum")
    if best is None or best.trajectory is None:
        return drawers
    label, margin = _design_label("optimum", best), result.problem.margin
    names = design.GAIT_FIGURES[:3]
    titles = (
        f"Periodic gait of the {label}: one step",
        f"{label}: periodic gait",
        f"Floquet multipliers of the {label}",
    )
    drawers.update(
        gait_figures(
            best.trajectory,
            best.params,
            best.gait,
            names,
            titles,
            steps=design.ANIMATION_STEPS,
            margin=margin,
            label="optimum",
        )
    )
    shown = {
        _design_label(n, dg): (dg.trajectory, dg.gait.floquet)
        for n, dg in out.gaits.items()
        if dg.trajectory is not None
    }
    drawers[design.GAIT_FIGURES[3]] = partial(
        plot_gait_comparison,
        shown,
        margin=margin,
        l0=float(best.params.l0),
        title="The optimum's periodic gait beside the paper design's",
    )
    return drawers
