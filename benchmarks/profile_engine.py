"""Where the gait engine's compile time goes: per part and per program, the size of the
traced program (jaxpr equations, counted through every nested jaxpr), the trace time
and XLA's compile time, with no compilation cache.

    python benchmarks/profile_engine.py [--batch 4] [--out benchmarks/profile.json]

Parts, one design each (what the engine's two programs are made of): the step map
alone; the map with the 6 + 2 tangents of a Newton evaluation (z and K, B); the Floquet
derivative (forward over forward). Programs, batched as the engine runs them: the solve
program (rollout, map-only search, Newton evaluation, implicit tangents) and the Floquet
program, then both built as the engine builds them (traced one after the other,
compiled in two threads at once). Run it on an idle machine (``uptime``): the times are
wall-clock seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.extend
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from inerjax import robot as hybrid  # noqa: E402
from inerjax.gait import _engine as engine  # noqa: E402
from inerjax.gait import _fixed_point as fixed_point  # noqa: E402
from inerjax.robot._params import Params, Settings  # noqa: E402

HERE = Path(__file__).resolve().parent


def equations(jaxpr) -> int:
    """Equations of a (closed) jaxpr, counting those of every nested jaxpr."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            n += equations(sub)
    return n


def profile(name: str, fn, *args) -> dict:
    t0 = time.perf_counter()
    traced = jax.jit(fn).trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    lowered.compile()
    t3 = time.perf_counter()
    row = {
        "part": name,
        "equations": equations(traced.jaxpr),
        "trace_s": t1 - t0,
        "lower_s": t2 - t1,
        "xla_s": t3 - t2,
    }
    print(
        f"{name:44s} {row['equations']:8d} eqns  trace {row['trace_s']:6.2f} s  "
        f"lower {row['lower_s']:5.2f} s  XLA {row['xla_s']:6.2f} s",
        flush=True,
    )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=engine.DEFAULT_BATCH)
    ap.add_argument("--out", default=str(HERE / "profile.json"))
    args = ap.parse_args()
    settings, names = Settings(), engine.DEFAULT_NAMES
    p = Params()
    z0 = hybrid.initial_state(jnp.float64)
    load0 = os.getloadavg()
    rows = [
        profile("step map", lambda z, p: hybrid.step_map(z, p, settings), z0, p),
        profile(
            "Newton evaluation (map + 6 + 2 tangents)",
            lambda z, p: fixed_point.evaluate(z, p, names, settings)[:5],
            z0,
            p,
        ),
        profile(
            "Floquet derivative (forward over forward)",
            lambda z, j, d, p: engine.floquet_derivative(z, j, d, p, names, settings),
            z0,
            jnp.eye(6) * 0.5,
            jnp.ones((6, 2)),
            p,
        ),
    ]
    progs = engine.programs(names, settings, args.batch)
    for kind in ("solve", "floquet"):
        fn = engine.program_function(kind, names, settings)
        shapes = [jax.ShapeDtypeStruct(s.shape, s.dtype) for s in progs.shapes(kind)]
        rows.append(profile(f"{kind} program, batch {args.batch}", fn, *shapes))
    t0 = time.perf_counter()
    progs.build(floquet=True)
    build = {"wall_s": time.perf_counter() - t0, **progs.timings}
    print(
        f"engine build as the engine does it (no cache): {build['wall_s']:.1f} s "
        + ", ".join(f"{k} {v:.1f}" for k, v in progs.timings.items() if k != "build_s"),
        flush=True,
    )
    record = {
        "command": f"python benchmarks/profile_engine.py --batch {args.batch}",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "jax": jax.__version__,
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
        "parts": rows,
        "engine_build": build,
    }
    Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out}; load average {load0[0]:.2f} before, {os.getloadavg()[0]:.2f} after")


if __name__ == "__main__":
    main()
