"""What every column of every CSV file inerjax writes holds: its unit and its meaning.

:func:`describe` gives ``(column, unit, meaning)`` for each column of a file's header
(a run folder's ``columns.csv``): ``steps.csv`` (``inerjax simulate``), ``sweep.csv``
and ``boundary.csv`` (``inerjax sweep``), ``history.csv`` (``inerjax optimise`` and
``inerjax pareto``), ``grid.csv`` and ``branch_map.csv`` (``inerjax optimise``),
``pareto.csv`` (``inerjax pareto``) and ``trajectories.csv`` (``inerjax translational``).

Units are SI. Where a file's writer keeps a unit table, its units are that table's
(``robot.STEP_COLUMNS``, ``sweep.SWEEP_COLUMNS``, ``sweep.BOUNDARY_COLUMNS``); a design
variable's unit, and those of the derivatives in it, come from ``robot.UNITS``. ``"1"``
is dimensionless, ``"text"`` a word or a sentence, ``"bool"`` ``true``/``false``, and
``"rad, m, rad/s, m/s"`` a largest absolute value over the six components of a state
``z = [th1, th2, l1, th1dot, th2dot, l1dot]`` (angles from the slope normal, positive
with the hip ahead of the foot). An empty cell is a value not available (a number of a
gait that did not converge, a design not found; each meaning says where), in every file. Columns that come one a design
variable (``K``, ``dspeed_dK``), one a component of the fixed point (``z0``, ``z_th1``),
one a condition (``z_m[Normal]``) or as a complex number's parts (``*_re``, ``*_im``) are
described by rules. Nothing of inerjax is imported at module level (:func:`describe`
imports the unit tables), so that any layer can import this module.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import PurePath
from typing import NamedTuple

__all__ = ["describe", "per"]

#: A rule: ``(column, units)`` to ``(unit, meaning)``, or None where it does not apply.
_Rule = Callable[[str, Mapping[str, str]], "tuple[str, str] | None"]

#: The six components of a post-impact state z (``robot.step_map``'s): name, unit, what.
_STATE = (
    ("th1", "rad", "leg angle th1"),
    ("th2", "rad", "body angle th2"),
    ("l1", "m", "leg length l1"),
    ("th1dot", "rad/s", "leg angular rate th1dot"),
    ("th2dot", "rad/s", "body angular rate th2dot"),
    ("l1dot", "m/s", "leg length rate l1dot"),
)

_NAN = "empty where the gait did not converge"

# -- steps.csv: units from robot.STEP_COLUMNS (but step and status) -------------------------

_STEP_OWN = {
    "step": ("1", "the step's number in the rollout, from 1"),
    "status": (
        "text",
        "the step map's outcome: ok, or why the step failed (fall, scuff, ...); "
        "a failed rollout's last row is its failed step",
    ),
}
_STEP_MEANINGS = {
    "speed": "the step's speed, step_length / step_time; empty where the step failed",
    "step_length": "the foot's displacement along the slope from this touch-down to the next",
    "step_time": "the step's duration, stance_time + flight_time; empty where the step failed",
    "stance_time": "time from the touch-down to the lift-off; empty where the step failed",
    "flight_time": "time from the lift-off to the next touch-down; empty where the step failed",
    "theta_td": "leg angle th1 of the post-impact state that starts the step",
    "theta_lo": "leg angle th1 at the lift-off; empty where the stance failed",
    "l_td": "leg length l1 of the post-impact state that starts the step",
    "l_lo": "leg length l1 at the lift-off; empty where the stance failed",
    "alpha": "the flight's target leg angle, eq (21); empty where the stance failed",
    "max_compression": "l0 - the least leg length l1 over the stance; empty where it failed",
    "foot_clearance": "the foot's greatest height z1 over the flight; empty where the step failed",
    "dip_depth": "how far the foot dipped below the ground before the touch-down guard armed",
    "impact_loss": "kinetic energy lost in the touch-down impact; empty where the step failed",
}

# -- sweep.csv and boundary.csv: units from sweep.SWEEP_COLUMNS, sweep.BOUNDARY_COLUMNS --------

_SWEEP_MEANINGS = {
    "K": "the design's leg spring constant K, one of the grid's K lines",
    "B": "the design's inerter constant B, one of the grid's B values",
    "status": (
        "converged where the K line's branch reaches the design, else why not (branch "
        "ended: ..., no branch: ...); designs not computed yet are left out"
    ),
    "speed": "the gait's speed; empty where status is not converged",
    "step_length": "the gait's step length along the slope; empty where not converged",
    "step_time": "the gait's step period, stance plus flight; empty where not converged",
    "stance_time": "the gait's stance duration; empty where not converged",
    "flight_time": "the gait's flight duration; empty where not converged",
    "max_compression": "the gait's l0 - least leg length over the stance; empty where not converged",
    "floquet_max": "largest Floquet multiplier modulus of the gait; < 1 is stable",
    "stable": "whether the gait converged and floquet_max < 1",
    "floquet_dominant": "the gait's Floquet multiplier of largest modulus",
    "residual": "max |P(z*) - z*| over the six state components at the end of the gait solve",
    "iterations": "Newton iterations (evaluations of P and dP/dz) of the solve; empty if no gait",
}
_BOUNDARY_MEANINGS = {
    "K": "the K line; its other cells are empty until the line's chunk is finished",
    "stable_at_first_B": "whether the gait at the grid's first B is stable; empty where none",
    "B_boundary": (
        "B of the first located crossing of floquet_max = 1 along the line (or of the fold "
        "where a stable branch ends); empty where there is none"
    ),
    "B_boundary_error": (
        "error bound of B_boundary (at a fold, the distance to the B where the branch "
        "failed); empty where there is no boundary"
    ),
    "boundary_kind": (
        "the kind of stability change (Neimark-Sacker, period doubling, multiplier +1, "
        "fold), or none on the branch, none in the grid, no branch"
    ),
    "boundary_change": "loses stability or gains stability as B grows; empty where no boundary",
    "boundary_multiplier": "the dominant Floquet multiplier at the boundary",
    "speed_at_boundary": "the gait's speed at the boundary; empty where there is none",
    "crossings": "crossings of floquet_max = 1 recorded along the line (at most 4)",
    "other_crossings_B": "the B of the further crossings, separated by ';'; empty where none",
    "branch_end_B": "B of the last gait of a branch that ends inside the grid; empty otherwise",
    "branch_failed_B": "B of the failed continuation step past branch_end_B; empty otherwise",
    "branch_end_reason": (
        "why the branch ended (fold (... beyond it), a gait's failure, no branch ...), or "
        "none: the branch reaches the last B of the grid"
    ),
    "end_multiplier_nearest_1": "the multiplier nearest +1 at the last gait of an ending branch",
}

# -- history.csv (inerjax optimise; inerjax pareto adds run and max_gsn) -----------------------

_LAMBDA = (
    "the optimiser's Lagrange multiplier of the {} constraint at this iterate (non-negative "
    "least squares, box units); empty where the trial was not accepted"
)
_HISTORY = {
    "run": (
        "text",
        "pareto's run of the row: unconstrained, robust_end (minimises the GSN), "
        "constrained (one start a GSN level) or refinement",
    ),
    "max_gsn": ("m/m", "the GSN limit of the row's start; empty in unconstrained, robust_end"),
    "start": ("1", "index of the optimiser start (within its run) the row belongs to"),
    "iteration": ("1", "0: the start's own evaluation; k: the trial of iteration k"),
    "accepted": (
        "bool",
        "whether the trial was accepted: a converged, stable gait with finite gradients "
        "on the branch followed",
    ),
    "reason": (
        "text",
        "accepted, or why the trial was rejected: its gait's status (no gait, step failure: "
        "...), unstable (floquet_max >= 1), gradient not finite or branch jump: ...",
    ),
    "speed": (
        "m/s",
        f"the gait's speed ({_NAN}); in pareto's robust_end rows minus gsn_step_down (m/m)",
    ),
    "floquet_max": ("1", f"largest Floquet multiplier modulus of the gait; < 1 is stable; {_NAN}"),
    "max_compression": ("m", f"the gait's l0 - least leg length over the stance; {_NAN}"),
    "g_stability": (
        "1",
        "normalised stability constraint (floquet_max - margin) / 0.01; <= 0 holds",
    ),
    "g_compression": (
        "1",
        "normalised compression constraint (max_compression - limit) / 0.01 m; <= 0 holds",
    ),
    "feasible": ("bool", "whether the trial was accepted and every constraint g_* <= 0 holds"),
    "kkt_residual": (
        "m/s",
        "norm of the projected gradient of -speed in box units (the KKT residual, 0 at a "
        "KKT point); empty where the trial was not accepted",
    ),
    "lam_stability": ("m/s", _LAMBDA.format("stability")),
    "lam_compression": ("m/s", _LAMBDA.format("compression")),
    "lam_robustness": ("m/s", _LAMBDA.format("robustness")),
    "fraction": ("1", "fraction of the proposed step the trial took: 1, halved at each rejection"),
    "branch_error": (
        "rad, m, rad/s, m/s",
        "max |z* - predicted z*| of a warm-started trial (0 for a fresh solve, inf if not finite)",
    ),
    "floquet_error": (
        "1",
        "|floquet_max - its linear prediction from the accepted iterate| (0 for a fresh solve "
        "or without one, inf if not finite)",
    ),
    "step_length": ("m", f"the gait's step length along the slope; {_NAN}"),
    "step_time": ("s", f"the gait's step period, stance plus flight; {_NAN}"),
    "newton_iterations": ("1", "Newton iterations (evaluations of P and dP/dz) of the gait solve"),
    "gsn_step_down": (
        "m/m",
        "gait sensitivity norm of a step down (smaller is more robust; inf where unstable, "
        "empty where none); written with max_gsn only, empty in pareto's runs without it",
    ),
    "g_robustness": (
        "1",
        "normalised robustness constraint (gsn_step_down - the start's max_gsn) / 1 m/m; "
        "<= 0 holds",
    ),
}

#: The outputs of history.csv's gradient columns ``d<label>_d<variable>``: unit, what.
_HISTORY_OUTPUTS = {
    "speed": ("m/s", "the gait's speed (of -gsn_step_down in pareto's robust_end rows)"),
    "floquet": ("1", "floquet_max"),
    "compression": ("m", "max_compression"),
    "gsn": ("m/m", "gsn_step_down (written with max_gsn only)"),
}
#: The outputs of sweep.csv's gradient columns (units from SWEEP_COLUMNS).
_SWEEP_OUTPUTS = {"speed": ("m/s", "the gait's speed"), "floquet_max": ("1", "floquet_max")}

# -- grid.csv, branch_map.csv (inerjax optimise) ---------------------------------------------

_GRID_STATUS = "the gait solved from the paper's initial state: converged, or why not (no gait)"
_BRANCH_STATUS = (
    "converged where the node is on the optimum's branch, else why not (not reached, "
    "unstable, branch jump: ..., or its gait's status)"
)


def _map_columns(status: str, nan: str) -> dict[str, tuple[str, str]]:
    """grid.csv's or branch_map.csv's columns (but the two axes): ``nan`` says where the
    numbers are not available (empty)."""
    return {
        "status": ("text", status),
        "speed": ("m/s", f"the gait's speed; empty where {nan}"),
        "floquet_max": ("1", f"largest Floquet multiplier modulus, < 1 stable; empty where {nan}"),
        "max_compression": ("m", f"l0 - least leg length over the stance; empty where {nan}"),
        "feasible": (
            "bool",
            "converged, floquet_max <= margin and max_compression <= its limit (no GSN limit)",
        ),
    }


# -- pareto.csv (inerjax pareto), one row a GSN level --------------------------------------

_NONE = "empty where no design was found"
_PARETO = {
    "level": ("1", "index of the GSN level, 0 the loosest (levels by decreasing max_gsn)"),
    "max_gsn": ("m/m", "the level's limit on gsn_step_down"),
    "refined": ("bool", "whether the level comes from the refinement run over the verified span"),
    "found": ("bool", "whether an accepted iterate feasible within the level's limit was found"),
    "source_start": ("1", f"the optimiser start (within its run) of the design; {_NONE}"),
    "source_end": (
        "text",
        f"where that start began: fast, robust (the robust end), seed or verified; {_NONE}",
    ),
    "source_iteration": ("1", f"the iteration of that start that found the design; {_NONE}"),
    "speed": ("m/s", f"the design's gait speed; {_NONE}"),
    "floquet_max": ("1", f"largest Floquet multiplier modulus of the gait, < 1 stable; {_NONE}"),
    "max_compression": ("m", f"the gait's l0 - least leg length over the stance; {_NONE}"),
    "gsn_step_down": ("m/m", f"gait sensitivity norm of a step down of the gait; {_NONE}"),
    "stability_slack": ("1", f"margin - floquet_max, >= 0 where stability holds; {_NONE}"),
    "gsn_slack": ("m/m", f"max_gsn - gsn_step_down, >= 0 within the level's limit; {_NONE}"),
    "at_bounds": ("text", f"the box bounds the design is on (B:upper K:lower), or none; {_NONE}"),
    "resolve_status": (
        "text",
        f"status of the design's gait solved afresh from the paper's initial state; {_NONE}",
    ),
    "resolve_speed": ("m/s", "the speed of that fresh solve; empty where it did not converge"),
    "resolve_distance": (
        "rad, m, rad/s, m/s",
        "max |z_fresh - z*| of that fresh solve; empty where it did not converge",
    ),
    "same_gait": (
        "bool",
        f"whether the fresh solve found the gait (resolve_distance < 1e-6); {_NONE}",
    ),
    "step_down_status": ("text", f"ok, or why the step-down tolerance was not measured; {_NONE}"),
    "step_down_tolerance": (
        "m",
        "largest step down up to which every step of the 2 mm grid is survived (0 if the "
        "first is not); empty where not measured",
    ),
    "step_down_first_failure": (
        "m",
        "the smallest step down not survived; empty where all up to the check's largest are",
    ),
    "step_down_failure": ("text", "why that step down failed; empty where none failed"),
    "passes_step_down": ("bool", "whether step_down_tolerance reaches min_step_down (2 mm)"),
    "non_dominated": (
        "bool",
        "verified, and no other verified design is as fast and as tolerant of a step down",
    ),
}

# -- trajectories.csv (inerjax translational) --------------------------------------------

_TRAJECTORIES = {"t_s": ("s", "sample time since the release from rest at the unloaded spring")}


# -- the rules -----------------------------------------------------------------------------


def per(numerator: str, denominator: str) -> str:
    """The unit of a derivative, in SWEEP_COLUMNS' style: ``("m/s", "N/m")`` gives
    ``"(m/s)/(N/m)"``, ``("m/s", "kg")`` ``"(m/s)/kg"`` and ``("1", "kg")`` ``"1/kg"``.

    Args:
        numerator: the unit of the output differentiated.
        denominator: the unit of the variable.

    Returns:
        The quotient, each side in parentheses where it holds a ``/`` or a space.
    """
    wrap = lambda unit: f"({unit})" if ("/" in unit or " " in unit) else unit
    return f"{wrap(numerator)}/{wrap(denominator)}"


def _description(name: str) -> str:
    """What the Params field ``name`` is (``robot.DESCRIPTIONS``)."""
    from inerjax.robot import DESCRIPTIONS

    return DESCRIPTIONS.get(name, f"the Params field {name}")


def _variable(template: str) -> _Rule:
    """A design variable's column (a name of ``units``): ``template`` with ``{var}``
    and ``{what}`` (its description) filled in."""

    def rule(column: str, units: Mapping[str, str]):
        if column not in units:
            return None
        return units[column], template.format(var=column, what=_description(column))

    return rule


def _gradient(outputs: Mapping[str, tuple[str, str]], where: str) -> _Rule:
    """``d<output>_d<variable>``: the implicit derivative of an output of ``outputs``
    in a variable of ``units``; ``where`` says where it is not available."""

    def rule(column: str, units: Mapping[str, str]):
        for label, (unit, what) in outputs.items():
            var = column.removeprefix(f"d{label}_d")
            if var != column and var in units:
                meaning = f"implicit derivative in {var} of {what}; empty where {where}"
                return per(unit, units[var]), meaning
        return None

    return rule


def _state_index(template: str) -> _Rule:
    """``z0`` ... ``z5``: a component of the fixed point z*; ``template`` with ``{what}``."""

    def rule(column: str, units: Mapping[str, str]):
        for i, (_, unit, what) in enumerate(_STATE):
            if column == f"z{i}":
                return unit, template.format(what=what)
        return None

    return rule


def _state_named(column: str, units: Mapping[str, str]):
    """``z_th1`` ... ``z_l1dot``: a component of the fixed point z* (sweep.csv)."""
    for name, unit, what in _STATE:
        if column == f"z_{name}":
            return unit, f"the fixed point z*'s {what} (post-impact state); empty if not converged"
    return None


def _complex(meanings: Mapping[str, str], none: str) -> _Rule:
    """``<name>_re``, ``<name>_im``: a part of the complex number ``meanings[name]``;
    ``none`` says what the cells hold where there is none."""

    def rule(column: str, units: Mapping[str, str]):
        for suffix, part in (("_re", "real"), ("_im", "imaginary")):
            base = column.removesuffix(suffix)
            if base != column and base in meanings:
                return "1", f"{part} part of {meanings[base]}; {none}"
        return None

    return rule


def _trajectory(column: str, units: Mapping[str, str]):
    """``z_m[<name>]``: one condition's z(t) in trajectories.csv."""
    if not (column.startswith("z_m[") and column.endswith("]")):
        return None
    return "m", (
        f"closed-form z(t), eq (26)/(27), of the condition {column[4:-1]} (Fig. 5's, then "
        "Fig. 6's): the body's displacement from the unloaded spring's point, upward positive"
    )


