"""Section IV: the vertically fixed spring-damper-inerter (eqs 22-27).

The leg is fixed upright on the ground and carries the body mass ``M1`` on a spring
``K1``, a damper ``D1`` and an inerter ``B1`` in parallel (the paper's Fig. 4). With
``z`` the leg compression coordinate (upward positive, ``z = 0`` at the unloaded spring,
released from rest at ``t = 0``), eq (22) reads

    M1 z'' = -K1 z - D1 z' - B1 z'' - M1 g,        z(0) = z'(0) = 0.

The inerter adds ``B1`` to the inertia that the spring accelerates, ``M_I = M1 + B1``,
but not to the weight ``M1 g`` that loads it. Hence the natural period
``T_n = 2 pi sqrt((M1 + B1) / K1)`` grows with ``B1`` while the static offset and the
amplitude ``M1 g / K1`` do not change: the inerter lengthens the period without
changing the amplitude.

Conventions:

- ``offset`` is the static equilibrium ``-M1 g / K1`` *with its sign* (negative: the
  spring is compressed). ``z`` oscillates about it between ``0`` and ``2 * offset``.
- ``amplitude`` is ``M1 g / K1 > 0``, the initial distance from that equilibrium (the
  excursion of the undamped motion; with damping the excursion decays from it).
- Only under-damped motion, ``zeta < 1``, is covered: eq (26) divides by
  ``omega_d = omega_n sqrt(1 - zeta**2)``. The validating constructor rejects
  ``zeta >= 1``.

Units are SI throughout: kg, N/m, N/(m/s), N/(m/s^2) (= kg), m/s^2, s, m.
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._integrate import rk_step
from ._params import require_float64

__all__ = [
    "PAPER_B1_SWEEP",
    "PAPER_CONDITIONS",
    "ConditionResult",
    "G",
    "TranslationalAnalysis",
    "TranslationalCharacteristics",
    "TranslationalParams",
    "analyse_translational",
    "b1_sweep",
    "characteristics",
    "closed_form",
    "integrate_numerically",
    "translational_params",
    "time_samples",
    "validate_translational_params",
    "vector_field",
]

G = 9.8
"""Gravitational acceleration used by the paper [m/s^2]."""


class TranslationalParams(NamedTuple):
    """Parameters of eq (22). A pytree: every field may be a float or a JAX array, so
    ``jit``, ``vmap`` and ``grad`` see them. Build it with :func:`translational_params`
    to have the values checked.

    Fields: body mass ``M1`` [kg], spring constant ``K1`` [N/m], inerter constant
    ``B1`` [N/(m/s^2)], damping constant ``D1`` [N/(m/s)], gravity ``g`` [m/s^2].
    """

    M1: float | jax.Array
    K1: float | jax.Array
    B1: float | jax.Array = 0.0
    D1: float | jax.Array = 0.0
    g: float | jax.Array = G


class TranslationalCharacteristics(NamedTuple):
    """Derived quantities of eq (23) (see the module docstring for the conventions).

    ``omega_n`` [rad/s], ``zeta`` [-], ``omega_d`` [rad/s], ``period`` = 2 pi/omega_n [s],
    ``damped_period`` = 2 pi/omega_d [s], ``amplitude`` = M1 g/K1 [m] (positive),
    ``offset`` = -M1 g/K1 [m] (the static equilibrium, negative).
    """

    omega_n: jax.Array
    zeta: jax.Array
    omega_d: jax.Array
    period: jax.Array
    damped_period: jax.Array
    amplitude: jax.Array
    offset: jax.Array


def _concrete(name: str, value) -> np.ndarray | None:
    """The value as a float array, or None when it is traced (checked by the caller's
    caller, outside ``jit``)."""
    try:
        return np.asarray(value, dtype=float)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a real number, got {value!r}") from err


def _show(value: np.ndarray) -> str:
    return repr(float(value)) if value.ndim == 0 else np.array2string(value)


def validate_translational_params(params: TranslationalParams) -> TranslationalParams:
    """Check ``params``. Requires ``M1 > 0``, ``K1 > 0``, ``B1 >= 0``, ``D1 >= 0``,
    ``g >= 0``, all finite, and under-damped motion ``zeta < 1`` (eq 26 does not cover
    critical or over-damping). Array fields are checked element-wise; traced fields
    (inside ``jit``) are not checked.

    Args:
        params: the parameters of eq (22): ``M1`` [kg], ``K1`` [N/m], ``B1``
            [N/(m/s^2)], ``D1`` [N/(m/s)], ``g`` [m/s^2].

    Returns:
        ``params``, unchanged.

    Raises:
        ValueError: naming the first bad parameter (not a real number, not finite, out
            of its bound, or ``zeta >= 1``).
    """
    values = {name: _concrete(name, getattr(params, name)) for name in params._fields}
    for name, v in values.items():
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite, got {_show(v)}")
    for name, bound, strict in (
        ("M1", 0, True),
        ("K1", 0, True),
        ("B1", 0, False),
        ("D1", 0, False),
        ("g", 0, False),
    ):
        v = values[name]
        if v is None:
            continue
        bad = v <= bound if strict else v < bound
        if np.any(bad):
            op = ">" if strict else ">="
            raise ValueError(f"{name} must be {op} {bound}, got {_show(v)}")
    if all(values[n] is not None for n in ("M1", "K1", "B1", "D1")):
        zeta = values["D1"] / (2.0 * np.sqrt(values["K1"] * (values["M1"] + values["B1"])))
        if np.any(zeta >= 1.0):
            raise ValueError(
                f"D1 = {_show(values['D1'])} gives damping ratio zeta = {_show(zeta)} >= 1 "
                "(critically or over-damped); the closed form eq (26) covers only "
                "under-damped motion, zeta < 1"
            )
    return params


def translational_params(
    M1: float, K1: float, B1: float = 0.0, D1: float = 0.0, g: float = G
) -> TranslationalParams:
    """Validated :class:`TranslationalParams` (see :func:`validate_translational_params`).

    Args:
        M1: the body mass [kg], > 0.
        K1: the spring constant [N/m], > 0.
        B1: the inerter constant [N/(m/s^2)] (= kg), >= 0.
        D1: the damping constant [N/(m/s)], >= 0, under-damped (``zeta < 1``).
        g: the gravitational acceleration [m/s^2], >= 0.

    Returns:
        The :class:`TranslationalParams`.

    Raises:
        ValueError: naming the first bad parameter.
    """
    return validate_translational_params(TranslationalParams(M1=M1, K1=K1, B1=B1, D1=D1, g=g))


def characteristics(params: TranslationalParams) -> TranslationalCharacteristics:
    """Natural and damped frequency and period, damping ratio, amplitude and static
    offset of eq (23): ``M_I = M1 + B1``, ``omega_n^2 = K1/M_I``,
    ``2 zeta omega_n = D1/M_I``, ``omega_d = omega_n sqrt(1 - zeta^2)``,
    ``F/omega_n^2 = M1 g/K1``. Vectorises over array fields. Needs float64.

    Args:
        params: the :class:`TranslationalParams` (SI units), not validated here.

    Returns:
        The :class:`TranslationalCharacteristics`: ``omega_n``, ``omega_d`` [rad/s],
        ``zeta`` [-], ``period``, ``damped_period`` [s], ``amplitude``, ``offset`` [m]
        (of the array fields' broadcast shape).
    """
    require_float64()
    M1, K1, B1, D1, g = (jnp.asarray(x) for x in params)
    inertia = M1 + B1
    omega_n = jnp.sqrt(K1 / inertia)
    zeta = D1 / (2.0 * jnp.sqrt(K1 * inertia))
    omega_d = omega_n * jnp.sqrt(1.0 - zeta**2)
    amplitude = M1 * g / K1
    return TranslationalCharacteristics(
        omega_n=omega_n,
        zeta=zeta,
        omega_d=omega_d,
        period=2.0 * jnp.pi / omega_n,
        damped_period=2.0 * jnp.pi / omega_d,
        amplitude=amplitude,
        offset=-amplitude,
    )


def closed_form(params: TranslationalParams, t: jax.Array) -> jax.Array:
    """z(t) of eq (26), first line, for 0 <= zeta < 1; with D1 = 0 it is eq (27),
    ``z = -(M1 g/K1)(1 - cos(omega_n t))``. Needs float64.

    Args:
        params: the :class:`TranslationalParams` (SI units).
        t: the times [s], any shape.

    Returns:
        ``z`` [m] (upward positive, from the unloaded spring), broadcast over ``t``
        and the array fields of ``params``.
    """
    c = characteristics(params)
    t = jnp.asarray(t)
    decay = jnp.exp(-c.zeta * c.omega_n * t)
    # The cos + sin form of eq (26) rather than the phase form: no arctan, and it stays
    # smooth (and differentiable) through zeta = 0.
    ring = jnp.cos(c.omega_d * t) + (c.zeta * c.omega_n / c.omega_d) * jnp.sin(c.omega_d * t)
    return c.offset * (1.0 - decay * ring)


def vector_field(y: jax.Array, params: TranslationalParams) -> jax.Array:
    """Eq (22) as a first-order system, ``y = (z, z')``: returns ``(z', z'')`` with
    ``z'' = -(K1 z + D1 z' + M1 g) / (M1 + B1)``."""
    z, zd = y[0], y[1]
    zdd = -(params.K1 * z + params.D1 * zd + params.M1 * params.g) / (params.M1 + params.B1)
    return jnp.stack([zd, zdd])


@partial(jax.jit, static_argnames="substeps")
def integrate_numerically(
    params: TranslationalParams, t: jax.Array, substeps: int = 4
) -> jax.Array:
    """z [m] at the times ``t`` [s] (1-D, non-decreasing, ``t >= 0``) by integrating eq (22)
    from rest at ``z = 0``, ``t = 0`` with the 8th-order fixed-step Runge-Kutta scheme of
    ``_integrate``, ``substeps`` equal steps between consecutive samples (keep
    those steps well below the period; at 1 ms sampling the default is accurate to
    ~1e-14 m). Needs float64."""
    require_float64()
    t = jnp.asarray(t)
    y0 = jnp.zeros(2, dtype=jnp.result_type(t.dtype, float))
    # Intervals from t = 0 to t[0], then between samples; a zero-length one is a no-op.
    dts = jnp.diff(t, prepend=jnp.zeros((1,), t.dtype))

    def sample(y, dt):
        h = dt / substeps
        y = jax.lax.fori_loop(0, substeps, lambda _, y: rk_step(vector_field, y, h, params), y)
        return y, y[0]

    _, z = jax.lax.scan(sample, y0, dts)
    return z


# -- the paper's experiments --------------------------------------------------------------

PAPER_CONDITIONS: Mapping[str, TranslationalParams] = types.MappingProxyType(
    {
        "Normal": translational_params(M1=5.0, K1=1500.0, B1=0.0),
        "Mass": translational_params(M1=19.7, K1=1500.0, B1=0.0),
        "Spring": translational_params(M1=5.0, K1=380.1, B1=0.0),
        "Inerter": translational_params(M1=5.0, K1=1500.0, B1=14.7),
    }
)
"""The four conditions of Fig. 5 (Section IV), all with D1 = 0."""


def b1_sweep(
    B1_values=(0.0, 5.0, 10.0, 14.7), M1: float = 5.0, K1: float = 1500.0, D1: float = 0.0
) -> dict[str, TranslationalParams]:
    """Conditions that vary only the inerter constant.

    Args:
        B1_values: the inerter constants [N/(m/s^2)] (= kg).
        M1: the body mass [kg].
        K1: the spring constant [N/m].
        D1: the damping constant [N/(m/s)].

    Returns:
        ``{"B1 = <value>": params}``, validated :class:`TranslationalParams` in the
        order of ``B1_values`` (``g`` = :data:`G`).

    Raises:
        ValueError: naming the first bad parameter (:func:`translational_params`).
    """
    return {f"B1 = {b:g}": translational_params(M1=M1, K1=K1, B1=b, D1=D1) for b in B1_values}


PAPER_B1_SWEEP: Mapping[str, TranslationalParams] = types.MappingProxyType(b1_sweep())
"""The inerter sweep of Fig. 6: B1 = 0, 5, 10, 14.7 N/(m/s^2) at M1 = 5 kg, K1 = 1500 N/m."""


class ConditionResult(NamedTuple):
    """One condition evaluated on the grid ``t``: the closed form ``z`` (eq 26/27), the
    numerical integral ``z_numerical`` of eq (22), and ``max_error`` = max |difference| [m]."""

    name: str
    params: TranslationalParams
    characteristics: TranslationalCharacteristics
    z: np.ndarray
    z_numerical: np.ndarray
    max_error: float


class TranslationalAnalysis(NamedTuple):
    """Section IV on the time grid ``t`` [s]: ``conditions`` (Fig. 5) and ``sweep``
    (Fig. 6), each a tuple of :class:`ConditionResult`."""

    t: np.ndarray
    conditions: tuple[ConditionResult, ...]
    sweep: tuple[ConditionResult, ...]


@partial(jax.jit, static_argnames="substeps")
def _solve_batch(stacked: TranslationalParams, t: jax.Array, substeps: int):
    z = jax.vmap(closed_form, in_axes=(0, None))(stacked, t)
    z_num = jax.vmap(partial(integrate_numerically, substeps=substeps), in_axes=(0, None))(
        stacked, t
    )
    return z, z_num


def _evaluate(
    conditions: Mapping[str, TranslationalParams], t: jax.Array, substeps: int
) -> tuple[ConditionResult, ...]:
    if not conditions:
        return ()
    names = list(conditions)
    for params in conditions.values():
        validate_translational_params(params)
    stacked = TranslationalParams(
        *(
            jnp.asarray([float(getattr(conditions[n], f)) for n in names])
            for f in TranslationalParams._fields
        )
    )
    z, z_num = (np.asarray(a) for a in _solve_batch(stacked, t, substeps))
    chars = characteristics(stacked)
    return tuple(
        ConditionResult(
            name=name,
            params=conditions[name],
            characteristics=TranslationalCharacteristics(*(float(c[i]) for c in chars)),
            z=z[i],
            z_numerical=z_num[i],
            max_error=float(np.max(np.abs(z[i] - z_num[i]))),
        )
        for i, name in enumerate(names)
    )


def time_samples(t_end: float, dt: float, substeps: int = 4) -> int:
    """The number of samples of the grid ``linspace(0, t_end, round(t_end / dt) + 1)``
    (spacing ``dt`` where ``t_end`` is a multiple of it) that
    :func:`analyse_translational` evaluates.

    Args:
        t_end: the grid's end [s], > 0.
        dt: the sampling interval [s], in ``(0, t_end]``.
        substeps: the Runge-Kutta steps between samples, >= 1.

    Returns:
        ``round(t_end / dt) + 1``.

    Raises:
        ValueError: for a bad grid.
    """
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be > 0, got {t_end!r}")
    if not (math.isfinite(dt) and 0 < dt <= t_end):
        raise ValueError(f"dt must be in (0, t_end], got {dt!r}")
    if int(substeps) < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps!r}")
    if not math.isfinite(t_end / dt):
        raise ValueError(f"t_end / dt must be finite, got {t_end!r} / {dt!r}")
    return round(t_end / dt) + 1


def analyse_translational(
    t_end: float = 1.5,
    dt: float = 1e-3,
    conditions: Mapping[str, TranslationalParams] = PAPER_CONDITIONS,
    sweep: Mapping[str, TranslationalParams] = PAPER_B1_SWEEP,
    substeps: int = 4,
) -> TranslationalAnalysis:
    """Evaluate the closed form and the numerical integral of each condition on the grid
    ``linspace(0, t_end, round(t_end / dt) + 1)`` (one vmapped, jitted call per group). Needs float64.

    Args:
        t_end: the grid's end [s].
        dt: the sampling interval [s].
        conditions: the conditions of Fig. 5, by name (:class:`TranslationalParams`).
        sweep: the conditions of Fig. 6, by name.
        substeps: the Runge-Kutta steps between samples of the numerical integral.

    Returns:
        The :class:`TranslationalAnalysis`: the grid ``t`` [s] and one
        :class:`ConditionResult` a condition of each group (``z`` in m).

    Raises:
        ValueError: for a bad grid (:func:`time_samples`) or a bad condition
            (:func:`validate_translational_params`).
    """
    require_float64()
    n = time_samples(t_end, dt, substeps)
    t = jnp.linspace(0.0, t_end, n)
    return TranslationalAnalysis(
        t=np.asarray(t),
        conditions=_evaluate(conditions, t, int(substeps)),
        sweep=_evaluate(sweep, t, int(substeps)),
    )


def condition_record(r: ConditionResult) -> dict[str, Any]:
    """One condition as results.json records it.

    Args:
        r: the :class:`ConditionResult`.

    Returns:
        A JSON-able dict (SI units): ``name``, ``M1``, ``K1``, ``B1``, ``D1``, ``g``,
        ``period`` and ``damped_period`` [s], ``zeta``, ``amplitude`` and ``offset``
        [m], and ``max_error_vs_numerical`` [m].
    """
    c = r.characteristics
    return {
        "name": r.name,
        **{f: float(getattr(r.params, f)) for f in ("M1", "K1", "B1", "D1", "g")},
        "period": c.period,
        "damped_period": c.damped_period,
        "zeta": c.zeta,
        "amplitude": c.amplitude,
        "offset": c.offset,
        "max_error_vs_numerical": r.max_error,
    }


def trajectory_table(analysis: TranslationalAnalysis):
    """trajectories.csv: the header and the rows (one a sample), as strings.

    Args:
        analysis: the :func:`analyse_translational` result.

    Returns:
        ``(header, rows)``: ``t_s`` and one ``z_m[<name>]`` a condition (Fig. 5's, then
        Fig. 6's), and a generator of one list a sample (t [s], each z [m]).
    """
    rows = (*analysis.conditions, *analysis.sweep)
    header = ["t_s", *(f"z_m[{r.name}]" for r in rows)]
    # "+ 0.0" turns the -0.0 of z(0) = offset * 0 into 0.
    lines = (
        [f"{t:.6g}", *(f"{float(r.z[i]) + 0.0:.17g}" for r in rows)]
        for i, t in enumerate(analysis.t)
    )
    return header, lines
