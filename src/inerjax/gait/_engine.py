"""The gait engine: the fixed-point solve, its implicit tangents and its Floquet
derivative (``_fixed_point``, one design), as batched, compiled programs that
every entry point calls.

**The host side** (:func:`solve`): any batch of designs (``Params`` with leaves of shape
``(n,)`` or scalars), padded to a fixed batch (``DEFAULT_BATCH`` designs a device, so
that every caller shares one compiled program), chunked and sharded over the local JAX
devices (``_batches``); the chunks run at once on host threads (XLA runs two
calls of one compiled program concurrently, each on its own core). The programs' traced
form is kept on disk (``_exported``) and their compiled form in JAX's persistent compilation cache when one is set (the ``inerjax``
command sets ``~/.cache/inerjax/jax``): a new process then neither traces nor compiles.
``find_gait``, ``gait_gradients``, ``inerjax gait``, ``sweep``, ``optimise``, the
notebooks and the benchmarks all go through :func:`solve`.
"""

from __future__ import annotations

import concurrent.futures
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from inerjax import runs
from inerjax.robot import PARAM_FIELDS, Params, Settings, require_float64

from . import _batches as batches
from . import _exported as exported
from . import _xla_cache as xla_cache
from ._fixed_point import (
    DEFAULT_NAMES,
    DERIVATIVE_OUTPUTS,
    Gait,
    NewtonOptions,
    check_names,
    solve_design,
)
from ._floquet import (
    check_method,
    difference_points,
    floquet_derivative,
    floquet_from_differences,
)

#: Designs a device per call of the shared program. On a CPU a vmapped solve costs
#: least a design at small batches (it runs as long as its slowest member; see the
#: benchmarks), and one size for every caller means one program to compile.
DEFAULT_BATCH = 4


# -- the two batched programs ----------------------------------------------------------

# Their arguments and results are flat tuples of arrays with a leading batch axis: a
# Params batch as a (batch, 12) matrix in PARAM_FIELDS order, so that the traced
# program can be kept on disk (jax.export) and read back.


def _params_rows(m: jax.Array) -> Params:
    return Params.from_vector(m)


def _solve_program(names, settings) -> Callable:
    # The Newton options are an argument (one vector for the call), not constants: every
    # caller's options then share the one compiled program.
    def program(pm, guess, fresh, opts):
        options = NewtonOptions(*[opts[i] for i in range(len(NewtonOptions._fields))])

        def one(row, z, f):
            s = solve_design(_params_rows(row), z, f, names, settings, options)
            return (*s.gait, s.jac, s.dz, s.doutputs)

        return jax.vmap(one)(pm, guess, fresh)

    return program


def _floquet_program(names, settings) -> Callable:
    def program(pm, z, jac, dz):
        def one(row, z, jac, dz):
            return floquet_derivative(z, jac, dz, _params_rows(row), names, settings)

        # Where there is no gait z is NaN (the map then skips its integration) and the
        # Jacobian is zeroed for the eigensolver; the result is masked.
        d = jax.vmap(one)(pm, z, jnp.nan_to_num(jac), dz)
        return (jnp.where(jnp.all(jnp.isfinite(z), axis=1)[:, None], d, jnp.nan),)

    return program


def program_function(kind: str, names, settings: Settings) -> Callable:
    """The un-jitted batched function of the program ``kind``, "solve" or "floquet"
    (arrays in, a flat tuple of arrays out; for profiling and export)."""
    if kind == "solve":
        return _solve_program(names, settings)
    if kind == "floquet":
        return _floquet_program(names, settings)
    raise ValueError(f"no engine program {kind!r}; choose 'solve' or 'floquet'")


def _report(message: str) -> None:
    sys.stderr.write(message + "\n")  # one write: a caller on another thread prints too
    sys.stderr.flush()


#: Called with a one-line message when a program is compiled (default: stderr).
report: Callable[[str], None] = _report


