"""Timing of the step map and its Jacobian, batched over designs (warm, compile excluded).

    python benchmarks/step_map.py [--designs 64 256] [--repeat 3]

Prints one line per batch size: per-design time of the step map, of the map with its
forward-mode Jacobian in z (``jax.jacfwd`` of :func:`inerjax.robot.step_map`, the value
as aux: about what each Newton evaluation of the engine costs, which adds the K and B
columns), and the compile times.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from inerjax import robot as hybrid  # noqa: E402
from inerjax.robot._params import Settings, batch_params  # noqa: E402


def _timed(fn, *args, repeat):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first - best, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--designs", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    settings = Settings()
    step = jax.jit(jax.vmap(lambda z, p: hybrid.step_map(z, p, settings)))

    def step_and_jacobian(z, p):
        def f(x):
            z_next, info = hybrid.step_map(x, p, settings)
            return z_next, (z_next, info)

        return jax.jacfwd(f, has_aux=True)(z)

    jac = jax.jit(jax.vmap(step_and_jacobian))
    print(
        f"device: {jax.devices()[0].device_kind}, cores: {os.cpu_count()}, "
        f"load average: {os.getloadavg()[0]:.1f}, h = {settings.h} s"
    )
    for n in args.designs:
        p = batch_params(K=jnp.linspace(1480, 1600, n), B=jnp.linspace(0.0, 0.003, n))
        z = jnp.broadcast_to(hybrid.initial_state(), (n, 6))
        # Start from a state near the gait: 20 steps of the paper's run.
        for _ in range(20):
            z, _ = step(z, p)
        c_map, t_map = _timed(step, z, p, repeat=args.repeat)
        c_jac, t_jac = _timed(jac, z, p, repeat=args.repeat)
        print(
            f"{n:5d} designs: step map {1e3 * t_map / n:.3f} ms/design, "
            f"map + Jacobian {1e3 * t_jac / n:.3f} ms/design "
            f"(compile {c_map:.1f} s and {c_jac:.1f} s)"
        )


if __name__ == "__main__":
    main()
