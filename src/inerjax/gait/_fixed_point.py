"""The fixed point of one design, pure and traceable: Newton's method on the Poincare map
with exact Jacobians, the implicit tangents and the Floquet derivative. The gait engine
(``_engine``) batches and compiles these.

The Poincare section is just after the touch-down impact; its coordinates are the
step state ``z = [th1, th2, l1, th1dot, th2dot, l1dot]`` and the Poincare map ``P`` is
:func:`inerjax.robot.step_map`. A 1-periodic gait is a root of ``P(z) - z``.

**The solve** (:func:`solve_design`, pure, one design). Newton's method with the exact
Jacobian: every iteration is a map-only search from the last evaluation (the Newton step
with Armijo backtracking, then Broyden chord steps while they shrink ``|P(z) - z|``),
then one evaluation of ``(P, [P_z | P_theta])`` where the search ended: the map and its
``6 + n`` tangents in one forward pass (``n`` the differentiated ``Params`` leaves,
``theta``). Convergence is always decided by that evaluation, so its exact Jacobian
gives the Floquet multipliers and, with its ``theta`` columns, the implicit tangent
``dz*/dtheta = (I - P_z)^-1 P_theta`` at no extra cost. In the first iteration the
search is the default guess's rollout (``NewtonOptions.warmup_steps`` steps from the
paper's initial state) for the members marked ``fresh``: the rollout and the search are
one call site of the map, the evaluation the one call site of its Jacobian. (So this
warm-up is the one rollout that is not :func:`inerjax.robot.scan_steps`, the rollout
primitive of ``simulate`` and the tolerances: a second call site would put a second
copy of the step map's integrator into the engine's compiled program.) A member of
a ``vmap`` batch that has converged or failed is frozen and reports its own status.

The derivative of ``floquet_max`` is ``_floquet``'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

from inerjax import robot
from inerjax.results import Result
from inerjax.robot import PAPER_VALUES, PARAM_FIELDS, Params, Settings, follow

#: Step outputs that a gait reports and differentiates, in this order.
GAIT_OUTPUTS = (
    "speed",
    "step_length",
    "step_time",
    "stance_time",
    "flight_time",
    "max_compression",
)

#: Rows of ``Solution.doutputs``: the step outputs, then floquet_max.
DERIVATIVE_OUTPUTS = (*GAIT_OUTPUTS, "floquet_max")

#: The Params leaves the shared program differentiates.
DEFAULT_NAMES = ("K", "B")


class NewtonOptions(NamedTuple):
    """Settings of the fixed-point solve (static)."""

    tol: float = 1e-10  # converged when max |P(z) - z| <= tol
    max_iterations: int = 40  # evaluations of (P, dP/dz)
    min_step: float = 1.0 / 1024  # smallest line-search fraction before "no gait"
    max_update: float = 1.0  # cap on max |dz| of a Newton update
    chord_steps: int = 8  # Broyden steps (map only) after each Newton step
    chord_contraction: float = 0.5  # a chord step must shrink |P(z) - z| by this factor
    chord_tol: float = 1e-13  # chord steps go on below tol, to here: cheap digits
    warmup_steps: int = 30  # simulated steps from the paper's initial state (default guess)


class Gait(NamedTuple):
    """A periodic gait (or why there is none), for one design or a batch.

    ``status`` is a :class:`~inerjax.results.Result` of the gait solve (``CONVERGED``,
    ``NOT_CONVERGED``, ``NO_GAIT``, ``STEP_FAILURE``, ``INVALID_PARAMETER``); for
    ``STEP_FAILURE`` the step's own reason is ``step_status`` (the step map's Result).
    Where the gait did not converge the numbers are NaN, and so are their gradients: "not available".
    Units: m/s, m, s, m; ``z`` as in :mod:`inerjax.robot`.
    """

    status: jax.Array
    step_status: jax.Array
    z: jax.Array
    residual: jax.Array
    iterations: jax.Array  # evaluations of (P, dP/dz)
    evaluations: jax.Array  # evaluations of P in all: iterations plus map-only ones
    speed: jax.Array
    step_length: jax.Array
    step_time: jax.Array
    stance_time: jax.Array
    flight_time: jax.Array
    max_compression: jax.Array
    floquet: jax.Array  # eigenvalues of dP/dz at z* (complex)
    floquet_max: jax.Array  # their largest modulus
    stable: jax.Array  # floquet_max < 1

    @property
    def converged(self) -> jax.Array:
        return self.status == Result.CONVERGED


def status_name(status, step_status=Result.OK) -> str:
    """A readable status, e.g. ``"converged"`` or ``"step failure: fall"``.

    Args:
        status: the solve's :class:`~inerjax.results.Result` code (an int or a 0-d array).
        step_status: the step map's code, named after a ``Result.STEP_FAILURE``.

    Returns:
        The status's message (``"unknown"`` for a code that is none).
    """
    name = Result.message_of(status)
    if int(status) == Result.STEP_FAILURE:
        name += ": " + Result.message_of(step_status)
    return name


def check_names(names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(names)
    unknown = [n for n in names if n not in PARAM_FIELDS]
    if unknown:
        raise ValueError(f"unknown Params field(s) {unknown}; choose from {PARAM_FIELDS}")
    if len(set(names)) != len(names):
        raise ValueError(f"Params fields listed twice: {names}")
    return names


def with_leaves(p: Params, names: Sequence[str], theta) -> Params:
    """``p`` with the leaves ``names`` replaced by the entries of ``theta`` (traceable)."""
    leaves = dict(zip(names, theta))
    return jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(p), [leaves.get(n, getattr(p, n)) for n in PARAM_FIELDS]
    )


def leaves_vector(p: Params, names, dtype) -> jax.Array:
    """The leaves ``names`` of ``p`` as one vector ``theta`` (n,) (traceable)."""
    return (
        jnp.stack([jnp.asarray(getattr(p, n), dtype) for n in names])
        if names
        else (jnp.zeros((0,), dtype))
    )


def _outputs(info: robot.StepInfo) -> jax.Array:
    return jnp.stack([getattr(info, name) for name in GAIT_OUTPUTS])


def valid_params(p: Params) -> jax.Array:
    """Whether the (possibly traced) leaves of ``p`` define the model: finite, positive
    masses, length, stiffness, inertia and gravity, ``|slope| < 0.5``, and an inertance
    that keeps the inertia matrix positive definite, ``B > -m1 m2 / (m1 + m2)``.
    Concrete values are held to the physical range by ``Params`` itself (``B >= 0``);
    a traced ``B`` may dip just below 0, as a central difference at ``B = 0`` does."""
    leaves = {n: jnp.asarray(getattr(p, n)) for n in PARAM_FIELDS}
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in leaves.values()]))
    for n in ("m1", "m2", "l0", "K", "I", "g"):
        ok &= jnp.all(leaves[n] > 0)
    m1, m2 = leaves["m1"], leaves["m2"]
    reduced = m1 * m2 / jnp.where(m1 + m2 > 0, m1 + m2, 1.0)
    return ok & jnp.all(leaves["B"] > -reduced) & jnp.all(jnp.abs(leaves["slope"]) < 0.5)


# -- evaluation of the map with its Jacobian -----------------------------------------


class _Eval(NamedTuple):
    r: jax.Array  # P(z) - z
    jac: jax.Array  # dP/dz (6, 6)
    jout: jax.Array  # d(GAIT_OUTPUTS)/dz (6 outputs, 6)
    jp: jax.Array  # dP/dtheta (6, n)
    joutp: jax.Array  # d(GAIT_OUTPUTS)/dtheta (6 outputs, n)
    info: robot.StepInfo


def evaluate(z, p: Params, names, settings: Settings) -> _Eval:
    """``P(z)`` and its derivatives in ``z`` and in the leaves ``names``: the map and
    its ``6 + n`` tangents in one forward pass (jacfwd with the value as aux)."""
    nz = z.shape[0]

    def f(x):
        z_next, info = robot.step_map(x[:nz], with_leaves(p, names, x[nz:]), settings)
        return (z_next, _outputs(info)), (z_next, info)

    x0 = jnp.concatenate([z, leaves_vector(p, names, z.dtype)])
    (jac, jout), (z_next, info) = jax.jacfwd(f, has_aux=True)(x0)
    return _Eval(z_next - z, jac[:, :nz], jout[:, :nz], jac[:, nz:], jout[:, nz:], info)


def _usable(ev: _Eval) -> jax.Array:
    return (
        (ev.info.status == Result.OK) & jnp.all(jnp.isfinite(ev.r)) & jnp.all(jnp.isfinite(ev.jac))
    )


def _minus_eye(jac: jax.Array) -> jax.Array:
    """``dP/dz - I``, the Jacobian of the residual ``P(z) - z``."""
    return jac - jnp.eye(jac.shape[0], dtype=jac.dtype)


def _newton_direction(a: jax.Array, r: jax.Array, max_update: float) -> jax.Array:
    """The step ``-a^-1 r``, scaled down to ``max |dz| <= max_update``."""
    dz = jnp.linalg.solve(a, -r)
    big = jnp.max(jnp.abs(dz))
    scale = jnp.where(big > max_update, max_update / jnp.where(big > 0, big, 1.0), 1.0)
    return dz * scale


# -- the map-only search (and the rollout) ---------------------------------------------


class _Search(NamedTuple):
    a: jax.Array  # the approximation of dP/dz - I in use
    z: jax.Array  # the last accepted point (in a rollout: the state reached)
    r: jax.Array  # P(z) - z there
    norm: jax.Array
    dz: jax.Array  # the direction of the next trial, z + frac * dz
    frac: jax.Array
    n: jax.Array  # map evaluations
    steps: jax.Array  # accepted steps
    trial_ok: jax.Array  # the last trial's map evaluation was usable
    trial_status: jax.Array  # its step status
    active: jax.Array


def _search(ev: _Eval, z0, dz0, p, settings: Settings, opts: NewtonOptions, active, rollout):
    """From ``z0``, where ``ev = (P, dP/dz)`` was evaluated, the steps that need only
    the map, a quarter of the cost of the map with its Jacobian:

    - the Newton step ``dz0``, globalised by backtracking (halving ``frac``) until
      ``|P(z) - z|`` shows the Armijo decrease, down to ``opts.min_step``;
    - then quasi-Newton (chord) steps that update the Jacobian by Broyden's rank-one
      rule. Each must shrink ``|P(z) - z|`` by ``opts.chord_contraction``; the search
      stops at the first that does not, after ``opts.chord_steps`` of them, or at
      ``opts.chord_tol``. It goes on below ``opts.tol`` to ``opts.chord_tol``
      (round-off): the fixed point's error is the residual over ``1 - |lambda|``, 30
      times it for a multiplier of 0.97, and those digits cost a map evaluation each.

    With ``rollout`` (the first iteration of a ``fresh`` member) the same loop instead
    iterates the map from ``z0`` for ``opts.warmup_steps`` steps, keeping the last
    state whose step succeeded: the default guess, through the same call site.

    Keeping the line search's trials map-only matters in a ``vmap`` batch, whose loops
    run as long as their slowest member: one design's backtracking then costs map
    evaluations, not evaluations of the Jacobian for the whole batch."""
    const = lambda x: follow(x, z0)
    state = _Search(
        a=_minus_eye(ev.jac),
        z=z0,
        r=ev.r,
        norm=jnp.linalg.norm(ev.r),
        dz=dz0,
        frac=const(jnp.ones((), z0.dtype)),
        n=const(jnp.zeros((), jnp.int32)),
        steps=const(jnp.zeros((), jnp.int32)),
        trial_ok=const(jnp.ones((), bool)),
        trial_status=const(jnp.zeros((), jnp.int32)),
        active=const(active & (~rollout | (opts.warmup_steps > 0))),
    )

    def body(c: _Search):
        step = c.frac * c.dz
        z_try = jnp.where(rollout, c.z, c.z + step)
        z_next, info = robot.step_map(z_try, p, settings)
        r = z_next - z_try
        norm = jnp.linalg.norm(r)
        ok = (info.status == Result.OK) & jnp.all(jnp.isfinite(r))
        newton = c.steps == 0  # still on the Newton direction of the fresh Jacobian
        bound = jnp.where(newton, 1.0 - 1e-4 * c.frac, opts.chord_contraction)
        good = ~rollout & ok & (norm <= bound * c.norm)
        # Broyden's rank-one update of the Jacobian along the step just taken.
        a = c.a + jnp.outer(r - c.r - c.a @ step, step) / jnp.sum(step**2)
        a = jnp.where(good, a, c.a)
        dz = _newton_direction(a, r, opts.max_update)
        steps = c.steps + good
        converged = jnp.max(jnp.abs(r)) <= opts.chord_tol
        frac = jnp.where(good, 1.0, 0.5 * c.frac)
        go_on = jnp.where(
            good,
            ~converged & (steps <= opts.chord_steps) & jnp.all(jnp.isfinite(dz)),
            newton & (frac >= opts.min_step),  # backtrack the Newton step
        )
        # A rollout keeps the last state whose step succeeded and stops at a failure.
        go_on = jnp.where(rollout, ok & (c.n + 1 < opts.warmup_steps), go_on)
        z_new = jnp.where(rollout, jnp.where(ok, z_next, c.z), jnp.where(good, z_try, c.z))
        return _Search(
            a=a,
            z=z_new,
            r=jnp.where(good, r, c.r),
            norm=jnp.where(good, norm, c.norm),
            dz=jnp.where(good, dz, c.dz),
            frac=frac,
            n=c.n + 1,
            steps=steps,
            trial_ok=ok,
            trial_status=info.status.astype(jnp.int32),
            active=go_on,
        )

    return jax.lax.while_loop(lambda c: c.active, body, state)


# -- Newton's method -----------------------------------------------------------------


class _Newton(NamedTuple):
    z: jax.Array  # the point of the last evaluation
    ev: _Eval  # (P, [P_z | P_theta]) at z
    dz: jax.Array  # the Newton direction from there
    it: jax.Array
    evaluations: jax.Array
    done: jax.Array
    status: jax.Array
    step_status: jax.Array


def _eval_shapes(z0, p, names, settings) -> _Eval:
    # From the map alone: tracing its Jacobian for the shapes would double the tracing.
    info = jax.eval_shape(lambda z, p: robot.step_map(z, p, settings)[1], z0, p)
    n, k, m = z0.shape[0], len(names), len(GAIT_OUTPUTS)
    s = lambda *shape: jax.ShapeDtypeStruct(shape, z0.dtype)
    return _Eval(s(n), s(n, n), s(m, n), s(n, k), s(m, k), info)


def _newton(z0, p: Params, fresh, names, settings: Settings, opts: NewtonOptions) -> _Newton:
    # One call site of the map (the search, and the rollout) and one of the map with its
    # Jacobian (the evaluation) keep the compiled program small.
    const = lambda x: follow(x, z0)
    zeros = jax.tree_util.tree_map(
        lambda a: const(jnp.zeros(a.shape, a.dtype)), _eval_shapes(z0, p, names, settings)
    )
    state = _Newton(
        z=z0,
        ev=zeros,
        dz=const(jnp.zeros_like(z0)),
        it=const(jnp.zeros((), jnp.int32)),
        evaluations=const(jnp.zeros((), jnp.int32)),
        done=const(jnp.zeros((), bool)),
        status=const(jnp.full((), Result.RUNNING, jnp.int32)),
        step_status=const(jnp.zeros((), jnp.int32)),
    )

    def body(s: _Newton):
        first = s.it == 0
        search = _search(s.ev, s.z, s.dz, p, settings, opts, ~first | fresh, first)
        # The search from the last evaluation (not in the first iteration): exhausted
        # on failing steps, a step failure; on a residual that will not decrease, no gait.
        moved = first | (search.steps > 0)
        failed = ~moved & ~search.trial_ok
        stuck = ~moved & search.trial_ok
        stop = failed | stuck
        z = jnp.where(moved, search.z, s.z)
        ev = jax.lax.cond(stop, lambda: s.ev, lambda: evaluate(z, p, names, settings))
        ok = _usable(ev)
        converged = ~stop & ok & (jnp.max(jnp.abs(ev.r)) <= opts.tol)
        dz = _newton_direction(_minus_eye(ev.jac), ev.r, opts.max_update)
        bad_dir = ~stop & ok & ~converged & ~jnp.all(jnp.isfinite(dz))
        unusable = ~stop & ~ok  # the guess, or the search's end, cannot be evaluated
        it = s.it + jnp.where(stop, 0, 1)
        status = jnp.where(
            converged,
            Result.CONVERGED,
            jnp.where(
                failed | unusable,
                Result.STEP_FAILURE,
                jnp.where(
                    stuck | bad_dir,
                    Result.NO_GAIT,
                    jnp.where(it >= opts.max_iterations, Result.NOT_CONVERGED, Result.RUNNING),
                ),
            ),
        ).astype(jnp.int32)
        step_status = jnp.where(
            unusable, ev.info.status, jnp.where(failed, search.trial_status, s.step_status)
        )
        return _Newton(
            z=z,
            ev=ev,
            dz=dz,
            it=it,
            evaluations=s.evaluations + jnp.where(first, 0, search.n) + (~stop),
            done=status != Result.RUNNING,
            status=status,
            step_status=step_status.astype(jnp.int32),
        )

    return jax.lax.while_loop(lambda s: ~s.done, body, state)


# -- the gait, its implicit tangents and the Floquet derivative --------------------------


class DesignSolution(NamedTuple):
    """One design's gait with its Jacobian and implicit tangents (inside a program)."""

    gait: Gait
    jac: jax.Array  # P_z at z* (6, 6)
    dz: jax.Array  # dz*/dtheta (6, n)
    doutputs: jax.Array  # d(GAIT_OUTPUTS)/dtheta (6 outputs, n)


