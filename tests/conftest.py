"""Test configuration: the physics runs in float64, switched on here at the entry point.

Compiled programs are kept in a persistent JAX compilation cache under
``.pytest_cache/jax`` (exported as ``JAX_COMPILATION_CACHE_DIR`` so that subprocesses,
such as the CLI and notebook kernels started by the tests, share it): the same solver
compiled by two test modules, or by a test and a subprocess, is compiled once.
"""

import os
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest

_CACHE = Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
# One engine thread a process: the two test workers use the two cores already (the
# engine's threads are tested on their own, tests/test_gait.py).
os.environ.setdefault("INERJAX_THREADS", "1")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update(
    "jax_persistent_cache_min_compile_time_secs",
    float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
)


# -- what several modules check: computed once a session ---------------------------------

#: The main sweep (test_sweep.py, and the sweep notebook's own grid): K = 1500 folds
#: near B = 1.81 g, K = 1525 loses stability by period doubling near B = 3.22 g, K = 1550
#: stays stable up to 3.6 g.
MAIN_K = ["1500", "1525", "1550"]
MAIN_B = "0:0.0036:4"


@pytest.fixture(scope="session")
def main_sweep(tmp_path_factory):
    """``inerjax sweep --K MAIN_K --B MAIN_B --out DIR``: the sweep's one end-to-end
    run (its folder)."""
    from inerjax.cli import main

    out = tmp_path_factory.mktemp("sweep") / "main"
    assert main(["sweep", "--K", *MAIN_K, "--B", MAIN_B, "--out", str(out)]) == 0
    return out


#: Members of a call of the shared batched step map (padded): one compiled program for
#: every module that checks single steps.
STEP_BATCH = 16


@pytest.fixture(scope="session")
def batched_step():
    """The step map vmapped over ``(z, Params)`` and jitted: call it through
    :func:`run_batch`, which pads every call to ``STEP_BATCH`` members."""
    from inerjax import robot as hybrid

    return jax.jit(jax.vmap(hybrid.step_map))


def run_batch(batched_step, zs, ps):
    """The compiled batched step map on any number of ``(z, Params)`` pairs (``ps`` a
    list of scalar Params, one a state), padded to ``STEP_BATCH`` members a call so
    that it never recompiles: NumPy ``(z_next, info)`` with a leading axis."""
    zs = np.asarray(zs, dtype=float)
    outs = []
    stack = lambda ps: jax.tree_util.tree_map(lambda *xs: jax.numpy.stack(xs), *ps)
    for k in range(0, len(zs), STEP_BATCH):
        n = min(STEP_BATCH, len(zs) - k)
        pad = STEP_BATCH - n
        z_chunk = np.concatenate([zs[k : k + n], np.repeat(zs[k + n - 1 : k + n], pad, 0)])
        p_chunk = ps[k : k + n] + [ps[k + n - 1]] * pad
        z_next, info = batched_step(jax.numpy.asarray(z_chunk), stack(p_chunk))
        outs.append(jax.tree_util.tree_map(lambda x, n=n: np.asarray(x)[:n], (z_next, info)))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)


# -- the notebooks (test_notebooks.py; the sweep notebook's in test_sweep.py) ---------------

ROOT = Path(__file__).resolve().parent.parent

#: Per notebook: lines its stored outputs must contain, and how many figures they show.
NOTEBOOKS = {
    "optimise": (["active constraints: stability, K max", "same gait as the optimiser's: True"], 2),
    "sweep": (["designs in the sweep: 12", "period doubling", "fold"], 5),
    "robust_design": (["K, B + gains at equal speed", "re-solve to the same gait"], 1),
}


