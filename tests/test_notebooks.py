"""The notebooks are stored with their outputs (figures included), and those outputs are
the current code's: each notebook is executed as it is stored, parameters included, in a
temporary folder laid out like the repository, and every number it prints must equal the
stored one to 1e-9 relative (``experiments/run_notebooks.py`` executes, compares and
saves them: after a change that moves a printed number, ``python
experiments/run_notebooks.py`` regenerates both). Also: that comparison itself (it finds
a changed number, ignores only what it masks), and the interpolation of the branch map
and the step events that the optimisation figures draw.

The notebook kernels share the tests' persistent compilation cache (conftest.py): the
gait engine compiles once per suite. The optimise notebook solves its small problem (4
starts, at most 30 iterations, a 3 x 3 grid, a 5 x 5 branch map). The sweep notebook is
checked in test_sweep.py, beside the main sweep whose folder it reads back (the same
3 x 4 sweep, conftest.main_sweep), so that one worker computes that sweep once.
"""

import copy
from types import SimpleNamespace

import nbformat
import numpy as np
import pytest

from conftest import NOTEBOOKS, assert_notebook_is_fresh, load_runner
from inerjax import design as opt
from inerjax.plots.optimise import branch_surface, step_events

runner = load_runner()


# -- the notebooks' stored outputs are fresh ---------------------------------------------


@pytest.mark.slow  # a notebook kernel each
@pytest.mark.parametrize("name", sorted(set(NOTEBOOKS) - {"sweep"}))  # sweep: test_sweep.py
def test_stored_outputs_are_fresh(name, tmp_path):
    assert_notebook_is_fresh(name, tmp_path)


# -- the comparison ------------------------------------------------------------------------


def _notebook(*outputs):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("pass", outputs=list(outputs))]
    return nb


def _stdout(text):
    return nbformat.v4.new_output("stream", name="stdout", text=text)


def test_comparison_finds_a_changed_number_and_ignores_only_what_it_masks():
    image = nbformat.v4.new_output(
        "display_data", data={"image/png": "iVBORw0KGgo=", "text/plain": "<Image object>"}
    )
    stored = _notebook(
        _stdout("speed 1.3522 m/s, gradient [-8.9e-16  4.4e-16], multiplier -1.000000+0.000000j\n"),
        nbformat.v4.new_output("stream", name="stderr", text="inerjax: loading ...\n"),
        _stdout("sweep done in 12.5 s, saved to /tmp/abc/run\n"),
        image,
    )
    assert runner.differences(stored, copy.deepcopy(stored)) == []
    same = _notebook(
        # 1e-13 relative, roundoff around zero, the sign of a zero imaginary part
        _stdout(
            "speed 1.35220000000013 m/s, gradient [ 1.1e-15 -2.2e-16], "
            "multiplier -1.000000-0.000000j\n"
        ),
        nbformat.v4.new_output("stream", name="stderr", text="inerjax: compiling ...\n"),
        _stdout("sweep done in 31 s, saved to /tmp/xyz/run\n"),
        image,
    )
    assert runner.differences(stored, same) == []
    for changed in ("speed 1.3523 m/s", "speed 1.3522 km/s", "speed 1.3522 m/s\nextra"):
        other = copy.deepcopy(stored)
        other.cells[0].outputs[0] = _stdout(
            stored.cells[0].outputs[0].text.replace("speed 1.3522 m/s", changed)
        )
        assert len(runner.differences(stored, other)) == 1, changed
    no_figure = copy.deepcopy(stored)
    no_figure.cells[0].outputs.pop()
    assert runner.differences(stored, no_figure)[0] == "cell 0: 1 images stored, 0 shown now"
    # What depends on the solver's path is masked: counts of evaluations and rejected
    # trials, progress lines, a residual below the solver's tolerance; a result is not.
    run = "start 0: converged after 21 evaluations (0 rejected), best 1.3522 m/s\n"
    path = _notebook(_stdout("iteration  5: best 1.33 m/s\n" + run))
    other = _notebook(_stdout(run.replace("21", "19").replace("(0", "(2")))
    assert runner.differences(path, other) == []
    slower = _notebook(_stdout(run.replace("1.3522", "1.3521")))
    assert len(runner.differences(path, slower)) == 1
    gait = "converged, residual 3.0e-14 after 10 evaluations (2 with the Jacobian)\n"
    assert (
        runner.differences(
            _notebook(_stdout(gait)), _notebook(_stdout(gait.replace("3.0e-14", "3.8e-14")))
        )
        == []
    )
    assert runner.differences(
        _notebook(_stdout(gait)), _notebook(_stdout(gait.replace("3.0e-14", "3.0e-09")))
    )
    # Numbers inside words are text.
    skeleton, numbers = runner.split_numbers("K = 1500 N/m, 3x3 grid, x64: 0.99-0.01j, nan")
    assert skeleton == "K = # N/m, 3x3 grid, x64: ##j, #"
    np.testing.assert_array_equal(numbers, [1500.0, 0.99, -0.01, np.nan])


