"""inerjax against the SciPy approach, side by side, in one run; and the cold starts.

    python benchmarks/gait_batch.py [--designs 256] [--chunk 4] [--scipy-sample 8]
        [--repeat 3] [--batch-table] [--no-cold-start | --only-cold-start] [--only-gpu]

Measures on this machine, and prints as a table (also written to
``benchmarks/results.json``):

- ``cold_start``: ``inerjax gait --K 1500 --B 0 --json``, ``inerjax sweep --K 1500 1525
  1550 --B 0:0.004:41`` and ``inerjax optimise`` (the default job) as whole processes,
  each first with an empty cache (``INERJAX_CACHE_DIR`` a new temporary folder) and then
  rerun with the cache it left (into a new ``--out`` folder, so that the rerun does the
  work again): wall seconds, seconds until the first line on stdout or stderr, the
  longest silence between lines, and ``os.getloadavg()`` before and after, with the
  shell command that reproduces each. They run first, before this process loads the
  machine; ``--settle-load L`` waits (up to 5 minutes) for the 1-minute load average
  to fall to ``L`` before each process;
- ``batch``: ``--designs`` designs (a K x B grid over the stable region) solved to
  periodic gaits (max |P(z) - z| <= 1e-10) by the gait engine, ``inerjax.gait.solve``,
  the one program every entry point uses, ``--chunk`` designs a call (the engine's
  ``batch``, padded): ms a design, warm (compile excluded; best and median of
  ``--repeat`` runs) for (c) the gait and its Floquet multipliers alone (``names=()``,
  no parameter tangents), (a) the same with the implicit derivatives of every output in
  K and B (``names=("K", "B"), floquet=False``) and (b) with ``d floquet_max/d(K, B)``
  too (``floquet=True``); the gradient's cost (a)/(c); each program's trace and XLA
  compile seconds (``engine.programs(...).timings``; this process sets no compilation
  cache, so the engine traces with plain ``jax.jit`` and XLA really compiles); with
  ``--batch-table``, (a) at 4, 8 and 16 designs a call (a compile each, about a minute);
- ``scipy``: a sample of ``--scipy-sample`` of the designs spread over the grid, the way
  one writes it without inerjax (``benchmarks/scipy_reference.py``: ``solve_ivp`` DOP853
  at rtol 1e-10 with event functions, the impact map in NumPy, Newton with
  finite-difference Jacobians, central differences for the Floquet multipliers and the
  speed gradient), from the same guesses; the agreement with inerjax on speed,
  floquet_max and d speed/d(K, B) (the reference has no d floquet_max), and the ratio
  of the times;
- ``map``: where the time goes: integration steps per phase, map evaluations per design,
  one batched step map (``inerjax.robot.step_map``) against ``jax.jacfwd`` of it in z;
- the engine program's memory (XLA's buffer assignment) and the process's peak RSS.

``gpu``: on a GPU (``jax.devices()[0].platform == "gpu"``) the engine also solves
``--gpu-designs`` (default 1e5) designs in one call (``batch`` = all of them), (a) and
(b), each a first call (compile included) and then one warm call; ``--only-gpu`` runs
just that. Both implementations start every design from the
same guess: the paper design's gait (K = 1500 N/m, B = 0) predicted along its implicit
tangent dz*/d(K, B) to the design. A part that is skipped (``--no-cold-start``,
``--only-cold-start``, ``--only-gpu``, no GPU) keeps its section of an existing
``--out`` file; every section carries its own date and load average.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

_CORES = os.cpu_count() or 1
# ``--cpu-devices N`` splits the CPU into N XLA devices, each running its slice of the
# batch (set before jax is imported). Off by default: on this 2-core machine a 256-design
# batch on 2 CPU devices hung, idle, in its first execution (jax 0.10.2), while 8 and 16
# designs ran.
if "--cpu-devices" in sys.argv:
    _n = sys.argv[sys.argv.index("--cpu-devices") + 1]
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={_n}"
    ).strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)
# No persistent compilation cache in this process (JAX_COMPILATION_CACHE_DIR included):
# the engine then traces with plain jax.jit and XLA compiles for real.
jax.config.update("jax_compilation_cache_dir", None)

from inerjax import robot as hybrid  # noqa: E402
from inerjax.gait import _engine as engine  # noqa: E402
from inerjax.robot._params import Params, Settings, batch_params  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import inerjax.gait  # noqa: E402
import scipy_reference as ref  # noqa: E402

HERE = Path(__file__).resolve().parent
NAMES = ("K", "B")
BATCH_TABLE = (4, 8, 16)

#: The cold-start commands: ``inerjax`` arguments; ``{out}`` is a new run folder.
COLD_START_COMMANDS = {
    "gait": ["gait", "--K", "1500", "--B", "0", "--json"],
    "sweep": ["sweep", "--K", "1500", "1525", "1550", "--B", "0:0.004:41", "--out", "{out}"],
    "optimise": ["optimise", "--out", "{out}"],
}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def design_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """An n-design K x B grid over the stable region of the paper design's branch:
    K 1500-1560 N/m, B 0-1.5 g (the K = 1500 line folds at B = 1.81 g, the stiffer ones
    are stable further; see ``inerjax sweep``)."""
    nk = int(round(np.sqrt(n)))
    nb = n // nk
    K, B = np.meshgrid(np.linspace(1500.0, 1560.0, nk), np.linspace(0.0, 1.5e-3, nb), indexing="ij")
    K, B = K.ravel(), B.ravel()
    if K.size < n:  # n not a product: repeat the last designs
        K = np.concatenate([K, K[: n - K.size]])
        B = np.concatenate([B, B[: n - B.size]])
    return K, B


# -- the engine ------------------------------------------------------------------------


def anchor(batch: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """The paper design's gait and its implicit tangent dz*/d(K, B) (6, 2), from the
    engine's default guess; and the seconds of that first call (build included)."""
    t0 = time.perf_counter()
    sol = engine.solve(Params(), names=NAMES, floquet=False, batch=batch)
    first = time.perf_counter() - t0
    if sol.gait.status[0] != inerjax.Result.CONVERGED:
        raise SystemExit(f"the paper design did not converge: {sol.gait.status[0]}")
    return sol.gait.z[0], sol.dz[0], {"first_call_s": first}


