"""Robustness of a gait to disturbances: the gait sensitivity norm and its implicit
gradients, and the report of the norm and the tolerances (``inerjax gait --robustness``).

Disturbances are those of :func:`inerjax.robot.step_map`, ``w = [dh, dv]``: a step
down ``dh`` [m] at the disturbed step's touch-down and a push ``dv`` [m/s] of the hip
along the slope at its lift-off (the step map's docstring says how they enter).

**Gait sensitivity norm** (Hobbelen and Wisse, IEEE T-RO 23(6), 2007). At the fixed
point ``z*`` of the Poincare map ``P(z, w)``, with the gait indicators ``y`` of a step
(``INDICATORS``: step length [m] and step time [s]), ``A = P_z``, ``b = P_w`` (the
column of one disturbance), ``C = y_z`` and ``D = y_w`` (the disturbed step's own
indicators), a unit disturbance changes the indicators of the disturbed step by ``D``
and those of the ``k``-th step after it by ``C A^(k-1) b``, so

    GSN^2 = |D|^2 + sum_{k>=0} |C A^k b|^2 = |D|^2 + b^T W b,  W = A^T W A + C^T C,

the discrete Lyapunov equation, solved in its Kronecker form
``(I - A^T kron A^T) vec W = vec(C^T C)`` (36 unknowns). The sum converges only for a
stable gait (all Floquet multipliers inside the unit circle); an unstable one has
``GSN = inf``. ``parts`` are the same formula with ``C`` and ``D`` restricted to one
indicator: for the step down in m/m (step length) and s/m (step time), for the push
in m/(m/s) and s/(m/s).

**Gradients** with respect to ``Params`` leaves are implicit: the norm is a function
``G(p, z*)`` of the map's first derivatives, and ``dz*/dp = (I - A)^-1 P_p``, so
``dG/dp = G_p + G_z (I - A)^-1 P_p``: by default (``method="differences"``) the central
difference of ``G`` along each implicit direction ``(dz*/dp_j, e_j)``, through the
first-order programs (the map's Jacobian for ``dz*/dp``, the linearisation at the
``2 n`` points, one ``vmap``), at the steps of ``_floquet.FLOQUET_STEP``;
``method="exact"``: one forward-over-forward pass gives ``G_z``, ``G_p``, ``A`` and
``P_p`` together (``jacfwd`` in ``(z, p)`` of the norms and of ``P``: second order).

**Tolerance** (the disturbed rollouts): :mod:`inerjax.gait._tolerance`.

Statuses, not NaN: a design whose ``z*`` is not a fixed point, whose step fails there,
or (for the norm) whose gait is unstable reports why (its :class:`~inerjax.results.Result`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from inerjax import robot, runs
from inerjax.results import Result
from inerjax.robot import PARAM_FIELDS, Params, Settings, require_float64

from . import _batches as batches
from . import _exported as exported
from ._engine import params_matrix, programs
from ._fixed_point import check_names, evaluate, leaves_vector, with_leaves
from ._floquet import check_method, difference_points
from ._tolerance import (
    INDICATORS,
    TOLERANCE_KINDS,
    _indicators,
    _one_design,
    tolerance,
)

#: The disturbances of the norm, the columns of ``w = [dh, dv]``.
DISTURBANCES = ("step_down", "push")
#: The outputs that ``sensitivity_gradients`` differentiates, in this order.
SENSITIVITY_OUTPUTS = (
    *(f"gsn_{d}" for d in DISTURBANCES),
    *(f"{d}_{i}" for d in DISTURBANCES for i in INDICATORS),
)
# -- the gait sensitivity norm -----------------------------------------------------------


class Linearisation(NamedTuple):
    """The step map at ``(z*, w = 0)`` and its first derivatives."""

    z_next: jax.Array  # P(z*) (6,)
    step_status: jax.Array
    A: jax.Array  # dP/dz (6, 6)
    b: jax.Array  # dP/dw (6, 2): columns DISTURBANCES
    C: jax.Array  # dy/dz (2, 6): rows INDICATORS
    D: jax.Array  # dy/dw (2, 2)


def linearise(p: Params, z_star: jax.Array, settings: Settings = Settings()) -> Linearisation:
    """``P`` and ``y`` with their derivatives in ``z`` and ``w`` at ``(z*, 0)``: the map
    and its 8 tangents in one forward pass. Traceable."""
    nz = z_star.shape[0]

    def f(x):
        z_next, info = robot.step_map(x[:nz], p, settings, w=x[nz:])
        return (z_next, _indicators(info)), (z_next, info.status)

    x0 = jnp.concatenate([z_star, jnp.zeros(2, z_star.dtype)])
    (jp, jy), (z_next, status) = jax.jacfwd(f, has_aux=True)(x0)
    return Linearisation(z_next, status, jp[:, :nz], jp[:, nz:], jy[:, :nz], jy[:, nz:])


def lyapunov_gramians(a: jax.Array, c: jax.Array) -> jax.Array:
    """``W_i = A^T W_i A + c_i^T c_i`` for each row ``c_i`` of ``c``, shape (rows, n, n):
    the Kronecker form solved at once for every row (differentiable in every mode).
    ``sum_i W_i`` is the Gramian of all of ``c``."""
    n = a.shape[0]
    m = jnp.eye(n * n, dtype=a.dtype) - jnp.kron(a.T, a.T)
    rhs = jax.vmap(lambda ci: jnp.outer(ci, ci).reshape(-1))(c)  # (rows, n*n)
    return jnp.linalg.solve(m, rhs.T).T.reshape(-1, n, n)


def _safe_sqrt(x: jax.Array) -> jax.Array:
    # The double-where: sqrt'(0) = inf must not reach the gradient.
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _squared_parts(lin: Linearisation) -> jax.Array:
    """``D_ij^2 + b_j^T W_i b_j``, shape (DISTURBANCES, INDICATORS)."""
    w = lyapunov_gramians(lin.A, lin.C)  # (indicators, 6, 6)
    series = jnp.einsum("aj,iab,bj->ji", lin.b, w, lin.b)
    return lin.D.T**2 + series


class GaitSensitivity(NamedTuple):
    """The gait sensitivity norm of one design (SI units, see the module docstring).

    ``gsn[j]`` for ``DISTURBANCES[j]``; ``parts[j, i]`` its part in ``INDICATORS[i]``
    (``gsn^2 = sum_i parts^2``). NaN where ``status`` is not Result.OK (``inf`` where the gait
    is unstable); the reason is ``Result(status).message``."""

    status: jax.Array
    step_status: jax.Array  # the step map's status at z*
    residual: jax.Array  # max |P(z*) - z*|
    floquet_max: jax.Array  # spectral radius of A
    gsn: jax.Array  # (2,)
    parts: jax.Array  # (2, 2)
    linearisation: Linearisation


def _status(lin: Linearisation, z_star, tol: float):
    residual = jnp.max(jnp.abs(lin.z_next - z_star))
    # No derivative through the eigensolver: the spectral radius only decides the status.
    rho = jnp.max(jnp.abs(jnp.linalg.eigvals(jnp.nan_to_num(jax.lax.stop_gradient(lin.A)))))
    status = jnp.where(
        lin.step_status != Result.OK,
        Result.FAILS_AT_FIXED_POINT,
        jnp.where(
            ~(residual <= tol),
            Result.NOT_A_FIXED_POINT,
            jnp.where(rho >= 1.0, Result.NORM_DIVERGES, Result.OK),
        ),
    )
    return status.astype(jnp.int32), residual, rho


def _from_linearisation(lin: Linearisation, z_star, tol: float) -> GaitSensitivity:
    status, residual, rho = _status(lin, z_star, tol)
    sq = _squared_parts(lin)
    bad = jnp.where(status == Result.NORM_DIVERGES, jnp.inf, jnp.nan)
    mask = lambda x: jnp.where(status == Result.OK, x, bad)
    return GaitSensitivity(
        status=status,
        step_status=lin.step_status,
        residual=residual,
        floquet_max=jnp.where(jnp.isfinite(residual), rho, jnp.nan),
        gsn=mask(_safe_sqrt(jnp.sum(sq, axis=1))),
        parts=mask(_safe_sqrt(sq)),
        linearisation=lin,
    )


@runs.memoised("gait_sensitivity")
def gait_sensitivity(
    params: Params, z_star: jax.Array, settings: Settings = Settings(), *, tol: float = 1e-8
) -> GaitSensitivity:
    """The gait sensitivity norm of the design ``params`` at its fixed point ``z_star``,
    computed by the program of :func:`sensitivity_gradients` (in K and B, the gradients
    dropped): one compiled program for both, per ``settings``.

    Args:
        params: one design (scalar leaves, SI units).
        z_star: its fixed point (6,) [rad, m, rad/s, m/s], e.g. ``find_gait(params).z``.
        settings: the step map's integration settings.
        tol: the largest residual ``max |P(z*) - z*|`` that still counts as a fixed point.

    Returns:
        The :class:`GaitSensitivity` (SI units: m/m, s/m, m/(m/s), s/(m/s)).

    Raises:
        ValueError: unless ``params`` is one design and ``z_star`` of shape (6,).
    """
    require_float64()
    z = _one_design(params, z_star)
    return _differences(params, z, ("K", "B"), settings, tol)[0]


def _flat_norms(lin: Linearisation) -> jax.Array:
    """The ``SENSITIVITY_OUTPUTS`` (unmasked) as one vector."""
    sq = _squared_parts(lin)
    return jnp.concatenate([_safe_sqrt(jnp.sum(sq, axis=1)), _safe_sqrt(sq).reshape(-1)])


def point_norms(lins: Linearisation) -> jax.Array:
    """The ``SENSITIVITY_OUTPUTS`` (unmasked) of each linearisation of a stack (leading
    axis: the points), point by point (``lax.map``, not ``vmap``). A vmap makes the
    Lyapunov solves one batched LAPACK LU call, which splits its batch over XLA's
    intra-op thread pool; two such calls from two threads
    (:func:`sensitivity_gradients_batch`) then wait for each other's pool workers for
    ever (jaxlib 0.10.2, 13 points of 6 variables). Each matrix is factored by the same
    LAPACK routine either way: the norms are the same to the bit."""
    return jax.lax.map(_flat_norms, lins)


def _sensitivity_gradients(p: Params, z_star, names, settings: Settings, tol: float):
    nz = z_star.shape[0]
    theta = jnp.stack([jnp.asarray(getattr(p, n), z_star.dtype) for n in names])

    def g(x):
        lin = linearise(with_leaves(p, names, x[nz:]), x[:nz], settings)
        return (_flat_norms(lin), lin.z_next), lin

    # Forward over forward: G_z, G_p and [A | P_p] (the derivatives of P(z*)) at once.
    (jg, jp), lin = jax.jacfwd(g, has_aux=True)(jnp.concatenate([z_star, theta]))
    dz = jnp.linalg.solve(jnp.eye(nz, dtype=z_star.dtype) - jp[:, :nz], jp[:, nz:])
    total = jg[:, nz:] + jg[:, :nz] @ dz  # (outputs, names)
    sens = _from_linearisation(lin, z_star, tol)
    return sens, jnp.where(sens.status == Result.OK, total, jnp.nan)


def _sensitivity_differences(p: Params, z_star, names, settings: Settings, tol: float):
    n = len(names)
    theta = leaves_vector(p, names, z_star.dtype)
    ev = evaluate(z_star, p, names, settings)
    dz = jnp.linalg.solve(jnp.eye(z_star.shape[0], dtype=z_star.dtype) - ev.jac, ev.jp)
    zs, thetas, h = difference_points(z_star, dz, theta, names)
    # The fixed point itself first: one call site of the linearisation for all 2n + 1.
    zs, thetas = jnp.concatenate([z_star[None], zs]), jnp.concatenate([theta[None], thetas])
    lins = jax.vmap(lambda z, th: linearise(with_leaves(p, names, th), z, settings))(zs, thetas)
    norms = point_norms(lins)  # (2n + 1, outputs)
    total = ((norms[1 : n + 1] - norms[n + 1 :]) / (2 * h[:, None])).T  # (outputs, names)
    lin = jax.tree_util.tree_map(lambda a: a[0], lins)
    sens = _from_linearisation(lin, z_star, tol)
    return sens, jnp.where(sens.status == Result.OK, total, jnp.nan)


_exact_jit = jax.jit(_sensitivity_gradients, static_argnames=("names", "settings", "tol"))

#: The structure of the programs' results: ``(GaitSensitivity, total derivatives)``.
_OUT_TREE = jax.tree.structure((GaitSensitivity(*[0] * 6, Linearisation(*[0] * 6)), 0))


def _differences_program(names, settings: Settings, tol: float) -> Callable:
    """The ``"differences"`` program (one design, its Params as a vector, and its fixed
    point): its traced form kept on disk beside the gait engine's where a cache is set
    (``_exported.program``), so that a new process does not trace it again."""
    f64 = jnp.result_type(float)
    vector = jax.ShapeDtypeStruct((len(PARAM_FIELDS),), f64)
    z = jax.ShapeDtypeStruct((6,), f64)
    name = f"gsn-differences-{'_'.join(names)}-{exported.settings_tag(settings)}-{tol!r}"
    fn = lambda v, z: _sensitivity_differences(Params.from_vector(v), z, names, settings, tol)
    return exported.program(name, fn, _OUT_TREE, vector, z)


def _differences(params: Params, z, names, settings: Settings, tol: float):
    vector = params_matrix(params)[0]  # on the host, as the engine's rows
    return _differences_program(names, settings, tol)(vector, z)


def prepare(names: Sequence[str], settings: Settings = Settings(), *, tol: float = 1e-8) -> None:
    """Build the programs a design problem in ``names`` evaluates: the gait engine's
    solve program (:func:`inerjax.gait.programs`, on this thread) and the norm's
    program of :func:`sensitivity_gradients` (on a thread of its own, traced once the
    engine's is traced, while XLA compiles that: on 2 cores the two compilations then
    overlap instead of following each other). Returns once the engine is built; a first
    call of the norm's program before its build ends waits for it. Loaded, not
    compiled, where the compilation cache holds them.

    Args:
        names: the Params leaves the programs differentiate in.
        settings: the step map's integration settings.
        tol: the norm's fixed-point tolerance (:func:`sensitivity_gradients`'s).
    """
    names = check_names(names)
    build_norm = lambda: _differences_program(names, settings, tol)
    programs(names, settings).build(False, then=build_norm)


@runs.memoised("sensitivity_gradients")
def sensitivity_gradients(
    params: Params,
    z_star: jax.Array,
    names: Sequence[str] = ("K", "B"),
    settings: Settings = Settings(),
    *,
    tol: float = 1e-8,
    method: str = "differences",
) -> tuple[GaitSensitivity, dict[str, dict[str, jax.Array]]]:
    """The norm of :func:`gait_sensitivity` and the total (implicit) derivatives of
    its ``SENSITIVITY_OUTPUTS`` with respect to the ``Params`` leaves ``names``. One
    compiled program per ``(names, settings, method)``.

    Args:
        params: one design (scalar leaves, SI units).
        z_star: its fixed point (6,) [rad, m, rad/s, m/s].
        names: the ``Params`` leaves to differentiate in.
        settings: the step map's integration settings.
        tol: the largest residual ``max |P(z*) - z*|`` that still counts as a fixed point.
        method: how the derivatives are taken, ``"differences"`` or ``"exact"`` (see the
            module docstring).

    Returns:
        ``(sens, grads)``: the :class:`GaitSensitivity` and ``grads[output][name]``
        (``grads["gsn_step_down"]["K"]`` in the norm's units per N/m); NaN where the
        status is not Result.OK.

    Raises:
        ValueError: for unknown or repeated ``names`` or a bad ``method``, or unless
            ``params`` is one design and ``z_star`` of shape (6,).
    """
    require_float64()
    names = check_names(names)
    z = _one_design(params, z_star)
    if check_method(method, "method") == "exact":
        sens, total = _exact_jit(params, z, names=names, settings=settings, tol=tol)
    else:
        sens, total = _differences(params, z, names, settings, tol)
    total = np.asarray(total)  # on the host: no eager device op a derivative
    grads = {
        out: {n: total[r, k] for k, n in enumerate(names)}
        for r, out in enumerate(SENSITIVITY_OUTPUTS)
    }
    return sens, grads


@runs.memoised("sensitivity_gradients_batch")
def sensitivity_gradients_batch(
    designs: Sequence[Params],
    z_stars,
    names: Sequence[str] = ("K", "B"),
    settings: Settings = Settings(),
    *,
    tol: float = 1e-8,
) -> list[tuple[GaitSensitivity, dict[str, dict[str, jax.Array]]]]:
    """:func:`sensitivity_gradients` (``method="differences"``) of several designs,
    ``batches.THREADS`` of them at once (one a host thread, each a call of the same
    compiled program): each result is the one design's own call, to the bit.

    Args:
        designs: the designs, one ``Params`` each (scalar leaves, SI units).
        z_stars: their fixed points (n, 6) [rad, m, rad/s, m/s].
        names: the ``Params`` leaves to differentiate in.
        settings: the step map's integration settings.
        tol: the largest residual ``max |P(z*) - z*|`` that still counts as a fixed point.

    Returns:
        One ``(sens, grads)`` a design, as :func:`sensitivity_gradients` returns them.

    Raises:
        ValueError: as :func:`sensitivity_gradients`, or for ``z_stars`` that are not
            one fixed point a design.
    """
    require_float64()
    names = check_names(names)
    designs = list(designs)
    z_stars = np.asarray(z_stars, float).reshape(-1, 6) if len(designs) else np.zeros((0, 6))
    if z_stars.shape[0] != len(designs):
        raise ValueError(
            f"{len(designs)} designs need {len(designs)} fixed points, got {z_stars.shape[0]}"
        )

    # Each design is sensitivity_gradients' own call (inside this kept call, or on a
    # worker thread, it is not kept again). Threads that call the program before it is
    # compiled wait for one compilation.
    def one(i: int):
        return sensitivity_gradients(designs[i], z_stars[i], names, settings, tol=tol)

    return batches.in_threads(one, range(len(designs)))


# -- the report: what inerjax gait --robustness prints --------------------------------------

#: The largest size each tolerance is searched to: steps of 0.1 m, pushes of 1 m/s (51
#: sizes each on the default grids: one compiled rollout program for the three kinds).
REPORT_MAX_SIZES = {"step_down": 0.1, "step_up": 0.1, "push": 1.0}


def _number(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def report(
    params: Params,
    z_star,
    names: Sequence[str] = ("K", "B"),
    settings: Settings = Settings(),
) -> dict:
    """The robustness of the gait ``z_star`` of ``params`` as JSON-able data: the gait
    sensitivity norm of each disturbance with its parts per indicator and the gradients
    of all of them in ``names``, and the step-down, step-up and push tolerances with the
    first size not survived (``REPORT_MAX_SIZES``, default grids).

    Args:
        params: one design (scalar leaves, SI units).
        z_star: its fixed point (6,) [rad, m, rad/s, m/s].
        names: the ``Params`` leaves of the gradients.
        settings: the step map's integration settings.

    Returns:
        ``{"gsn": ..., "tolerance": ..., "units": ...}``: the norms (status, each
        disturbance's norm, parts and gradients), the tolerances (status, tolerance,
        first_failure, failure_reason, searched_to, grid) and their units.

    Raises:
        ValueError: as :func:`sensitivity_gradients`.
    """
    sens, grads = sensitivity_gradients(params, z_star, names, settings)
    gsn: dict = {"status": Result.message_of(sens.status)}
    for j, d in enumerate(DISTURBANCES):
        gsn[d] = {
            "norm": _number(sens.gsn[j]),
            **{i: _number(sens.parts[j, k]) for k, i in enumerate(INDICATORS)},
            "grad": {
                out: {n: _number(grads[key][n]) for n in grads[key]}
                for out, key in (("norm", f"gsn_{d}"), *((i, f"{d}_{i}") for i in INDICATORS))
            },
        }
    tolerances = {}
    for kind, max_size in REPORT_MAX_SIZES.items():
        t = tolerance(params, z_star, kind, max_size=max_size, settings=settings)
        tolerances[kind] = {
            "status": t.reason,
            "tolerance": t.tolerance,
            "first_failure": t.first_failure,
            "failure_reason": t.failure_reason,
            "searched_to": max_size,
            "grid": TOLERANCE_KINDS[kind][1],
        }
    return {"gsn": gsn, "tolerance": tolerances, "units": _REPORT_UNITS}


_REPORT_UNITS = {
    "step_down": "norm and step_length part in m/m, step_time part in s/m",
    "push": "norm and step_length part in m/(m/s), step_time part in s/(m/s)",
    "tolerance": "step_down, step_up in m; push in m/s",
}