# -- the files -----------------------------------------------------------------------------


class _Spec(NamedTuple):
    """A file's columns: the writer's unit table (None: none), the named columns (unit
    None: the writer's table's) and the rules of the others (in the table, where one is)."""

    table: Mapping[str, str] | None
    named: Mapping[str, tuple[str | None, str]]
    rules: tuple[_Rule, ...] = ()


def _from_table(meanings: Mapping[str, str]) -> dict[str, tuple[None, str]]:
    """Named columns whose units are the writer's table's."""
    return {name: (None, meaning) for name, meaning in meanings.items()}


def _history() -> _Spec:
    z = "the trial's fixed point z*'s {what} (post-impact state); " + _NAN
    rules = (
        _variable("the trial design's {var}, {what}"),
        _gradient(_HISTORY_OUTPUTS, "the gait did not converge"),
        _state_index(z),
    )
    return _Spec(None, _HISTORY, rules)


def _pareto() -> _Spec:
    z = "the design's fixed point z*'s {what} (post-impact state); " + _NONE
    rules = (_variable("the level's design's {var}, {what}; " + _NONE), _state_index(z))
    return _Spec(None, _PARETO, rules)


def _map(status: str, nan: str) -> _Spec:
    axis = "the node's {var}, {what}: an axis of the map (the other variables: result.json)"
    return _Spec(None, _map_columns(status, nan), (_variable(axis),))


