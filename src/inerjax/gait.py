"""Periodic gaits: fixed points of the Poincare map, their stability and their
implicit gradients.

The Poincare section is just after the touch-down impact; its coordinates are the
step state ``z = [th1, th2, l1, th1dot, th2dot, l1dot]`` and the Poincare map ``P`` is
:func:`inerjax.hybrid.step_map`. A 1-periodic gait is a root of ``P(z) - z``.

:func:`find_gait` solves it by Newton's method with the exact Jacobian ``dP/dz``
(forward-mode AD of the step map, evaluated with the map in one pass). Every
iteration is one evaluation of ``(P, dP/dz)``, followed by a search that evaluates
only ``P`` (a quarter of the cost): the Newton step with a backtracking line search
on ``|P(z) - z|``, then Broyden (chord) steps from that Jacobian while they shrink
the residual. Convergence is always decided by a full evaluation, whose exact
Jacobian gives the Floquet multipliers and the gradients. A member of a ``vmap``
batch that has converged or failed is frozen and reports its own status.

Gradients of the gait's outputs with respect to any ``Params`` leaf come from the
implicit function theorem at the fixed point, ``dz*/dp = (I - P_z)^-1 P_p``, never
from the Newton iterations: ``find_gait`` carries a ``custom_jvp`` that computes
only the columns for the leaves whose tangents are not symbolically zero, as
explicit Jacobian columns, so ``jax.jvp``, ``jax.jacfwd`` and ``jax.grad`` all work
(also under ``jit`` and ``vmap``). The derivative of ``floquet_max`` uses the
dominant eigenpair, ``d|lam| = Re(conj(lam) w^T dA v / (w^T v)) / |lam|``, with
``dA`` the second derivative of ``P`` along the implicit tangent. The individual
``floquet`` multipliers are returned without gradient (they are not differentiable
where they collide).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from inerjax import hybrid
from inerjax.integrate import follow
from inerjax.params import PARAM_FIELDS, Params, Settings

CONVERGED, NOT_CONVERGED, NO_GAIT, STEP_FAILURE = range(4)
GAIT_STATUS_NAMES = {
    CONVERGED: "converged",
    NOT_CONVERGED: "not converged",
    NO_GAIT: "no gait",
    STEP_FAILURE: "step failure",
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


# -- evaluation of the map with its Jacobian -----------------------------------------


class _Eval(NamedTuple):
    r: jax.Array  # P(z) - z
    jac: jax.Array  # dP/dz
    jout: jax.Array  # d(GAIT_OUTPUTS)/dz, for the implicit gradients at the fixed point
    info: hybrid.StepInfo


def _evaluate(z, p, settings) -> _Eval:
    def f(z):
        z_next, info = hybrid.step_map(z, p, settings)
        return (z_next, _outputs(info)), (z_next, info)

    # jacfwd with the value as aux: the map and its 6 tangents in one forward pass.
    (jac, jout), (z_next, info) = jax.jacfwd(f, has_aux=True)(z)
    return _Eval(z_next - z, jac, jout, info)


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


class _Newton(NamedTuple):
    z: jax.Array  # the current point: the guess, then the end of each search
    ev: _Eval  # (P, dP/dz) at z
    it: jax.Array
    evaluations: jax.Array
    done: jax.Array
    status: jax.Array
    step_status: jax.Array


class _Search(NamedTuple):
    a: jax.Array  # the approximation of dP/dz - I in use
    z: jax.Array  # the last accepted point
    r: jax.Array  # P(z) - z there
    norm: jax.Array
    dz: jax.Array  # the direction of the next trial, z + frac * dz
    frac: jax.Array
    n: jax.Array  # map evaluations
    steps: jax.Array  # accepted steps
    trial_ok: jax.Array  # the last trial's map evaluation was usable
    active: jax.Array


def _search(ev: _Eval, z0, dz0, p, settings: Settings, opts: NewtonOptions, active) -> _Search:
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

    Near the fixed point this converges superlinearly. The caller evaluates
    ``(P, dP/dz)`` where the search ends: that is where convergence is decided and the
    Jacobian for the Floquet multipliers and the gradients is taken. Keeping the line
    search's trials map-only matters in a ``vmap`` batch, whose loops run as long as
    their slowest member: one design's backtracking then costs map evaluations, not
    evaluations of the Jacobian for the whole batch."""
    state = _Search(
        a=_minus_eye(ev.jac),
        z=z0,
        r=ev.r,
        norm=jnp.linalg.norm(ev.r),
        dz=dz0,
        frac=follow(jnp.ones((), z0.dtype), z0),
        n=follow(jnp.zeros((), jnp.int32), z0),
        steps=follow(jnp.zeros((), jnp.int32), z0),
        trial_ok=follow(jnp.ones((), bool), z0),
        active=follow(active, z0),
    )

    def body(c: _Search):
        step = c.frac * c.dz
        z_try = c.z + step
        z_next, info = hybrid.step_map(z_try, p, settings)
        r = z_next - z_try
        norm = jnp.linalg.norm(r)
        ok = (info.status == hybrid.OK) & jnp.all(jnp.isfinite(r))
        newton = c.steps == 0  # still on the Newton direction of the fresh Jacobian
        bound = jnp.where(newton, 1.0 - 1e-4 * c.frac, opts.chord_contraction)
        good = ok & (norm <= bound * c.norm)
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
        return _Search(
            a=a,
            z=jnp.where(good, z_try, c.z),
            r=jnp.where(good, r, c.r),
            norm=jnp.where(good, norm, c.norm),
            dz=jnp.where(good, dz, c.dz),
            frac=frac,
            n=c.n + 1,
            steps=steps,
            trial_ok=ok,
            active=go_on,
        )

    return jax.lax.while_loop(lambda c: c.active, body, state)


