"""Periodic gaits of the step map: the fixed-point solve and its implicit derivatives, the batched gait engine and its store of traced programs,
Floquet stability, continuation of gait branches, and robustness (gait sensitivity norms and step tolerances)."""

from inerjax.gait._batches import (
    THREADS,
    one_thread,
)
from inerjax.gait._continuation import (
    BranchTest,
    bifurcation_kind,
    dominant,
    fold_indicator,
    is_fold,
    locate_crossings,
    same_branch,
    walk,
)
from inerjax.gait._engine import (
    DEFAULT_BATCH,
    programs,
    solve,
)
from inerjax.gait._exported import (
    TRACED_PACKAGES,
)
from inerjax.gait._fixed_point import (
    DEFAULT_NAMES,
    DERIVATIVE_OUTPUTS,
    GAIT_OUTPUTS,
    Gait,
    NewtonOptions,
    status_name,
)
from inerjax.gait._gait import (
    GRADIENT_OUTPUTS,
    find_gait,
    gait_gradients,
    solve_gait,
)
from inerjax.gait._robustness import (
    DISTURBANCES,
    gait_sensitivity,
    prepare,
    report,
    sensitivity_gradients,
    sensitivity_gradients_batch,
)
from inerjax.gait._tolerance import (
    MAX_STEP_DOWN,
    TOLERANCE_KINDS,
    Rollouts,
    Tolerance,
    rollouts,
    tolerance,
)
from inerjax.gait._xla_cache import (
    enable_cache,
)

__all__ = [
    "BranchTest",
    "DEFAULT_BATCH",
    "DEFAULT_NAMES",
    "DERIVATIVE_OUTPUTS",
    "DISTURBANCES",
    "GAIT_OUTPUTS",
    "GRADIENT_OUTPUTS",
    "Gait",
    "MAX_STEP_DOWN",
    "NewtonOptions",
    "THREADS",
    "TOLERANCE_KINDS",
    "TRACED_PACKAGES",
    "bifurcation_kind",
    "dominant",
    "enable_cache",
    "find_gait",
    "fold_indicator",
    "gait_gradients",
    "gait_sensitivity",
    "is_fold",
    "locate_crossings",
    "one_thread",
    "prepare",
    "programs",
    "report",
    "rollouts",
    "Rollouts",
    "Tolerance",
    "same_branch",
    "sensitivity_gradients",
    "sensitivity_gradients_batch",
    "solve",
    "solve_gait",
    "status_name",
    "tolerance",
    "walk",
]
