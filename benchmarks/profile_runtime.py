"""Where a gait's run time goes: map-equivalents per part and per entry point, with the
engine's chunks on one host thread and on one a core (``INERJAX_THREADS``).

    python benchmarks/profile_runtime.py [--threads 1 2] [--out benchmarks/runtime.json]

Every engine call is recorded (``inerjax.gait._solve_chunk``: the designs of the
chunk, which of them started fresh, each member's Newton iterations and map
evaluations, the Floquet mode, the wall time) while these run, each warm (compiled
first):

- ``find_gait``: the paper design from the paper's initial state;
- ``gait --json``: the same with the gradients and d floquet_max (``gait_gradients``);
- ``sweep line``: ``run_sweep`` of K = 1500, B = 0:0.004:11 (continuation);
- the main job (``run_optimisation``, the default problem and starts: the optimiser's
  probe, the re-solve of the optimum, the 7 x 7 grid from the paper's initial state and
  the 13 x 13 branch map by continuation), each part by its progress stage;
- ``reachable probe``: 3 steps of the optimiser with ``reachable=True`` (as a pareto
  level evaluates its trials: a fresh solve each).

A member's work in map-equivalents is ``30`` for the default guess's rollout (fresh
members: ``NewtonOptions.warmup_steps`` maps), its map-only search steps
(``evaluations - iterations``), ``r`` a Newton evaluation (the map with its ``6 + 2``
tangents; ``r`` measured: one batched evaluation over one batched map at the engine's
batch) and, for ``d floquet_max`` by differences, ``2 n r`` (the ``2 n`` points'
evaluations). A vmapped batch runs as long as its slowest member, so a device's chunk
costs its batch times its slowest member's work: ``paid`` against ``useful`` (the sum
over the designs) is what the batch waits (4 for a lone design: three padding copies).
``ms/design`` is the wall time of the stage's engine calls over its designs. Run it on
an idle machine (``uptime``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _timed(fn, *args, repeat: int = 5) -> float:
    import jax

    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def unit_costs(batch: int) -> dict:
    """One batched map and one batched Newton evaluation (map + 6 + 2 tangents) at
    ``batch`` designs, on one device: seconds a call, and their ratio ``r``."""
    import jax
    import jax.numpy as jnp

    from inerjax import robot as hybrid
    from inerjax.gait import _engine as engine
    from inerjax.gait import _fixed_point as fixed_point
    from inerjax.robot._params import Settings, batch_params

    settings = Settings()
    K = jnp.linspace(1500.0, 1560.0, batch)
    p = batch_params(K=K, B=jnp.zeros(batch))
    z = jnp.tile(jnp.asarray(engine.solve(batch_params(K=K[:1])).gait.z), (batch, 1))
    step = jax.jit(jax.vmap(lambda z, p: hybrid.step_map(z, p, settings)[0]))
    evaluate = jax.jit(
        jax.vmap(lambda z, p: fixed_point.evaluate(z, p, engine.DEFAULT_NAMES, settings)[:3])
    )
    map_s, eval_s = _timed(step, z, p), _timed(evaluate, z, p)
    return {"batch": batch, "map_call_s": map_s, "evaluation_call_s": eval_s, "r": eval_s / map_s}


def record_chunks(log: list, stage: list):
    """Wrap the engine's chunk solve: every call appends what it did to ``log``."""
    import numpy as np

    from inerjax.gait import _engine as engine

    original = engine._solve_chunk

    def recorded(progs, pm, guess, fresh, opts, floquet, one):
        t0 = time.perf_counter()
        sol = original(progs, pm, guess, fresh, opts, floquet, one)
        log.append(
            {
                "stage": stage[0],
                "designs": int(pm.shape[0]),
                "size": int(progs.size),
                "devices": len(progs.devices),
                "fresh": np.asarray(fresh, bool).tolist(),
                "iterations": np.asarray(sol.gait.iterations).tolist(),
                "evaluations": np.asarray(sol.gait.evaluations).tolist(),
                "floquet": floquet,
                "names": len(progs.names),
                "wall_s": time.perf_counter() - t0,
            }
        )
        return sol

    engine._solve_chunk = recorded


