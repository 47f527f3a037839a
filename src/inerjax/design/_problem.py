"""The design problem: what is optimised and how a design is evaluated.

- :class:`DesignProblem`: maximise the gait's speed over a box of any float Params
  leaves (``variables``, default ``("K", "B")``; :data:`DEFAULT_RANGES` are their default
  ranges) subject to ``floquet_max <= margin`` and ``max_compression <= limit`` and,
  with ``max_gsn``, the gait sensitivity norm of a step down ``gsn_step_down <=
  max_gsn`` (a scalar, or one limit a start); its box coordinates (``x = (theta -
  lower) / span`` in ``[0, 1]^d``) and its normalised constraints ``g_i <= 0``.
- :func:`default_starts`: the given start (by default the base design's values) and a
  Halton set in the box.
- :class:`Probe` and :func:`model_probe`: a batch of designs evaluated by the gait
  engine, with the implicit derivatives of speed, floquet_max, max_compression and of the
  fixed point in the variables; any function of the same shape (:data:`ProbeFn`) can
  stand in.
- :class:`OptimiserSettings`: how the optimiser steps and when it rejects a trial.
- :func:`trial_verdict` and :func:`branch_test`: whether an evaluated design is a usable
  gait on the branch followed (``Result.ACCEPTED``) or why not; shared by the optimiser
  (``_gradient_projection``) and the branch map (``_maps``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from inerjax import gait
from inerjax.results import Result
from inerjax.robot import UNITS, Params, Settings, batch_params

from ._fields import (
    FieldError,
    check_max_gsn,
    check_range,
    check_variables,
    merged_ranges,
)

#: The outputs whose gradients the optimiser uses, in this order.
OBJECTIVE_OUTPUTS = ("speed", "floquet_max", "max_compression")

#: The inequality constraints ``g_i <= 0`` (names used in history.csv and result.json).
CONSTRAINTS = ("stability", "compression")

#: Normalisation of the constraints: 0.01 of floquet_max, 0.01 m of compression.
CONSTRAINT_SCALES = (0.01, 0.01)

#: The robustness constraint (``DesignProblem(max_gsn=...)``): its name, the output it
#: bounds (a fourth column of a Probe's values and jac) and its normalisation (1 m/m).
ROBUSTNESS = "robustness"
GSN_OUTPUT = "gsn_step_down"
GSN_SCALE = 1.0

#: The default variables.
VARIABLES = ("K", "B")


#: ``DesignProblem.constraints``'s default ``max_gsn``: the problem's own limit.
_OWN_LIMIT = object()


# -- the problem -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    """Maximise the gait's speed over the ``variables`` (float Params leaves, default
    ``("K", "B")``), each within its range, subject to ``floquet_max <= margin`` and
    ``max_compression <= max_compression`` [m]; every other Params field from ``base``.

    ``ranges`` maps a variable to its ``(min, max)`` in SI units (``params.UNITS``);
    a variable not in it gets its :data:`DEFAULT_RANGES` box. After construction
    ``variables`` is a tuple and ``ranges`` a dict in the variables' order. Validated: a ``ValueError`` names the variable at fault.

    ``max_gsn`` [m/m] (keyword): a third smooth constraint ``gsn_step_down <= max_gsn``
    (:func:`inerjax.gait.sensitivity_gradients` gives its implicit gradient); a
    scalar, or one limit a start (stored as a tuple; the optimiser's batch must then
    have that many starts: N epsilon-constraint problems as N starts of one run).
    ``min_step_down`` [m] (keyword): not a constraint but a verification of the result:
    the final best is the fastest feasible accepted iterate whose nonlinear step-down
    tolerance (:func:`inerjax.gait.tolerance`) reaches it
    (``_result.verify_step_down``)."""

    variables: tuple[str, ...] = VARIABLES
    ranges: Mapping[str, tuple[float, float]] | None = None
    margin: float = 0.99
    max_compression: float = 0.2
    # A factory, not Params() itself: building JAX arrays at import would initialise the
    # backend before a user can start jax.distributed (inerjax sweep --distributed).
    base: Params = dataclasses.field(default_factory=Params)
    settings: Settings = Settings()
    newton: gait.NewtonOptions = gait.NewtonOptions()
    max_gsn: float | tuple[float, ...] | None = dataclasses.field(default=None, kw_only=True)
    min_step_down: float | None = dataclasses.field(default=None, kw_only=True)

    def __post_init__(self):
        variables = check_variables(self.variables)
        boxes = merged_ranges(variables, self.ranges)
        ranges = {n: check_range(self.base, n, *boxes[n]) for n in variables}
        if not (0 < self.margin <= 1):
            raise FieldError(f"margin must be in (0, 1], got {self.margin:g}", "margin")
        if not (self.max_compression > 0 and math.isfinite(self.max_compression)):
            raise FieldError(
                f"max_compression must be > 0 m, got {self.max_compression:g}", "max_compression"
            )
        object.__setattr__(self, "variables", variables)
        object.__setattr__(self, "ranges", ranges)
        object.__setattr__(self, "max_gsn", check_max_gsn(self.max_gsn))
        if self.min_step_down is not None:
            value, top = float(self.min_step_down), gait.MAX_STEP_DOWN
            if not 0 < value <= top:
                raise FieldError(
                    f"min_step_down must be in (0, {top:g}] m, got {value!r}", "min_step_down"
                )
            object.__setattr__(self, "min_step_down", value)

    @property
    def constraint_names(self) -> tuple[str, ...]:
        """The smooth constraints: CONSTRAINTS, then ROBUSTNESS with ``max_gsn``."""
        return CONSTRAINTS + ((ROBUSTNESS,) if self.max_gsn is not None else ())

    @property
    def constraint_scales(self) -> tuple[float, ...]:
        return CONSTRAINT_SCALES + ((GSN_SCALE,) if self.max_gsn is not None else ())

    @property
    def outputs(self) -> tuple[str, ...]:
        """The probe's outputs: OBJECTIVE_OUTPUTS, then GSN_OUTPUT with ``max_gsn``."""
        return OBJECTIVE_OUTPUTS + ((GSN_OUTPUT,) if self.max_gsn is not None else ())

    @property
    def units(self) -> tuple[str, ...]:
        """The variables' units (``params.UNITS``)."""
        return tuple(UNITS[n] for n in self.variables)

    @property
    def lower(self) -> np.ndarray:
        return np.array([self.ranges[n][0] for n in self.variables])

    @property
    def upper(self) -> np.ndarray:
        return np.array([self.ranges[n][1] for n in self.variables])

    @property
    def span(self) -> np.ndarray:
        """The box's size; a fixed variable (min == max) gets span 1 and no steps."""
        span = self.upper - self.lower
        return np.where(span > 0, span, 1.0)

    @property
    def free(self) -> np.ndarray:
        return self.upper > self.lower

    def base_theta(self) -> np.ndarray:
        """The base design's values of the variables (d,)."""
        return np.array([float(getattr(self.base, n)) for n in self.variables])

    def params(self, theta) -> Params:
        """The designs ``theta`` (n, d) as a batch of Params (the rest from ``base``)."""
        theta = np.atleast_2d(np.asarray(theta, float))
        cols = {n: theta[:, j] for j, n in enumerate(self.variables)}
        return batch_params(self.base, **cols)

    def to_box(self, theta) -> np.ndarray:
        return (np.asarray(theta, float) - self.lower) / self.span

    def from_box(self, x) -> np.ndarray:
        return self.lower + np.asarray(x, float) * self.span

    def contains(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        return np.all((theta >= self.lower) & (theta <= self.upper), axis=-1)

    def check_inside(self, theta, what: str = "the start") -> None:
        """A ``ValueError`` naming the first variable of ``theta`` (d,) outside its range."""
        for name, value, unit in zip(self.variables, np.asarray(theta, float), self.units):
            lo, hi = self.ranges[name]
            if not lo <= value <= hi:
                raise FieldError(
                    f"{what}: {name} = {value:g} {unit} is outside its range "
                    f"[{lo:g}, {hi:g}] {unit}",
                    *((f"start:{name}",) if what == "the start" else ()),
                )

    def constraints(self, values, max_gsn: Any = _OWN_LIMIT) -> np.ndarray:
        """Normalised ``g_i`` (:attr:`constraint_names`) of the :attr:`outputs` values
        ``(..., 3 or 4)``: ``<= 0`` holds (the one definition of a feasible design's
        outputs). ``max_gsn`` is the problem's unless given (None: no GSN limit). With
        one limit a start, ``values`` must be ``(n_starts, 4)``, one row a start."""
        values = np.asarray(values, float)
        max_gsn = self.max_gsn if max_gsn is _OWN_LIMIT else max_gsn
        limits = np.array([self.margin, self.max_compression])
        g = (values[..., 1:3] - limits) / np.array(CONSTRAINT_SCALES)
        if max_gsn is None:
            return g
        limit = np.asarray(max_gsn, float)
        if limit.ndim and values.shape[:-1] != limit.shape:
            raise ValueError(
                f"max_gsn has one limit a start ({limit.size}); the values must be one "
                f"row a start, got shape {values.shape}"
            )
        return np.concatenate([g, ((values[..., 3] - limit) / GSN_SCALE)[..., None]], -1)


def feasible(problem: DesignProblem, status, values) -> np.ndarray:
    """Which designs are feasible: a converged gait, stable with the margin, the
    compression within its limit and, with one scalar ``max_gsn`` and values (..., 4),
    the GSN within it (one limit a start is not checked here: the optimiser's rows are,
    with their start's limit).

    Args:
        problem: the design problem (its margin and limits).
        status: the gait status codes (...).
        values: the OBJECTIVE_OUTPUTS (..., 3) (speed [m/s], floquet_max, max_compression
            [m]), and GSN_OUTPUT [m/m] as a fourth column (..., 4).

    Returns:
        A bool array (...).
    """
    values = np.asarray(values, float)
    gsn = isinstance(problem.max_gsn, float) and values.shape[-1] > 3
    g = problem.constraints(values[..., : 4 if gsn else 3], problem.max_gsn if gsn else None)
    with np.errstate(invalid="ignore"):
        return (status == Result.CONVERGED) & np.all(g <= 0.0, axis=-1)


def primes(d: int) -> tuple[int, ...]:
    """The first ``d`` primes: the Halton bases of a ``d``-dimensional box."""
    out: list[int] = []
    k = 2
    while len(out) < d:
        if all(k % p for p in out):
            out.append(k)
        k += 1
    return tuple(out)


def halton(n: int, bases: Sequence[int] = (2, 3), skip: int = 1) -> np.ndarray:
    """The first ``n`` points (after ``skip``) of the Halton sequence.

    Args:
        n: how many points.
        bases: one base a dimension (distinct primes: :func:`primes`).
        skip: the points of the sequence left out first (index 0 is the origin).

    Returns:
        The points in ``[0, 1)^len(bases)``, shape (n, len(bases)).
    """

    def radical_inverse(i: int, b: int) -> float:
        f, r = 1.0, 0.0
        while i > 0:
            f /= b
            r += f * (i % b)
            i //= b
        return r

    points = [[radical_inverse(i, b) for b in bases] for i in range(skip, skip + n)]
    return np.array(points, float).reshape(n, len(bases))


def start_design(problem: DesignProblem, start=None) -> np.ndarray:
    """The start (d,): ``start`` (a mapping name -> value, or d values in the
    variables' order; missing names from ``problem.base``). ``ValueError`` for an unknown name or a value outside the box."""
    theta = dict(zip(problem.variables, problem.base_theta()))
    if start is not None:
        if not isinstance(start, Mapping):
            values = np.atleast_1d(np.asarray(start, float))
            if values.shape != (len(problem.variables),):
                raise ValueError(
                    f"a start has {len(problem.variables)} values "
                    f"{problem.variables}, got {values.shape}"
                )
            start = dict(zip(problem.variables, values))
        theta.update(start)
    unknown = [n for n in theta if n not in problem.variables]
    if unknown:
        raise ValueError(
            f"the start gives {unknown[0]}, which is not a variable {problem.variables}"
        )
    out = np.array([float(theta[n]) for n in problem.variables])
    problem.check_inside(out)
    return out


def default_starts(problem: DesignProblem, n: int, *, start=None) -> np.ndarray:
    """The start (:func:`start_design`: by default the base design's values) and
    ``n - 1`` points of the Halton sequence (bases 2, 3, 5, 7, ...: one a variable) in
    the box (a fixed variable at its value).

    Args:
        problem: the design problem (its variables and box).
        n: the number of starts, >= 1.
        start: the first start: a mapping name -> value, or d values in the variables'
            order [SI]; missing names from ``problem.base``.

    Returns:
        The starts, shape (n, d) [SI].

    Raises:
        ValueError: for ``n < 1``, or a ``start`` with an unknown name, the wrong number
            of values or a value outside the box.
    """
    if n < 1:
        raise ValueError(f"the number of starts must be >= 1, got {n}")
    first = start_design(problem, start)
    d = len(first)
    others = problem.from_box(halton(n - 1, primes(d)) * problem.free)
    return np.concatenate([first[None], others])[:n]


# -- probes: what the optimiser evaluates ---------------------------------------------


class Probe(NamedTuple):
    """One batch of evaluated designs, host-side (NumPy), SI units; ``d`` variables."""

    status: np.ndarray  # (n,) gait status code (Result.CONVERGED, ...)
    reason: list[str]  # (n,) readable status
    values: np.ndarray  # (n, 3) OBJECTIVE_OUTPUTS (n, 4): + GSN_OUTPUT with max_gsn
    jac: np.ndarray  # (n, 3 or 4, d) d values / d variables
    z: np.ndarray  # (n, 6) fixed point
    dz: np.ndarray  # (n, 6, d) d z* / d variables
    extra: dict[str, np.ndarray]  # step_length, step_time, iterations, residual ...


#: A probe function: (theta (n, d) [SI], guess (n, 6), fresh (n,)) -> Probe.
ProbeFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Probe]


