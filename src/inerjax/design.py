"""The design problem of the leg's spring ``K`` and inerter ``B``: what is optimised and
how a design is evaluated.

- :class:`DesignProblem`: maximise the gait's speed over the box ``K_range x B_range``
  subject to ``floquet_max <= margin`` and ``max_compression <= limit``; its box
  coordinates (``x = (theta - lower) / span`` in ``[0, 1]^2``) and its normalised
  constraints ``g_i <= 0``.
- :func:`default_starts`: the given start and a Halton set in the box.
- :class:`Probe` and :func:`model_probe`: a batch of designs evaluated by the gait
  engine, with the implicit derivatives of speed, floquet_max, max_compression and of the
  fixed point in ``(K, B)``; any function of the same shape (:data:`ProbeFn`) can stand in.
- :class:`OptimiserSettings`: how the optimiser steps and when it rejects a trial.
- :func:`trial_verdict` and :func:`branch_test`: whether an evaluated design is a usable
  gait on the branch followed (``ACCEPTED``) or why not; shared by the optimiser
  (:mod:`inerjax.gradient_projection`) and the branch map (:mod:`inerjax.design_maps`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from inerjax import continuation, engine, gait
from inerjax.params import Params, Settings, batch_params

#: The outputs whose gradients the optimiser uses, in this order.
OBJECTIVE_OUTPUTS = ("speed", "floquet_max", "max_compression")

#: The inequality constraints ``g_i <= 0`` (names used in history.csv and result.json).
CONSTRAINTS = ("stability", "compression")

#: Normalisation of the constraints: 0.01 of floquet_max, 0.01 m of compression.
CONSTRAINT_SCALES = (0.01, 0.01)

VARIABLES = ("K", "B")

# Why a trial was rejected (or "accepted"), as written to history.csv.
ACCEPTED = "accepted"
UNSTABLE = "unstable (floquet_max >= 1)"
BRANCH_JUMP = "branch jump"
NO_GRADIENT = "gradient not finite"


# -- the problem -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    """Maximise the gait's speed over ``(K, B)`` in the box ``K_range x B_range``
    [N/m, kg] subject to ``floquet_max <= margin`` and ``max_compression <=
    max_compression`` [m]; every other Params field from ``base``. Validated."""

    K_range: tuple[float, float] = (1400.0, 1800.0)
    B_range: tuple[float, float] = (0.0, 0.006)
    margin: float = 0.99
    max_compression: float = 0.2
    # A factory, not Params() itself: building JAX arrays at import would initialise the
    # backend before a user can start jax.distributed (inerjax sweep --distributed).
    base: Params = dataclasses.field(default_factory=Params)
    settings: Settings = Settings()
    newton: gait.NewtonOptions = gait.NewtonOptions()

    def __post_init__(self):
        for name in ("K_range", "B_range"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"{name} must be finite with min <= max, got {lo:g} {hi:g}")
            object.__setattr__(self, name, (lo, hi))
        if self.K_range[0] <= 0:
            raise ValueError(f"K_range must be > 0 N/m, got {self.K_range[0]:g}")
        if self.B_range[0] < 0:
            raise ValueError(f"B_range must be >= 0 kg, got {self.B_range[0]:g}")
        if not (0 < self.margin <= 1):
            raise ValueError(f"margin must be in (0, 1], got {self.margin:g}")
        if not (self.max_compression > 0 and math.isfinite(self.max_compression)):
            raise ValueError(f"max_compression must be > 0 m, got {self.max_compression:g}")

    @property
    def lower(self) -> np.ndarray:
        return np.array([self.K_range[0], self.B_range[0]])

    @property
    def upper(self) -> np.ndarray:
        return np.array([self.K_range[1], self.B_range[1]])

    @property
    def span(self) -> np.ndarray:
        """The box's size; a fixed variable (min == max) gets span 1 and no steps."""
        span = self.upper - self.lower
        return np.where(span > 0, span, 1.0)

    @property
    def free(self) -> np.ndarray:
        return self.upper > self.lower

    def to_box(self, theta) -> np.ndarray:
        return (np.asarray(theta, float) - self.lower) / self.span

    def from_box(self, x) -> np.ndarray:
        return self.lower + np.asarray(x, float) * self.span

    def contains(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        return np.all((theta >= self.lower) & (theta <= self.upper), axis=-1)

    def constraints(self, values) -> np.ndarray:
        """Normalised ``g_i`` of OBJECTIVE_OUTPUTS values ``(..., 3)``: ``<= 0`` holds."""
        values = np.asarray(values, float)
        limits = np.array([self.margin, self.max_compression])
        return (values[..., 1:3] - limits) / np.array(CONSTRAINT_SCALES)


def feasible(problem: DesignProblem, status, values) -> np.ndarray:
    """Which designs are feasible: a converged gait, stable with the margin, the
    compression within its limit (``status`` (...), OBJECTIVE_OUTPUTS ``values`` (..., 3))."""
    with np.errstate(invalid="ignore"):
        return (
            (status == gait.CONVERGED)
            & (values[..., 1] <= problem.margin)
            & (values[..., 2] <= problem.max_compression)
        )


def halton(n: int, bases: tuple[int, int] = (2, 3), skip: int = 1) -> np.ndarray:
    """The first ``n`` points (after ``skip``) of the Halton sequence in ``[0, 1)^2``."""

    def radical_inverse(i: int, b: int) -> float:
        f, r = 1.0, 0.0
        while i > 0:
            f /= b
            r += f * (i % b)
            i //= b
        return r

    return np.array([[radical_inverse(i, b) for b in bases] for i in range(skip, skip + n)])


def default_starts(problem: DesignProblem, n: int, K0: float, B0: float) -> np.ndarray:
    """``(K0, B0)`` and ``n - 1`` Halton points inside the box, shape (n, 2) [N/m, kg]."""
    if n < 1:
        raise ValueError(f"the number of starts must be >= 1, got {n}")
    start = np.array([[K0, B0]], float)
    if not problem.contains(start[0]):
        raise ValueError(
            f"the start K0 = {K0:g} N/m, B0 = {B0:g} kg is outside K_range {problem.K_range} "
            f"x B_range {problem.B_range}"
        )
    # reshape: halton(0) is an empty (0,) array, which would not broadcast with free.
    others = problem.from_box(halton(n - 1).reshape(n - 1, 2) * problem.free)
    return np.concatenate([start, others])[:n]


# -- probes: what the optimiser evaluates ---------------------------------------------


class Probe(NamedTuple):
    """One batch of evaluated designs, host-side (NumPy), SI units."""

    status: np.ndarray  # (n,) gait status code (gait.CONVERGED, ...)
    reason: list[str]  # (n,) readable status
    values: np.ndarray  # (n, 3) OBJECTIVE_OUTPUTS
    jac: np.ndarray  # (n, 3, 2) d values / d (K, B)
    z: np.ndarray  # (n, 6) fixed point
    dz: np.ndarray  # (n, 6, 2) d z* / d (K, B)
    extra: dict[str, np.ndarray]  # step_length, step_time, iterations, residual ...


#: A probe function: (theta (n, 2) [N/m, kg], guess (n, 6), fresh (n,)) -> Probe.
ProbeFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Probe]