class _Programs:
    """The compiled solve and Floquet programs for one configuration (names, settings,
    batch size, devices), built on first use."""

    def __init__(self, names, settings, size: int, devices):
        self.names, self.settings = names, settings
        self.size, self.devices = size, devices
        self.mesh = jax.sharding.Mesh(np.asarray(devices), ("designs",))
        self.sharding = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("designs"))
        self.replicated = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec())
        self.solve = None
        self.floquet = None
        self._lock = threading.Lock()  # one build at a time: callers on two threads wait
        self.builds = 0  # programs built (traced or read, then compiled or loaded)
        self.timings: dict[str, float] = {}  # seconds: trace and compile per program

    def shapes(self, kind: str):
        """The argument shapes of the program ``kind`` ("solve" or "floquet")."""
        f64, n, k = jnp.result_type(float), self.size, len(self.names)
        s = lambda *shape, dtype=f64: jax.ShapeDtypeStruct(
            (n, *shape), dtype, sharding=self.sharding
        )
        if kind == "solve":
            opts = jax.ShapeDtypeStruct(
                (len(NewtonOptions._fields),), f64, sharding=self.replicated
            )
            return (s(len(PARAM_FIELDS)), s(6), s(dtype=bool), opts)
        return (s(len(PARAM_FIELDS)), s(6), s(6, 6), s(6, k))

    def _name(self, kind: str) -> str:
        return (
            f"engine-{kind}-{'_'.join(self.names) or 'none'}-{self.size}x{len(self.devices)}"
            f"-{exported.settings_tag(self.settings)}"
        )

    def _function(self, kind: str) -> Callable:
        """The program's function; over several devices a ``shard_map`` of it, so that
        each device runs its own shard's loops (a loop of the sharded batch would
        otherwise wait for every device at every iteration of every loop)."""
        fn = program_function(kind, self.names, self.settings)
        if len(self.devices) == 1:
            return fn
        spec, every = jax.sharding.PartitionSpec("designs"), jax.sharding.PartitionSpec()
        n_args = len(self.shapes(kind))
        in_specs = (spec,) * (n_args - 1) + ((every,) if kind == "solve" else (spec,))
        return jax.shard_map(fn, mesh=self.mesh, in_specs=in_specs, out_specs=spec, check_vma=False)

    def _lower(self, kind: str):
        fn = self._function(kind)
        shapes = self.shapes(kind)
        # The traced program on disk where possible (one process: jax.export).
        if exported.cache_dir() is not None and jax.process_count() == 1:
            exp = exported.load_or_export(self._name(kind), fn, *shapes)
            return jax.jit(exp.call).lower(*shapes)
        return jax.jit(fn).lower(*shapes)

    def build(self, floquet: bool, then: Callable[[], Any] | None = None) -> None:
        """Trace (or read) and compile the programs not yet built: the second is traced
        while the first compiles, and then both compile at once (XLA releases the GIL).
        A caller on another thread meanwhile waits for this build, not a second one.
        ``then`` (another program's build, say) starts on a thread of its own once these
        are traced, while XLA compiles them (at once where nothing is to be built); its
        errors are dropped: what it built is built again, and raises, where it is used."""
        if then is None:
            with self._lock:
                self._build(floquet)
            return
        thread = threading.Thread(target=_quietly(then), name="inerjax-build")
        with self._lock:
            self._build(floquet, thread.start)
        if thread.ident is None:  # not started: nothing was traced
            thread.start()

    def _build(self, floquet: bool, traced: Callable[[], None] | None = None) -> None:
        # The Floquet program first: it takes longest to trace and to compile, and the
        # solve program is traced and compiled meanwhile (2 cores: 52 s, not 58 s one
        # after the other; benchmarks/profile_engine.py).
        kinds = [
            k
            for k, have in (("floquet", self.floquet), ("solve", self.solve))
            if have is None and (k == "solve" or floquet)
        ]
        if not kinds:
            return
        t0 = time.perf_counter()
        hits = xla_cache.cache_hits()
        what = f"the gait engine ({', '.join(kinds)}; batches of {self.size})"
        first = 80 if "floquet" in kinds else 40
        report(
            f"inerjax: building {what} - compiling takes about {first} s on a 2-core CPU, "
            "loading a compiled program from the cache a few seconds"
        )

        def compile_(kind, lowered):
            t = time.perf_counter()
            compiled = lowered.compile()
            self.timings[f"{kind}_compile_s"] = time.perf_counter() - t
            return compiled

        with concurrent.futures.ThreadPoolExecutor(len(kinds)) as pool:
            futures = {}
            for k in kinds:
                t = time.perf_counter()
                lowered = self._lower(k)
                self.timings[f"{k}_trace_s"] = time.perf_counter() - t
                futures[k] = pool.submit(compile_, k, lowered)
            if traced is not None:
                traced()
            for k, fut in futures.items():
                setattr(self, k, fut.result())
                self.builds += 1
        self.timings["build_s"] = time.perf_counter() - t0
        report(
            f"inerjax: {what} ready in {self.timings['build_s']:.1f} s: "
            + _built(len(kinds), xla_cache.cache_hits() - hits)
        )

    def put(self, x: np.ndarray, replicated: bool = False):
        # make_array_from_callback works with one process and with jax.distributed
        # alike: each process supplies the shards of its own devices.
        sharding = self.replicated if replicated else self.sharding
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def _quietly(fn: Callable[[], Any]) -> Callable[[], None]:
    def run() -> None:
        try:
            fn()
        except Exception:  # built again where it is used, and raised there
            pass

    return run


