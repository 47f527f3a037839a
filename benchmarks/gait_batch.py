"""inerjax against the SciPy approach, side by side, in one run.

    python benchmarks/gait_batch.py [--designs 256] [--chunk 16] [--scipy-sample 8] [--repeat 3]

Measures on this machine, and prints as a table (also written to
``benchmarks/results.json``):

- a batch of ``--designs`` designs (a K x B grid over the stable region) solved to
  periodic gaits (max |P(z) - z| <= 1e-10) with their Floquet multipliers, by one
  ``jit(vmap(...))`` program for ``--chunk`` designs, called chunk after chunk and
  sharded over the local devices: the time per design, warm (compile excluded), and
  the trace and compile times on their own; the same with the implicit gradients of
  speed in K and B (the gradient's cost). Chunks, because a vmapped solve runs as long
  as its slowest member: on this CPU 16 designs a call take 26 ms a design, 256 in one
  call 63 ms;
- the same designs, a sample of ``--scipy-sample`` spread over the grid, the way one
  writes it without inerjax (``benchmarks/scipy_reference.py``: ``solve_ivp`` DOP853
  at rtol 1e-10 with event functions, the impact map in NumPy, Newton with
  finite-difference Jacobians, central differences for the Floquet multipliers and
  the speed gradient), from the same guesses; the agreement with inerjax on speed,
  floquet_max and the gradient (equal accuracy), and the ratio of the times;
- where the time goes: integration steps per phase, map evaluations per design, one
  batched step map against the map with its forward-mode Jacobian;
- the cold start of ``inerjax gait --K 1500 --B 0 --json`` as a whole process, with an
  empty compilation cache and with the cache it leaves;
- the batch program's memory (XLA's buffer assignment) and the process's peak RSS.

On a GPU (``jax.devices()[0].platform == "gpu"``) the batch part also runs on
``--gpu-designs`` (default 1e5) designs. Both implementations start every design
from the same guess: the paper design's gait (K = 1500 N/m, B = 0) predicted along
its implicit tangent dz*/d(K, B) to the design.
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

from inerjax import hybrid  # noqa: E402
from inerjax.gait import _evaluate, _with_leaves, find_gait, solve_gait  # noqa: E402
from inerjax.params import Params, Settings, batch_params  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import scipy_reference as ref  # noqa: E402

HERE = Path(__file__).resolve().parent
NAMES = ("K", "B")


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


def _gait_only(p: Params, guess):
    return solve_gait(p, guess)


def _gait_and_gradient(base: Params):
    def one(theta, guess):
        def speed(th):
            g = solve_gait(_with_leaves(base, NAMES, th), guess)
            return (g.speed, g.z), g

        (dspeed, dz), g = jax.jacfwd(speed, has_aux=True)(theta)
        return g, dspeed, dz

    return one


def _sharded(x, sharding):
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sharding), x)


def _per_device(fn, mesh):
    """``fn`` (a vmapped function) run by each device on its own slice of the batch
    (``shard_map``): the devices' while loops run independently, without the
    cross-device reduction of the loop condition that a partitioned ``jit`` inserts."""
    spec = jax.sharding.PartitionSpec("d")
    return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)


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


def _split(args, chunk: int, shard) -> list:
    """Host (NumPy) arguments cut into chunks of ``chunk`` designs, each placed on
    the devices before the clock starts."""
    n = jax.tree_util.tree_leaves(args)[0].shape[0]
    return [
        _sharded(jax.tree_util.tree_map(lambda a, k=k: np.asarray(a)[k : k + chunk], args), shard)
        for k in range(0, n, chunk)
    ]


def _chunked(compiled):
    """``compiled`` run on every chunk of arguments (a list from ``_split``) in turn,
    the results joined on the host."""

    def run(chunks):
        outs = jax.block_until_ready([compiled(*args) for args in chunks])
        join = lambda *xs: np.concatenate([np.asarray(x) for x in xs])  # noqa: E731
        return jax.tree_util.tree_map(join, *outs)

    return run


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


def bench_batch(n: int, repeat: int, chunk: int) -> dict:
    """The batch of ``n`` designs, solved ``chunk`` designs at a time by one compiled
    program (``n`` a multiple of ``chunk``)."""
    if n % chunk:
        raise SystemExit(f"--designs ({n}) must be a multiple of --chunk ({chunk})")
    devices = jax.devices()
    mesh = jax.sharding.Mesh(np.array(devices), ("d",))
    shard = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
    base = Params()
    anchor = find_gait(base)
    z0 = np.asarray(anchor.z)
    K, B = design_grid(n)
    theta_np = np.stack([K, B], axis=1)

    grad_fn = _per_device(jax.vmap(_gait_and_gradient(base)), mesh)
    at_anchor = np.broadcast_to([base.K, base.B], (chunk, 2)).astype(float)
    z0_chunk = _sharded(np.broadcast_to(z0, (chunk, 6)).copy(), shard)
    c_grad, tr_grad, co_grad = _timed_compile(grad_fn, _sharded(at_anchor, shard), z0_chunk)
    # The guesses: the paper design's gait predicted along its implicit tangent
    # dz*/d(K, B) (the first run of the compiled gradient program, on the anchor).
    # (np.asarray first: indexing the sharded output would dispatch a gather program.)
    dz0 = np.asarray(c_grad(_sharded(at_anchor, shard), z0_chunk)[2])[0]  # (6, 2)
    guesses = z0 + (theta_np - np.asarray([base.K, base.B])) @ dz0.T
    gait_chunks = _split((batch_params(base, K=K, B=B), guesses), chunk, shard)
    grad_chunks = _split((theta_np, guesses), chunk, shard)

    gait_fn = _per_device(jax.vmap(_gait_only), mesh)
    c_gait, tr_gait, co_gait = _timed_compile(gait_fn, *gait_chunks[0])
    g, best_gait, med_gait = _best(_chunked(c_gait), gait_chunks, repeat=repeat)
    (g2, dspeed, _), best_grad, med_grad = _best(_chunked(c_grad), grad_chunks, repeat=repeat)

    status = np.asarray(g.status)
    ok = status == 0
    stable = np.asarray(g.stable)
    same = np.nanmax(np.abs(np.asarray(g2.speed) - np.asarray(g.speed)))
    return {
        "designs": n,
        "chunk": chunk,
        "devices": [d.device_kind for d in devices],
        "anchor": z0.tolist(),
        "anchor_tangent": dz0.tolist(),
        "guesses": guesses.tolist(),
        "K": K.tolist(),
        "B": B.tolist(),
        "converged": int(ok.sum()),
        "stable": int(stable.sum()),
        "max_residual": float(np.max(np.asarray(g.residual)[ok])),
        "iterations_mean": float(np.mean(np.asarray(g.iterations)[ok])),
        "evaluations_mean": float(np.mean(np.asarray(g.evaluations)[ok])),
        "evaluations_max": int(np.max(np.asarray(g.evaluations)[ok])),
        "gait": {
            "trace_s": tr_gait,
            "compile_s": co_gait,
            "batch_s": best_gait,
            "batch_median_s": med_gait,
            "per_design_ms": 1e3 * best_gait / n,
            "memory": _memory(c_gait),
        },
        "gait_gradient": {
            "trace_s": tr_grad,
            "compile_s": co_grad,
            "batch_s": best_grad,
            "batch_median_s": med_grad,
            "per_design_ms": 1e3 * best_grad / n,
            "memory": _memory(c_grad),
        },
        "gradient_cost_ratio": best_grad / best_gait,
        "gradient_program_speed_difference": float(same),
        "speed": np.asarray(g.speed).tolist(),
        "floquet_max": np.asarray(g.floquet_max).tolist(),
        "dspeed_dK": np.asarray(dspeed)[:, 0].tolist(),
        "dspeed_dB": np.asarray(dspeed)[:, 1].tolist(),
        "stance_steps_mean": float(np.mean(np.asarray(g.stance_time)[ok]) / Settings().h),
        "flight_steps_mean": float(np.mean(np.asarray(g.flight_time)[ok]) / Settings().h),
    }


def bench_map(n: int, z0: np.ndarray, repeat: int) -> dict:
    """One batched step map against the map with its 6-column forward-mode Jacobian."""
    settings = Settings()
    K, B = design_grid(n)
    p = batch_params(K=K, B=B)
    z = jnp.broadcast_to(jnp.asarray(z0), (n, 6))
    c_map, _, co_map = _timed_compile(jax.vmap(lambda z, p: hybrid.step_map(z, p, settings)), z, p)
    c_jac, _, co_jac = _timed_compile(jax.vmap(lambda z, p: _evaluate(z, p, settings)), z, p)
    _, t_map, _ = _best(c_map, z, p, repeat=repeat)
    _, t_jac, _ = _best(c_jac, z, p, repeat=repeat)
    return {
        "designs": n,
        "map_per_design_ms": 1e3 * t_map / n,
        "map_jacobian_per_design_ms": 1e3 * t_jac / n,
        "jacobian_cost_ratio": t_jac / t_map,
        "map_compile_s": co_map,
        "map_jacobian_compile_s": co_jac,
    }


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
        print(
            f"  scipy design {i:3d} (K {K:.1f}, B {1e3 * B:.3f} g): {r['status']}, "
            f"{row['time_total_s']:.2f} s, speed rel. diff {row['speed_rel_diff']:.1e}",
            file=sys.stderr,
            flush=True,
        )
    mean = lambda key: float(np.mean([r[key] for r in rows]))  # noqa: E731
    worst = lambda key: float(np.max([r[key] for r in rows]))  # noqa: E731
    return {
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


def bench_cold_start() -> dict:
    """``inerjax gait`` as a whole process: an empty compilation cache, then warm."""
    exe = Path(sys.executable).with_name("inerjax")
    cmd = [str(exe) if exe.exists() else "inerjax", "gait", "--K", "1500", "--B", "0", "--json"]
    out = {"command": " ".join(["inerjax"] + cmd[1:])}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "INERJAX_CACHE_DIR": cache}
        env.pop("XLA_FLAGS", None)  # the command as a user runs it
        for key in ("empty_cache_s", "warm_cache_s"):
            t0 = time.perf_counter()
            res = subprocess.run(cmd, env=env, capture_output=True, text=True)
            out[key] = time.perf_counter() - t0
            if res.returncode != 0:
                out["error"] = res.stderr[-2000:]
                break
            out["speed"] = json.loads(res.stdout)["speed"]
    return out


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
        "python": platform.python_version(),
        "jax": jax.__version__,
        "load_average_start": os.getloadavg()[0],
    }


def _table(r: dict) -> str:
    b, s, m, c = r["batch"], r["scipy"], r["map"], r["cold_start"]
    inerjax_total = b["gait_gradient"]["per_design_ms"] / 1e3
    inerjax_gait = b["gait"]["per_design_ms"] / 1e3
    rows = [
        ("designs (inerjax batch / scipy sample)", f"{b['designs']} / {len(s['designs'])}"),
        ("converged / stable", f"{b['converged']} / {b['stable']}"),
        ("inerjax gait + Floquet, per design (warm)", f"{1e3 * inerjax_gait:.2f} ms"),
        ("inerjax gait + Floquet + d speed/d(K, B)", f"{1e3 * inerjax_total:.2f} ms"),
        ("gradient cost: (gait + gradient) / gait", f"{b['gradient_cost_ratio']:.2f}x"),
        (
            "inerjax compile (trace + XLA), gait",
            f"{b['gait']['trace_s']:.1f} + {b['gait']['compile_s']:.1f} s",
        ),
        (
            "inerjax compile (trace + XLA), gait + gradient",
            f"{b['gait_gradient']['trace_s']:.1f} + {b['gait_gradient']['compile_s']:.1f} s",
        ),
        ("scipy gait (Newton), per design", f"{s['time_gait_s']:.2f} s"),
        ("scipy Floquet, per design", f"{s['time_floquet_s']:.2f} s"),
        ("scipy d speed/d(K, B), per design", f"{s['time_gradient_s']:.2f} s"),
        (
            "scipy total, per design",
            f"{s['time_total_s']:.2f} s ({s['map_evals']:.0f} map evaluations)",
        ),
        (
            "ratio scipy / inerjax, gait + Floquet",
            f"{(s['time_gait_s'] + s['time_floquet_s']) / inerjax_gait:.0f}x",
        ),
        ("ratio scipy / inerjax, with gradient", f"{s['time_total_s'] / inerjax_total:.0f}x"),
        ("agreement on speed (max rel.)", f"{s['max_speed_rel_diff']:.1e}"),
        (
            "agreement on floquet_max, dspeed/dK, dspeed/dB",
            f"{s['max_floquet_max_rel_diff']:.1e}, {s['max_dspeed_dK_rel_diff']:.1e}, {s['max_dspeed_dB_rel_diff']:.1e}",
        ),
        (
            "inerjax map evaluations per design (Jacobian ones)",
            f"{b['evaluations_mean']:.1f} ({b['iterations_mean']:.1f})",
        ),
        (
            "integration steps, stance + flight",
            f"{b['stance_steps_mean']:.0f} + {b['flight_steps_mean']:.0f}",
        ),
        (
            "step map / map + Jacobian, per design",
            f"{m['map_per_design_ms']:.2f} / {m['map_jacobian_per_design_ms']:.2f} ms ({m['jacobian_cost_ratio']:.1f}x)",
        ),
        (
            "cold `inerjax gait`, empty cache / warm cache",
            f"{c['empty_cache_s']:.1f} s / {c.get('warm_cache_s', float('nan')):.1f} s",
        ),
        (
            "batch memory (XLA temp + args + out), gait + gradient",
            _mb(b["gait_gradient"]["memory"]),
        ),
        ("process peak RSS", f"{r['peak_rss_mb']:.0f} MB"),
    ]
    if "gpu" in r:
        g = r["gpu"]
        rows.append(
            (
                f"GPU {g['devices'][0]}: {g['designs']} designs",
                f"{g['gait_gradient']['per_design_ms']:.3f} ms/design",
            )
        )
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _mb(mem: dict) -> str:
    if "error" in mem:
        return "n/a"
    total = mem["temp_bytes"] + mem["argument_bytes"] + mem["output_bytes"]
    return f"{total / 2**20:.1f} MB"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--designs", type=int, default=256)
    ap.add_argument(
        "--chunk", type=int, default=16, help="designs per call of the compiled batch program"
    )
    ap.add_argument("--scipy-sample", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--gpu-designs", type=int, default=100_000)
    ap.add_argument("--no-cold-start", action="store_true", help="skip the cold-start runs")
    ap.add_argument(
        "--cpu-devices", type=int, default=1, help="split the CPU into N XLA devices (see above)"
    )
    ap.add_argument("--out", default=str(HERE / "results.json"))
    args = ap.parse_args()
    command = "python benchmarks/gait_batch.py " + " ".join(sys.argv[1:])
    t_start = time.perf_counter()
    results = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": command.strip(),
        "machine": _machine(),
        "settings": {"h": Settings().h, "tol": 1e-10},
    }
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    log(f"inerjax batch of {args.designs} designs on {len(jax.devices())} device(s) ...")
    results["batch"] = bench_batch(args.designs, args.repeat, args.chunk)
    log("step map and its Jacobian ...")
    results["map"] = bench_map(args.designs, np.asarray(results["batch"]["anchor"]), args.repeat)
    log(f"scipy reference on {args.scipy_sample} of the designs ...")
    results["scipy"] = bench_scipy(results["batch"], args.scipy_sample)
    if jax.devices()[0].platform == "gpu":
        log(f"GPU batch of {args.gpu_designs} designs ...")
        results["gpu"] = bench_batch(args.gpu_designs, 1, args.gpu_designs)
        for key in ("K", "B", "speed", "floquet_max", "dspeed_dK", "dspeed_dB"):
            results["gpu"].pop(key)
    if not args.no_cold_start:
        log("cold start of `inerjax gait` ...")
        results["cold_start"] = bench_cold_start()
    else:
        results["cold_start"] = {"empty_cache_s": float("nan")}
    results["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    results["wall_s"] = time.perf_counter() - t_start
    results["machine"]["load_average_end"] = os.getloadavg()[0]
    table = _table(results)
    results["table"] = table
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    m = results["machine"]
    print(
        f"{m['cpu']}, {m['cores']} cores, {m['platform']} ({len(results['batch']['devices'])} devices), jax {m['jax']}, {results['date']}"
    )
    print(table)
    print(f"\nwritten {args.out}; rerun with: {command.strip()}")


if __name__ == "__main__":
    main()