def model_probe(problem: DesignProblem, batch_size: int = gait.DEFAULT_BATCH) -> ProbeFn:
    """The running model's probe: the gait engine (:func:`inerjax.gait.solve`, the one
    compiled program a set of names that every entry point shares) with the implicit
    derivatives of ``OBJECTIVE_OUTPUTS`` and of the fixed point in the problem's
    variables (the engine's ``names``).

    Args:
        problem: the design problem (its variables, base design, settings and
            ``max_gsn``: with it the GSN of each converged design too).
        batch_size: the designs a device a call (the default is the program every other
            caller uses).

    Returns:
        The :data:`ProbeFn`: ``probe(theta (n, d) [SI], guess (n, 6), fresh (n,))``
        gives the :class:`Probe` of the designs (SI units).
    """
    rows = [gait.DERIVATIVE_OUTPUTS.index(o) for o in OBJECTIVE_OUTPUTS]

    def probe(theta, guess, fresh) -> Probe:
        theta = np.atleast_2d(np.asarray(theta, float))
        sol = gait.solve(
            problem.params(theta),
            np.asarray(guess, float),
            np.asarray(fresh, bool),
            names=problem.variables,
            settings=problem.settings,
            options=problem.newton,
            batch=batch_size,
        )
        g = sol.gait
        status = np.asarray(g.status, int)
        values = np.stack([np.asarray(getattr(g, o), float) for o in OBJECTIVE_OUTPUTS], 1)
        jac = sol.doutputs[:, rows, :]
        if problem.max_gsn is not None:
            gsn, dgsn = gsn_columns(problem, theta, status, np.asarray(g.z, float), values[:, 1])
            values = np.concatenate([values, gsn[:, None]], 1)
            jac = np.concatenate([np.asarray(jac, float), dgsn[:, None, :]], 1)
        return Probe(
            status=status,
            reason=[gait.status_name(s, t) for s, t in zip(status, g.step_status)],
            values=values,
            jac=jac,
            z=np.asarray(g.z, float),
            dz=sol.dz,
            extra={
                "step_length": np.asarray(g.step_length, float),
                "step_time": np.asarray(g.step_time, float),
                "stance_time": np.asarray(g.stance_time, float),
                "flight_time": np.asarray(g.flight_time, float),
                "residual": np.asarray(g.residual, float),
                "newton_iterations": np.asarray(g.iterations, int),
                "fold_indicator": gait.fold_indicator(g.floquet),
            },
        )

    return probe