def work(call: dict, r: float, warmup: int) -> tuple[list[float], float, int]:
    """Each design's map-equivalents and what the chunk paid (each device: its batch
    times its slowest member), and the Newton evaluations of the chunk's Floquet
    differences."""
    from inerjax.gait import _batches as batches

    per = []
    for f, it, ev in zip(call["fresh"], call["iterations"], call["evaluations"]):
        per.append(warmup * f + (ev - it) + r * it)
    fd = 2 * call["names"] if call["floquet"] == "differences" else 0
    _, slots = batches.layout(call["designs"], call["size"], call["devices"])
    batch = call["size"] // call["devices"]
    paid = 0.0
    for k in range(call["devices"]):
        mine = [per[i] for i, s in enumerate(slots) if s // batch == k]
        if mine:
            paid += batch * (max(mine) + fd * r)
    per = [w + fd * r for w in per]
    return per, paid, fd


def entry_points(stage: list) -> None:
    """Run every entry point once warm (the first run compiles; the log is cleared)."""

    from inerjax import Params, design, gait, sweep
    from inerjax import design as opt

    def set_stage(name):
        stage[0] = name

    set_stage("find_gait")
    gait.find_gait(Params())
    set_stage("gait --json (gradients, d floquet_max)")
    gait.gait_gradients(Params())
    set_stage("sweep line (K = 1500, 11 B)")
    spec = sweep.SweepSpec(K=(1500.0,), B=("0:0.004:11",))
    sweep.run_sweep(spec)
    problem = design.DesignProblem()
    starts = opt.default_starts(problem, 4)
    names = {"optimise": "optimiser probe", "grid": "7 x 7 grid", "map": "13 x 13 branch map"}
    set_stage("optimiser probe")

    def progress(info):
        label = next((v for k, v in names.items() if k in info["stage"]), info["stage"])
        set_stage(label)

    opt.run_optimisation(problem, starts, progress=progress)
    set_stage("reachable probe (a pareto level's trials)")
    opt.optimise(problem, starts, opt.OptimiserSettings(steps=3, reachable=True))


def child(threads: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from inerjax.gait import _engine as engine
    from inerjax.gait._gait import NewtonOptions

    warmup = NewtonOptions().warmup_steps
    units = {b: unit_costs(b) for b in (engine.DEFAULT_BATCH, 64)}
    r = units[engine.DEFAULT_BATCH]["r"]
    log, stage = [], ["warm-up"]
    record_chunks(log, stage)
    entry_points(stage)  # compiles
    log.clear()
    t0 = time.perf_counter()
    entry_points(stage)
    total = time.perf_counter() - t0
    stages = collections.OrderedDict()
    for call in log:
        per, paid, fd = work(call, r, warmup)
        s = stages.setdefault(call["stage"], collections.Counter())
        s["calls"] += 1
        s["designs"] += call["designs"]
        s["fresh"] += sum(call["fresh"])
        s["rollout"] += warmup * sum(call["fresh"])
        s["search"] += sum(e - i for e, i in zip(call["evaluations"], call["iterations"]))
        s["newton"] += r * sum(call["iterations"])
        s["floquet_differences"] += fd * r * call["designs"]
        s["useful"] += sum(per)
        s["paid"] += paid
        s["wall_s"] += call["wall_s"]
    rows = []
    for name, s in stages.items():
        rows.append(
            {
                "stage": name,
                **{k: float(v) for k, v in s.items()},
                "per_design": s["useful"] / s["designs"],
                "ms_per_design": 1e3 * s["wall_s"] / s["designs"],
            }
        )
    return {
        "threads": threads,
        "units": list(units.values()),
        "r": r,
        "stages": rows,
        "entry_points_s": total,
    }


def print_table(result: dict) -> None:
    print(
        f"\n{result['threads']} thread(s); r = {result['r']:.2f} maps a Newton evaluation "
        f"(batch {result['units'][0]['batch']}: map {1e3 * result['units'][0]['map_call_s']:.2f}"
        f" ms a call, evaluation {1e3 * result['units'][0]['evaluation_call_s']:.2f} ms)"
    )
    head = (
        "stage",
        "designs",
        "rollout",
        "search",
        "Newton",
        "Floquet",
        "per design",
        "paid/useful",
        "ms/design",
    )
    print(f"  {head[0]:42s}" + "".join(f"{h:>12s}" for h in head[1:]))
    for s in result["stages"]:
        d = s["designs"]
        print(
            f"  {s['stage']:42s}{d:12.0f}{s['rollout'] / d:12.1f}{s['search'] / d:12.1f}"
            f"{s['newton'] / d:12.1f}{s['floquet_differences'] / d:12.1f}"
            f"{s['per_design']:12.1f}{s['paid'] / s['useful']:12.2f}{s['ms_per_design']:12.1f}"
        )
    print(f"  all entry points, warm: {result['entry_points_s']:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=str(HERE / "runtime.json"))
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    load0 = os.getloadavg()
    results = []
    for n in args.threads:
        env = {
            **os.environ,
            "INERJAX_THREADS": str(n),
            "INERJAX_CACHE_DIR": "",
        }
        done = subprocess.run(
            [sys.executable, __file__, "--child", str(n)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print_table(results[-1])
    record = {
        "command": "python benchmarks/profile_runtime.py --threads "
        + " ".join(map(str, args.threads)),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
        "results": results,
    }
    Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out}; load average {load0[0]:.2f} before, {os.getloadavg()[0]:.2f} after")


if __name__ == "__main__":
    main()
