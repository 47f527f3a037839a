"""inerjax: differentiable simulation of a running robot with a spring-inerter leg
(Hanazawa, Takano and Yamakita). Public names are re-exported here.

inerjax does not switch JAX to float64 on import; call
``jax.config.update("jax_enable_x64", True)`` first (the ``inerjax`` command does).
"""

from inerjax.gait import Gait, find_gait, gait_gradients, solve_gait, status_name
from inerjax.hybrid import STATUS_NAMES, StepInfo, initial_state, step_map

# ``optimise`` stays the module's name (inerjax.optimise.optimise is the solver).
from inerjax.optimise import DesignProblem
from inerjax.params import Params, Settings, batch_params
from inerjax.simulate import (
    NOT_RUN,
    Rollout,
    StepTrajectory,
    rollout_trajectory,
    simulate,
    step_trajectory,
)
from inerjax.sweep import SweepSpec, load_sweep, run_sweep
from inerjax.translational import (
    PAPER_B1_SWEEP,
    PAPER_CONDITIONS,
    ConditionResult,
    TranslationalAnalysis,
    TranslationalCharacteristics,
    TranslationalParams,
    analyse_translational,
    b1_sweep,
    characteristics,
    closed_form,
    integrate_numerically,
    translational_params,
    validate_translational_params,
)

__all__ = [
    "DesignProblem",
    "Gait",
    "SweepSpec",
    "find_gait",
    "gait_gradients",
    "load_sweep",
    "run_sweep",
    "solve_gait",
    "status_name",
    "NOT_RUN",
    "PAPER_B1_SWEEP",
    "PAPER_CONDITIONS",
    "STATUS_NAMES",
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