def _newton(z0, p, settings: Settings, opts: NewtonOptions) -> _Newton:
    # Every iteration is one evaluation of (P, dP/dz), at the guess and then where
    # the previous search ended, followed by a search that evaluates only the map.
    # One call site of each keeps the compiled program small.
    # The shapes of an evaluation, from the map alone (tracing its Jacobian for
    # them would double the tracing time).
    info = jax.eval_shape(lambda z, p: hybrid.step_map(z, p, settings)[1], z0, p)
    n = z0.shape[0]
    shapes = _Eval(
        jax.ShapeDtypeStruct((n,), z0.dtype),
        jax.ShapeDtypeStruct((n, n), z0.dtype),
        jax.ShapeDtypeStruct((len(GAIT_OUTPUTS), n), z0.dtype),
        info,
    )
    # Constant fields start as dependent on z0 (``follow``): one tracing pass of the body.
    const = lambda x: follow(x, z0)  # noqa: E731
    state = _Newton(
        z=z0,
        ev=jax.tree_util.tree_map(lambda a: const(jnp.zeros(a.shape, a.dtype)), shapes),
        it=const(jnp.zeros((), jnp.int32)),
        evaluations=const(jnp.zeros((), jnp.int32)),
        done=const(jnp.zeros((), bool)),
        status=const(jnp.full((), -1, jnp.int32)),
        step_status=const(jnp.zeros((), jnp.int32)),
    )

    def body(s: _Newton):
        ev = _evaluate(s.z, p, settings)
        ok = _usable(ev)
        converged = ok & (jnp.max(jnp.abs(ev.r)) <= opts.tol)
        dz = _newton_direction(_minus_eye(ev.jac), ev.r, opts.max_update)
        bad_dir = ok & ~converged & ~jnp.all(jnp.isfinite(dz))
        search = _search(ev, s.z, dz, p, settings, opts, ok & ~converged & ~bad_dir)
        moved = search.steps > 0
        # A point that cannot be evaluated (the guess, or a Jacobian that is not
        # finite), or backtracking exhausted on failing steps, is a step failure;
        # exhausted on a residual that will not decrease, or no Newton direction,
        # no gait.
        failed = ~ok | (~converged & ~bad_dir & ~moved & ~search.trial_ok)
        no_gait = bad_dir | (ok & ~converged & ~moved & search.trial_ok)
        it = s.it + 1
        status = jnp.where(
            converged,
            CONVERGED,
            jnp.where(
                failed,
                STEP_FAILURE,
                jnp.where(
                    no_gait, NO_GAIT, jnp.where(it >= opts.max_iterations, NOT_CONVERGED, -1)
                ),
            ),
        ).astype(jnp.int32)
        return _Newton(
            z=jnp.where(moved, search.z, s.z),
            ev=ev,
            it=it,
            evaluations=s.evaluations + 1 + search.n,
            done=status >= 0,
            status=status,
            step_status=jnp.where(ok, s.step_status, ev.info.status).astype(jnp.int32),
        )

    return jax.lax.while_loop(lambda s: ~s.done, body, state)


# -- implicit differentiation ---------------------------------------------------------


class _Values(NamedTuple):
    """The differentiable part of a Gait."""

    z: jax.Array
    speed: jax.Array
    step_length: jax.Array
    step_time: jax.Array
    stance_time: jax.Array
    flight_time: jax.Array
    max_compression: jax.Array
    floquet_max: jax.Array


def _outputs(info: hybrid.StepInfo) -> jax.Array:
    return jnp.stack([getattr(info, name) for name in GAIT_OUTPUTS])


def _values(z, info, jac, ok) -> _Values:
    nan = jnp.asarray(jnp.nan, z.dtype)
    mask = lambda x: jnp.where(ok, x, nan)  # noqa: E731
    rho = jnp.max(jnp.abs(jnp.linalg.eigvals(jac)))
    return _Values(mask(z), *[mask(getattr(info, n)) for n in GAIT_OUTPUTS], mask(rho))


