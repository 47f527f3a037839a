"""inerjax: differentiable simulation of a running robot with a spring-inerter leg
(Hanazawa, Takano and Yamakita). The user-facing names are re-exported here; the
subpackages hold the rest:

- :mod:`inerjax.robot`: the model (parameters, dynamics, controllers, the step map,
  rollouts, Section IV's translational analysis);
- :mod:`inerjax.gait`: periodic gaits (the fixed point, the batched engine, Floquet
  stability, continuation, robustness);
- :mod:`inerjax.sweep`: K x B sweeps and the stability boundary;
- :mod:`inerjax.design`: the design problem, the optimiser, maps and the Pareto front;
- :mod:`inerjax.results`: the one vocabulary of outcomes (:class:`Result`: a code and a
  message each), from a step's status to an optimiser start's;
- :mod:`inerjax.runs`: run folders, kept calls and job estimates;
- :mod:`inerjax.cli` and :mod:`inerjax.plots`: the command line and the figures.

inerjax does not switch JAX to float64 on import; call
``jax.config.update("jax_enable_x64", True)`` first (the ``inerjax`` command does).
"""

from inerjax.design import DesignProblem
from inerjax.gait import Gait, find_gait, gait_gradients, solve_gait, status_name
from inerjax.results import Result
from inerjax.robot import (
    PAPER_B1_SWEEP,
    PAPER_CONDITIONS,
    ConditionResult,
    Params,
    Rollout,
    Settings,
    StepInfo,
    StepTrajectory,
    TranslationalAnalysis,
    TranslationalCharacteristics,
    TranslationalParams,
    analyse_translational,
    b1_sweep,
    batch_params,
    characteristics,
    closed_form,
    initial_state,
    integrate_numerically,
    rollout_trajectory,
    simulate,
    step_map,
    step_trajectory,
    translational_params,
    validate_translational_params,
)
from inerjax.sweep import SweepSpec, load_sweep, run_sweep

__all__ = [
    "DesignProblem",
    "Gait",
    "Result",
    "SweepSpec",
    "find_gait",
    "gait_gradients",
    "load_sweep",
    "run_sweep",
    "solve_gait",
    "status_name",
    "PAPER_B1_SWEEP",
    "PAPER_CONDITIONS",
    "ConditionResult",
    "Params",
    "Rollout",
    "Settings",
    "StepInfo",
    "StepTrajectory",
    "TranslationalAnalysis",
    "TranslationalCharacteristics",
    "TranslationalParams",
    "analyse_translational",
    "b1_sweep",
    "batch_params",
    "characteristics",
    "closed_form",
    "initial_state",
    "integrate_numerically",
    "rollout_trajectory",
    "simulate",
    "step_map",
    "step_trajectory",
    "translational_params",
    "validate_translational_params",
]
