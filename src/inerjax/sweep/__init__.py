"""Sweeps of gaits over a K x B grid by continuation along K lines, with the stability boundary, kept in a resumable run folder."""

from inerjax.sweep._files import (
    BOUNDARY_COLUMNS,
    SWEEP_COLUMNS,
    SweepResult,
    read_csv,
)
from inerjax.sweep._spec import (
    SweepSpec,
    grid_count,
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
    "SweepResult",
    "SweepSpec",
    "grid_count",
    "load_sweep",
    "parse_grid",
    "read_csv",
    "run_sweep",
    "summary",
]
