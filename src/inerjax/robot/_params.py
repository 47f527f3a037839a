"""Parameters of the running robot (the paper's Tables I-II and the slope) and the
numerical settings of the hybrid integration.

``Params`` is an immutable pytree whose every field is an array leaf, so ``jit``,
``vmap`` and ``grad`` see each value and nothing recompiles when one changes.
Values given as Python or NumPy numbers or concrete JAX arrays are validated whenever
a ``Params`` is built (the constructor, ``replace``, ``from_vector``); traced values
(inside ``jit``/``vmap``/``grad``) are not, since they cannot be inspected.

``Settings`` holds the numerical and failure thresholds. It is static (hashable,
Python floats): changing it recompiles, as changing a solver would.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

#: Field order of ``Params``; also the order of ``Params.as_vector``.
PARAM_FIELDS = (
    "m1",
    "m2",
    "l0",
    "K",
    "B",
    "I",
    "g",
    "KP1",
    "KD1",
    "KP2",
    "KD2",
    "slope",
)

#: The paper's values: Table I (physical), Table II (control), Section V (slope).
PAPER_VALUES = {
    "m1": 0.05,  # foot mass [kg]
    "m2": 5.0,  # body mass [kg]
    "l0": 0.8,  # natural leg length [m]
    "K": 1500.0,  # leg spring stiffness [N/m]
    "B": 0.0,  # leg inertance [kg] = [N/(m/s^2)]
    "I": 0.5 * 5.0 * 0.15**2,  # body inertia about the hip [kg m^2]
    "g": 9.8,  # gravity [m/s^2]
    "KP1": 1.0,  # stance body-attitude gain, eq (17) [N m/rad]
    "KD1": 0.1,  # [N m s/rad]
    "KP2": -10.0,  # flight leg-angle gain, eq (18) [N m/rad]
    "KD2": -0.5,  # [N m s/rad]
    "slope": 0.008,  # slope angle phi [rad], downhill is +x
}

UNITS = {
    "m1": "kg",
    "m2": "kg",
    "l0": "m",
    "K": "N/m",
    "B": "kg",
    "I": "kg m^2",
    "g": "m/s^2",
    "KP1": "N m/rad",
    "KD1": "N m s/rad",
    "KP2": "N m/rad",
    "KD2": "N m s/rad",
    "slope": "rad",
}

#: What each field is (the command line's help texts are made of it and ``UNITS``).
DESCRIPTIONS = {
    "m1": "foot mass",
    "m2": "body mass",
    "l0": "natural leg length",
    "K": "leg spring constant",
    "B": "inerter constant (inertance)",
    "I": "body inertia about the hip",
    "g": "gravitational acceleration",
    "KP1": "stance body-attitude gain, eq (17)",
    "KD1": "stance body-rate gain, eq (17)",
    "KP2": "flight leg-angle gain, eq (18)",
    "KD2": "flight leg-rate gain, eq (18)",
    "slope": "slope angle phi, downhill is +x",
}

_POSITIVE = ("m1", "m2", "l0", "K", "I", "g")


FLOAT64_MESSAGE = (
    "inerjax needs float64: call jax.config.update('jax_enable_x64', True) before using it "
    "(the inerjax command does this itself)"
)


def require_float64() -> None:
    """Raise ``RuntimeError`` unless float64 is on (``jax_enable_x64``). The physics is
    computed in float64; in float32 the event location, the fixed-point solve and the
    gradients silently lose their accuracy, so the library's entry points refuse."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(FLOAT64_MESSAGE)


def _is_concrete(x: Any) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _validate(name: str, value: Any) -> None:
    v = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if name in _POSITIVE and not np.all(v > 0):
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if name == "B" and not np.all(v >= 0):
        raise ValueError(f"B must be >= 0, got {value!r}")
    if name == "slope" and not np.all(np.abs(v) < 0.5):
        raise ValueError(f"|slope| must be < 0.5 rad, got {value!r}")


def _check_batch_shapes(leaves: dict[str, Any]) -> None:
    """Fields are scalars or 1-D arrays, and the 1-D ones of one length (or 1): a batch
    of designs, as every entry point takes it."""
    lengths = {}
    for name, value in leaves.items():
        shape = np.shape(value)
        if len(shape) > 1:
            raise ValueError(
                f"{name} must be a scalar or a 1-D array (a batch of designs), got shape {shape}"
            )
        if shape and shape[0] != 1:
            lengths[name] = shape[0]
    if len(set(lengths.values())) > 1:
        sizes = ", ".join(f"{n}: {k}" for n, k in lengths.items())
        raise ValueError(f"batched fields must have one common length, got {sizes}")


def require_one_design(p: Params) -> None:
    """Check that ``p`` is one design, for the functions that take one design
    (``jax.vmap`` them over a batch).

    Args:
        p: the design (SI units).

    Raises:
        ValueError: unless every field of ``p`` is a scalar.
    """
    batched = [n for n in PARAM_FIELDS if np.ndim(getattr(p, n)) > 0]
    if batched:
        shape = np.shape(getattr(p, batched[0]))
        raise ValueError(
            f"params must be one design (scalar fields), got {batched[0]} of shape {shape}; "
            "call it per design or jax.vmap it over the batch"
        )


