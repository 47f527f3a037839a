"""The gaits an optimisation shows: the optimum's (the very gait the optimiser found,
solved warm from its z*) and the paper design's (solved fresh), with their one-step
trajectories for the figures (``GAIT_FIGURES`` of ``inerjax optimise``, drawn by
:func:`inerjax.plots.run_figures.optimisation_figures`)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from inerjax import gait
from inerjax.results import Result
from inerjax.robot import PAPER_VALUES, PARAM_FIELDS, Params, batch_params, step_trajectory

from ._problem import VARIABLES, DesignProblem

#: The gait figures, added to those of a run with the running model that found an
#: optimum: the optimum's gait (one step, the stick figure over ``ANIMATION_STEPS``
#: steps, its Floquet multipliers) and its comparison with the paper design's gait.
GAIT_FIGURES = (
    "gait_trajectory.png",
    "gait_animation.gif",
    "gait_floquet.png",
    "gait_comparison.png",
)
#: The paper's design (Section V), whose gait is compared with the optimum's [N/m, kg].
PAPER_DESIGN = (PAPER_VALUES["K"], PAPER_VALUES["B"])
#: Periodic steps of the optimum's gait in gait_animation.gif.
ANIMATION_STEPS = 3


class DesignGait(NamedTuple):
    """The periodic gait of one design: its Params, its :class:`inerjax.gait.Gait`
    (NumPy, one design), its record in result.json and, where asked for and the gait
    exists, the :class:`inerjax.robot.StepTrajectory` of one step from its fixed
    point (for the figures)."""

    params: Params
    gait: gait.Gait
    record: dict[str, Any]
    trajectory: Any = None


def gait_record(g: gait.Gait) -> dict[str, Any]:
    """A gait of one design as result.json records it (None where there is none)."""
    ok = int(g.status) == Result.CONVERGED
    num = lambda a: float(a) if ok else None
    return {
        "status": gait.status_name(g.status, g.step_status),
        **{f: num(getattr(g, f)) for f in gait.GAIT_OUTPUTS},
        "floquet_max": num(g.floquet_max),
        "stable": bool(g.stable) and ok,
        "floquet": [[float(x.real), float(x.imag)] for x in g.floquet] if ok else None,
        "z": [float(a) for a in g.z] if ok else None,
        "residual": float(g.residual),
    }


def design_gaits(
    problem: DesignProblem,
    optimum: tuple | None = None,
    trajectories: bool = False,
) -> dict[str, DesignGait]:
    """The gait of the paper's design (:data:`PAPER_DESIGN`, every other Params field
    from ``problem.base``) solved as find_gait solves it, from the paper's initial
    state, and, given ``optimum = (design, z)`` (``design``: a mapping of Params fields
    to values, the optimum's variables; or the older ``(K, B, z)``), the optimum's gait
    solved warm from its fixed point ``z`` (the very gait the optimiser found, now with
    its Floquet multipliers): ``{"optimum": ..., "paper_design": ...}``. One call of the gait
    engine's shared program (no new compilation); ``trajectories`` adds each gait's
    one-step trajectory (:func:`inerjax.robot.step_trajectory`)."""
    if optimum is not None and len(optimum) == 3:  # the older (K, B, z)
        optimum = ({"K": optimum[0], "B": optimum[1]}, optimum[2])
    designs = {} if optimum is None else {"optimum": optimum}
    designs["paper_design"] = (dict(zip(VARIABLES, PAPER_DESIGN)), None)
    chosen = {
        name: problem.base.replace(**{k: float(v) for k, v in d.items()})
        for name, (d, _) in designs.items()
    }
    theta = np.array([[float(q.K), float(q.B)] for q in chosen.values()])
    guess = np.stack(
        [np.zeros(6) if z is None else np.asarray(z, float) for _, z in designs.values()]
    )
    fresh = np.array([z is None for _, z in designs.values()])
    rows = {f: np.array([float(getattr(q, f)) for q in chosen.values()]) for f in PARAM_FIELDS}
    p = batch_params(problem.base, **rows)
    sol = gait.solve(
        p,
        guess,
        fresh,
        names=VARIABLES,
        settings=problem.settings,
        options=problem.newton,
        floquet=False,
    )
    out = {}
    for i, name in enumerate(designs):
        g = gait.Gait(*[np.asarray(a)[i] for a in sol.gait])
        params = chosen[name]
        design = {k: float(v) for k, v in designs[name][0].items()}
        record = {"K": float(theta[i, 0]), "B": float(theta[i, 1]), **design, **gait_record(g)}
        traj = None
        if trajectories and int(g.status) == Result.CONVERGED:
            traj = step_trajectory(g.z, params, problem.settings)
        out[name] = DesignGait(params, g, record, traj)
    return out


def gaits_summary(gaits: dict[str, DesignGait]) -> dict[str, Any]:
    """result.json's ``paper_design`` (with the optimum's speed gain over it) and
    ``optimum_gait`` (the gait drawn, with its Floquet multipliers)."""
    paper = dict(gaits["paper_design"].record)
    out: dict[str, Any] = {"paper_design": paper}
    if "optimum" in gaits:
        best = gaits["optimum"].record
        out["optimum_gait"] = best
        both = best["speed"] is not None and paper["speed"] is not None
        gain = best["speed"] - paper["speed"] if both else None
        paper["optimum_minus_paper_design_speed"] = gain
    return out
