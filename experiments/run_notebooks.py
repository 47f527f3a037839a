"""Execute the notebooks and save them with their outputs (figures included), or check
that the stored outputs are what the code gives now.

    python experiments/run_notebooks.py               # every notebooks/*.ipynb, saved
    python experiments/run_notebooks.py sweep         # notebooks/sweep.ipynb only
    python experiments/run_notebooks.py --check       # execute and compare; write nothing

Each notebook runs as it is stored (its parameters cell included) in a fresh temporary
folder laid out like the repository (the kernel's working directory is
``<tmp>/notebooks``), so a relative run folder, such as the sweep notebook's
``../runs/notebook_sweep``, is computed afresh, never resumed from this checkout's
``runs/``: the stored outputs are what ``tests/test_notebooks.py`` reproduces when it runs
the notebook the same way (:func:`execute`).

The comparison (:func:`differences`) takes the text outputs of every code cell (stdout
and the ``text/plain`` of results), requires the text between the numbers to be equal
(whitespace aside) and every number to agree to ``RTOL`` (relative; ``ATOL`` absolute, for numbers that are
zero to roundoff), and each cell to show as many images. Left out, because they change
from one execution to the next without the code changing:

- stderr: the gait engine's "inerjax: compiling (or loading) the gait engine ... kept in
  <cache folder>" line says whether the compilation cache was warm and where it lives;
  it is dropped from the saved notebooks and never compared;
- wall-clock times ("in 12.3 s", "took 4 s", "[12.3 s]"), absolute paths under a
  temporary folder and memory addresses (``0x7f...``) are masked (:data:`MASKS`; the
  notebooks print none of them today, the masks keep a future progress line from making
  the check fail for the wrong reason);
- what depends on the solvers' path rather than on the results (:data:`PATH_MASKS`):
  counts of evaluations, iterations and rejected trials, a residual below the solver's
  tolerance (round-off), and the optimiser's progress lines ("iteration 10: ..."), whose
  number follows the iteration count. Another CPU's XLA build rounds differently, and a
  last-digit change can take an optimiser start one step more or less to the same
  optimum; the optimum itself is compared.

Figures are not compared pixel by pixel (fonts and libraries vary); the numbers they are
drawn from are printed and compared.

The kernels use the command line's compilation cache (``$INERJAX_CACHE_DIR``, default
``~/.cache/inerjax/jax``) unless ``JAX_COMPILATION_CACHE_DIR`` is set (the tests set
their own): the first run compiles the gait engine (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
#: Stored results the notebooks read (relative to the repository), copied beside them.
DATA = ("docs/robust",)
KERNEL = "python3"
TIMEOUT = 900  # seconds a cell may take (a cold compilation cache included)

RTOL = 1e-9
ATOL = 1e-12

#: (pattern, replacement) applied to the text outputs before they are compared.
MASKS = (
    (re.compile(r"\b(in|took|after) \d+(\.\d+)? ?(s|ms|min)\b"), r"\1 <time>"),
    (re.compile(r"\[\d+(\.\d+)? ?s\]"), "[<time>]"),
    (re.compile(r"(/private)?/(tmp|var/folders)/\S+"), "<path>"),
    (re.compile(r"\b0x[0-9a-fA-F]+\b"), "<address>"),
)

#: Path-dependent text (see the module docstring), masked before the comparison.
PATH_MASKS = (
    (re.compile(r"(?m)^iteration +\d+: .*\n?"), ""),
    (re.compile(r"\b\d+ (evaluations|iterations|rejected|with the Jacobian)\b"), r"<count> \1"),
    (re.compile(r"\bresidual \d(\.\d+)?e-(1[1-9]|[2-9]\d)\b"), "residual <round-off>"),
)

# A number not inside a word: 12, -0.5, 1.5e+03, .5, nan, inf; its sign may follow a
# digit (the imaginary part of 0.99-0.01j), a j (complex) or a full stop may follow it.
_NUMBER = re.compile(
    r"(?:(?<=\d)[-+]|(?<![\w.])[-+]?)(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?|nan|inf)"
    r"(?![0-9A-Za-ik-z_]|\.\d)"
)
_WHITESPACE = re.compile(r"\s+")


def execute(path: str | Path, workdir: str | Path) -> nbformat.NotebookNode:
    """The notebook at ``path`` executed as stored, its kernel in ``workdir/notebooks``
    (relative paths resolve as from the repository's notebooks/), with its outputs;
    stderr streams dropped (see the module docstring)."""
    nb = nbformat.read(path, as_version=4)
    cwd = Path(workdir) / "notebooks"
    cwd.mkdir(parents=True, exist_ok=True)
    for name in DATA:  # the stored results a notebook reads, where the repository has them
        if not (Path(workdir) / name).exists():
            shutil.copytree(ROOT / name, Path(workdir) / name)
    NotebookClient(
        nb,
        timeout=TIMEOUT,
        kernel_name=KERNEL,
        record_timing=False,
        resources={"metadata": {"path": str(cwd)}},
    ).execute()
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = [o for o in cell.outputs if o.get("name") != "stderr"]
    return nb


def cell_outputs(nb: nbformat.NotebookNode) -> dict[int, tuple[str, int]]:
    """Per code cell (by its index among the notebook's cells): its text output (stdout
    and ``text/plain`` results, masked) and the number of images it shows."""
    out = {}
    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        text, images = [], 0
        for o in cell.get("outputs", []):
            if o.output_type == "stream" and o.get("name") == "stdout":
                text.append(o.text)
            elif o.output_type in ("execute_result", "display_data"):
                text.append(o.data.get("text/plain", "") + "\n")
                images += "image/png" in o.data
        out[index] = (mask("".join(text)), images)
    return out


def mask(text: str) -> str:
    """``text`` with what changes between executions masked (:data:`MASKS`,
    :data:`PATH_MASKS`)."""
    for pattern, replacement in (*MASKS, *PATH_MASKS):
        text = pattern.sub(replacement, text)
    return text


def split_numbers(text: str) -> tuple[str, list[float]]:
    """``text`` with every number replaced by ``#``, and the numbers."""
    return _NUMBER.sub("#", text), [float(m) for m in _NUMBER.findall(text)]


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= RTOL * max(abs(a), abs(b)) + ATOL


def differences(stored: nbformat.NotebookNode, fresh: nbformat.NotebookNode) -> list[str]:
    """Where the outputs of the ``fresh`` execution differ from the ``stored`` ones:
    one line per difference (empty when the stored outputs are fresh)."""
    a, b = cell_outputs(stored), cell_outputs(fresh)
    if a.keys() != b.keys():
        return [f"code cells {sorted(a)} stored, {sorted(b)} executed"]
    found = []
    for i in a:
        (text_a, img_a), (text_b, img_b) = a[i], b[i]
        if img_a != img_b:
            found.append(f"cell {i}: {img_a} images stored, {img_b} shown now")
        found += [f"cell {i}: {d}" for d in line_differences(text_a, text_b)]
    return found


def line_differences(stored: str, fresh: str) -> list[str]:
    """Where the masked text ``fresh`` differs from ``stored``: the same lines, the same
    text between the numbers (whitespace aside) and every number within ``RTOL``."""
    lines_a, lines_b = stored.splitlines(), fresh.splitlines()
    if len(lines_a) != len(lines_b):
        return [f"{len(lines_a)} lines stored, {len(lines_b)} now"]
    found = []
    for line_a, line_b in zip(lines_a, lines_b):
        (skel_a, num_a), (skel_b, num_b) = split_numbers(line_a), split_numbers(line_b)
        # Whitespace aside: NumPy pads an array's columns for a sign that roundoff flips.
        same_text = _WHITESPACE.sub("", skel_a) == _WHITESPACE.sub("", skel_b)
        if not same_text or not all(map(_close, num_a, num_b)):
            found.append(f"stored {line_a!r}\n{'':9}now {line_b!r}")
    return found


def _use_compilation_cache() -> None:
    # The kernels inherit the environment: the command line's cache unless one is set.
    cache = os.environ.get("INERJAX_CACHE_DIR", str(Path.home() / ".cache" / "inerjax" / "jax"))
    if cache:
        os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")


def _paths(names: list[str]) -> list[Path]:
    if not names:
        return sorted(NOTEBOOKS.glob("*.ipynb"))
    paths = []
    for name in names:
        path = Path(name) if name.endswith(".ipynb") else NOTEBOOKS / f"{name}.ipynb"
        if not path.is_file():
            raise SystemExit(f"no notebook {path}")
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Execute the notebooks and save them with their outputs."
    )
    parser.add_argument(
        "notebooks", nargs="*", help="names (optimise, sweep) or paths; default every notebook"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="compare with the stored outputs instead of saving; exit 1 if they differ",
    )
    args = parser.parse_args(argv)
    _use_compilation_cache()
    status = 0
    for path in _paths(args.notebooks):
        t = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            fresh = execute(path, tmp)
        took = time.perf_counter() - t
        if args.check:
            found = differences(nbformat.read(path, as_version=4), fresh)
            verdict = "fresh" if not found else f"{len(found)} differences"
            print(f"{path.relative_to(ROOT)}: {verdict} ({took:.0f} s)")
            for line in found:
                print("  " + line)
            status |= bool(found)
        else:
            nbformat.write(fresh, path)
            size = path.stat().st_size / 1e3
            print(f"wrote {path.relative_to(ROOT)}: {size:.0f} kB ({took:.0f} s)")
    return status


if __name__ == "__main__":
    sys.exit(main())