def _with_leaves(p: Params, names, theta) -> Params:
    leaves = dict(zip(names, theta))
    return jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(p),
        [leaves.get(n, getattr(p, n)) for n in PARAM_FIELDS],
    )


def _sensitivities(z, jac, jout, p: Params, names, settings: Settings):
    """d(values)/d(theta) for the Params leaves ``names``, at the fixed point z, where
    ``jac = P_z`` and ``jout`` is the outputs' derivative in z (both from the solve's
    last evaluation, at z itself).

    Returns (dz* (6, n), d outputs (len(GAIT_OUTPUTS), n), d floquet_max (n,)). A
    first-order pass in the parameters alone (n tangents, not 6 + n) gives P_p and the
    outputs' partials, hence the implicit tangent dz*; a second-order pass
    differentiates ``P_z v`` (``v`` the dominant eigenvector) along each tangent for
    the Floquet derivative. The passes are separate so that, under ``jit``, a caller
    who does not use ``floquet_max``'s derivative does not compile or run the
    second-order one (it is dead code).
    """
    theta0 = jnp.stack([jnp.asarray(getattr(p, name), z.dtype) for name in names])
    x0 = jnp.concatenate([z, theta0])

    def f(x):
        z_next, info = hybrid.step_map(x[:6], _with_leaves(p, names, x[6:]), settings)
        return z_next, _outputs(info)

    pp, jo_p = jax.jacfwd(lambda theta: f(jnp.concatenate([z, theta])))(theta0)  # (6, n)
    eye = jnp.eye(6, dtype=z.dtype)
    dz = jnp.linalg.solve(eye - jac, pp)  # (6, n)
    dout = jout @ dz + jo_p

    # Dominant Floquet multiplier: right eigenvector v of A = P_z, left w (A^T w = lam w).
    lams, vs = jnp.linalg.eig(jac)
    k = jnp.argmax(jnp.abs(lams))
    lam, v = lams[k], vs[:, k]
    mus, ws = jnp.linalg.eig(jac.T)
    w = ws[:, jnp.argmin(jnp.abs(mus - lam))]
    basis = jnp.stack([v.real, v.imag])  # (2, 6)

    def a_times_basis(x):
        # A(x) [v.real, v.imag]: jvps of the map in z.
        jvp = lambda u: jax.jvp(lambda y: f(jnp.concatenate([y, x[6:]]))[0], (x[:6],), (u,))[1]
        return jax.vmap(jvp)(basis)  # (2, 6)

    # d(A v)/ds along the implicit tangent (dz_j, e_j) of each parameter j.
    directions = jnp.concatenate([dz, jnp.eye(len(names), dtype=z.dtype)], axis=0).T
    dav = jax.vmap(lambda d: jax.jvp(a_times_basis, (x0,), (d,))[1])(directions)  # (n, 2, 6)
    dav = dav[:, 0] + 1j * dav[:, 1]
    dlam = (dav @ w) / (w @ v)
    drho = jnp.real(jnp.conj(lam) * dlam) / jnp.abs(lam)
    return dz, dout, drho


def _make_values_fn(settings: Settings):
    @jax.custom_jvp
    def values(p: Params, z, info, jac, jout, ok):
        return _values(z, info, jac, ok)

    def values_jvp(primals, tangents):
        p, z, info, jac, jout, ok = primals
        dp = tangents[0]
        out = _values(z, info, jac, ok)
        names = [n for n in PARAM_FIELDS if not isinstance(getattr(dp, n), SymbolicZero)]
        if not names:
            return out, jax.tree_util.tree_map(jnp.zeros_like, out)
        dz, dout, drho = _sensitivities(jax.lax.stop_gradient(z), jac, jout, p, names, settings)
        # NaN coefficients where there is no gait: the tangent (jvp) and the cotangent
        # (grad, the transpose) are then both NaN, "not available", for that design.
        nan_mask = jnp.where(ok, 1.0, jnp.nan)
        dz, dout, drho = dz * nan_mask, dout * nan_mask, drho * nan_mask
        t = jnp.stack([jnp.asarray(getattr(dp, n), z.dtype) for n in names])
        tout = dout @ t
        tangent = _Values(dz @ t, *[tout[i] for i in range(len(GAIT_OUTPUTS))], drho @ t)
        return out, tangent

    values.defjvp(values_jvp, symbolic_zeros=True)
    return values


# -- the public solver -----------------------------------------------------------------