def _built(programs: int, loaded: int) -> str:
    """What a build did, by what happened: the cache hits it saw (JAX's events) and
    whether the compiled programs could be kept."""
    if loaded >= programs:
        return "loaded from the compilation cache"
    done = "compiled" if loaded == 0 else f"{programs - loaded} of {programs} compiled"
    folder = xla_cache.writable_folder()
    if folder is not None:
        return f"{done}; kept in {folder}"
    where = jax.config.jax_compilation_cache_dir
    why = f"{where} cannot be written" if where else "no compilation cache is set"
    return f"{done}; not kept ({why})"


_PROGRAMS: dict[Any, _Programs] = {}
_PROGRAMS_LOCK = threading.Lock()


def programs(
    names: tuple[str, ...] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    batch: int = DEFAULT_BATCH,
) -> _Programs:
    """The programs of one configuration, shared by every caller in the process.

    Args:
        names: the Params leaves the programs differentiate in.
        settings: the step map's integration settings.
        batch: the designs a device of a call.

    Returns:
        The configuration's compiled solve and Floquet programs (built on first use;
        ``size``: the designs a call, ``batch`` times the local devices).
    """
    devices = tuple(jax.devices())
    key = (names, settings, batch, devices)
    with _PROGRAMS_LOCK:  # one configuration, one object, whichever thread asks first
        if key not in _PROGRAMS:
            _PROGRAMS[key] = _Programs(names, settings, batch * len(devices), devices)
        return _PROGRAMS[key]


def builds() -> int:
    """How many engine programs this process has built (each is built once per
    configuration and then reused by every caller)."""
    return sum(p.builds for p in _PROGRAMS.values())


def _to_host(x) -> np.ndarray:
    if getattr(x, "is_fully_addressable", True):
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


# -- the host side ---------------------------------------------------------------------


class Solution(NamedTuple):
    """Gaits of a batch of designs (NumPy arrays with a leading batch axis) and their
    implicit derivatives with respect to the Params leaves ``names``, SI units:

    - ``dz[i, :, j]``: dz*/d names[j] of design i;
    - ``doutputs[i, r, j]``: d DERIVATIVE_OUTPUTS[r] / d names[j] (the step outputs and
      ``floquet_max``; NaN where there is no gait, or where the Floquet derivative was
      not asked for).
    """

    gait: Gait
    names: tuple[str, ...]
    dz: np.ndarray
    doutputs: np.ndarray

    def grad(self, output: str, name: str) -> np.ndarray:
        """d output / d name for every design of the batch."""
        return self.doutputs[:, DERIVATIVE_OUTPUTS.index(output), self.names.index(name)]

    def __len__(self) -> int:
        return self.dz.shape[0]


def params_matrix(p: Params) -> np.ndarray:
    """The leaves of ``p`` (scalars or (n,) arrays) as an (n, 12) matrix."""
    leaves = [np.asarray(getattr(p, name), float) for name in PARAM_FIELDS]
    sizes = {a.shape[0] for a in leaves if a.ndim == 1}
    if len(sizes) > 1 or any(a.ndim > 1 for a in leaves):
        raise ValueError("a batch of Params needs leaves that are scalars or of one length")
    n = sizes.pop() if sizes else 1
    return np.stack([np.broadcast_to(a, (n,)) for a in leaves], axis=1)