def probe_rows(probe: ProbeFn, theta, guess, fresh, rows) -> Probe:
    """``probe`` of the designs ``rows`` of ``theta`` (n, d) alone, as a Probe of all n:
    the others are not evaluated (status ``Result.NOT_RUN``, NaN numbers, -1 counts). A
    design's result does not depend on the others in its call, so the rows are those of
    the probe of all n, to the bit."""
    n, rows = len(theta), np.asarray(rows, int)
    pr = probe(theta[rows], guess[rows], fresh[rows])
    if rows.size == n:
        return pr

    def full(a):
        a = np.asarray(a)
        out = np.full((n,) + a.shape[1:], np.nan if a.dtype.kind == "f" else -1, a.dtype)
        out[rows] = a
        return out

    status = np.full(n, int(Result.NOT_RUN))
    status[rows] = pr.status
    reason = [Result.NOT_RUN.message] * n
    for k, i in enumerate(rows):
        reason[i] = pr.reason[k]
    arrays = (full(pr.values), full(pr.jac), full(pr.z), full(pr.dz))
    return Probe(status, reason, *arrays, {k: full(v) for k, v in pr.extra.items()})


def design_params(problem: DesignProblem, theta) -> Params:
    """One design ``theta`` (d,) [SI] as (unbatched) Params, the rest from ``base``."""
    return problem.base.replace(**{n: float(v) for n, v in zip(problem.variables, theta)})