def model_probe(problem: DesignProblem, batch_size: int = engine.DEFAULT_BATCH) -> ProbeFn:
    """The running model's probe: the gait engine (:func:`inerjax.engine.solve`, the one
    compiled program that every entry point shares) with the implicit derivatives of
    ``OBJECTIVE_OUTPUTS`` and of the fixed point in (K, B), ``batch_size`` designs a
    device a call (the default is the program every other caller uses)."""
    rows = [engine.DERIVATIVE_OUTPUTS.index(o) for o in OBJECTIVE_OUTPUTS]

    def probe(theta, guess, fresh) -> Probe:
        theta = np.asarray(theta, float)
        p = batch_params(problem.base, K=theta[:, 0], B=theta[:, 1])
        sol = engine.solve(
            p,
            np.asarray(guess, float),
            np.asarray(fresh, bool),
            names=VARIABLES,
            settings=problem.settings,
            options=problem.newton,
            batch=batch_size,
        )
        g = sol.gait
        status = np.asarray(g.status, int)
        return Probe(
            status=status,
            reason=[gait.status_name(s, t) for s, t in zip(status, g.step_status)],
            values=np.stack([np.asarray(getattr(g, o), float) for o in OBJECTIVE_OUTPUTS], 1),
            jac=sol.doutputs[:, rows, :],
            z=np.asarray(g.z, float),
            dz=sol.dz,
            extra={
                "step_length": np.asarray(g.step_length, float),
                "step_time": np.asarray(g.step_time, float),
                "stance_time": np.asarray(g.stance_time, float),
                "flight_time": np.asarray(g.flight_time, float),
                "residual": np.asarray(g.residual, float),
                "newton_iterations": np.asarray(g.iterations, int),
                "fold_indicator": continuation.fold_indicator(g.floquet),
            },
        )

    return probe


# -- the optimiser's settings and its verdict on a trial ------------------------------


class OptimiserSettings(NamedTuple):
    """Settings of the constrained optimiser (lengths in box units: fractions of each
    range; constraints normalised, see ``CONSTRAINT_SCALES``)."""

    steps: int = 40  # trial evaluations per start after the start's own
    learning_rate: float = 0.05  # initial step of the optax transformation
    max_step: float = 0.25  # largest step of the default optimizer (Rprop)
    active_band: float = 1.0  # a constraint with g > -active_band is a candidate for the active set
    feasibility_offset: float = 1e-5  # restoration aims at g = -offset (1e-7 of floquet_max)
    max_halvings: int = 10  # consecutive rejected trials before a start stops
    jump_tolerance: float = 0.5  # max |z* - predicted z*| before a trial is a branch jump
    floquet_tolerance: float = 0.05  # max |floquet_max - predicted| before it is one too
    xtol: float = 1e-6  # a start has converged after ``patience`` steps below this
    patience: int = 3


DEFAULT_SETTINGS = OptimiserSettings()


def branch_test(settings: OptimiserSettings) -> continuation.BranchTest:
    """The continuation's same-branch test with the optimiser's tolerances."""
    return continuation.BranchTest(settings.jump_tolerance, settings.floquet_tolerance)


def trial_verdict(probe: Probe, i: int, stable, finite, jump, why: str = "") -> str:
    """``ACCEPTED``, or why design ``i`` of ``probe`` is not a usable gait: its status
    (no gait, a failing step ...), ``UNSTABLE``, ``NO_GRADIENT`` or ``BRANCH_JUMP`` (with
    the branch test's reason ``why``), in that order of precedence."""
    if probe.status[i] != gait.CONVERGED:
        return probe.reason[i]
    if not stable:
        return UNSTABLE
    if not finite:
        return NO_GRADIENT
    if jump:
        return f"{BRANCH_JUMP}: {why}" if why else BRANCH_JUMP
    return ACCEPTED