def solve(
    p: Params,
    guess=None,
    fresh=None,
    names: Sequence[str] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
    floquet: bool = True,
    batch: int = DEFAULT_BATCH,
    floquet_method: str = "differences",
) -> Solution:
    """Gaits of a batch of designs with their implicit derivatives in ``names``.

    Calls of any n reuse one compiled program a configuration: the designs are padded
    to ``batch`` a device, chunked and sharded over the local devices.

    Args:
        p: Params whose leaves are scalars or arrays of one length n (concrete values,
            SI units: K in N/m, B in kg, ...).
        guess: warm starts, post-impact states (n, 6) or (6,) [rad, m, rad/s, m/s].
        fresh: bool (n,) or one flag: the members solved from find_gait's default guess
            instead (default: all of them when ``guess`` is None, none otherwise).
        names: the Params leaves to differentiate in.
        settings: the step map's integration settings.
        options: Newton's settings.
        floquet: ``False`` skips the Floquet derivative (its row of ``doutputs`` is
            then NaN).
        batch: the designs a device of a call of the program.
        floquet_method: how the Floquet derivative is computed (``FLOQUET_METHODS``):
            ``"differences"`` through the solve program (no program of its own),
            ``"exact"`` by the second-order Floquet program.

    Returns:
        The :class:`Solution`: the gaits (NumPy arrays with a leading axis n, SI units)
        and their derivatives ``dz`` (n, 6, k) and ``doutputs`` (n, outputs, k), for
        the k ``names``.

    Raises:
        ValueError: for unknown or repeated ``names``, a bad ``floquet_method``,
            leaves of different lengths, an empty batch, or a ``guess`` or ``fresh``
            of the wrong shape.
    """
    return solve_vectors(
        params_matrix(p),
        guess,
        fresh,
        names,
        settings,
        options,
        floquet=floquet,
        batch=batch,
        floquet_method=floquet_method,
    )


@runs.memoised("solve")
def solve_vectors(
    pm,
    guess=None,
    fresh=None,
    names: Sequence[str] = DEFAULT_NAMES,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
    floquet: bool = True,
    batch: int = DEFAULT_BATCH,
    floquet_method: str = "differences",
) -> Solution:
    """:func:`solve` for designs given as rows of an (n, 12) matrix of the ``Params``
    fields in ``PARAM_FIELDS`` order (sampled designs, say). Rows are not validated on
    the host: a row outside the model's domain (``valid_params``: NaN, a negative mass)
    gets the status ``Result.INVALID_PARAMETER``, and its neighbours are solved as usual."""
    require_float64()
    names = check_names(names)
    check_method(floquet_method)
    pm = np.atleast_2d(np.asarray(pm, float))
    if pm.ndim != 2 or pm.shape[1] != len(PARAM_FIELDS):
        raise ValueError(f"a design matrix has {len(PARAM_FIELDS)} columns {PARAM_FIELDS}")
    n = pm.shape[0]
    if n == 0:
        raise ValueError("no designs to solve: the batch is empty")
    if guess is None:
        guess = np.zeros((n, 6))
        fresh = np.ones(n, bool) if fresh is None else fresh
    guess = np.asarray(guess, float)
    if guess.shape not in ((6,), (n, 6)):
        raise ValueError(
            f"guess must be a step state of shape (6,) or ({n}, 6) for {n} designs, "
            f"got shape {guess.shape}"
        )
    fresh = np.asarray(False if fresh is None else fresh, bool)
    if fresh.shape not in ((), (n,)):
        raise ValueError(f"fresh must be one flag or {n} flags, got shape {fresh.shape}")
    guess, fresh = np.broadcast_to(guess, (n, 6)), np.broadcast_to(fresh, (n,))
    progs = programs(names, settings, int(batch))
    floquet = floquet and bool(names)  # no leaves, no Floquet derivative
    exact = floquet and floquet_method == "exact"
    progs.build(exact)
    opts = progs.put(np.asarray(options, float), replicated=True)
    # One evaluation of the map with its Jacobian at the guess: the differences' points.
    one = progs.put(np.asarray(options._replace(max_iterations=1), float), replicated=True)
    mode = "exact" if exact else ("differences" if floquet else None)

    def part(rows: np.ndarray) -> Solution:
        return _solve_chunk(progs, pm[rows], guess[rows], fresh[rows], opts, mode, one)

    parts = batches.in_threads(part, batches.chunks(n, progs.size))
    cat = lambda *a: np.concatenate(a)
    return Solution(
        Gait(*[cat(*[pt.gait[f] for pt in parts]) for f in range(len(Gait._fields))]),
        names,
        cat(*[pt.dz for pt in parts]),
        cat(*[pt.doutputs for pt in parts]),
    )


