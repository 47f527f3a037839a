"""The README's and the docs pages' figures, example outputs and links hold: each
measured figure is the one in benchmarks/results.json (``benchmarks/readme_claims.py``),
the example outputs of ``inerjax gait`` and ``inerjax simulate`` are what the commands
print now, and every local link and image exists."""

import json
import re
from pathlib import Path

from conftest import load_module, load_runner
from inerjax.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _claims():
    return load_module("readme_claims", ROOT / "benchmarks" / "readme_claims.py")


#: The notebooks' comparison of printed outputs: numbers to 1e-9 relative, counts of
#: evaluations and a residual below the solver's tolerance masked (path and round-off,
#: which differ between CPUs' XLA builds).
_runner = load_runner()


def _same_output(printed: list[str], shown: list[str]) -> list[str]:
    return _runner.line_differences(
        _runner.mask("\n".join(shown)), _runner.mask("\n".join(printed))
    )


def _blocks(first_line_start: str) -> list[list[str]]:
    """The lines of every fenced block of the README and the docs pages whose first line
    starts so (at least one)."""
    text = _claims().pages()
    found = [
        block.rstrip("\n").split("\n")
        for block in re.findall(r"```\w*\n(.*?)```", text, flags=re.DOTALL)
        if block.startswith(first_line_start)
    ]
    assert found, f"no block of the README or the docs starts with {first_line_start!r}"
    return found


def test_every_measured_figure_matches_the_benchmark_results():
    claims = _claims()
    results = json.loads(claims.RESULTS.read_text())
    pages = claims.pages()  # README.md and the docs pages
    stale = [text for text, ok in claims.check(pages, results) if not ok]
    assert not stale, "README figures no longer in benchmarks/results.json: " + "; ".join(stale)
    # The check can fail: results that differ from what the README quotes are reported.
    changed = json.loads(json.dumps(results))
    changed["cold_start"]["commands"]["gait"]["warm_cache"]["wall_s"] += 1.0
    assert not all(ok for _, ok in claims.check(pages, changed))


def test_the_gait_example_prints_what_the_readme_shows(capsys):
    assert main(["gait", "--K", "1500", "--B", "0"]) == 0
    printed = capsys.readouterr().out.rstrip("\n").split("\n")
    for shown in _blocks("gait: converged (K = 1500"):
        assert not _same_output(printed, shown), "\n".join(_same_output(printed, shown))
    # The comparison can fail: a changed speed is found, a changed residual below the
    # solver's tolerance is not.
    changed = [line.replace("speed 0.881362", "speed 0.881363") for line in printed]
    assert _same_output(changed, shown)
    assert not _same_output([printed[0].replace("e-14", "e-13"), *printed[1:]], shown)


def test_the_simulate_json_example_prints_what_the_readme_shows(capsys, tmp_path):
    assert main(["simulate", "--json", "--no-write"]) == 0
    printed = json.loads(capsys.readouterr().out)
    for block in _blocks('{"schema_version": 1, "status": "ok", "steps_completed": 150'):
        assert printed == json.loads("\n".join(block))  # every digit: this run's numbers


def test_the_simulate_example_prints_what_the_readme_shows(capsys, tmp_path):
    assert main(["simulate", "--out", str(tmp_path / "run")]) == 0
    printed = capsys.readouterr().out.rstrip("\n").split("\n")
    for shown in _blocks("simulate: 150 of 150 steps completed"):
        assert printed[:-1] == shown[:-1]  # the last line names the run folder
        assert printed[-1].split(": ", 1)[1] == shown[-1].split(": ", 1)[1]


# -- links -----------------------------------------------------------------------------

#: The pages a visitor reads: every local link in them must exist.
PAGES = ("CHANGELOG.md", *(str(p.relative_to(ROOT)) for p in _claims().page_paths()))


def _slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to -."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", text))


def broken_links(page: Path) -> list[str]:
    """The local links and images of a Markdown page (``[text](target)``) whose file
    does not exist, or whose ``#anchor`` is no heading of the page it points to."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        linked = (page.parent / path) if path else page
        if not linked.exists():
            broken.append(target)
        elif anchor and linked.suffix == ".md":
            headings = re.findall(r"^#+\s+(.*)$", linked.read_text(), flags=re.MULTILINE)
            if anchor not in {_slug(h) for h in headings}:
                broken.append(target)
    return broken


def test_every_local_link_and_image_exists(tmp_path):
    for name in PAGES:
        assert not broken_links(ROOT / name), name
    for name in ("LICENSE", "CITATION.cff"):
        assert (ROOT / name).is_file(), name
    assert "Apache License" in (ROOT / "LICENSE").read_text()
    citation = (ROOT / "CITATION.cff").read_text()
    assert "Inerter Effects for Running Robots with Mechanical Impedance" in citation
    # The check can fail: a missing image, file and anchor are each found.
    page = tmp_path / "page.md"
    (tmp_path / "there.png").write_bytes(b"")
    page.write_text(
        "# A heading\n![a](there.png) ![b](missing.png) [c](#a-heading) [d](#nowhere)\n"
        "[e](missing.md) [f](https://example.org/x.png)\n```\n[g](in-code.png)\n```\n"
    )
    assert broken_links(page) == ["missing.png", "#nowhere", "missing.md"]
