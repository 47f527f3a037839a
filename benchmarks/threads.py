"""The gait engine on one host thread and on one a core: 64 designs in one call.

    INERJAX_THREADS=1 python benchmarks/threads.py; python benchmarks/threads.py

64 designs (K 1500-1560 N/m, B 0-1.5 g) from the paper design's gait predicted along its
implicit tangent, with the derivatives in K and B and d floquet_max (the default
``inerjax.gait.solve``): wall and CPU milliseconds a call (after a first, compiling call) and
per design. The engine's chunks run on ``inerjax.gait.THREADS`` threads.
"""

from __future__ import annotations

import resource
import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from inerjax import Params, batch_params, gait  # noqa: E402


def main(n: int = 64, repeat: int = 2) -> None:
    K, B = np.linspace(1500, 1560, n), np.linspace(0, 0.0015, n)
    s0 = gait.solve(Params(), floquet=False)
    z0, dz = s0.gait.z[0], s0.dz[0]
    guess = np.array([z0 + dz @ np.array([k - 1500, b]) for k, b in zip(K, B)])
    p = batch_params(K=K, B=B)
    gait.solve(p, guess=guess, fresh=False)
    for _ in range(repeat):
        r0, t = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        gait.solve(p, guess=guess, fresh=False)
        wall, r1 = time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        print(
            f"threads={gait.THREADS} designs={n}: wall {wall * 1e3:.0f} ms, cpu "
            f"{cpu * 1e3:.0f} ms ({100 * cpu / wall:.0f}%), {wall * 1e3 / n:.1f} ms a design"
        )


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
