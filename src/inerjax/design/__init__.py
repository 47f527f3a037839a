"""Design of the leg: the design problem, its constrained optimiser (gradient projection with an active set), the reference maps,
the speed-robustness (Pareto) front and the comparison of fronts."""

from inerjax.design._fields import (
    DEFAULT_RANGES,
    FieldError,
)
from inerjax.design._fronts import (
    compare,
    designs,
    fastest_within,
    front_seeds,
    in_front,
    is_verified,
    read_front,
)
from inerjax.design._gaits import (
    ANIMATION_STEPS,
    GAIT_FIGURES,
    PAPER_DESIGN,
)
from inerjax.design._gradient_projection import (
    final_result,
    finished,
    init,
    optimise,
    step,
)
from inerjax.design._maps import (
    GridResult,
    branch_map,
    grid_search,
)
from inerjax.design._optimise import (
    FIGURES,
    RUN_FILES,
    FiguresFn,
    OptimisationRun,
    draws_paths,
    reevaluate,
    run_optimisation,
)
from inerjax.design._pareto import (
    ROBUSTNESS_MEASURES,
    ParetoFront,
    pareto_front,
    summary,
)
from inerjax.design._problem import (
    CONSTRAINTS,
    VARIABLES,
    DesignProblem,
    OptimiserSettings,
    Probe,
    ProbeFn,
    default_starts,
    feasible,
    halton,
    model_probe,
)
from inerjax.design._result import (
    Iterate,
    OptimisationResult,
    StartResult,
    active_constraints,
    history_records,
    summarise,
)

__all__ = [
    "ANIMATION_STEPS",
    "CONSTRAINTS",
    "DEFAULT_RANGES",
    "DesignProblem",
    "FIGURES",
    "FieldError",
    "FiguresFn",
    "GAIT_FIGURES",
    "GridResult",
    "Iterate",
    "OptimisationResult",
    "OptimisationRun",
    "OptimiserSettings",
    "PAPER_DESIGN",
    "ParetoFront",
    "Probe",
    "ProbeFn",
    "ROBUSTNESS_MEASURES",
    "RUN_FILES",
    "StartResult",
    "VARIABLES",
    "active_constraints",
    "branch_map",
    "compare",
    "default_starts",
    "designs",
    "draws_paths",
    "fastest_within",
    "feasible",
    "final_result",
    "finished",
    "front_seeds",
    "grid_search",
    "halton",
    "history_records",
    "in_front",
    "init",
    "is_verified",
    "model_probe",
    "optimise",
    "pareto_front",
    "read_front",
    "reevaluate",
    "run_optimisation",
    "step",
    "summarise",
    "summary",
]