def _spec(name: str) -> _Spec | None:
    """The columns of the file ``name``, or None for a file inerjax does not write."""
    from inerjax.robot import STEP_COLUMNS
    from inerjax.sweep import BOUNDARY_COLUMNS, SWEEP_COLUMNS

    if name == "steps.csv":
        return _Spec(STEP_COLUMNS, {**_STEP_OWN, **_from_table(_STEP_MEANINGS)})
    if name == "sweep.csv":
        rules = (
            _gradient(_SWEEP_OUTPUTS, "not converged"),
            _complex(_SWEEP_MEANINGS, "empty where not converged"),
            _state_named,
        )
        return _Spec(SWEEP_COLUMNS, _from_table(_SWEEP_MEANINGS), rules)
    if name == "boundary.csv":
        rule = _complex(_BOUNDARY_MEANINGS, "empty where there is none")
        return _Spec(BOUNDARY_COLUMNS, _from_table(_BOUNDARY_MEANINGS), (rule,))
    if name == "history.csv":
        return _history()
    if name == "grid.csv":
        return _map(_GRID_STATUS, "no gait converged")
    if name == "branch_map.csv":
        return _map(_BRANCH_STATUS, "the node is off the branch")
    if name == "pareto.csv":
        return _pareto()
    if name == "trajectories.csv":
        return _Spec(None, _TRAJECTORIES, (_trajectory,))
    return None


