"""The design problem's fields checked: its variables, their ranges (the default boxes,
``ranges``) and the GSN limit, each error a
:class:`FieldError` that names the field at fault."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from inerjax.robot import PAPER_VALUES, PARAM_FIELDS, Params

#: Default ranges ``(min, max)`` in SI units (``params.UNITS``) of the Params leaves a
#: designer would vary; ``DesignProblem(ranges=...)`` overrides any of them.
#:
#: ======  ==========  =========  ================  ===========================
#: name    unit        paper      default range     why
#: ======  ==========  =========  ================  ===========================
#: K       N/m         1500       1400 .. 1800      today's box (the paper's
#:                                                  Fig. 6 region)
#: B       kg          0          0 .. 0.006        today's box (0 to 6 g)
#: KP1     N m/rad     1.0        0.5 .. 2.0        paper / 2 .. paper x 2
#: KD1     N m s/rad   0.1        0.05 .. 0.2       paper / 2 .. paper x 2
#: KP2     N m/rad     -10        -20 .. -5         paper x 2 .. paper / 2
#: KD2     N m s/rad   -0.5       -1.0 .. -0.25     paper x 2 .. paper / 2
#: m1      kg          0.05       0.025 .. 0.1      paper / 2 .. paper x 2
#: l0      m           0.8        0.7 .. 0.9        paper -/+ 0.1 m
#: ======  ==========  =========  ================  ===========================
#:
#: The gains keep the paper's signs (eqs (17)-(18): the stance gains positive, the
#: flight gains negative) within a factor of 2 of the paper's values. No default for
#: the body (m2, I), gravity or the slope: they are the robot's or the world's, not the
#: leg's design; give their ranges to vary them.
DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "K": (1400.0, 1800.0),
    "B": (0.0, 0.006),
    "KP1": (0.5 * PAPER_VALUES["KP1"], 2.0 * PAPER_VALUES["KP1"]),
    "KD1": (0.5 * PAPER_VALUES["KD1"], 2.0 * PAPER_VALUES["KD1"]),
    "KP2": (2.0 * PAPER_VALUES["KP2"], 0.5 * PAPER_VALUES["KP2"]),
    "KD2": (2.0 * PAPER_VALUES["KD2"], 0.5 * PAPER_VALUES["KD2"]),
    "m1": (0.5 * PAPER_VALUES["m1"], 2.0 * PAPER_VALUES["m1"]),
    "l0": (0.7, 0.9),
}


class FieldError(ValueError):
    """A ``ValueError`` about fields of the design problem, named in ``fields`` as the
    message names them (``margin``, ``max_gsn``, ``range of KP1``,
    ``ranges['KP1']``, ``variables``, ``start:K``), so that a caller can say the same in
    its own names (the command line's options: ``inerjax.cli.problem``)."""

    def __init__(self, message: str, *fields: str):
        super().__init__(message)
        self.fields = fields


def check_variables(variables: Sequence[str]) -> tuple[str, ...]:
    """``variables`` as a tuple: one or more distinct float Params leaves, else a
    ``ValueError`` naming the first offender."""
    names = (variables,) if isinstance(variables, str) else tuple(variables)
    if not names:
        raise FieldError("the design needs at least one variable", "variables")
    for name in names:
        if name not in PARAM_FIELDS:
            raise FieldError(
                f"variable {name!r} is not a float Params leaf; choose from {PARAM_FIELDS}",
                "variables",
            )
        if names.count(name) > 1:
            raise FieldError(f"variable {name} is listed twice in {names}", "variables")
    return names


def check_range(problem_base: Params, name: str, box, label: str) -> tuple[float, float]:
    """The range ``box`` of variable ``name`` as floats: finite, ``min <= max`` and both
    ends valid values of the Params leaf (e.g. K > 0, B >= 0), else a ``ValueError``
    that starts with ``label`` (``"range of KP1"``)."""
    try:
        lo, hi = (float(v) for v in box)
    except (TypeError, ValueError):
        raise FieldError(f"{label} must be two numbers (min, max), got {box!r}", label) from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise FieldError(f"{label} must be finite with min <= max, got ({lo!r}, {hi!r})", label)
    for end in (lo, hi):
        try:
            problem_base.replace(**{name: end})
        except ValueError as err:
            raise FieldError(f"{label} must lie in the domain of {name}: {err}", label) from None
    return lo, hi


def merged_ranges(variables, ranges) -> dict[str, tuple[Any, str]]:
    # name -> (box, label in messages): the defaults, then ``ranges``.
    given = dict(ranges or {})
    for name in given:
        if name not in variables:
            raise ValueError(f"a range is given for {name}, which is not a variable {variables}")
    boxes = {}
    for name in variables:
        if name in given:
            boxes[name] = (given[name], f"range of {name}")
        elif name in DEFAULT_RANGES:
            boxes[name] = (DEFAULT_RANGES[name], f"range of {name}")
        else:
            raise FieldError(
                f"variable {name} has no default range; give ranges[{name!r}]",
                "variables",
                f"ranges[{name!r}]",
            )
    return boxes


def check_max_gsn(max_gsn) -> float | tuple[float, ...] | None:
    """``max_gsn`` as None, a float or a tuple of floats, each finite and > 0, else a
    ``FieldError`` naming it."""
    if max_gsn is None:
        return None
    limit = np.asarray(max_gsn, float)
    if limit.ndim > 1 or limit.size == 0 or not np.all(np.isfinite(limit) & (limit > 0)):
        raise FieldError(
            f"max_gsn must be > 0 m/m (a scalar or one a start), got {max_gsn!r}", "max_gsn"
        )
    return float(limit) if limit.ndim == 0 else tuple(float(v) for v in limit)
