"""Test configuration: the physics runs in float64, switched on here at the entry point.

Compiled programs are kept in a persistent JAX compilation cache under
``.pytest_cache/jax`` (exported as ``JAX_COMPILATION_CACHE_DIR`` so that subprocesses,
such as the CLI and notebook kernels started by the tests, share it): the same solver
compiled by two test modules, or by a test and a subprocess, is compiled once.
"""

import os
from pathlib import Path

import jax

_CACHE = Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update(
    "jax_persistent_cache_min_compile_time_secs",
    float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
)


class TraceCounter:
    """Counts the programs JAX traces (``jit`` tracing events) while it is active, by
    function name: a second call of a jitted function with new values in the same
    shapes must trace nothing."""

    def __init__(self):
        self.names: list[str] = []

    def __call__(self, event: str, duration: float, **kwargs) -> None:
        if event == "/jax/core/compile/jaxpr_trace_duration":
            self.names.append(str(kwargs.get("fun_name", "")))

    def __enter__(self) -> "TraceCounter":
        jax.monitoring.register_event_duration_secs_listener(self)
        return self

    def __exit__(self, *exc) -> None:
        jax.monitoring.unregister_event_duration_listener(self)

    def count(self, name: str) -> int:
        return sum(n == name for n in self.names)


# -- the two tiers: ``pytest -q`` runs the quick one, ``pytest -q --all`` (CI) both --------


def pytest_addoption(parser):
    parser.addoption(
        "--all",
        action="store_true",
        help="run the slow tier too (the README's test command and CI do); by default "
        "pytest runs the quick tier, the tests not marked slow",
    )


def pytest_collection_modifyitems(config, items):
    """Leave out the slow tier unless ``--all`` is given or ``-m`` chooses the tests."""
    if config.getoption("--all") or config.getoption("markexpr"):
        return
    slow = [item for item in items if "slow" in item.keywords]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if "slow" not in item.keywords]