def _guesses(K, B, z0, dz0) -> np.ndarray:
    base = Params()
    return z0 + (np.stack([K, B], axis=1) - np.asarray([base.K, base.B])) @ dz0.T


def _timings(names, batch: int) -> dict:
    """Trace and compile seconds of the engine's programs for ``names`` (a copy)."""
    return dict(engine.programs(tuple(names), Settings(), batch).timings)


def _memory(compiled) -> dict:
    try:
        m = compiled.memory_analysis()
        return {
            "argument_bytes": int(m.argument_size_in_bytes),
            "output_bytes": int(m.output_size_in_bytes),
            "temp_bytes": int(m.temp_size_in_bytes),
        }
    except Exception as exc:  # not every backend reports it
        return {"error": repr(exc)}


def _timed_solve(p, guesses, repeat: int, **kw) -> tuple[engine.Solution, dict]:
    """``engine.solve`` once untimed (the build, if any, and the first run), then
    ``repeat`` timed runs; the last solution and its times."""
    n = guesses.shape[0]
    fresh = np.zeros(n, bool)
    t0 = time.perf_counter()
    sol = engine.solve(p, guesses, fresh, **kw)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = engine.solve(p, guesses, fresh, **kw)
        times.append(time.perf_counter() - t0)
    best, median = min(times), float(np.median(times))
    return sol, {
        "first_call_s": first,
        "batch_s": best,
        "batch_median_s": median,
        "per_design_ms": 1e3 * best / n,
        "per_design_median_ms": 1e3 * median / n,
    }