def load_module(name: str, path: Path):
    """The script at ``path`` (a benchmark or an experiment) as the module ``name``."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_runner():
    """``experiments/run_notebooks.py`` as a module: it executes and compares notebooks."""
    return load_module("inerjax_run_notebooks", ROOT / "experiments" / "run_notebooks.py")


def assert_notebook_is_fresh(name: str, workdir: Path, seeded: dict | None = None) -> None:
    """The notebook ``name`` is stored with its outputs and figures, and executing it as
    stored (in ``workdir``, laid out like the repository) prints the same numbers.
    ``seeded`` maps a run folder the notebook computes (relative to the repository) to
    a folder a session fixture computed with the same arguments: the notebook's run
    then reads it back (its resume), so its numbers are those the current code computed
    in this session, without computing them twice."""
    import shutil

    import nbformat

    runner = load_runner()
    for folder, source in (seeded or {}).items():
        shutil.copytree(source, Path(workdir) / folder)
    path = ROOT / "notebooks" / f"{name}.ipynb"
    stored = nbformat.read(path, as_version=4)
    expected, figures = NOTEBOOKS[name]
    outputs = runner.cell_outputs(stored).values()
    text = "".join(t for t, _ in outputs)
    for line in expected:
        assert line in text, f"{path.name} is stored without {line!r}"
    assert sum(n for _, n in outputs) == figures, f"{path.name} is stored without its figures"
    fresh = runner.execute(path, workdir)
    found = runner.differences(stored, fresh)
    assert not found, (
        f"{path.name}'s stored outputs are not the code's; regenerate them with "
        "python experiments/run_notebooks.py\n" + "\n".join(found[:20])
    )


def assert_columns_described(folder: Path, files: list[str]) -> None:
    """The run folder's columns.csv describes every column of each CSV of ``files``, in
    order, with a meaning (none "(not described)"), and no other file."""
    import csv

    with (folder / "columns.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["file"] for r in rows] == [
        name for name in files for _ in next(csv.reader((folder / name).open()))
    ]
    for name in files:
        header = next(csv.reader((folder / name).open(newline="")))
        assert [r["column"] for r in rows if r["file"] == name] == header, name
    assert all(r["meaning"] and r["meaning"] != "(not described)" for r in rows), rows


def assert_figure(path, min_size=(400, 300), min_colours=16) -> tuple[int, int]:
    """``path`` is a PNG image of at least ``min_size`` pixels that draws something (at
    least ``min_colours`` distinct colours: not a blank canvas); returns its size."""
    from PIL import Image

    assert Path(path).read_bytes().startswith(b"\x89PNG\r\n\x1a\n"), path
    with Image.open(path) as im:
        assert im.format == "PNG", path
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1], (path, im.size)
        colours = im.convert("RGB").getcolors(maxcolors=1 << 24)
        assert len(colours) >= min_colours, (path, len(colours))
        return im.size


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
    """Leave out the slow tier unless ``--all`` is given or ``-m`` chooses the tests, and
    the multihost test (two processes under ``jax.distributed``) unless ``-m`` does."""
    if config.getoption("markexpr"):
        return
    left_out = ("multihost",) if config.getoption("--all") else ("slow", "multihost")
    out = [item for item in items if any(m in item.keywords for m in left_out)]
    if out:
        config.hook.pytest_deselected(items=out)
        items[:] = [item for item in items if item not in out]


# -- the compile report and budget ------------------------------------------------------

#: Distinct large compiled programs that a whole tier may build from an empty cache (a
#: clean clone, as CI runs it): the whole suite (``pytest -q --all``) and the quick tier
#: (``pytest -q``). They are counted as the persistent cache's new entries (every test
#: process's, subprocesses included) of at least ``PROGRAM_BYTES``: the programs that
#: hold the step map's integration loop (195 kB to 2 MB compressed; each compiles in 3 s
#: or more), not the small ones (90 kB or less) that the cache keeps only when they take
#: over its 1 s threshold, which depends on the machine's load. Measured on 2026-12-20 (a
#: clean clone, 2 cores): 15 and 8. A new large program fails the run; raise the budget
#: deliberately, with the reason, when one is needed.
PROGRAM_BUDGET = {"all": 15, "quick": 8}
PROGRAM_BYTES = 150_000
#: The report lists this process's XLA compilations of at least HEAVY_S seconds.
HEAVY_S = 1.0


class CompileLog:
    """XLA compilations of this process (name, seconds, whether the persistent cache
    served it) from jax's monitoring events, and the jaxpr tracing time."""

    def __init__(self):
        self.programs: list[tuple[str, float, bool]] = []
        self.trace_s = 0.0
        self.compile_s = 0.0
        self._hit = threading.local()

    def event(self, event: str, **kwargs) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            self._hit.value = True

    def duration(self, event: str, duration: float, **kwargs) -> None:
        if event == "/jax/core/compile/jaxpr_trace_duration":
            self.trace_s += duration
        elif event == "/jax/core/compile/backend_compile_duration":
            hit = getattr(self._hit, "value", False)
            self._hit.value = False
            self.compile_s += duration
            if hit or duration >= HEAVY_S:
                self.programs.append((str(kwargs.get("fun_name", "")), duration, hit))


