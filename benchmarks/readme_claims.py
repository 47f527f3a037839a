"""The measured figures of the README and the docs pages, each tied to the benchmark
result it quotes.

    python benchmarks/readme_claims.py        # lists every claim: ok, or stale and why

Each claim is a piece of text with ``{}`` fields and the values that fill them, read
from ``benchmarks/results.json`` (written by ``python benchmarks/gait_batch.py``). The
claim holds when the filled-in text is in README.md or a page of docs/ (:func:`pages`). After rerunning the benchmarks,
this script (and ``tests/test_readme.py``, which runs it) names every README figure that no
longer matches, with the text the README should say. Exit status 1 when any is stale.
The README's example outputs (``inerjax gait``, ``inerjax simulate --json``) are checked
against fresh runs by ``tests/test_readme.py`` itself.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results.json"

_COLD = "cold_start.commands"

#: (README text with {} fields, the results.json paths that fill them).
CLAIMS = (
    ("| **`inerjax gait --K 1500 --B 0 --json`**, empty / warm cache | **{:.1f} s** / **{:.1f} s** |",
     (f"{_COLD}.gait.empty_cache.wall_s", f"{_COLD}.gait.warm_cache.wall_s")),
    ("| **`inerjax sweep --K 1500 1525 1550 --B 0:0.004:41`**, empty / warm cache | **{:.1f} s** / {:.1f} s |",
     (f"{_COLD}.sweep.empty_cache.wall_s", f"{_COLD}.sweep.warm_cache.wall_s")),
    ("| **`inerjax optimise`** (the default job), empty / warm cache | **{:.1f} s** / **{:.1f} s** |",
     (f"{_COLD}.optimise.empty_cache.wall_s", f"{_COLD}.optimise.warm_cache.wall_s")),
    ("| (c) gait + Floquet multipliers, no parameter tangents, per design (warm) | {:.1f} ms |",
     ("batch.gait.per_design_ms",)),
    ("| (a) gait + Floquet + the derivatives of every output in K and B, per design | {:.1f} ms |",
     ("batch.gait_gradient.per_design_ms",)),
    ("| (b) (a) + d floquet_max/d(K, B) (central differences of the exact Jacobian) | {:.1f} ms |",
     ("batch.gait_gradient_floquet.per_design_ms",)),
    ("| **gradient cost**: (a) / (c), (b) / (c) | **{:.2f}x**, {:.2f}x |",
     ("batch.gradient_cost_ratio", "batch.floquet_gradient_cost_ratio")),
    ("| designs converged / stable (inerjax, {}) | {} / {} |",
     ("batch.designs", "batch.converged", "batch.stable")),
    ("| compile, solve program (K, B): trace + XLA | {:.1f} s + {:.1f} s |",
     ("batch.gait_gradient.timings.solve_trace_s",
      "batch.gait_gradient.timings.solve_compile_s")),
    ("| process peak RSS | {:.0f} MB |", ("batch.peak_rss_mb",)),
    ("running speed ({} on a 2-core CPU the first time, most of it compiling the gait engine once; {} on later runs",
     (f"{_COLD}.optimise.empty_cache.wall_s", f"{_COLD}.optimise.warm_cache.wall_s"), "about"),
    ("the default job takes {} from a cold start",
     (f"{_COLD}.optimise.empty_cache.wall_s",), "about"),
    ("and {} when the engine is cached", (f"{_COLD}.optimise.warm_cache.wall_s",), "about"),
    ("a first `inerjax gait` takes {} (compiling), a rerun {}",
     (f"{_COLD}.gait.empty_cache.wall_s", f"{_COLD}.gait.warm_cache.wall_s"), "about"),
)  # fmt: skip


def about(seconds: float) -> str:
    """Prose: "about 1 min 40 s", "about 1 min", "about 50 s" (to 10 s), "about 5 s"."""
    s = int(round(seconds / 10.0) * 10) if seconds >= 10 else int(round(seconds))
    if s < 60:
        return f"about {s} s"
    return f"about {s // 60} min" + (f" {s % 60} s" if s % 60 else "")


_FORMATS = {"about": about}


def value(results: dict, path: str):
    for key in path.split("."):
        results = results[key]
    return results


def _words(text: str) -> str:
    return " ".join(text.split())


def check(readme: str, results: dict) -> list[tuple[str, bool]]:
    """Each claim filled in from ``results``, and whether the README says it (line
    breaks and runs of spaces count as one space)."""
    readme = _words(readme)
    out = []
    for text, paths, *how in CLAIMS:
        fmt = _FORMATS[how[0]] if how else (lambda v: v)
        filled = text.format(*(fmt(value(results, p)) for p in paths))
        filled = _words(filled)
        out.append((filled, filled in readme))
    return out


def page_paths() -> list[Path]:
    """README.md and every Markdown page of docs/."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def pages() -> str:
    """README.md and every Markdown page of docs/, one text."""
    return "\n".join(path.read_text() for path in page_paths())


def main() -> int:
    readme = pages()
    results = json.loads(RESULTS.read_text())
    stale = 0
    for filled, ok in check(readme, results):
        stale += not ok
        print(("ok     " if ok else "STALE  the README should say: ") + filled)
    print(f"{len(CLAIMS) - stale} of {len(CLAIMS)} README figures match {RESULTS.name} "
          f"({value(results, 'date')}; rerun: {value(results, 'command')})")  # fmt: skip
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