def implicit_tangents(jac, jp, jout, joutp):
    """``dz*/dtheta = (I - P_z)^-1 P_theta`` and the outputs' total derivatives
    ``d out/dz dz* + d out/dtheta`` at a fixed point."""
    eye = jnp.eye(jac.shape[0], dtype=jac.dtype)
    dz = jnp.linalg.solve(eye - jac, jp)
    return dz, jout @ dz + joutp


def _gait(sol: _Newton, ok) -> Gait:
    z, info, jac = sol.z, sol.ev.info, sol.ev.jac
    nan = jnp.asarray(jnp.nan, z.dtype)
    mask = lambda x: jnp.where(ok, x, nan)
    floquet = jnp.linalg.eigvals(jac)
    rho = mask(jnp.max(jnp.abs(floquet)))
    return Gait(
        status=sol.status,
        step_status=jnp.where(sol.status == Result.STEP_FAILURE, sol.step_status, Result.OK),
        z=mask(z),
        residual=jnp.max(jnp.abs(sol.ev.r)),
        iterations=sol.it,
        evaluations=sol.evaluations,
        **{name: mask(getattr(info, name)) for name in GAIT_OUTPUTS},
        floquet=jnp.where(ok, floquet, nan + 0j),
        floquet_max=rho,
        stable=ok & (rho < 1.0),
    )