def default_guess(p: Params, settings: Settings = Settings(), steps: int = 30) -> jax.Array:
    """The state after ``steps`` steps from the paper's initial state (a rollout)."""
    z0 = hybrid.initial_state(jnp.result_type(float))

    def body(z, _):
        z_next, info = hybrid.step_map(z, p, settings)
        # Keep the last good state if the rollout fails: Newton then reports why.
        return jnp.where(info.status == hybrid.OK, z_next, z), None

    z, _ = jax.lax.scan(body, z0, None, length=steps)
    return z


def solve_gait(
    p: Params,
    guess: jax.Array | None = None,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
) -> Gait:
    """The un-jitted body of :func:`find_gait` (for use inside a user's own jit)."""
    if guess is None:
        # No tangents through the rollout: the guess carries no derivative anyway, and
        # tracing the rollout's jvp would only cost time.
        guess = default_guess(jax.lax.stop_gradient(p), settings, options.warmup_steps)
    guess = jax.lax.stop_gradient(jnp.asarray(guess, jnp.result_type(float)))
    # The iterations carry no derivative: gradients come from the implicit rule.
    sol = _newton(guess, jax.lax.stop_gradient(p), settings, options)
    ok = sol.status == CONVERGED
    z, info, jac, jout = jax.lax.stop_gradient((sol.z, sol.ev.info, sol.ev.jac, sol.ev.jout))
    vals = _make_values_fn(settings)(p, z, info, jac, jout, ok)
    floquet = jnp.linalg.eigvals(jac)
    nan = jnp.asarray(jnp.nan, z.dtype)
    floquet = jnp.where(ok, floquet, nan + 0j)
    return Gait(
        status=sol.status,
        step_status=jnp.where(sol.status == STEP_FAILURE, sol.step_status, hybrid.OK),
        z=vals.z,
        residual=jnp.max(jnp.abs(sol.ev.r)),
        iterations=sol.it,
        evaluations=sol.evaluations,
        speed=vals.speed,
        step_length=vals.step_length,
        step_time=vals.step_time,
        stance_time=vals.stance_time,
        flight_time=vals.flight_time,
        max_compression=vals.max_compression,
        floquet=floquet,
        floquet_max=vals.floquet_max,
        stable=ok & (vals.floquet_max < 1.0),
    )


_find_gait = jax.jit(solve_gait, static_argnames=("settings", "options"))


def find_gait(
    p: Params,
    guess: jax.Array | None = None,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
) -> Gait:
    """The 1-periodic gait of design ``p``: a fixed point of the Poincare map.

    ``guess`` is a post-impact state ``z``; by default the state after
    ``options.warmup_steps`` steps from the paper's initial state. Jit-compiled;
    ``jax.vmap(find_gait)`` over a batch of Params (and guesses) works, and so do
    ``jax.grad``/``jax.jacfwd`` of any function of its float outputs.
    """
    return _find_gait(p, guess, settings=settings, options=options)


#: The gait outputs whose gradients ``gait_gradients`` and ``inerjax gait`` report.
GRADIENT_OUTPUTS = ("speed", "step_length", "step_time", "floquet_max")


def _gait_gradients(p, guess, names, settings, options):
    theta0 = jnp.stack([jnp.asarray(getattr(p, n), jnp.result_type(float)) for n in names])

    def outs(theta):
        g = solve_gait(_with_leaves(p, names, theta), guess, settings, options)
        return jnp.stack([getattr(g, o) for o in GRADIENT_OUTPUTS]), g

    jac, g = jax.jacfwd(outs, has_aux=True)(theta0)
    return g, jac


_gait_gradients_jit = jax.jit(_gait_gradients, static_argnames=("names", "settings", "options"))


def gait_gradients(
    p: Params,
    names: tuple[str, ...] = ("K", "B"),
    guess: jax.Array | None = None,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
) -> tuple[Gait, dict[str, dict[str, jax.Array]]]:
    """The gait of ``p`` and the gradients of ``GRADIENT_OUTPUTS`` with respect to
    the Params leaves ``names`` (implicit differentiation), in SI units:
    ``grads["speed"]["K"]`` is d(speed)/dK in (m/s)/(N/m). NaN where the gait did not
    converge ("not available")."""
    names = tuple(names)
    unknown = [n for n in names if n not in PARAM_FIELDS]
    if unknown:
        raise ValueError(f"unknown Params field(s) {unknown}; choose from {PARAM_FIELDS}")
    g, jac = _gait_gradients_jit(p, guess, names=names, settings=settings, options=options)
    return g, gradients_by_name(jac, names)


def gradients_by_name(jac, names) -> dict[str, dict[str, jax.Array]]:
    """The (len(GRADIENT_OUTPUTS), len(names)) Jacobian of ``_gait_gradients`` as
    ``grads[output][name]``."""
    return {
        out: {name: jac[i, j] for j, name in enumerate(names)}
        for i, out in enumerate(GRADIENT_OUTPUTS)
    }
