"""The gait engine: the fixed-point solve, its implicit tangents and its Floquet
derivative, as one batched, compiled program that every entry point calls.

The Poincare section is just after the touch-down impact; its coordinates are the
step state ``z = [th1, th2, l1, th1dot, th2dot, l1dot]`` and the Poincare map ``P`` is
:func:`inerjax.hybrid.step_map`. A 1-periodic gait is a root of ``P(z) - z``.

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
one call site of the map, the evaluation the one call site of its Jacobian. A member of
a ``vmap`` batch that has converged or failed is frozen and reports its own status.

**The Floquet derivative** (:func:`floquet_derivative`): ``d|lam|`` of the dominant
multiplier, ``Re(conj(lam) w^T dA v / (w^T v)) / |lam|``, with ``dA`` the derivative
of ``P_z`` along the implicit tangent (forward over forward mode of the map, the only
second-order pass). It is a program of its own: the two programs are traced one after
the other and compiled in two threads at once.

**The host side** (:func:`solve`): any batch of designs (``Params`` with leaves of shape
``(n,)`` or scalars), padded to a fixed batch (``DEFAULT_BATCH`` designs a device, so
that every caller shares one compiled program), chunked and sharded over the local JAX
devices. The programs' traced form is kept on disk (:mod:`inerjax.exported`) and their
compiled form in JAX's persistent compilation cache when one is set (the ``inerjax``
command sets ``~/.cache/inerjax/jax``): a new process then neither traces nor compiles.
``find_gait``, ``gait_gradients``, ``inerjax gait``, ``sweep``, ``optimise``, the
notebooks and the benchmarks all go through :func:`solve`.
"""

from __future__ import annotations

import concurrent.futures
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from inerjax import exported, hybrid
from inerjax.integrate import follow
from inerjax.params import PAPER_VALUES, PARAM_FIELDS, Params, Settings, require_float64

CONVERGED, NOT_CONVERGED, NO_GAIT, STEP_FAILURE, INVALID = range(5)
GAIT_STATUS_NAMES = {
    CONVERGED: "converged",
    NOT_CONVERGED: "not converged",
    NO_GAIT: "no gait",
    STEP_FAILURE: "step failure",
    INVALID: "invalid parameter",
}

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

#: Designs a device per call of the shared program. On a CPU a vmapped solve costs
#: least a design at small batches (it runs as long as its slowest member; see the
#: benchmarks), and one size for every caller means one program to compile.
DEFAULT_BATCH = 4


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

    ``status`` is a code of ``GAIT_STATUS_NAMES``; for ``STEP_FAILURE`` the step's
    own reason is ``step_status`` (``hybrid.STATUS_NAMES``). Where the gait did not
    converge the numbers are NaN, and so are their gradients: "not available".
    Units: m/s, m, s, m; ``z`` as in :mod:`inerjax.hybrid`.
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
        return self.status == CONVERGED


def status_name(status, step_status=hybrid.OK) -> str:
    """A readable status, e.g. ``"converged"`` or ``"step failure: fall"``."""
    name = GAIT_STATUS_NAMES[int(status)]
    if int(status) == STEP_FAILURE:
        name += ": " + hybrid.STATUS_NAMES.get(int(step_status), "unknown")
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


def _theta(p: Params, names, dtype) -> jax.Array:
    return (
        jnp.stack([jnp.asarray(getattr(p, n), dtype) for n in names])
        if names
        else (jnp.zeros((0,), dtype))
    )


def _outputs(info: hybrid.StepInfo) -> jax.Array:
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
    info: hybrid.StepInfo


def evaluate(z, p: Params, names, settings: Settings) -> _Eval:
    """``P(z)`` and its derivatives in ``z`` and in the leaves ``names``: the map and
    its ``6 + n`` tangents in one forward pass (jacfwd with the value as aux)."""
    nz = z.shape[0]

    def f(x):
        z_next, info = hybrid.step_map(x[:nz], with_leaves(p, names, x[nz:]), settings)
        return (z_next, _outputs(info)), (z_next, info)

    x0 = jnp.concatenate([z, _theta(p, names, z.dtype)])
    (jac, jout), (z_next, info) = jax.jacfwd(f, has_aux=True)(x0)
    return _Eval(z_next - z, jac[:, :nz], jout[:, :nz], jac[:, nz:], jout[:, nz:], info)