def bench_batch(n: int, repeat: int, chunk: int, batch_table: bool) -> dict:
    """The ``n`` designs of the grid through ``engine.solve``, ``chunk`` a call."""
    start = {"date": _now(), "load_average_start": list(os.getloadavg())}
    z0, dz0, anchor_call = anchor(chunk)
    timings_a = _timings(NAMES, chunk)  # the anchor's call built program (a)
    K, B = design_grid(n)
    guesses = _guesses(K, B, z0, dz0)
    p = batch_params(Params(), K=K, B=B)
    kw = {"settings": Settings(), "batch": chunk}

    log(f"  (a) gait + Floquet + d outputs/d(K, B), {chunk} designs a call ...")
    sol_a, t_a = _timed_solve(p, guesses, repeat, names=NAMES, floquet=False, **kw)
    log("  (b) the same + d floquet_max/d(K, B) ...")
    sol_b, t_b = _timed_solve(p, guesses, repeat, names=NAMES, floquet=True, **kw)
    timings_b = _timings(NAMES, chunk)
    log("  (c) gait + Floquet alone (no parameter tangents) ...")
    sol_c, t_c = _timed_solve(p, guesses, repeat, names=(), floquet=False, **kw)
    timings_c = _timings((), chunk)
    table = {}
    if batch_table:
        for b in BATCH_TABLE:
            if b == chunk:
                table[str(b)] = {**t_a, "timings": timings_a}
                continue
            log(f"  (a) at {b} designs a call (a compile) ...")
            _, t = _timed_solve(
                p, guesses, repeat, names=NAMES, floquet=False, settings=Settings(), batch=b
            )
            table[str(b)] = {**t, "timings": _timings(NAMES, b)}

    g = sol_a.gait
    ok = g.status == inerjax.Result.CONVERGED
    progs_a = engine.programs(NAMES, Settings(), chunk)
    diff = lambda x, y: float(np.nanmax(np.abs(x - y))) if x.size else float("nan")
    return {
        **start,
        "designs": n,
        "chunk": chunk,
        "designs_per_call": progs_a.size,
        "devices": [d.device_kind for d in jax.devices()],
        "anchor": z0.tolist(),
        "anchor_tangent": dz0.tolist(),
        "anchor_call": anchor_call,
        "guesses": guesses.tolist(),
        "K": K.tolist(),
        "B": B.tolist(),
        "converged": int(ok.sum()),
        "stable": int(np.sum(g.stable)),
        "max_residual": float(np.max(g.residual[ok])) if ok.any() else float("nan"),
        "iterations_mean": float(np.mean(g.iterations[ok])) if ok.any() else float("nan"),
        "evaluations_mean": float(np.mean(g.evaluations[ok])) if ok.any() else float("nan"),
        "evaluations_max": int(np.max(g.evaluations[ok])) if ok.any() else -1,
        "gait": {
            **t_c,
            "timings": timings_c,
            "memory": _memory(engine.programs((), Settings(), chunk).solve),
        },
        "gait_gradient": {**t_a, "timings": timings_a, "memory": _memory(progs_a.solve)},
        "gait_gradient_floquet": {
            **t_b,
            "timings": timings_b,
            "memory": _memory(progs_a.floquet),
        },
        "gradient_cost_ratio": t_a["batch_s"] / t_c["batch_s"],
        "floquet_gradient_cost_ratio": t_b["batch_s"] / t_c["batch_s"],
        "batch_table": table,
        # The three programs solve the same designs the same way: their gaits agree.
        "speed_difference_a_c": diff(sol_a.gait.speed, sol_c.gait.speed),
        "speed_difference_a_b": diff(sol_a.gait.speed, sol_b.gait.speed),
        "speed": g.speed.tolist(),
        "floquet_max": g.floquet_max.tolist(),
        "dspeed_dK": sol_a.grad("speed", "K").tolist(),
        "dspeed_dB": sol_a.grad("speed", "B").tolist(),
        "dfloquet_max_dK": sol_b.grad("floquet_max", "K").tolist(),
        "dfloquet_max_dB": sol_b.grad("floquet_max", "B").tolist(),
        "stance_steps_mean": float(np.mean(g.stance_time[ok]) / Settings().h),
        "flight_steps_mean": float(np.mean(g.flight_time[ok]) / Settings().h),
        "load_average_end": list(os.getloadavg()),
    }


