"""One vocabulary for every outcome inerjax reports, as optimistix's ``RESULTS``: each
member of :class:`Result` has one integer code (what traced code carries, an int32 in a
JAX array) and one message (what CSV and JSON files write, and what errors say).

The step map, rollouts, the gait solve, robustness, sweeps and the optimiser all draw
their statuses from it, so that no name has two meanings: ``Result.NO_GAIT`` is the
gait solve's "no gait" everywhere, and the gait sensitivity norm's "z_star is not a
fixed point" is a member of its own (``NOT_A_FIXED_POINT``). ``Result(code).message``
names any code; :func:`inerjax.gait.status_name` adds the failing step's reason to a
gait's ``STEP_FAILURE``.

The members are grouped by who reports them:

- the step map (:func:`inerjax.robot.step_map`, ``StepInfo.status``): ``OK`` and the
  failures ``FALL`` ... ``INVALID_STATE``; a rollout marks the steps after a failure
  ``NOT_RUN``;
- the gait solve (``Gait.status``): ``CONVERGED``, ``NOT_CONVERGED``, ``NO_GAIT``,
  ``STEP_FAILURE``, ``INVALID_PARAMETER``; ``RUNNING`` while it iterates;
- robustness (the norm's ``Sensitivity.status``, a tolerance's ``status``, a
  disturbed rollout's ``outcome``): ``OK``, ``NOT_A_FIXED_POINT``,
  ``FAILS_AT_FIXED_POINT``, ``NORM_DIVERGES``; ``SURVIVED``, ``STEP_FAILURE``,
  ``NOT_RECOVERED``;
- sweeps: ``PENDING`` (not computed yet), ``CONVERGED``;
- the optimiser's trials and starts: ``ACCEPTED``, ``UNSTABLE``, ``NO_GRADIENT``,
  ``BRANCH_JUMP``; ``RUNNING``, ``CONVERGED``, ``STALLED``, ``STEPS_EXHAUSTED``,
  ``NO_GAIT``; a map's node not reached is ``NOT_REACHED``.
"""

from __future__ import annotations

import enum

__all__ = ["Result"]


class Result(enum.IntEnum):
    """An outcome: an ``int`` (its code, usable in traced code) with a ``message``
    (what ``str()`` and an f-string give)."""

    message: str

    def __new__(cls, code: int, message: str):
        member = int.__new__(cls, code)
        member._value_ = code
        member.message = message
        return member

    # The step map's statuses (StepInfo.status): codes 0-7, as before the vocabulary.
    OK = 0, "ok"
    FALL = 1, "fall"
    COLLAPSE = 2, "leg collapse"
    NO_LIFTOFF = 3, "no lift-off"
    NO_TOUCHDOWN = 4, "no touch-down"
    ALPHA_DOMAIN = 5, "alpha out of domain"
    SCUFF = 6, "scuff"
    INVALID_STATE = 7, "non-finite state"
    NOT_RUN = 8, "not run"  # a rollout's step after its first failure
    # The gait solve's statuses (Gait.status).
    RUNNING = -1, "running"  # still iterating (the solve, an optimiser start)
    CONVERGED = 10, "converged"
    NOT_CONVERGED = 11, "not converged"
    NO_GAIT = 12, "no gait"
    STEP_FAILURE = 13, "step failure"
    INVALID_PARAMETER = 14, "invalid parameter"
    # Robustness: the gait sensitivity norm's and a tolerance's statuses, and the
    # outcome of a disturbed rollout (SURVIVED, STEP_FAILURE or NOT_RECOVERED).
    NOT_A_FIXED_POINT = 20, "no gait: z_star is not a fixed point of the step map"
    FAILS_AT_FIXED_POINT = 21, "step failure at z_star"
    NORM_DIVERGES = 22, "unstable gait: the norm's sum diverges"
    SURVIVED = 23, "survived"
    NOT_RECOVERED = 24, "not recovered"
    # Sweeps: a design on the grid not computed yet.
    PENDING = 30, "pending"
    # The optimiser: a trial's verdict (history.csv's reason), a start's end, a map's node.
    ACCEPTED = 40, "accepted"
    UNSTABLE = 41, "unstable (floquet_max >= 1)"
    NO_GRADIENT = 42, "gradient not finite"
    BRANCH_JUMP = 43, "branch jump"
    STALLED = 44, "stalled"
    STEPS_EXHAUSTED = 45, "steps exhausted"
    NOT_REACHED = 46, "not reached"
    AT_EDGE = 47, "stopped at an edge"  # an optimiser start: a rejected trial next to it

    def __str__(self) -> str:
        return self.message

    def __format__(self, spec: str) -> str:
        # f"{result}" is its message, as str(); a numeric spec formats the code.
        return self.message if not spec else format(int(self), spec)

    @classmethod
    def message_of(cls, code) -> str:
        """The message of a code (an int or a 0-d array), ``"unknown"`` for none."""
        try:
            return cls(int(code)).message
        except ValueError:
            return "unknown"