COMPILES = CompileLog()
jax.monitoring.register_event_listener(COMPILES.event)
jax.monitoring.register_event_duration_secs_listener(COMPILES.duration)


def _cache_entries(min_bytes: int = 0) -> set[str]:
    """The persistent cache's compiled programs (every process's) of at least
    ``min_bytes``, by file name."""
    return {p.name for p in _CACHE.glob("*-cache") if p.stat().st_size >= min_bytes}


_CACHE_AT_START = _cache_entries()


def _new_large() -> set[str]:
    """The large programs (``PROGRAM_BYTES``) compiled since the session started."""
    return _cache_entries(PROGRAM_BYTES) - _CACHE_AT_START


_START = time.perf_counter()


def _whole_tier(config) -> str | None:
    """ "all" or "quick" when this run is a whole tier (no paths, -k or -m chosen)."""
    if config.args_source != pytest.Config.ArgsSource.TESTPATHS:
        return None
    if config.getoption("keyword") or config.getoption("markexpr"):
        return None
    return "all" if config.getoption("--all") else "quick"


def _is_worker(config) -> bool:
    """Whether this process is a pytest-xdist worker (the suite runs on two)."""
    return hasattr(config, "workerinput")


def pytest_testnodedown(node, error):
    """pytest-xdist: a worker's compile log joins the controller's."""
    data = getattr(node, "workeroutput", {}).get("compiles")
    if data:
        COMPILES.programs += [tuple(p) for p in data["programs"]]
        COMPILES.trace_s += data["trace_s"]
        COMPILES.compile_s += data["compile_s"]


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if _is_worker(config):
        return
    programs = COMPILES.programs
    compiled = [p for p in programs if not p[2]]
    new = _cache_entries() - _CACHE_AT_START
    tr = terminalreporter
    tr.section("compiled programs")
    tr.write_line(
        f"the test processes built {len(programs)} programs: {len(compiled)} compiled "
        f"(XLA >= {HEAVY_S:g} s each, {sum(p[1] for p in compiled):.1f} s in all), "
        f"{len(programs) - len(compiled)} loaded from the persistent cache; "
        f"tracing {COMPILES.trace_s:.1f} s, XLA (all sizes) {COMPILES.compile_s:.1f} s; "
        f"new persistent cache entries (every process): {len(new)}, "
        f"{len(_new_large())} of them of {PROGRAM_BYTES // 1000} kB or more; "
        f"session {time.perf_counter() - _START:.0f} s"
    )
    for name, seconds, _ in sorted(compiled, key=lambda p: -p[1])[:10]:
        tr.write_line(f"  {seconds:7.1f} s  {name}")
    verdict = _budget_verdict(config, len(_new_large()))
    if verdict:
        tr.write_line(verdict)


def _budget_verdict(config, new_programs: int) -> str | None:
    """The budget's verdict on a whole tier run from an empty cache, else None."""
    tier = _whole_tier(config)
    if tier is None or _CACHE_AT_START:
        return None
    budget = PROGRAM_BUDGET[tier]
    within = new_programs <= budget
    return (
        f"{'within' if within else 'OVER'} the {tier} tier's budget: {new_programs} distinct "
        f"large programs compiled, at most {budget} (conftest.PROGRAM_BUDGET)"
    )


def pytest_sessionfinish(session, exitstatus):
    if _is_worker(session.config):
        session.config.workeroutput["compiles"] = {
            "programs": COMPILES.programs,
            "trace_s": COMPILES.trace_s,
            "compile_s": COMPILES.compile_s,
        }
        return
    verdict = _budget_verdict(session.config, len(_new_large()))
    if verdict and verdict.startswith("OVER"):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