def bench_gpu(n: int, z0=None, dz0=None) -> dict:
    """``n`` designs in one call of the engine (``batch`` = all of them), (a) and (b),
    from the anchor ``z0, dz0`` (by default solved with the same program: no compile
    of its own)."""
    start = {"date": _now(), "load_average_start": list(os.getloadavg())}
    ndev = len(jax.devices())
    batch = -(-n // ndev)  # designs a device
    if z0 is None:
        z0, dz0, _ = anchor(batch)
    K, B = design_grid(n)
    guesses = _guesses(K, B, z0, dz0)
    p = batch_params(Params(), K=K, B=B)
    kw = {"settings": Settings(), "batch": batch}
    sol_a, t_a = _timed_solve(p, guesses, 1, names=NAMES, floquet=False, **kw)
    t_a["timings"] = _timings(NAMES, batch)
    sol_b, t_b = _timed_solve(p, guesses, 1, names=NAMES, floquet=True, **kw)
    t_b["timings"] = _timings(NAMES, batch)
    ok = sol_a.gait.status == inerjax.Result.CONVERGED
    return {
        **start,
        "designs": n,
        "designs_per_call": batch * ndev,
        "devices": [d.device_kind for d in jax.devices()],
        "converged": int(ok.sum()),
        "stable": int(np.sum(sol_a.gait.stable)),
        "gait_gradient": t_a,  # the first call (compile included), then one warm call
        "gait_gradient_floquet": t_b,
        "speed_difference_a_b": float(np.nanmax(np.abs(sol_a.gait.speed - sol_b.gait.speed))),
        "load_average_end": list(os.getloadavg()),
    }


# -- the step map and its Jacobian -------------------------------------------------------


def _timed_compile(fn, *args):
    t0 = time.perf_counter()
    traced = jax.jit(fn).trace(*args)
    t1 = time.perf_counter()
    compiled = traced.lower().compile()
    t2 = time.perf_counter()
    return compiled, t1 - t0, t2 - t1


def _best(fn, *args, repeat):
    out = jax.block_until_ready(fn(*args))  # the first run (allocations, caches)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return out, min(times), float(np.median(times))


def bench_map(n: int, z0: np.ndarray, repeat: int) -> dict:
    """One batched step map against the map with its 6-column forward-mode Jacobian in
    z (``jax.jacfwd``, the value as aux: one pass)."""
    settings = Settings()
    K, B = design_grid(n)
    p = batch_params(K=K, B=B)
    z = jnp.broadcast_to(jnp.asarray(z0), (n, 6))

    def step(z, p):
        return hybrid.step_map(z, p, settings)

    def step_and_jacobian(z, p):
        def f(x):
            z_next, info = hybrid.step_map(x, p, settings)
            return z_next, (z_next, info)

        return jax.jacfwd(f, has_aux=True)(z)

    c_map, tr_map, co_map = _timed_compile(jax.vmap(step), z, p)
    c_jac, tr_jac, co_jac = _timed_compile(jax.vmap(step_and_jacobian), z, p)
    _, t_map, _ = _best(c_map, z, p, repeat=repeat)
    _, t_jac, _ = _best(c_jac, z, p, repeat=repeat)
    return {
        "date": _now(),
        "designs": n,
        "map_per_design_ms": 1e3 * t_map / n,
        "map_jacobian_per_design_ms": 1e3 * t_jac / n,
        "jacobian_cost_ratio": t_jac / t_map,
        "map_trace_s": tr_map,
        "map_compile_s": co_map,
        "map_jacobian_trace_s": tr_jac,
        "map_jacobian_compile_s": co_jac,
    }


# -- the SciPy reference ---------------------------------------------------------------


def bench_scipy(batch: dict, sample: int) -> dict:
    n = batch["designs"]
    idx = np.unique(np.linspace(0, n - 1, sample).round().astype(int))
    rows = []
    for i in idx:
        K, B = batch["K"][i], batch["B"][i]
        r = ref.solve_design(K, B, np.asarray(batch["guesses"][i]))
        row = {
            "index": int(i),
            "K": K,
            "B": B,
            "status": r["status"],
            "map_evals": r.get("map_evals_total"),
            "time_gait_s": r["time_gait"],
            "time_floquet_s": r.get("time_floquet", float("nan")),
            "time_gradient_s": r.get("time_gradient", float("nan")),
            "time_total_s": r.get("time_total", float("nan")),
        }
        for name in ("speed", "floquet_max", "dspeed_dK", "dspeed_dB"):
            mine = batch[name][i]
            row[name] = r.get(name, float("nan"))
            row[name + "_rel_diff"] = abs(row[name] / mine - 1.0)
        rows.append(row)
        log(
            f"  scipy design {i:3d} (K {K:.1f}, B {1e3 * B:.3f} g): {r['status']}, "
            f"{row['time_total_s']:.2f} s, speed rel. diff {row['speed_rel_diff']:.1e}"
        )
    mean = lambda key: float(np.mean([r[key] for r in rows]))
    worst = lambda key: float(np.max([r[key] for r in rows]))
    return {
        "date": _now(),
        "rtol": ref.RTOL,
        "atol": ref.ATOL,
        "designs": rows,
        "time_gait_s": mean("time_gait_s"),
        "time_floquet_s": mean("time_floquet_s"),
        "time_gradient_s": mean("time_gradient_s"),
        "time_total_s": mean("time_total_s"),
        "map_evals": mean("map_evals"),
        "max_speed_rel_diff": worst("speed_rel_diff"),
        "max_floquet_max_rel_diff": worst("floquet_max_rel_diff"),
        "max_dspeed_dK_rel_diff": worst("dspeed_dK_rel_diff"),
        "max_dspeed_dB_rel_diff": worst("dspeed_dB_rel_diff"),
    }


# -- cold starts -------------------------------------------------------------------------


def _settle(load: float | None, wait_s: float = 300.0) -> None:
    if load is None:
        return
    t0 = time.perf_counter()
    while os.getloadavg()[0] > load and time.perf_counter() - t0 < wait_s:
        time.sleep(5.0)


def _run_process(cmd: list[str], env: dict, timeout: float) -> dict:
    """``cmd`` as a whole process: wall seconds, seconds to its first line of output
    (stdout or stderr), the longest silence, the load average before and after."""
    load_before = list(os.getloadavg())
    lines: list[tuple[float, str, str]] = []
    stdout: list[str] = []
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
    )

    def read(stream, name):
        for line in stream:
            lines.append((time.perf_counter() - t0, name, line.rstrip("\n")))
            if name == "stdout":
                stdout.append(line)

    readers = [
        threading.Thread(target=read, args=(proc.stdout, "stdout"), daemon=True),
        threading.Thread(target=read, args=(proc.stderr, "stderr"), daemon=True),
    ]
    for r in readers:
        r.start()
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    for r in readers:
        r.join()
    wall = time.perf_counter() - t0
    lines.sort(key=lambda x: x[0])
    times = [0.0] + [t for t, _, _ in lines] + [wall]
    out = {
        "wall_s": wall,
        "first_output_s": lines[0][0] if lines else float("nan"),
        "first_line": lines[0][2][:200] if lines else "",
        "longest_silence_s": float(np.max(np.diff(times))),
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "returncode": rc,
        "timed_out": rc != 0 and wall >= timeout,
        "output": [[round(t, 2), s, text[:200]] for t, s, text in lines[:120]],
        "stdout": "".join(stdout),
    }
    return out