def _column(spec: _Spec, column: str, units: Mapping[str, str]) -> tuple[str, str] | None:
    """``(unit, meaning)`` of one column, or None where ``spec`` does not describe it."""
    found = spec.named.get(column)
    if found is None and (spec.table is None or column in spec.table):
        found = next((f for rule in spec.rules if (f := rule(column, units)) is not None), None)
    if found is None:
        return None
    unit, meaning = found
    if spec.table is not None and column in spec.table:
        unit = spec.table[column]  # the writer's own table is the authority
    return (unit, meaning) if unit is not None else None


def describe(
    file: str, header: Sequence[str], units: Mapping[str, str] | None = None
) -> list[tuple[str, str, str]]:
    """(column, unit, meaning) for each column of ``header`` of the CSV ``file``.

    Args:
        file: the file's name, e.g. ``"history.csv"`` (a path is read by its name).
        header: its column names, in order (the first row of the file).
        units: the Params units, name to unit (default ``inerjax.robot.UNITS``): those of
            the design variables' columns and of the derivatives in them.

    Returns:
        One ``(column, unit, meaning)`` a column of ``header``, in its order: the SI unit
        (``"1"`` dimensionless, ``"text"``, ``"bool"``) and one sentence.

    Raises:
        KeyError: naming the file, for a file inerjax does not write, or naming the file
            and the column, for a column it does not know.
    """
    if units is None:
        from inerjax.robot import UNITS

        units = UNITS
    spec = _spec(PurePath(file).name)
    if spec is None:
        raise KeyError(f"{file}: not a CSV file inerjax writes")
    out = []
    for column in header:
        found = _column(spec, column, units)
        if found is None:
            raise KeyError(f"{file}: no description of the column {column!r}")
        out.append((column, *found))
    return out
