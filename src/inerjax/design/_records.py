"""A front design's record (one row of ``pareto.csv``) and its checks: the fresh
re-solve from the paper's initial state and the nonlinear step-down tolerance; and the
reference designs a front is drawn with (the paper's design, the fast optimum, the
robust end), scored like the front."""

from __future__ import annotations

from typing import Any

import numpy as np

from inerjax import gait, runs
from inerjax.results import Result
from inerjax.robot import PAPER_VALUES

from ._active_set import at_bounds
from ._problem import DesignProblem, design_params, gsn_columns
from ._result import SAME_GAIT_TOL, Iterate


def fresh_solves(problem: DesignProblem, thetas):
    """The designs ``thetas`` (n, d) solved as :func:`inerjax.gait.find_gait` solves
    them, from the paper's initial state, in one call of the problem's own engine
    program (its variables' configuration: the optimiser's, no other to compile)."""
    theta = np.atleast_2d(np.asarray(thetas, float))
    sol = gait.solve(
        problem.params(theta),
        None,
        True,
        names=problem.variables,
        settings=problem.settings,
        options=problem.newton,
        floquet=False,
    )
    return sol.gait


def step_down_check(
    problem: DesignProblem, theta, z, max_size: float, ahead=None
) -> gait.Tolerance:
    """The step-down tolerance of design ``theta`` at its fixed point ``z``, on the
    default 2 mm grid up to ``max_size``, rolled out until the first size not survived.
    ``ahead`` (:func:`checks_ahead`'s): the check it made ahead, where it did."""
    found, tol = (False, None) if ahead is None else ahead.take(design_key(theta, z))
    if found:
        return tol
    p = design_params(problem, theta)
    return gait.tolerance(
        p,
        np.asarray(z),
        "step_down",
        max_size=max_size,
        settings=problem.settings,
        until_failure=True,
    )


def checks_ahead(problem: DesignProblem, max_size: float) -> runs.Ahead:
    """Step-down checks made ahead (:class:`inerjax.runs.Ahead`: on one thread at the
    lowest priority, in the time a front's runs leave a core idle), for designs known
    before their checks are due (the two ends' designs, a level's once its starts have
    stopped): :func:`check_ahead` adds one; :func:`step_down_check` given it takes the
    check from there. Close it when done."""

    def check(theta, z) -> gait.Tolerance:
        with gait.one_thread():  # one core: the run beside it has the other
            return step_down_check(problem, theta, z, max_size)

    return runs.Ahead(check)


def check_ahead(ahead, row: Iterate | None) -> None:
    """Give ``row``'s design (if any) to ``ahead`` (:func:`checks_ahead`) for its
    step-down check."""
    if row is not None:
        ahead.add(design_key(row.theta, row.z), row.theta, row.z)


def check_designs(
    problem: DesignProblem, thetas, zs, max_size: float, say=None, ahead=None
) -> list[dict[str, Any]]:
    """Each design's fresh re-solve from the paper's initial state (one batched call,
    :func:`fresh_solves`) and its step-down tolerance at its ``z`` (rolled out until
    the first failure; those ``ahead`` has started are taken last, so that its one core
    is not waited for while there are others to roll out); ``say`` (a progress
    callback) hears of each design's."""
    g = fresh_solves(problem, thetas)
    keys = [design_key(theta, z) for theta, z in zip(thetas, zs)]
    order = sorted(range(len(keys)), key=lambda i: ahead is not None and ahead.started(keys[i]))
    out: list[dict[str, Any]] = [{} for _ in keys]
    for done, i in enumerate(order):
        theta, z = thetas[i], zs[i]
        ok = int(g.status[i]) == Result.CONVERGED
        z_fresh = np.asarray(g.z[i], float)
        distance = float(np.max(np.abs(z_fresh - np.asarray(z)))) if ok else None
        tol = step_down_check(problem, theta, z, max_size, ahead)
        out[i] = {
            "resolve_status": gait.status_name(int(g.status[i]), int(g.step_status[i])),
            "resolve_speed": float(g.speed[i]) if ok else None,
            "resolve_distance": distance,
            "same_gait": bool(distance is not None and distance < SAME_GAIT_TOL),
            "step_down_status": tol.reason,
            "step_down_tolerance": tol.tolerance,
            "step_down_first_failure": tol.first_failure,
            "step_down_failure": tol.failure_reason,
        }
        if say is not None:
            size = "n/a" if tol.tolerance is None else f"{tol.tolerance:.3f} m"
            say(f"checked {done + 1} of {len(zs)} (design {i + 1}): step-down tolerance {size}")
    return out


def check_rows(
    problem: DesignProblem, rows, max_size: float, checked: dict, say=None, ahead=None
) -> None:
    """The checks of the designs of ``rows`` (Iterates or None) not yet in ``checked``
    (by :func:`design_key`), in one batch (:func:`check_designs`), added to it."""
    new = {}
    for r in rows:
        key = None if r is None else design_key(r.theta, r.z)
        if key is not None and key not in checked:
            new.setdefault(key, r)
    if new:
        todo = list(new.values())
        thetas, zs = [r.theta for r in todo], [r.z for r in todo]
        results = check_designs(problem, thetas, zs, max_size, say, ahead)
        checked.update(zip(new, results))


