"""inerjax: differentiable simulation of a running robot with a spring-inerter leg
(Hanazawa, Takano and Yamakita). Public names are re-exported here.

inerjax does not switch JAX to float64 on import; call
``jax.config.update("jax_enable_x64", True)`` first (the ``inerjax`` command does).
"""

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
    # Section IV: translational motion (translational.py)
    "PAPER_B1_SWEEP",
    "PAPER_CONDITIONS",
    "ConditionResult",
    "TranslationalAnalysis",
    "TranslationalCharacteristics",
    "TranslationalParams",
    "analyse_translational",
    "b1_sweep",
    "characteristics",
    "closed_form",
    "integrate_numerically",
    "translational_params",
    "validate_translational_params",
]
