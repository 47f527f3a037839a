"""Run folders (the one writer of every file a command puts in one), the calls a run keeps so that it resumes, and job estimates."""

from inerjax.runs._budget import (
    check,
    format_duration,
    optimise_estimate,
    pareto_estimate,
    simulate_estimate,
    sweep_estimate,
    translational_estimate,
)
from inerjax.runs._checkpoint import (
    CALLS_FOLDER,
    kept_in,
    memoised,
    resumed_text,
    source_digest,
    source_files,
)
from inerjax.runs._rundir import (
    RunFolder,
    RunFolderError,
    WriteError,
    json_text,
    package_version,
    records_table,
    run_record,
    savez,
    versioned,
    write_csv,
    write_json,
)

__all__ = [
    "CALLS_FOLDER",
    "RunFolder",
    "RunFolderError",
    "WriteError",
    "check",
    "format_duration",
    "json_text",
    "kept_in",
    "memoised",
    "optimise_estimate",
    "package_version",
    "pareto_estimate",
    "records_table",
    "resumed_text",
    "run_record",
    "savez",
    "simulate_estimate",
    "source_digest",
    "source_files",
    "sweep_estimate",
    "translational_estimate",
    "versioned",
    "write_csv",
    "write_json",
]
