"""Beyond the default box of B (0-6 g): the gait a robot started in the paper's initial
state runs into, for B from 0 to 30 g at a few K, and which of them are feasible designs
(stable with the optimiser's margin, compression within its limit).

    python experiments/b_box.py                     # 3 x 31 designs, about 2 min warm
    python experiments/b_box.py --K 1500 --B 0:0.03:61

Every design is solved as ``find_gait`` solves it (30 steps from the paper's initial
state, then Newton): the reachable gait, as the comparison grid and ``--reachable``
solve it. Writes b_box.csv (one row a design) and b_box.png (speed against B, one
curve a K; filled markers for feasible designs) into ``--out``, and prints, for each K,
the fastest feasible design inside the default box and beyond it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from inerjax import gait, sweep  # noqa: E402
from inerjax.design._problem import DesignProblem, feasible  # noqa: E402
from inerjax.robot._params import batch_params  # noqa: E402
from inerjax.runs import _rundir as rundir  # noqa: E402

#: The default optimum's K (README): its B = 6 g is the upper bound of the default box.
OPTIMUM_K = 1611.0617596519082


def scan(K_values, B_values) -> list[dict]:
    """The reachable gait of every (K, B), one batched engine call."""
    K, B = (a.ravel() for a in np.meshgrid(K_values, B_values, indexing="ij"))
    g = gait.solve(batch_params(K=K, B=B), floquet=False).gait
    problem = DesignProblem()
    status = np.asarray(g.status)
    values = np.stack(
        [np.asarray(g.speed), np.asarray(g.floquet_max), np.asarray(g.max_compression)], 1
    )
    ok = feasible(problem, status, values)
    return [
        {
            "K": float(K[i]),
            "B": float(B[i]),
            "status": gait.status_name(status[i], np.asarray(g.step_status)[i]),
            "speed": float(values[i, 0]),
            "floquet_max": float(values[i, 1]),
            "max_compression": float(values[i, 2]),
            "feasible": bool(ok[i]),
        }
        for i in range(K.size)
    ]


def plot(rows: list[dict], path: Path, box_top: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for K in sorted({r["K"] for r in rows}):
        line = [r for r in rows if r["K"] == K]
        B = np.array([r["B"] for r in line]) * 1e3
        v = np.array([r["speed"] for r in line])
        ok = np.array([r["feasible"] for r in line])
        # markers only: neighbouring B values may lie on different gaits (no line joins them)
        (h,) = ax.plot(B[ok], v[ok], "o", ms=5, label=f"K = {K:.1f} N/m")
        ax.plot(B[~ok], v[~ok], "o", mfc="none", color=h.get_color(), ms=5)
    ax.axvspan(0, box_top * 1e3, color="0.9", zorder=0, label="the default box of B")
    ax.set_xlabel("B [g]")
    ax.set_ylabel("speed of the reachable gait [m/s]")
    ax.set_title("Filled: feasible (floquet_max <= 0.99, compression <= 0.2 m); open: not")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/b_box"))
    parser.add_argument("--K", nargs="+", default=["1500", str(OPTIMUM_K), "1700"])
    parser.add_argument("--B", default="0:0.03:31", help="the B values [kg] (START:STOP:N)")
    args = parser.parse_args(argv)
    K_values = sweep.parse_grid(args.K, "K")
    B_values = sweep.parse_grid(args.B, "B")
    box_top = DesignProblem().upper[1]
    rows = scan(K_values, B_values)
    args.out.mkdir(parents=True, exist_ok=True)
    rundir.write_csv(args.out / "b_box.csv", *rundir.records_table(rows))
    rundir.write_with(args.out / "b_box.png", lambda p: plot(rows, p, box_top))
    record = rundir.run_record(vars(args), experiment="b_box", box_top=box_top)
    rundir.write_json(args.out / "experiment.json", record)
    for K in K_values:
        line = [r for r in rows if r["K"] == float(K) and r["feasible"]]
        for label, part in (
            ("inside the box", [r for r in line if r["B"] <= box_top + 1e-12]),
            ("beyond it", [r for r in line if r["B"] > box_top + 1e-12]),
        ):
            best = max(part, key=lambda r: r["speed"], default=None)
            text = (
                "none"
                if best is None
                else (
                    f"{best['speed']:.5f} m/s at B = {best['B'] * 1e3:.1f} g "
                    f"(floquet_max {best['floquet_max']:.5f})"
                )
            )
            print(f"K = {K:.2f} N/m, fastest feasible {label}: {text}")
    print(f"wrote {args.out}/: b_box.csv b_box.png experiment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