def _usable(ev: _Eval) -> jax.Array:
    return (
        (ev.info.status == hybrid.OK) & jnp.all(jnp.isfinite(ev.r)) & jnp.all(jnp.isfinite(ev.jac))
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
    const = lambda x: follow(x, z0)  # noqa: E731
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
        z_next, info = hybrid.step_map(z_try, p, settings)
        r = z_next - z_try
        norm = jnp.linalg.norm(r)
        ok = (info.status == hybrid.OK) & jnp.all(jnp.isfinite(r))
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
    info = jax.eval_shape(lambda z, p: hybrid.step_map(z, p, settings)[1], z0, p)
    n, k, m = z0.shape[0], len(names), len(GAIT_OUTPUTS)
    s = lambda *shape: jax.ShapeDtypeStruct(shape, z0.dtype)  # noqa: E731
    return _Eval(s(n), s(n, n), s(m, n), s(n, k), s(m, k), info)


def _newton(z0, p: Params, fresh, names, settings: Settings, opts: NewtonOptions) -> _Newton:
    # One call site of the map (the search, and the rollout) and one of the map with its
    # Jacobian (the evaluation) keep the compiled program small.
    const = lambda x: follow(x, z0)  # noqa: E731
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
        status=const(jnp.full((), -1, jnp.int32)),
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
            CONVERGED,
            jnp.where(
                failed | unusable,
                STEP_FAILURE,
                jnp.where(
                    stuck | bad_dir,
                    NO_GAIT,
                    jnp.where(it >= opts.max_iterations, NOT_CONVERGED, -1),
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
            done=status >= 0,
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
    mask = lambda x: jnp.where(ok, x, nan)  # noqa: E731
    floquet = jnp.linalg.eigvals(jac)
    rho = mask(jnp.max(jnp.abs(floquet)))
    return Gait(
        status=sol.status,
        step_status=jnp.where(sol.status == STEP_FAILURE, sol.step_status, hybrid.OK),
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
    from the implicit rule). Invalid parameters (``valid_params``) give ``INVALID``."""
    p = jax.lax.stop_gradient(p)
    valid = valid_params(p)
    # An invalid member solves the paper's design instead (a bounded cost: NaN or a
    # negative mass could otherwise run every phase to its time-out) and reports INVALID.
    p = jax.tree_util.tree_map(
        lambda a, d: jnp.where(valid, a, jnp.asarray(d, a.dtype)), p, _paper_leaves(p)
    )
    z0 = jnp.where(fresh, hybrid.initial_state(guess.dtype), guess)
    sol = _newton(jax.lax.stop_gradient(z0), p, fresh, names, settings, options)
    sol = sol._replace(status=jnp.where(valid, sol.status, INVALID).astype(jnp.int32))
    ok = sol.status == CONVERGED
    nan = jnp.where(ok, 1.0, jnp.nan)  # "not available" where there is no gait
    dz, dout = implicit_tangents(sol.ev.jac, sol.ev.jp, sol.ev.jout, sol.ev.joutp)
    return DesignSolution(_gait(sol, ok), sol.ev.jac, dz * nan, dout * nan)


def floquet_derivative(z, jac, dz, p: Params, names, settings: Settings) -> jax.Array:
    """``d floquet_max / dtheta`` (n,) at the fixed point ``z`` (``jac = P_z`` there,
    ``dz`` the implicit tangent): the dominant eigenpair's first-order perturbation,
    ``d|lam| = Re(conj(lam) w^T dA v / (w^T v)) / |lam|``, with ``dA v`` the
    derivative of ``P_z v`` along each implicit tangent ``(dz_j, e_j)`` (forward over
    forward mode)."""
    nz = z.shape[0]
    theta0 = _theta(p, names, z.dtype)
    x0 = jnp.concatenate([z, theta0])

    def f(x):
        return hybrid.step_map(x[:nz], with_leaves(p, names, x[nz:]), settings)[0]

    # Dominant Floquet multiplier: right eigenvector v of A = P_z, left w (A^T w = lam w).
    lams, vs = jnp.linalg.eig(jac)
    k = jnp.argmax(jnp.abs(lams))
    lam, v = lams[k], vs[:, k]
    mus, ws = jnp.linalg.eig(jac.T)
    w = ws[:, jnp.argmin(jnp.abs(mus - lam))]
    basis = jnp.stack([v.real, v.imag])  # (2, 6)

    def a_times_basis(x):
        # A(x) [v.real, v.imag]: jvps of the map in z.
        jvp = lambda u: jax.jvp(lambda y: f(jnp.concatenate([y, x[nz:]])), (x[:nz],), (u,))[1]  # noqa: E731
        return jax.vmap(jvp)(basis)  # (2, 6)

    directions = jnp.concatenate([dz, jnp.eye(len(names), dtype=z.dtype)], axis=0).T
    dav = jax.vmap(lambda d: jax.jvp(a_times_basis, (x0,), (d,))[1])(directions)  # (n, 2, 6)
    dav = dav[:, 0] + 1j * dav[:, 1]
    dlam = (dav @ w) / (w @ v)
    return jnp.real(jnp.conj(lam) * dlam) / jnp.abs(lam)


# -- the two batched programs ----------------------------------------------------------

# Their arguments and results are flat tuples of arrays with a leading batch axis: a
# Params batch as a (batch, 12) matrix in PARAM_FIELDS order, so that the traced
# program can be kept on disk (jax.export) and read back.


def _params_rows(m: jax.Array) -> Params:
    return Params.from_vector(m)


def _solve_program(names, settings) -> Callable:
    # The Newton options are an argument (one vector for the call), not constants: every
    # caller's options then share the one compiled program.
    def program(pm, guess, fresh, opts):
        options = NewtonOptions(*[opts[i] for i in range(len(NewtonOptions._fields))])

        def one(row, z, f):
            s = solve_design(_params_rows(row), z, f, names, settings, options)
            return (*s.gait, s.jac, s.dz, s.doutputs)

        return jax.vmap(one)(pm, guess, fresh)

    return program


def _floquet_program(names, settings) -> Callable:
    def program(pm, z, jac, dz):
        def one(row, z, jac, dz):
            return floquet_derivative(z, jac, dz, _params_rows(row), names, settings)

        # Where there is no gait z is NaN (the map then skips its integration) and the
        # Jacobian is zeroed for the eigensolver; the result is masked.
        d = jax.vmap(one)(pm, z, jnp.nan_to_num(jac), dz)
        return (jnp.where(jnp.all(jnp.isfinite(z), axis=1)[:, None], d, jnp.nan),)

    return program


def program_function(kind: str, names, settings: Settings) -> Callable:
    """The un-jitted batched function of the program ``kind``, "solve" or "floquet"
    (arrays in, a flat tuple of arrays out; for profiling and export)."""
    if kind == "solve":
        return _solve_program(names, settings)
    if kind == "floquet":
        return _floquet_program(names, settings)
    raise ValueError(f"no engine program {kind!r}; choose 'solve' or 'floquet'")


def _report(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


#: Called with a one-line message when a program is compiled (default: stderr).
report: Callable[[str], None] = _report


class _Programs:
    """The compiled solve and Floquet programs for one configuration (names, settings,
    batch size, devices), built on first use."""

    def __init__(self, names, settings, size: int, devices):
        self.names, self.settings = names, settings
        self.size, self.devices = size, devices
        self.mesh = jax.sharding.Mesh(np.asarray(devices), ("designs",))
        self.sharding = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("designs"))
        self.replicated = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec())
        self.solve = None
        self.floquet = None
        self.builds = 0  # programs built (traced or read, then compiled or loaded)
        self.timings: dict[str, float] = {}  # seconds: trace and compile per program

    def shapes(self, kind: str):
        """The argument shapes of the program ``kind`` ("solve" or "floquet")."""
        f64, n, k = jnp.result_type(float), self.size, len(self.names)
        s = lambda *shape, dtype=f64: jax.ShapeDtypeStruct(  # noqa: E731
            (n, *shape), dtype, sharding=self.sharding
        )
        if kind == "solve":
            opts = jax.ShapeDtypeStruct(
                (len(NewtonOptions._fields),), f64, sharding=self.replicated
            )
            return (s(len(PARAM_FIELDS)), s(6), s(dtype=bool), opts)
        return (s(len(PARAM_FIELDS)), s(6), s(6, 6), s(6, k))

    def _name(self, kind: str) -> str:
        return (
            f"engine-{kind}-{'_'.join(self.names) or 'none'}-{self.size}x{len(self.devices)}"
            f"-{hash(self.settings) & 0xFFFFFFFF:08x}"
        )

    def _lower(self, kind: str):
        fn = program_function(kind, self.names, self.settings)
        shapes = self.shapes(kind)
        # The traced program on disk where possible (one device: jax.export).
        if len(self.devices) == 1 and exported.cache_dir() is not None:
            exp = exported.load_or_export(self._name(kind), fn, *shapes)
            return jax.jit(exp.call).lower(*shapes)
        return jax.jit(fn).lower(*shapes)

    def build(self, floquet: bool) -> None:
        """Trace (or read) and compile the programs not yet built: the second is traced
        while the first compiles, and then both compile at once (XLA releases the GIL)."""
        # The Floquet program first: it takes longest to trace and to compile, and the
        # solve program is traced and compiled meanwhile (2 cores: 52 s, not 58 s one
        # after the other; benchmarks/profile_engine.py).
        kinds = [k for k, have in (("floquet", self.floquet), ("solve", self.solve))
                 if have is None and (k == "solve" or floquet)]  # fmt: skip
        if not kinds:
            return
        t0 = time.perf_counter()
        cached = (
            all(exported.is_cached(self._name(k), *self.shapes(k)) for k in kinds)
            and len(self.devices) == 1
        )
        where = exported.cache_dir()
        report(
            "inerjax: "
            + ("loading" if cached else "compiling")
            + f" the gait engine ({', '.join(kinds)}; batches of {self.size})"
            + (
                ""
                if cached
                else " - the first run takes about a minute on a 2-core CPU"
                + (f"; kept in {where.parent}" if where else "; no compilation cache is set")
            )
        )

        def compile_(kind, lowered):
            t = time.perf_counter()
            compiled = lowered.compile()
            self.timings[f"{kind}_compile_s"] = time.perf_counter() - t
            return compiled

        with concurrent.futures.ThreadPoolExecutor(len(kinds)) as pool:
            futures = {}
            for k in kinds:
                t = time.perf_counter()
                lowered = self._lower(k)
                self.timings[f"{k}_trace_s"] = time.perf_counter() - t
                futures[k] = pool.submit(compile_, k, lowered)
            for k, fut in futures.items():
                setattr(self, k, fut.result())
                self.builds += 1
        self.timings["build_s"] = time.perf_counter() - t0

    def put(self, x: np.ndarray, replicated: bool = False):
        # make_array_from_callback works with one process and with jax.distributed
        # alike: each process supplies the shards of its own devices.
        sharding = self.replicated if replicated else self.sharding
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


_PROGRAMS: dict[Any, _Programs] = {}


def programs(
    names: tuple[str, ...] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    batch: int = DEFAULT_BATCH,
) -> _Programs:
    """The programs of one configuration, shared by every caller in the process."""
    devices = tuple(jax.devices())
    key = (names, settings, batch, devices)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = _Programs(names, settings, batch * len(devices), devices)
    return _PROGRAMS[key]


def builds() -> int:
    """How many engine programs this process has built (each is built once per
    configuration and then reused by every caller)."""
    return sum(p.builds for p in _PROGRAMS.values())


def _to_host(x) -> np.ndarray:
    if getattr(x, "is_fully_addressable", True):
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


# -- the host side ---------------------------------------------------------------------


class Solution(NamedTuple):
    """Gaits of a batch of designs (NumPy arrays with a leading batch axis) and their
    implicit derivatives with respect to the Params leaves ``names``, SI units:

    - ``dz[i, :, j]``: dz*/d names[j] of design i;
    - ``doutputs[i, r, j]``: d DERIVATIVE_OUTPUTS[r] / d names[j] (the step outputs and
      ``floquet_max``; NaN where there is no gait, or where the Floquet derivative was
      not asked for).
    """

    gait: Gait
    names: tuple[str, ...]
    dz: np.ndarray
    doutputs: np.ndarray

    def grad(self, output: str, name: str) -> np.ndarray:
        """d output / d name for every design of the batch."""
        return self.doutputs[:, DERIVATIVE_OUTPUTS.index(output), self.names.index(name)]

    def __len__(self) -> int:
        return self.dz.shape[0]


def params_matrix(p: Params) -> np.ndarray:
    """The leaves of ``p`` (scalars or (n,) arrays) as an (n, 12) matrix."""
    leaves = [np.asarray(getattr(p, name), float) for name in PARAM_FIELDS]
    sizes = {a.shape[0] for a in leaves if a.ndim == 1}
    if len(sizes) > 1 or any(a.ndim > 1 for a in leaves):
        raise ValueError("a batch of Params needs leaves that are scalars or of one length")
    n = sizes.pop() if sizes else 1
    return np.stack([np.broadcast_to(a, (n,)) for a in leaves], axis=1)


def solve(
    p: Params,
    guess=None,
    fresh=None,
    names: Sequence[str] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
    floquet: bool = True,
    batch: int = DEFAULT_BATCH,
) -> Solution:
    """Gaits of a batch of designs with their implicit derivatives in ``names``.

    ``p``: Params whose leaves are scalars or arrays of one length n (concrete values).
    ``guess`` (n, 6) or (6,) are warm starts; members with ``fresh[i]`` are solved from
    find_gait's default guess instead (default: all of them when ``guess`` is None,
    none otherwise). ``floquet=False`` skips the Floquet derivative (its row of
    ``doutputs`` is then NaN). Calls of any n reuse one compiled program a
    configuration: the designs are padded to ``batch`` a device, chunked and sharded
    over the local devices."""
    return solve_vectors(
        params_matrix(p), guess, fresh, names, settings, options, floquet=floquet, batch=batch
    )


def solve_vectors(
    pm,
    guess=None,
    fresh=None,
    names: Sequence[str] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
    floquet: bool = True,
    batch: int = DEFAULT_BATCH,
) -> Solution:
    """:func:`solve` for designs given as rows of an (n, 12) matrix of the ``Params``
    fields in ``PARAM_FIELDS`` order (sampled designs, say). Rows are not validated on
    the host: a row outside the model's domain (``valid_params``: NaN, a negative mass)
    gets the status ``INVALID``, and its neighbours are solved as usual."""
    require_float64()
    names = check_names(names)
    pm = np.atleast_2d(np.asarray(pm, float))
    if pm.ndim != 2 or pm.shape[1] != len(PARAM_FIELDS):
        raise ValueError(f"a design matrix has {len(PARAM_FIELDS)} columns {PARAM_FIELDS}")
    n = pm.shape[0]
    if guess is None:
        guess = np.zeros((n, 6))
        fresh = np.ones(n, bool) if fresh is None else fresh
    guess = np.broadcast_to(np.asarray(guess, float), (n, 6))
    fresh = np.broadcast_to(np.asarray(False if fresh is None else fresh, bool), (n,))
    progs = programs(names, settings, int(batch))
    floquet = floquet and bool(names)  # no leaves, no Floquet derivative to compile
    progs.build(floquet)
    opts = progs.put(np.asarray(options, float), replicated=True)
    parts = [
        _solve_chunk(
            progs,
            pm[i : i + progs.size],
            guess[i : i + progs.size],
            fresh[i : i + progs.size],
            opts,
            floquet,
        )  # fmt: skip
        for i in range(0, n, progs.size)
    ]
    cat = lambda *a: np.concatenate(a)  # noqa: E731
    return Solution(
        Gait(*[cat(*[pt.gait[f] for pt in parts]) for f in range(len(Gait._fields))]),
        names,
        cat(*[pt.dz for pt in parts]),
        cat(*[pt.doutputs for pt in parts]),
    )


def _solve_chunk(progs: _Programs, pm, guess, fresh, opts, floquet: bool) -> Solution:
    m, size = pm.shape[0], progs.size
    pad = lambda a: np.concatenate([a, np.repeat(a[-1:], size - m, 0)])  # noqa: E731
    args = [progs.put(np.ascontiguousarray(pad(a))) for a in (pm, guess, fresh)]
    out = progs.solve(*args, opts)
    nf = len(Gait._fields)
    gait_arrays, (jac, dz, dout) = out[:nf], out[nf:]
    host = [_to_host(a)[:m] for a in gait_arrays]
    dz_h, dout_h = _to_host(dz)[:m], _to_host(dout)[:m]
    dfl = np.full((m, 1, dz_h.shape[-1]), np.nan)
    if floquet:
        (d,) = progs.floquet(args[0], out[Gait._fields.index("z")], jac, dz)
        dfl = _to_host(d)[:m, None, :]
    return Solution(Gait(*host), progs.names, dz_h, np.concatenate([dout_h, dfl], axis=1))


__all__ = [
    "CONVERGED",
    "NOT_CONVERGED",
    "NO_GAIT",
    "STEP_FAILURE",
    "INVALID",
    "GAIT_STATUS_NAMES",
    "GAIT_OUTPUTS",
    "DERIVATIVE_OUTPUTS",
    "Gait",
    "NewtonOptions",
    "DEFAULT_BATCH",
    "DEFAULT_NAMES",
    "Solution",
    "builds",
    "floquet_derivative",
    "implicit_tangents",
    "programs",
    "solve",
    "solve_design",
    "solve_vectors",
    "status_name",
]
