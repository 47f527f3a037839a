"""What a sweep computes: the K x B grid (and the grid grammar of the command line), the
parameters held fixed, the continuation's steps and the solver's options."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from inerjax.gait import NewtonOptions
from inerjax.robot import PAPER_VALUES, PARAM_FIELDS, Params, Settings

# -- grids -------------------------------------------------------------------------------


def _grid_parts(tokens: str | Sequence[str | float], name: str):
    """Each grid token as ``(start, stop, n)`` (a number is ``(v, v, 1)``), checked: the
    one grammar of :func:`parse_grid` and :func:`grid_count`."""
    if isinstance(tokens, str | float | int):
        tokens = [tokens]
    for token in tokens:
        if isinstance(token, str) and ":" in token:
            parts = token.split(":")
            if len(parts) != 3:
                raise ValueError(f"{name} range {token!r} must be START:STOP:N")
            try:
                start, stop = float(parts[0]), float(parts[1])
            except ValueError:
                raise ValueError(
                    f"{name} range {token!r}: START and STOP must be numbers"
                ) from None
            try:
                n = int(parts[2])
            except ValueError:
                raise ValueError(f"{name} range {token!r}: N must be an integer") from None
            if n < 1:
                raise ValueError(f"{name} range {token!r}: N must be >= 1, got {n}")
            if not (math.isfinite(start) and math.isfinite(stop)):
                raise ValueError(f"{name} range {token!r}: START and STOP must be finite")
            if stop < start:
                raise ValueError(f"{name} range {token!r}: STOP ({stop:g}) < START ({start:g})")
            if n > 1 and stop == start:
                raise ValueError(f"{name} range {token!r}: STOP = START with N = {n} > 1")
            yield start, stop, n
        else:
            try:
                value = float(token)
            except ValueError:
                raise ValueError(
                    f"{name} value {token!r} is neither a number nor START:STOP:N"
                ) from None
            yield value, value, 1


def parse_grid(tokens: str | Sequence[str | float], name: str = "value") -> np.ndarray:
    """Grid values from tokens.

    Args:
        tokens: one token or a sequence of them, each a number or ``START:STOP:N`` (N
            evenly spaced values from START to STOP inclusive; N = 1 gives START), in
            the grid's units (K in N/m, B in kg).
        name: what the grid is, for the error messages.

    Returns:
        The values (m,), float, in the tokens' order and units.

    Raises:
        ValueError: with a readable message for N < 1, STOP < START, STOP = START with
            N > 1, a START or STOP that is not finite, or a malformed token.
    """
    values: list[float] = []
    for start, stop, n in _grid_parts(tokens, name):
        values.extend(np.linspace(start, stop, n).tolist() if n > 1 else [start])
    return np.asarray(values, dtype=float)


def grid_count(tokens: str | Sequence[str | float], name: str = "value") -> int:
    """How many values :func:`parse_grid` gives for ``tokens``, counted without building
    them (so that an absurd grid is refused before its arrays exist), with its checks
    and its errors.

    Args:
        tokens: the tokens of :func:`parse_grid`.
        name: what the grid is, for the error messages.

    Returns:
        The number of values.

    Raises:
        ValueError: as :func:`parse_grid`.
    """
    return sum(n for _, _, n in _grid_parts(tokens, name))


#: Newton settings of a sweep: from a predicted guess a gait converges in 3-6
#: iterations, so a step that needs more than 20 is rejected (and halved) early.
SWEEP_NEWTON = NewtonOptions(max_iterations=20)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep computes; two sweeps with equal specs give equal results.

    ``K`` [N/m] and ``B`` [kg] are the grid (any order of distinct K; B strictly
    increasing, the continuation's order); ``params`` the other ``Params`` fields
    (defaults the paper's). ``anchor_K``: the K of the B = 0 design whose gait starts
    the branch. ``max_dK`` [N/m] and ``max_dB`` [kg] bound a continuation step
    (``max_dB`` defaults to the grid spacing); ``resolution`` [kg] is how precisely
    branch ends and stability boundaries are located; ``jump_tol`` the largest Newton
    correction ``max |z - z_guess|`` accepted as the same branch; ``chunk`` the
    number of K lines solved together (one compiled batch).
    """

    K: tuple[float, ...]
    B: tuple[float, ...]
    params: tuple[tuple[str, float], ...] = ()
    anchor_K: float = PAPER_VALUES["K"]
    max_dK: float = 10.0
    max_dB: float | None = None
    resolution: float = 1e-6
    jump_tol: float = 0.05
    chunk: int = 32
    settings: Settings = Settings()
    options: NewtonOptions = SWEEP_NEWTON

    def __post_init__(self):
        K = parse_grid(list(self.K), "K") if not isinstance(self.K, np.ndarray) else self.K
        B = parse_grid(list(self.B), "B") if not isinstance(self.B, np.ndarray) else self.B
        K, B = np.asarray(K, float).ravel(), np.asarray(B, float).ravel()
        if K.size < 1 or B.size < 1:
            raise ValueError("the grid needs at least one K and one B value")
        if not np.all(np.isfinite(K)) or not np.all(K > 0):
            raise ValueError(f"K must be finite and > 0, got {K.tolist()}")
        if len(set(K.tolist())) != K.size:
            raise ValueError(f"K values must be distinct, got {K.tolist()}")
        if not np.all(np.isfinite(B)):
            raise ValueError(f"B must be finite, got {B.tolist()}")
        if np.any(B < 0):
            raise ValueError(f"B must be >= 0 (an inertance), got {B.min():g}")
        if B.size > 1 and not np.all(np.diff(B) > 0):
            raise ValueError("B values must be strictly increasing (the continuation's order)")
        params = dict(self.params)
        bad = [n for n in params if n not in PARAM_FIELDS or n in ("K", "B")]
        if bad:
            raise ValueError(
                f"params {bad}: give K and B as the grid; other fields: {PARAM_FIELDS}"
            )
        Params(**params)  # validates the values
        if not (self.anchor_K > 0 and math.isfinite(self.anchor_K)):
            raise ValueError(f"anchor_K must be finite and > 0, got {self.anchor_K}")
        for f in ("max_dK", "resolution", "jump_tol"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{f} must be finite and > 0, got {v}")
        if self.max_dB is not None and not (math.isfinite(self.max_dB) and self.max_dB > 0):
            raise ValueError(f"max_dB must be finite and > 0, got {self.max_dB}")
        if int(self.chunk) < 1:
            raise ValueError(f"chunk must be >= 1, got {self.chunk}")
        object.__setattr__(self, "K", tuple(float(k) for k in K))
        object.__setattr__(self, "B", tuple(float(b) for b in B))
        object.__setattr__(self, "params", tuple(sorted((n, float(v)) for n, v in params.items())))
        object.__setattr__(self, "chunk", int(self.chunk))

    @property
    def step_B(self) -> float:
        """The largest continuation step in B [kg]."""
        if self.max_dB is not None:
            return float(self.max_dB)
        if len(self.B) > 1:
            return float(np.min(np.diff(self.B)))
        return 1e-4

    @property
    def base(self) -> Params:
        return Params(**dict(self.params))

    def record(self) -> dict[str, Any]:
        """The spec as JSON-able data: what config.json stores and resume compares."""
        return {
            "K": list(self.K),
            "B": list(self.B),
            "params": {
                n: float(getattr(self.base, n)) for n in PARAM_FIELDS if n not in ("K", "B")
            },
            "anchor_K": self.anchor_K,
            "max_dK": self.max_dK,
            "max_dB": self.step_B,
            "resolution": self.resolution,
            "jump_tol": self.jump_tol,
            "chunk": self.chunk,
            "settings": dataclasses.asdict(self.settings),
            "options": self.options._asdict(),
        }


def spec_from_record(r: dict[str, Any]) -> SweepSpec:
    """The SweepSpec of ``SweepSpec.record()``."""
    return SweepSpec(
        K=tuple(r["K"]),
        B=tuple(r["B"]),
        params=tuple((n, v) for n, v in r["params"].items() if v != PAPER_VALUES[n]),
        anchor_K=r["anchor_K"],
        max_dK=r["max_dK"],
        max_dB=r["max_dB"],
        resolution=r["resolution"],
        jump_tol=r["jump_tol"],
        chunk=r["chunk"],
        settings=Settings(**r["settings"]),
        options=NewtonOptions(**r["options"]),
    )
