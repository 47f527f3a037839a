"""Figures, one function per figure, drawn without pyplot.

Each function builds a :class:`matplotlib.figure.Figure` and saves it through the Agg
canvas (:mod:`inerjax.plots.figure`), so importing or calling this package never
changes the user's matplotlib backend or opens a window. One module a subject, ordered
like the paper: ``translational`` (Section IV), ``running`` (a step, the speed per step,
the animation), ``gait`` (the periodic gait and its Floquet multipliers), ``sweep``
(Section V's sweeps and the stability boundary), ``optimise`` and ``progress`` (design
optimisation), ``pareto`` (the speed-robustness fronts) and ``robot`` (the model's
schematic); ``run_figures`` hands each command's run-folder figures to the library as
``{file name: drawer}``.
"""

from __future__ import annotations

from inerjax.plots.figure import DPI
from inerjax.plots.gait import plot_floquet, plot_gait_comparison, repeat_step
from inerjax.plots.optimise import plot_optimisation_paths
from inerjax.plots.pareto import plot_fronts, plot_pareto_front
from inerjax.plots.progress import plot_optimisation_progress
from inerjax.plots.robot import plot_robot
from inerjax.plots.running import animate_steps, plot_speed, plot_step_trajectory
from inerjax.plots.sweep import (
    PAPER_SWEEP_FIGURES,
    SWEEP_LABELS,
    plot_paper_sweep_figure,
    plot_stability_boundary,
    plot_sweep_floquet,
    plot_sweep_map,
    plot_sweep_quantity,
)
from inerjax.plots.translational import (
    plot_translational_conditions,
    plot_translational_sweep,
)

__all__ = [
    "DPI",
    "PAPER_SWEEP_FIGURES",
    "SWEEP_LABELS",
    "animate_steps",
    "plot_floquet",
    "plot_fronts",
    "plot_gait_comparison",
    "plot_optimisation_paths",
    "plot_optimisation_progress",
    "plot_paper_sweep_figure",
    "plot_pareto_front",
    "plot_robot",
    "plot_speed",
    "plot_stability_boundary",
    "plot_step_trajectory",
    "plot_sweep_floquet",
    "plot_sweep_map",
    "plot_sweep_quantity",
    "plot_translational_conditions",
    "plot_translational_sweep",
    "repeat_step",
]