def bench_cold_start(settle_load: float | None, timeout: float) -> dict:
    """Each command as a whole process, with an empty cache, then rerun with the cache
    it left (a new run folder each time: a rerun into the same one would resume)."""
    exe = Path(sys.executable).with_name("inerjax")
    program = str(exe) if exe.exists() else "inerjax"
    env = {
        k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")
    }
    # A user at a terminal sees each line as it is printed; a pipe would hold stdout.
    env["PYTHONUNBUFFERED"] = "1"
    out = {"date": _now(), "commands": {}}
    for key, args in COLD_START_COMMANDS.items():
        shown = " ".join(a.replace("{out}", "$r/1") for a in args)
        shown2 = " ".join(a.replace("{out}", "$r/2") for a in args)
        entry = {
            "command": "inerjax " + " ".join(a.replace("{out}", "DIR") for a in args),
            "reproduce": (
                "c=$(mktemp -d) r=$(mktemp -d); "
                f"time INERJAX_CACHE_DIR=$c inerjax {shown}; "
                f"time INERJAX_CACHE_DIR=$c inerjax {shown2}"
            ),
        }
        with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as runs:
            run_env = {**env, "INERJAX_CACHE_DIR": cache}
            for i, phase in enumerate(("empty_cache", "warm_cache")):
                cmd = [program] + [a.replace("{out}", str(Path(runs) / str(i + 1))) for a in args]
                _settle(settle_load)
                log(f"  {phase}: {entry['command']} ...")
                r = _run_process(cmd, run_env, timeout)
                text = r.pop("stdout")
                if key == "gait" and r["returncode"] == 0:
                    try:
                        entry["speed"] = json.loads(text)["speed"]
                    except (ValueError, KeyError, TypeError):
                        pass
                entry[phase] = r
                log(
                    f"    {r['wall_s']:.1f} s (first line after {r['first_output_s']:.1f} s), "
                    f"exit {r['returncode']}, load {r['load_average_before'][0]:.2f} -> "
                    f"{r['load_average_after'][0]:.2f}"
                )
                if r["returncode"] != 0:
                    entry["error"] = "\n".join(t for _, _, t in r["output"][-20:])
                    break
        out["commands"][key] = entry
    return out


