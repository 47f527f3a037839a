"""The README's figures and example outputs hold: each measured figure is the one in
benchmarks/results.json (``benchmarks/readme_claims.py``), and the example outputs of
``inerjax gait`` and ``inerjax simulate --json`` are what the commands print now."""

import importlib.util
import json
import re
from pathlib import Path

from inerjax.cli import main

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _claims():
    return _load("readme_claims", ROOT / "benchmarks" / "readme_claims.py")


#: The notebooks' comparison of printed outputs: numbers to 1e-9 relative, counts of
#: evaluations and a residual below the solver's tolerance masked (path and round-off,
#: which differ between CPUs' XLA builds).
_runner = _load("inerjax_run_notebooks", ROOT / "experiments" / "run_notebooks.py")


def _same_output(printed: list[str], shown: list[str]) -> list[str]:
    return _runner.line_differences(
        _runner.mask("\n".join(shown)), _runner.mask("\n".join(printed))
    )


def _block(first_line_start: str) -> list[str]:
    """The lines of the README's fenced block whose first line starts so."""
    for block in re.findall(r"```\w*\n(.*?)```", README, flags=re.DOTALL):
        if block.startswith(first_line_start):
            return block.rstrip("\n").split("\n")
    raise AssertionError(f"no README block starts with {first_line_start!r}")


def test_every_measured_figure_matches_the_benchmark_results():
    claims = _claims()
    results = json.loads(claims.RESULTS.read_text())
    stale = [text for text, ok in claims.check(README, results) if not ok]
    assert not stale, "README figures no longer in benchmarks/results.json: " + "; ".join(stale)
    # The check can fail: results that differ from what the README quotes are reported.
    changed = json.loads(json.dumps(results))
    changed["cold_start"]["commands"]["gait"]["warm_cache"]["wall_s"] += 1.0
    assert not all(ok for _, ok in claims.check(README, changed))


def test_the_gait_example_prints_what_the_readme_shows(capsys):
    assert main(["gait", "--K", "1500", "--B", "0"]) == 0
    printed = capsys.readouterr().out.rstrip("\n").split("\n")
    shown = _block("gait: converged (K = 1500")
    assert not _same_output(printed, shown), "\n".join(_same_output(printed, shown))
    # The comparison can fail: a changed speed is found, a changed residual below the
    # solver's tolerance is not.
    changed = [line.replace("speed 0.881362", "speed 0.881363") for line in printed]
    assert _same_output(changed, shown)
    assert not _same_output([printed[0].replace("e-14", "e-13"), *printed[1:]], shown)


def test_the_simulate_json_example_prints_what_the_readme_shows(capsys, tmp_path):
    assert main(["simulate", "--json", "--no-write"]) == 0
    printed = json.loads(capsys.readouterr().out)
    shown = json.loads("\n".join(_block('{"status": "ok", "steps_completed": 150')))
    assert printed == shown  # every digit: the README's numbers are this run's


def test_the_simulate_example_prints_what_the_readme_shows(capsys, tmp_path):
    assert main(["simulate", "--out", str(tmp_path / "run")]) == 0
    printed = capsys.readouterr().out.rstrip("\n").split("\n")
    shown = _block("simulate: 150 of 150 steps completed")
    assert printed[:-1] == shown[:-1]  # the last line names the run folder
    assert printed[-1].split(": ", 1)[1] == shown[-1].split(": ", 1)[1]