def _paper_leaves(p: Params) -> Params:
    return jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(p), [PAPER_VALUES[n] for n in PARAM_FIELDS]
    )


def solve_design(
    p: Params,
    guess: jax.Array,
    fresh,
    names: tuple[str, ...] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
) -> DesignSolution:
    """The gait of one design from ``guess`` (or, where ``fresh``, from the rollout of
    the paper's initial state), with the implicit tangents in the leaves ``names``.
    Pure and un-jitted; no derivative passes through the iterations (the tangents come
    from the implicit rule). Invalid parameters (``valid_params``) give
    ``Result.INVALID_PARAMETER``."""
    p = jax.lax.stop_gradient(p)
    valid = valid_params(p)
    # An invalid member solves the paper's design instead (a bounded cost: NaN or a
    # negative mass could otherwise run every phase to its time-out) and reports
    # INVALID_PARAMETER.
    p = jax.tree_util.tree_map(
        lambda a, d: jnp.where(valid, a, jnp.asarray(d, a.dtype)), p, _paper_leaves(p)
    )
    z0 = jnp.where(fresh, robot.initial_state(guess.dtype), guess)
    sol = _newton(jax.lax.stop_gradient(z0), p, fresh, names, settings, options)
    sol = sol._replace(
        status=jnp.where(valid, sol.status, Result.INVALID_PARAMETER).astype(jnp.int32)
    )
    ok = sol.status == Result.CONVERGED
    nan = jnp.where(ok, 1.0, jnp.nan)  # "not available" where there is no gait
    dz, dout = implicit_tangents(sol.ev.jac, sol.ev.jp, sol.ev.jout, sol.ev.joutp)
    return DesignSolution(_gait(sol, ok), sol.ev.jac, dz * nan, dout * nan)


__all__ = [
    "DEFAULT_NAMES",
    "DERIVATIVE_OUTPUTS",
    "GAIT_OUTPUTS",
    "DesignSolution",
    "Gait",
    "NewtonOptions",
    "check_names",
    "evaluate",
    "implicit_tangents",
    "leaves_vector",
    "solve_design",
    "status_name",
    "valid_params",
    "with_leaves",
]
