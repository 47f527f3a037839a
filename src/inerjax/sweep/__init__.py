"""Sweeps of gaits over a K x B grid by continuation along K lines, with the stability boundary, kept in a resumable run folder."""

from inerjax.sweep._files import (
    BOUNDARY_COLUMNS,
    SWEEP_COLUMNS,
)
from inerjax.sweep._spec import (
    SweepSpec,
    parse_grid,
)
from inerjax.sweep._sweep import (
    load_sweep,
    run_sweep,
    summary,
)

__all__ = [
    "BOUNDARY_COLUMNS",
    "SWEEP_COLUMNS",
    "SweepSpec",
    "load_sweep",
    "parse_grid",
    "run_sweep",
    "summary",
]
