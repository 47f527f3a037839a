"""The docs site's pages hold: the command-line pages are the parser's (fresh), and the
Python examples of the README and of every docs page run as they stand, each page's
blocks in order as one script (all pages in one fresh process, sharing the tests'
compilation cache), each in a temporary folder that sees the repository's ``docs/`` (the
stored fronts).
A block whose first line is ``# not run by the tests: <why>`` is left out, with its reason
on the page."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import assert_figure, load_module
from inerjax import plots

ROOT = Path(__file__).resolve().parent.parent
#: README.md and the docs pages (benchmarks/readme_claims.py's list).
PAGES = load_module("readme_claims", ROOT / "benchmarks" / "readme_claims.py").page_paths()
NOT_RUN = "# not run by the tests:"


def python_blocks(page: Path) -> list[str]:
    """The ```python blocks of a page, in order."""
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.DOTALL)


def test_the_command_line_pages_are_the_parsers():
    docs_cli = load_module("docs_cli", ROOT / "experiments" / "docs_cli.py")
    pages = docs_cli.pages()
    assert set(pages) == {"index.md"} | {
        f"{c}.md" for c in ("translational", "simulate", "gait", "sweep", "optimise", "pareto")
    }
    for name, text in pages.items():
        assert (docs_cli.PAGES / name).read_text() == text, (
            f"docs/cli/{name} is stale: python experiments/docs_cli.py rewrites it"
        )
    assert "--out" in pages["optimise.md"] and "usage: inerjax optimise" in pages["optimise.md"]


def test_every_page_with_python_has_runnable_examples():
    blocks = {page: python_blocks(page) for page in PAGES}
    assert sum(map(len, blocks.values())) >= 6
    for page, found in blocks.items():
        for block in found:
            if block.startswith(NOT_RUN):
                assert len(block.split("\n", 1)[0]) > len(NOT_RUN) + 5, f"{page}: say why"


#: Runs each page's script in its own folder (which sees the repository's ``docs/``) and
#: namespace, with float64 switched off first, so that a page works only if it switches
#: it on itself, as a reader's fresh process would need; writes {page: error or ""}.
RUNNER = """
import json, os, sys, traceback
import jax

results = {}
for page, folder in json.loads(sys.argv[1]).items():
    jax.config.update("jax_enable_x64", False)
    os.chdir(folder)
    try:
        code = compile(open("example.py").read(), page, "exec")
        exec(code, {"__name__": "__main__"})
        results[page] = ""
    except BaseException:
        results[page] = traceback.format_exc()[-3000:]
print(json.dumps(results))
"""


def _pages_with_examples():
    return [p for p in PAGES if python_blocks(p)]


@pytest.fixture(scope="module")
def examples_run(tmp_path_factory):
    """Every page's examples (its blocks in order, one script a page), run in one fresh
    process: the engine is loaded once for all pages instead of once a page."""
    folders = {}
    for page in _pages_with_examples():
        name = str(page.relative_to(ROOT))
        folder = tmp_path_factory.mktemp(name.replace("/", "_").replace(".", "_"))
        script = "\n\n".join(b for b in python_blocks(page) if not b.startswith(NOT_RUN))
        (folder / "example.py").write_text(script)
        (folder / "docs").symlink_to(ROOT / "docs")  # the stored fronts the examples read
        folders[name] = str(folder)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    run = subprocess.run(
        [sys.executable, "-c", RUNNER, json.dumps(folders)],
        env=env,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # the pages' examples compute gaits, a sweep, sensitivities
@pytest.mark.parametrize("page", _pages_with_examples(), ids=lambda p: str(p.relative_to(ROOT)))
def test_the_python_examples_run(page, examples_run):
    error = examples_run[str(page.relative_to(ROOT))]
    assert error == "", error


def test_the_robot_is_drawn(tmp_path):
    path = plots.plot_robot(tmp_path / "robot.png")
    assert_figure(path)
    assert (ROOT / "docs" / "robot.png").is_file()  # the model page's figure