def is_stable(floquet_max) -> np.ndarray:
    """The optimiser's test of a stable trial, ``floquet_max < 1`` (False where NaN): an
    unstable one is rejected, and its gait sensitivity norm is not evaluated."""
    return np.asarray(floquet_max, float) < 1.0


def gsn_columns(
    problem: DesignProblem, theta, status, z, floquet_max=None
) -> tuple[np.ndarray, np.ndarray]:
    """GSN_OUTPUT of each design (n,) and its implicit gradient (n, d) in the variables
    [SI], by :func:`inerjax.gait.sensitivity_gradients_batch` (the converged designs
    in one call, each its own call of one compiled program per variables and
    settings); NaN where the gait did not converge or the norm's status is not OK (inf
    where the gait is unstable). Given the engine's ``floquet_max`` (n,), a converged
    design with ``floquet_max >= 1`` (the optimiser's test of an unstable trial) is not
    evaluated: its norm diverges (inf, a NaN gradient), and an unstable trial is rejected
    whatever its norm (on the robust end most of the trials past the stability edge)."""
    theta = np.atleast_2d(np.asarray(theta, float))
    gsn = np.full(len(theta), np.nan)
    jac = np.full(theta.shape, np.nan)
    column = gait.DISTURBANCES.index("step_down")
    converged = np.asarray(status) == Result.CONVERGED
    if floquet_max is not None:
        unstable = converged & ~is_stable(floquet_max)  # NaN too: rejected as unstable
        gsn[unstable & ~np.isnan(np.asarray(floquet_max, float))] = np.inf
        converged &= ~unstable
    rows = np.flatnonzero(converged)
    if not rows.size:
        return gsn, jac
    designs = [design_params(problem, theta[i]) for i in rows]
    z = np.asarray(z, float)[rows]
    out = gait.sensitivity_gradients_batch(designs, z, problem.variables, problem.settings)
    for i, (sens, grads) in zip(rows, out):
        gsn[i] = float(sens.gsn[column])
        jac[i] = [float(grads[GSN_OUTPUT][n]) for n in problem.variables]
    return gsn, jac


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
    # A start stops at an edge of the usable designs (Result.AT_EDGE) when a trial
    # accepted after rejected ones moved less than this: the rejected trial before it, at
    # twice that step, lies within this of it (0.4 N/m of K, 6 mg of B by default).
    edge_tol: float = 1e-3
    # Every trial solved as find_gait solves it (the rollout of the paper's initial
    # state, then Newton) and kept only where that gait is the predicted one: the
    # iterates are then gaits a robot started in the paper's state runs into.
    reachable: bool = False