# -- the figures' interpolation and step events ------------------------------------------


def _linear_map(hole=None):
    """A 9 x 9 branch map whose floquet_max and speed are linear in (K, B), off the
    branch (NaN) where floquet_max >= 1 and at ``hole``."""
    K, B = np.linspace(1500.0, 1550.0, 9), np.linspace(0.001, 0.004, 9)
    floquet = lambda K, B: 0.905 - 0.1 * (K - 1500.0) / 50.0 + 0.2 * (B - 0.001) / 0.003
    speed = lambda K, B: 1.0 - 0.004 * (K - 1500.0) + 150.0 * B
    KK, BB = np.meshgrid(K, B, indexing="ij")
    on = floquet(KK, BB) < 1.0
    if hole is not None:
        on[hole] = False
    nan = lambda a: np.where(on, a, np.nan)
    branch = SimpleNamespace(K=K, B=B, floquet_max=nan(floquet(KK, BB)), speed=nan(speed(KK, BB)))
    return branch, floquet, speed


def test_branch_surface_of_a_linear_map_is_exact_up_to_the_boundary():
    branch, floquet, speed = _linear_map(hole=(6, 2))
    s = branch_surface(branch, refine=10)
    KK, BB = np.meshgrid(s.K, s.B, indexing="ij")
    known = np.isfinite(s.floquet_max)
    # Interpolated between nodes, extrapolated past the branch, across the hole: exact
    # for a linear map, so every contour (the margin, floquet_max = 1) crosses each grid
    # line where the linear function does.
    np.testing.assert_allclose(s.floquet_max[known], floquet(KK, BB)[known], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.speed[known], speed(KK, BB)[known], rtol=0, atol=1e-9)
    # ... and defined up to the boundary and a little past it, so both contours close.
    assert np.all(known[floquet(KK, BB) <= 1.0])
    assert np.any(known & (floquet(KK, BB) > 1.0))
    # The hole, between stable nodes, is bridged; the nodes past the boundary are not.
    assert np.argwhere(s.bridged).tolist() == [[6, 2]]
    assert s.filled[6, 2] and s.filled.sum() > 1


def test_branch_surface_puts_the_boundary_halfway_without_a_slope():
    # One stable node in a row: no slope to extrapolate, floquet_max = 1 halfway.
    K, B = np.array([1500.0, 1510.0]), np.array([0.001, 0.002])
    floquet = np.array([[0.96, np.nan], [np.nan, np.nan]])
    s = branch_surface(SimpleNamespace(K=K, B=B, floquet_max=floquet, speed=floquet), refine=4)
    row = s.floquet_max[:, 0]  # along K at the first B
    np.testing.assert_allclose(row[2], 1.0)  # the midpoint
    assert row[1] < 1.0 < row[3]


def test_step_events_name_the_bound_and_the_restoration():
    problem = opt.DesignProblem(ranges={"K": (1500.0, 1550.0), "B": (0.001, 0.004)})
    row = lambda K, B, feasible: SimpleNamespace(K=K, B=B, feasible=feasible)
    path = [
        row(1510.0, 0.002, True),
        row(1530.0, 0.004, True),  # the step reached B max
        row(1540.0, 0.004, False),  # along B max: no new bound, infeasible
        row(1535.0, 0.004, True),  # the restoration from it
        row(1550.0, 0.004, True),  # K max as well
    ]
    assert step_events(problem, path) == [
        ("", ""),
        ("bound", "B max"),
        ("", ""),
        ("restoration", ""),
        ("bound", "K max"),
    ]
