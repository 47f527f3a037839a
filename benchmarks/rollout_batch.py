"""What a disturbed rollout costs against the batch of the compiled rollout program.

    python benchmarks/rollout_batch.py [--batches 8 13 16 26] [--repeat 2]

For each batch size n: the rollout program (``inerjax.gait._tolerance``: 200 undisturbed
steps after a step down, ``vmap``-ed over n step-down sizes) of the fast optimum of the
K, B front (K = 1611.06 N/m, B = 6 g; sizes 2 .. 50 mm, every one survived, so every
member runs its 201 steps) is compiled, then timed warm: one call alone, and two calls
at once on two threads (what ``gait.rollouts`` does on this 2-core machine). Prints the
seconds and the seconds a member; the best of ``--repeat``. ``ROLLOUT_BATCH`` is the
size with the least a member on two threads that the default grids (52 rollouts) fill.
The 1-minute load is printed before and after: rerun when it is above 1.5 before.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from inerjax import gait  # noqa: E402
from inerjax.gait import _tolerance  # noqa: E402
from inerjax.robot import Params, Settings  # noqa: E402


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[8, 13, 16, 26])
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    print(f"load before: {os.getloadavg()[0]:.2f}", flush=True)
    p = Params(K=1611.0617596519082, B=0.006)
    z = jnp.asarray(gait.find_gait(p).z)
    pool = concurrent.futures.ThreadPoolExecutor(2)
    print("batch  compile+first [s]  alone [s]  ms a member  two threads [s]  ms a member")
    for n in args.batches:
        ws = jnp.stack([jnp.linspace(0.002, 0.05, n), jnp.zeros(n)], 1)

        def call(_=None, ws=ws):
            out = _tolerance._rollout_batch(p, z, ws, 200, Settings())
            return jax.block_until_ready(out)

        first = _best(call, 1)
        alone = _best(call, args.repeat)
        both = _best(lambda: list(pool.map(call, range(2))), args.repeat)
        print(
            f"{n:5d}  {first:17.1f}  {alone:9.2f}  {alone / n * 1e3:11.0f}  "
            f"{both:15.2f}  {both / (2 * n) * 1e3:11.0f}",
            flush=True,
        )
    print(f"load after: {os.getloadavg()[0]:.2f}")
    print("rerun: python benchmarks/rollout_batch.py --batches " + " ".join(map(str, args.batches)))


if __name__ == "__main__":
    main()