def design_key(theta, z) -> tuple[float, ...]:
    """A design by its variables and fixed point, to the bit: two levels (or a level and
    a reference) with the same key are the same design, checked once."""
    return (*map(float, theta), *map(float, z))


def record_key(problem: DesignProblem, record: dict[str, Any]) -> tuple[float, ...]:
    """:func:`design_key` of a record of ``pareto.csv``."""
    return design_key([record[n] for n in problem.variables], [record[f"z{i}"] for i in range(6)])


def design_record(
    problem, limit, row: Iterate | None, end, refined, max_size, min_step, checked=None
):
    """One row of pareto.csv (every key present, None where no design was found;
    ``level`` is numbered once the runs' records are merged). ``checked`` (a dict) keeps
    the checks of the designs seen, by their variables and fixed point to the bit: a
    design that is several levels' design is checked once."""
    out: dict[str, Any] = {"level": None, "max_gsn": float(limit), "refined": bool(refined)}
    out["found"] = row is not None
    out["source_start"] = None if row is None else row.start
    out["source_end"] = end
    out["source_iteration"] = None if row is None else row.iteration
    out.update({n: None if row is None else row.value(n) for n in problem.variables})
    keys = ("speed", "floquet_max", "max_compression", "gsn_step_down")
    out.update({k: None if row is None else getattr(row, k) for k in keys})
    out["stability_slack"] = None if row is None else problem.margin - row.floquet_max
    out["gsn_slack"] = None if row is None else float(limit) - row.gsn_step_down
    out["at_bounds"] = None if row is None else at_bounds(problem, row.theta)
    checks = {}
    if row is not None:
        seen = {} if checked is None else checked
        check_rows(problem, [row], max_size, seen)
        checks = seen[design_key(row.theta, row.z)]
    out.update({k: checks.get(k) for k in CHECK_KEYS})
    tol = checks.get("step_down_tolerance")
    out["passes_step_down"] = bool(tol is not None and tol >= min_step - 1e-12)
    out["non_dominated"] = False
    out.update({f"z{i}": None if row is None else row.z[i] for i in range(6)})
    return out


#: The keys of :func:`check_designs` in a record.
CHECK_KEYS = (
    "resolve_status",
    "resolve_speed",
    "resolve_distance",
    "same_gait",
    "step_down_status",
    "step_down_tolerance",
    "step_down_first_failure",
    "step_down_failure",
)


def reference(
    problem: DesignProblem, theta, z, max_size: float, checked=(), ahead=None
) -> dict[str, Any]:
    """Speed, GSN and step-down tolerance of a design at its fixed point ``z``. The
    tolerance of a design that is one of the ``checked`` records (the same variables and
    fixed point, to the bit) is that record's: the same rollouts, not run again. The
    rollouts come first: they do not need the norm's program, which may still be
    compiling on its own thread (:func:`inerjax.gait.prepare`)."""
    key = design_key(theta, z)
    same = [r for r in checked if r["found"] and record_key(problem, r) == key]
    if same:
        tolerance = same[0]["step_down_tolerance"]
    else:
        tolerance = step_down_check(problem, theta, z, max_size, ahead).tolerance
    gsn = float(
        gsn_columns(problem, np.asarray([theta]), [Result.CONVERGED], np.asarray([z]))[0][0]
    )
    return {
        "theta": [float(v) for v in theta],
        "gsn_step_down": gsn,
        "step_down_tolerance": tolerance,
    }


def paper_reference(problem: DesignProblem, max_size: float) -> dict[str, Any] | None:
    """The paper's design (its values of the variables, solved fresh from the paper's
    initial state) scored like the front; None where that solve finds no gait. It
    depends on nothing a front computes, so a front scores it while its robust end runs."""
    paper_theta = [PAPER_VALUES.get(n, float(getattr(problem.base, n))) for n in problem.variables]
    g = fresh_solves(problem, [paper_theta])
    if int(g.status[0]) != Result.CONVERGED:
        return None
    paper = reference(problem, paper_theta, np.asarray(g.z[0]), max_size)
    return {"speed": float(g.speed[0]), **paper}


def references(
    problem, paper, fast: Iterate, robust: Iterate | None, max_size: float, checked=(), ahead=None
):
    """The paper's design (``paper``: :func:`paper_reference`'s record, or None where
    it has no gait), the fast optimum and the robust end (when there is one), scored
    like the front (a design among the ``checked`` records keeps its record's
    tolerance: :func:`reference`)."""
    out = {} if paper is None else {"paper_design": paper}
    ends = {"fast_optimum": fast, "robust_end": robust}
    for name, row in ends.items():
        if row is not None:
            ref = reference(problem, row.theta, row.z, max_size, checked, ahead)
            out[name] = {"speed": row.speed, **ref}
    return out