# -- the report --------------------------------------------------------------------------


def _machine() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": _CORES,
        "platform": jax.devices()[0].platform,
        "device": jax.devices()[0].device_kind,
        "devices": len(jax.devices()),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "compilation_cache": jax.config.jax_compilation_cache_dir,
        "load_average_start": list(os.getloadavg()),
    }


def _ms(t: dict) -> str:
    return f"{t['per_design_ms']:.2f} ms (median {t['per_design_median_ms']:.2f})"


def _tc(t: dict, kind: str) -> str:
    return f"{t.get(f'{kind}_trace_s', float('nan')):.1f} + {t.get(f'{kind}_compile_s', float('nan')):.1f} s"


def _mb(mem: dict) -> str:
    if not mem or "error" in mem:
        return "n/a"
    total = mem["temp_bytes"] + mem["argument_bytes"] + mem["output_bytes"]
    return f"{total / 2**20:.1f} MB"


def _table(r: dict) -> str:
    rows: list[tuple[str, str]] = []
    b, s, m = r.get("batch"), r.get("scipy"), r.get("map")
    if b:
        a, bb, c = b["gait_gradient"], b["gait_gradient_floquet"], b["gait"]
        rows += [
            (
                "designs (inerjax batch / scipy sample)",
                f"{b['designs']} / {len(s['designs']) if s else 0}",
            ),
            ("converged / stable", f"{b['converged']} / {b['stable']}"),
            (
                "engine designs a call (--chunk), devices",
                f"{b['designs_per_call']}, {len(b['devices'])}",
            ),
            ("(c) gait + Floquet, no tangents, per design (warm)", _ms(c)),
            ("(a) gait + Floquet + d outputs/d(K, B)", _ms(a)),
            ("(b) (a) + d floquet_max/d(K, B)", _ms(bb)),
            (
                "gradient cost: (a) / (c), (b) / (c)",
                f"{b['gradient_cost_ratio']:.2f}x, {b['floquet_gradient_cost_ratio']:.2f}x",
            ),
            ("compile (trace + XLA), solve program, no tangents", _tc(c["timings"], "solve")),
            ("compile (trace + XLA), solve program, K and B", _tc(a["timings"], "solve")),
            ("compile (trace + XLA), floquet program, K and B", _tc(bb["timings"], "floquet")),
        ]
        for size, t in b.get("batch_table", {}).items():
            rows.append((f"(a) at {size} designs a call", _ms(t)))
    if s and b:
        a, c = b["gait_gradient"], b["gait"]
        rows += [
            ("scipy gait (Newton), per design", f"{s['time_gait_s']:.2f} s"),
            ("scipy Floquet, per design", f"{s['time_floquet_s']:.2f} s"),
            ("scipy d speed/d(K, B), per design", f"{s['time_gradient_s']:.2f} s"),
            (
                "scipy total, per design",
                f"{s['time_total_s']:.2f} s ({s['map_evals']:.0f} map evaluations)",
            ),
            (
                "ratio scipy / inerjax, gait + Floquet: / (c)",
                f"{1e3 * (s['time_gait_s'] + s['time_floquet_s']) / c['per_design_ms']:.0f}x",
            ),
            (
                "ratio scipy / inerjax, with gradient: / (a)",
                f"{1e3 * s['time_total_s'] / a['per_design_ms']:.0f}x",
            ),
            ("agreement on speed (max rel.)", f"{s['max_speed_rel_diff']:.1e}"),
            (
                "agreement on floquet_max, dspeed/dK, dspeed/dB",
                f"{s['max_floquet_max_rel_diff']:.1e}, {s['max_dspeed_dK_rel_diff']:.1e}, "
                f"{s['max_dspeed_dB_rel_diff']:.1e}",
            ),
        ]
    if b:
        rows += [
            (
                "inerjax map evaluations per design (Jacobian ones)",
                f"{b['evaluations_mean']:.1f} ({b['iterations_mean']:.1f}); max {b['evaluations_max']}",
            ),
            (
                "integration steps, stance + flight",
                f"{b['stance_steps_mean']:.0f} + {b['flight_steps_mean']:.0f}",
            ),
        ]
    if m:
        rows.append(
            (
                "step map / map + Jacobian in z, per design",
                f"{m['map_per_design_ms']:.2f} / {m['map_jacobian_per_design_ms']:.2f} ms "
                f"({m['jacobian_cost_ratio']:.1f}x)",
            )
        )
    for entry in r.get("cold_start", {}).get("commands", {}).values():
        parts = []
        for phase in ("empty_cache", "warm_cache"):
            p = entry.get(phase)
            if p is None:
                parts.append("n/a")
                continue
            fail = "" if p["returncode"] == 0 else f", exit {p['returncode']}"
            parts.append(
                f"{p['wall_s']:.1f} s (first line {p['first_output_s']:.1f} s, load "
                f"{p['load_average_before'][0]:.1f}-{p['load_average_after'][0]:.1f}{fail})"
            )
        rows.append((f"`{entry['command']}`, empty / warm cache", " / ".join(parts)))
    if b:
        rows.append(
            (
                "engine memory (XLA temp + args + out), (a) solve program",
                _mb(b["gait_gradient"].get("memory", {})),
            )
        )
    if b and "peak_rss_mb" in b:
        rows.append(("process peak RSS (batch, map and scipy parts)", f"{b['peak_rss_mb']:.0f} MB"))
    if "gpu" in r:
        g = r["gpu"]
        rows.append(
            (
                f"GPU {g['devices'][0]}: {g['designs']} designs in one call, (a) / (b)",
                f"{g['gait_gradient']['per_design_ms']:.4f} / "
                f"{g['gait_gradient_floquet']['per_design_ms']:.4f} ms/design",
            )
        )
    width = max((len(k) for k, _ in rows), default=0)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _previous(path: Path) -> dict:
    """The sections of an earlier results file that carry their own date (this
    format), kept where this run skips them."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    keys = ("batch", "map", "scipy", "cold_start", "gpu")
    return {k: old[k] for k in keys if isinstance(old.get(k), dict) and "date" in old[k]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--designs", type=int, default=256)
    ap.add_argument(
        "--chunk",
        type=int,
        default=engine.DEFAULT_BATCH,
        help="designs a call of the engine's program (its batch argument; "
        f"default {engine.DEFAULT_BATCH}, the one every entry point uses)",
    )
    ap.add_argument("--scipy-sample", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--batch-table",
        action="store_true",
        help=f"also time (a) at {', '.join(map(str, BATCH_TABLE))} designs a call "
        "(a compile each, about a minute on 2 cores)",
    )
    ap.add_argument("--gpu-designs", type=int, default=100_000)
    ap.add_argument("--only-gpu", action="store_true", help="only the GPU batch (needs a GPU)")
    cold = ap.add_mutually_exclusive_group()
    cold.add_argument("--no-cold-start", action="store_true", help="skip the cold-start runs")
    cold.add_argument("--only-cold-start", action="store_true", help="only the cold-start runs")
    ap.add_argument(
        "--settle-load",
        type=float,
        default=None,
        metavar="L",
        help="before each cold-start process wait (up to 5 min) for the 1-minute load "
        "average to fall to L",
    )
    ap.add_argument(
        "--cold-start-timeout", type=float, default=1800.0, help="seconds a process may run"
    )
    ap.add_argument(
        "--cpu-devices", type=int, default=1, help="split the CPU into N XLA devices (see above)"
    )
    ap.add_argument("--out", default=str(HERE / "results.json"))
    args = ap.parse_args()
    gpu = jax.devices()[0].platform == "gpu"
    if args.only_gpu and not gpu:
        raise SystemExit("--only-gpu: no GPU (jax.devices()[0].platform is not 'gpu')")
    if args.only_gpu and args.only_cold_start:
        raise SystemExit("--only-gpu and --only-cold-start exclude each other")
    command = ("python benchmarks/gait_batch.py " + " ".join(sys.argv[1:])).strip()
    t_start = time.perf_counter()
    results = {
        **_previous(Path(args.out)),
        "date": _now(),
        "command": command,
        "machine": _machine(),
        "settings": {"h": Settings().h, "tol": engine.NewtonOptions().tol},
    }
    if not (args.no_cold_start or args.only_gpu):
        log("cold starts, whole processes ...")
        results["cold_start"] = bench_cold_start(args.settle_load, args.cold_start_timeout)
        results["cold_start"]["command"] = command
    if not (args.only_cold_start or args.only_gpu):
        log(f"inerjax engine on {args.designs} designs, {len(jax.devices())} device(s) ...")
        results["batch"] = bench_batch(args.designs, args.repeat, args.chunk, args.batch_table)
        log("step map and its Jacobian ...")
        results["map"] = bench_map(
            args.designs, np.asarray(results["batch"]["anchor"]), args.repeat
        )
        log(f"scipy reference on {args.scipy_sample} of the designs ...")
        results["scipy"] = bench_scipy(results["batch"], args.scipy_sample)
        for key in ("batch", "map", "scipy"):
            results[key]["command"] = command
        results["batch"]["peak_rss_mb"] = _peak_rss_mb()
    if gpu and not args.only_cold_start:
        log(f"GPU batch of {args.gpu_designs} designs in one call ...")
        b = results["batch"] if "batch" in results and not args.only_gpu else {}
        results["gpu"] = bench_gpu(
            args.gpu_designs,
            *((np.asarray(b["anchor"]), np.asarray(b["anchor_tangent"])) if b else ()),
        )
        results["gpu"]["command"] = command
    results["peak_rss_mb"] = _peak_rss_mb()
    results["wall_s"] = time.perf_counter() - t_start
    results["machine"]["load_average_end"] = list(os.getloadavg())
    table = _table(results)
    results["table"] = table
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    m = results["machine"]
    print(
        f"{m['cpu']}, {m['cores']} cores, {m['platform']} ({m['devices']} devices), "
        f"jax {m['jax']}, {results['date']}, load {m['load_average_start'][0]:.2f} -> "
        f"{m['load_average_end'][0]:.2f}"
    )
    print(table)
    for entry in results.get("cold_start", {}).get("commands", {}).values():
        print(f"  reproduce: {entry['reproduce']}")
    print(f"\nwritten {args.out}; rerun with: {command}")


if __name__ == "__main__":
    main()