@dataclasses.dataclass(frozen=True)
class Params:
    """Physical and control parameters of the running robot (SI units).

    Defaults are the paper's: Table I, Table II, B = 0 and slope phi = 0.008 rad.
    Any field may be a 1-D array (a batch of designs); the 1-D fields have one length
    (or length 1), the scalars are shared by every design. Validated: a ``ValueError``
    names the field at fault.
    """

    m1: Any = PAPER_VALUES["m1"]
    m2: Any = PAPER_VALUES["m2"]
    l0: Any = PAPER_VALUES["l0"]
    K: Any = PAPER_VALUES["K"]
    B: Any = PAPER_VALUES["B"]
    I: Any = PAPER_VALUES["I"]  # noqa: E741 - the paper's symbol
    g: Any = PAPER_VALUES["g"]
    KP1: Any = PAPER_VALUES["KP1"]
    KD1: Any = PAPER_VALUES["KD1"]
    KP2: Any = PAPER_VALUES["KP2"]
    KD2: Any = PAPER_VALUES["KD2"]
    slope: Any = PAPER_VALUES["slope"]

    def __post_init__(self):
        _check_batch_shapes({n: v for n in PARAM_FIELDS if _is_concrete(v := getattr(self, n))})
        for name in PARAM_FIELDS:
            value = getattr(self, name)
            if _is_concrete(value):
                _validate(name, value)
                value = jnp.asarray(value, dtype=jnp.result_type(float))
                object.__setattr__(self, name, value)

    def replace(self, **changes: Any) -> Params:
        """A copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in PARAM_FIELDS}

    def as_vector(self) -> jax.Array:
        """The fields stacked in ``PARAM_FIELDS`` order (unbatched Params only)."""
        return jnp.stack([jnp.asarray(getattr(self, n)) for n in PARAM_FIELDS])

    @classmethod
    def from_vector(cls, v: jax.Array) -> Params:
        """The inverse of :meth:`as_vector`: ``v[i]`` is the field ``PARAM_FIELDS[i]``.
        Concrete values are validated as the constructor validates them; traced ones
        (inside ``jit``/``vmap``/``grad``) cannot be and are taken as they are."""
        leaves = tuple(v[i] for i in range(len(PARAM_FIELDS)))
        if _is_concrete(v):
            return cls(*leaves)
        return _unflatten(None, leaves)


def _flatten(p: Params):
    return tuple(getattr(p, n) for n in PARAM_FIELDS), None


def _unflatten(_, leaves) -> Params:
    # Bypass __init__: under jit/vmap the leaves are tracers or placeholders.
    p = object.__new__(Params)
    for name, leaf in zip(PARAM_FIELDS, leaves):
        object.__setattr__(p, name, leaf)
    return p


jax.tree_util.register_pytree_node(Params, _flatten, _unflatten)


def batch_params(base: Params | None = None, **fields: Any) -> Params:
    """A batch of designs: every field of ``base`` not in ``fields`` is broadcast to
    the batch's length. Validated.

    Args:
        base: the design the other fields come from (SI units); by default the
            paper's (:class:`Params`).
        **fields: equal-length 1-D arrays of ``Params`` fields, in their SI units
            (e.g. ``K=...`` in N/m, ``B=...`` in kg).

    Returns:
        The :class:`Params` whose every field has the shape ``(n,)``.

    Raises:
        ValueError: where ``fields`` is empty or its arrays differ in length, or a
            value is invalid (the field is named).
    """
    base = Params() if base is None else base
    lengths = {np.shape(v)[0] for v in fields.values()}
    if len(lengths) != 1:
        raise ValueError(f"batched fields must have one common length, got {sorted(lengths)}")
    (n,) = lengths
    values = {
        name: np.broadcast_to(np.asarray(fields.get(name, getattr(base, name)), float), (n,))
        for name in PARAM_FIELDS
    }
    return Params(**values)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Numerical settings and failure thresholds of the hybrid simulation.

    Thresholds follow the project's conventions: a fall is the hip lower than
    ``fall_height * l0`` above the ground, a leg collapse ``l1 < collapse_length * l0``,
    each phase must end within ``max_phase_time`` seconds, the touch-down guard is
    armed once the foot is ``arm_height`` above the ground and a dip deeper than
    ``scuff_depth`` before that is a scuff.
    """

    h: float = 2.0e-3  # fixed integration step [s]; see the README on its accuracy
    max_phase_time: float = 3.0  # [s]
    arm_height: float = 1.0e-9  # [m]
    scuff_depth: float = 1.0e-3  # [m]
    fall_height: float = 0.15  # fraction of l0
    collapse_length: float = 0.3  # fraction of l0
    event_iterations: int = 10  # safeguarded Newton iterations locating an event

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Settings.{f.name} must be finite and > 0, got {v!r}")

    @property
    def max_steps(self) -> int:
        return int(math.ceil(self.max_phase_time / self.h)) + 1