def _solve_chunk(progs: _Programs, pm, guess, fresh, opts, floquet, one) -> Solution:
    src, slots = batches.layout(pm.shape[0], progs.size, len(progs.devices))
    args = [progs.put(np.ascontiguousarray(a[src])) for a in (pm, guess, fresh)]
    out = progs.solve(*args, opts)
    nf = len(Gait._fields)
    gait_arrays, (jac, dz, dout) = out[:nf], out[nf:]
    host = [_to_host(a)[slots] for a in gait_arrays]
    dz_h, dout_h = _to_host(dz)[slots], _to_host(dout)[slots]
    dfl = np.full((len(slots), 1, dz_h.shape[-1]), np.nan)
    if floquet == "exact":
        (d,) = progs.floquet(args[0], out[Gait._fields.index("z")], jac, dz)
        dfl = _to_host(d)[slots, None, :]
    elif floquet == "differences":
        z_h = _to_host(out[Gait._fields.index("z")])
        d = _floquet_by_differences(progs, pm[src], z_h, _to_host(jac), _to_host(dz), one)
        dfl = d[slots, None, :]
    return Solution(Gait(*host), progs.names, dz_h, np.concatenate([dout_h, dfl], axis=1))


def _floquet_by_differences(progs: _Programs, pm, z, jac, dz, one) -> np.ndarray:
    """``d floquet_max / dtheta`` (size, n) of a padded chunk by central differences
    of the exact Jacobian along each implicit tangent
    (``_floquet.floquet_from_differences``): the ``2 n`` points of each
    design are evaluated by the solve program itself (one evaluation each, from the
    point as its guess), ``2 n`` calls of it. NaN where there is no gait."""
    names, size = progs.names, progs.size
    cols = [PARAM_FIELDS.index(n) for n in names]
    ok = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(dz), axis=(1, 2))
    # A member without a gait gets NaN points: the step map does not integrate a state
    # that is not finite (a bounded cost in the batch), and its result is masked.
    z0 = np.where(ok[:, None], z, np.nan)
    dz0 = np.where(ok[:, None, None], dz, 0.0)
    zs, thetas, h = _points(names)(z0, dz0, pm[:, cols])
    zs, thetas = np.asarray(zs), np.asarray(thetas)  # (size, 2n, 6), (size, 2n, n)
    rows = np.repeat(pm[:, None, :], 2 * len(names), axis=1)
    rows[:, :, cols] = thetas
    rows, zs = rows.reshape(-1, pm.shape[1]), zs.reshape(-1, 6)
    no = progs.put(np.zeros(size, bool))
    jacs = []
    for s in range(0, rows.shape[0], size):
        out = progs.solve(progs.put(rows[s : s + size]), progs.put(zs[s : s + size]), no, one)
        jacs.append(_to_host(out[len(Gait._fields)]))
    jacs = np.concatenate(jacs).reshape(size, 2 * len(names), 6, 6)
    d = np.asarray(_differences(np.where(ok[:, None, None], jac, 0.0), jacs, h))
    return np.where(ok[:, None] & np.all(np.isfinite(jacs), axis=(1, 2, 3))[:, None], d, np.nan)


_POINTS: dict[tuple[str, ...], Callable] = {}


def _points(names: tuple[str, ...]) -> Callable:
    """The difference points of a batch: a small compiled function a set of names."""
    if names not in _POINTS:
        _POINTS[names] = jax.jit(jax.vmap(lambda z, dz, th: difference_points(z, dz, th, names)))
    return _POINTS[names]


#: The derivative from the chunk's Jacobians (NaN rows are masked by the caller).
_differences = jax.jit(
    jax.vmap(lambda jac, jacs, h: floquet_from_differences(jac, jnp.nan_to_num(jacs), h))
)