DEFAULT_SETTINGS = OptimiserSettings()


def branch_test(settings: OptimiserSettings) -> gait.BranchTest:
    """The continuation's same-branch test with the optimiser's tolerances."""
    return gait.BranchTest(settings.jump_tolerance, settings.floquet_tolerance)


class Verdict(NamedTuple):
    """A trial's verdict: its Result and the reason history.csv writes (the Result's
    message, with the failing step's or the branch test's detail)."""

    result: Result
    reason: str


def trial_verdict(probe: Probe, i: int, stable, finite, jump, why: str = "") -> Verdict:
    """``Result.ACCEPTED``, or why design ``i`` of ``probe`` is not a usable gait: its
    gait status (no gait, a failing step ...), ``UNSTABLE``, ``NO_GRADIENT`` or
    ``BRANCH_JUMP`` (with the branch test's reason ``why``), in that order of precedence."""
    if probe.status[i] != Result.CONVERGED:
        return Verdict(Result(int(probe.status[i])), probe.reason[i])
    if not stable:
        return Verdict(Result.UNSTABLE, Result.UNSTABLE.message)
    if not finite:
        return Verdict(Result.NO_GRADIENT, Result.NO_GRADIENT.message)
    if jump:
        jump_reason = Result.BRANCH_JUMP.message
        return Verdict(Result.BRANCH_JUMP, f"{jump_reason}: {why}" if why else jump_reason)
    return Verdict(Result.ACCEPTED, Result.ACCEPTED.message)
