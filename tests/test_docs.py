"""The docs site's pages hold: the command-line pages are the parser's (fresh), and the
Python examples of the README and of every docs page run as they stand, each page's
blocks in order as one script in a fresh process (sharing the tests' compilation cache),
in a temporary folder that sees the repository's ``docs/`` (the stored fronts).
A block whose first line is ``# not run by the tests: <why>`` is left out, with its reason
on the page."""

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


@pytest.mark.slow  # a process (and the engine's load) a page
@pytest.mark.parametrize(
    "page", [p for p in PAGES if python_blocks(p)], ids=lambda p: str(p.relative_to(ROOT))
)
def test_the_python_examples_run(page, tmp_path):
    script = "\n\n".join(b for b in python_blocks(page) if not b.startswith(NOT_RUN))
    (tmp_path / "example.py").write_text(script)
    (tmp_path / "docs").symlink_to(ROOT / "docs")  # the stored fronts the examples read
    env = {**os.environ, "MPLBACKEND": "Agg"}
    run = subprocess.run(
        [sys.executable, "example.py"], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr[-3000:]


def test_the_robot_is_drawn(tmp_path):
    path = plots.plot_robot(tmp_path / "robot.png")
    assert_figure(path)
    assert (ROOT / "docs" / "robot.png").is_file()  # the model page's figure
