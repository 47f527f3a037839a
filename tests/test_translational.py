"""Section IV (eqs 22-27): closed form against numerical integration, periods,
amplitudes, validation, and the ``inerjax translational`` command."""

import json
import math
import subprocess
import sys
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import assert_columns_described
from inerjax import (
    PAPER_B1_SWEEP,
    PAPER_CONDITIONS,
    TranslationalParams,
    analyse_translational,
    characteristics,
    closed_form,
    integrate_numerically,
    translational_params,
    validate_translational_params,
)
from inerjax.cli import main

# The paper's Section IV, to its digits (T_n to 4 decimals, amplitude M1 g / K1 to 4
# significant figures).
PAPER_PERIODS = {"Normal": 0.3628, "Mass": 0.7201, "Spring": 0.7206, "Inerter": 0.7201}
PAPER_AMPLITUDES = {"Normal": 0.03267, "Mass": 0.1287, "Spring": 0.1289, "Inerter": 0.03267}


@pytest.fixture(scope="module")
def analysis():
    return analyse_translational(t_end=1.5, dt=1e-3)


@pytest.fixture(scope="module")
def long_sweep():
    """The B1 sweep simulated numerically over 3 s (4+ periods each) at 0.1 ms."""
    t = jnp.linspace(0.0, 3.0, 30001)
    stacked = TranslationalParams(
        *(
            jnp.asarray([getattr(p, f) for p in PAPER_B1_SWEEP.values()])
            for f in TranslationalParams._fields
        )
    )
    z = jax.vmap(lambda p: integrate_numerically(p, t, substeps=1))(stacked)
    return dict(zip(PAPER_B1_SWEEP, np.asarray(z)))


# -- closed form against numerical integration ------------------------------------------------


def test_closed_form_matches_numerical_integration(analysis):
    assert len(analysis.conditions) == 4 and len(analysis.sweep) == 4
    for r in (*analysis.conditions, *analysis.sweep):
        # The closed form (eq 26/27) against the 8th-order integration of eq 22.
        assert np.max(np.abs(r.z - r.z_numerical)) < 1e-8, r.name
        assert np.max(np.abs(r.z)) > 0.06  # the motion is not trivially zero


def test_undamped_closed_form_is_eq_27():
    t = jnp.linspace(0.0, 2.0, 401)
    for p in PAPER_CONDITIONS.values():
        omega = math.sqrt(p.K1 / (p.M1 + p.B1))
        eq27 = -(p.M1 / p.K1) * p.g * (1.0 - jnp.sin(omega * t + jnp.pi / 2))
        np.testing.assert_allclose(closed_form(p, t), eq27, rtol=0, atol=1e-15)


def test_initial_conditions_and_equation_of_motion():
    """z(0) = z'(0) = 0 and the closed form satisfies eq (22) (derivatives by autodiff)."""
    p = translational_params(M1=5.0, K1=1500.0, B1=3.0, D1=12.0)
    z = lambda t: closed_form(p, t)
    zd, zdd = jax.grad(z), jax.grad(jax.grad(z))
    assert z(0.0) == 0.0 and zd(0.0) == 0.0
    for t in (0.0, 0.1, 0.37, 1.2):
        residual = p.M1 * zdd(t) + p.K1 * z(t) + p.D1 * zd(t) + p.B1 * zdd(t) + p.M1 * p.g
        assert abs(residual) < 1e-10 * p.M1 * p.g


@pytest.mark.parametrize("B1", [0.0, 14.7])
def test_damped_closed_form_eq_26_matches_numerical(B1):
    M1, K1 = 5.0, 1500.0
    D1 = 0.2 * math.sqrt(K1 * (M1 + B1))  # zeta = 0.1
    p = translational_params(M1=M1, K1=K1, B1=B1, D1=D1)
    c = characteristics(p)
    assert float(c.zeta) == pytest.approx(0.1)
    assert float(c.damped_period) == pytest.approx(float(c.period) / math.sqrt(1 - 0.01))
    t = jnp.linspace(0.0, 3.0, 3001)
    z, z_num = closed_form(p, t), integrate_numerically(p, t)
    assert float(jnp.max(jnp.abs(z - z_num))) < 1e-8
    # Eq (26), second line: z - offset stays inside the envelope A e^(-zeta omega_n t) / sqrt(1 - zeta^2).
    envelope = c.amplitude * jnp.exp(-c.zeta * c.omega_n * t) / jnp.sqrt(1 - c.zeta**2)
    assert bool(jnp.all(jnp.abs(z_num - c.offset) <= envelope + 1e-12))


def test_numerical_integration_on_an_irregular_grid():
    p = PAPER_CONDITIONS["Inerter"]
    t = jnp.array([0.05, 0.05, 0.1, 0.31, 0.33, 0.9])  # starts after 0, repeats a time
    np.testing.assert_allclose(
        integrate_numerically(p, t, substeps=64), closed_form(p, t), atol=1e-12
    )


# -- periods and amplitudes -------------------------------------------------------------------


def test_periods(analysis):
    for r in (*analysis.conditions, *analysis.sweep):
        p = r.params
        expected = 2 * math.pi * math.sqrt((p.M1 + p.B1) / p.K1)
        assert r.characteristics.period == pytest.approx(expected, rel=1e-14)
    periods = {r.name: r.characteristics.period for r in analysis.conditions}
    assert {k: round(v, 4) for k, v in periods.items()} == PAPER_PERIODS
    # The Mass, Spring and Inerter conditions double the Normal period (to 1%).
    for name in ("Mass", "Spring", "Inerter"):
        assert periods[name] / periods["Normal"] == pytest.approx(2.0, rel=0.01)


def test_amplitudes_and_offsets(analysis):
    for r in analysis.conditions:
        c, p = r.characteristics, r.params
        assert c.amplitude == pytest.approx(p.M1 * p.g / p.K1, rel=1e-14)
        # The offset is the static equilibrium, where the spring carries the weight
        # (K1 z = -M1 g), whatever the inerter: it does not load the spring.
        assert c.offset == pytest.approx(-p.M1 * p.g / p.K1, rel=1e-14)
        assert float(f"{c.amplitude:.4g}") == PAPER_AMPLITUDES[r.name]
        # z swings between 0 and 2 * offset.
        assert np.min(r.z) == pytest.approx(2 * c.offset, rel=1e-4)
        assert np.max(r.z) == pytest.approx(0.0, abs=1e-12)


def test_numerical_motion_has_the_natural_period():
    """Integrated numerically, z returns to 0 after T_n and reaches 2 * offset at T_n / 2."""
    for p in (*PAPER_CONDITIONS.values(), *PAPER_B1_SWEEP.values()):
        c = characteristics(p)
        z = integrate_numerically(p, jnp.array([c.period / 2, c.period]), substeps=400)
        assert float(z[0]) == pytest.approx(2 * float(c.offset), rel=1e-12)
        assert abs(float(z[1])) < 1e-12


def test_amplitude_independent_of_B1(long_sweep):
    """The excursion of the simulated z is M1 g / K1 for every B1 (sampling at 0.1 ms
    resolves the extremes to ~1e-6 relative)."""
    expected = 5.0 * 9.8 / 1500.0
    excursions = {name: (z.max() - z.min()) / 2 for name, z in long_sweep.items()}
    for name, excursion in excursions.items():
        assert excursion == pytest.approx(expected, rel=1e-5), name
    values = np.array(list(excursions.values()))
    assert np.ptp(values) < 1e-5 * expected


# -- gradients ----------------------------------------------------------------------------------


def test_gradients_of_closed_form_and_numerical_agree():
    t = jnp.array([0.1, 0.25, 0.6])
    base = PAPER_CONDITIONS["Inerter"]._replace(D1=5.0)

    def z_of(f, theta):
        M1, K1, B1, D1 = theta
        return f(TranslationalParams(M1=M1, K1=K1, B1=B1, D1=D1), t)

    theta = jnp.array([base.M1, base.K1, base.B1, base.D1])
    jac_closed = jax.jacfwd(lambda th: z_of(closed_form, th))(theta)
    numerical = partial(integrate_numerically, substeps=256)
    jac_num = jax.jacfwd(lambda th: z_of(numerical, th))(theta)
    np.testing.assert_allclose(jac_num, jac_closed, rtol=1e-9, atol=1e-13)
    check_grads(jax.jit(lambda th: z_of(closed_form, th)), (theta,), order=1, modes=("fwd", "rev"))


# -- validation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"M1": 0.0, "K1": 1500.0}, "M1"),
        ({"M1": -1.0, "K1": 1500.0}, "M1"),
        ({"M1": 5.0, "K1": 0.0}, "K1"),
        ({"M1": 5.0, "K1": -3.0}, "K1"),
        ({"M1": 5.0, "K1": 1500.0, "B1": -0.1}, "B1"),
        ({"M1": 5.0, "K1": 1500.0, "D1": -1.0}, "D1"),
        ({"M1": float("nan"), "K1": 1500.0}, "M1"),
        ({"M1": 5.0, "K1": float("inf")}, "K1"),
        ({"M1": 5.0, "K1": 1500.0, "B1": float("nan")}, "B1"),
        ({"M1": 5.0, "K1": 20.0, "D1": 20.0}, "D1"),  # zeta = 1 exactly: critical
        ({"M1": 5.0, "K1": 1500.0, "D1": 500.0}, "D1"),  # over-damped
    ],
)
def test_bad_parameters_raise_naming_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        translational_params(**kwargs)


def test_over_damping_message_explains_the_limit():
    with pytest.raises(ValueError, match=r"zeta .*>= 1.*eq \(26\).*zeta < 1"):
        translational_params(M1=5.0, K1=1500.0, D1=200.0)


def test_validation_of_arrays_and_good_values():
    good = TranslationalParams(M1=np.array([5.0, 19.7]), K1=1500.0, B1=np.array([0.0, 14.7]))
    assert validate_translational_params(good) is good
    with pytest.raises(ValueError, match="^B1"):
        validate_translational_params(good._replace(B1=np.array([0.0, -1.0])))


# -- command line -------------------------------------------------------------------------------


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--M1", "-1"], "M1 must be > 0, got -1.0"),
        (["--K1", "0"], "K1 must be > 0"),
        (["--B1", "nan"], "B1 must be finite"),
        (["--D1", "200"], "D1 = 200.0 gives damping ratio zeta"),
        (["--M1", "abc"], "argument --M1: invalid float value"),
        (["--bogus"], "unrecognized arguments: --bogus"),
        (["--t-end", "-1"], "t_end must be > 0"),
    ],
)
def test_cli_bad_argument_exits_2_with_one_line(argv, fragment, capsys, tmp_path):
    status = main(["translational", "--out", str(tmp_path / "run"), *argv])
    captured = capsys.readouterr()
    assert status == 2
    line = _one_line(captured.err)
    assert line.startswith("inerjax") and ": error: " in line and fragment in line
    assert captured.out == ""
    assert not (tmp_path / "run").exists()


def test_cli_without_a_command_exits_2(capsys):
    assert main([]) == 2
    assert "error" in _one_line(capsys.readouterr().err)


def test_cli_help(capsys):
    assert main(["translational", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--out" in out and "--json" in out and "--M1" in out


def test_cli_json(capsys, tmp_path):
    status = main(
        ["translational", "--json", "--no-write", "--M1", "5", "--K1", "1500", "--B1", "3"]
    )
    assert status == 0
    out = capsys.readouterr().out
    data = json.loads(out)  # exactly one JSON object on stdout
    fields = {
        "name",
        "M1",
        "K1",
        "B1",
        "D1",
        "period",
        "amplitude",
        "offset",
        "max_error_vs_numerical",
    }
    assert [c["name"] for c in data["conditions"]] == [*PAPER_CONDITIONS, "custom"]
    assert [c["B1"] for c in data["sweep"]] == [0.0, 5.0, 10.0, 14.7]
    for record in (*data["conditions"], *data["sweep"]):
        assert fields <= record.keys()
        assert record["max_error_vs_numerical"] < 1e-8
        g = 9.8  # the translational analysis's gravity
        assert record["offset"] == pytest.approx(-record["M1"] * g / record["K1"], rel=1e-12)
    custom = data["conditions"][-1]
    assert custom["period"] == pytest.approx(2 * math.pi * math.sqrt(8.0 / 1500.0))
    assert not (tmp_path / "runs").exists()


def test_cli_writes_run_folder(capsys, tmp_path):
    out = tmp_path / "nested" / "run"
    assert main(["translational", "--out", str(out)]) == 0
    assert "Normal" in capsys.readouterr().out  # the readable table
    for name in ("fig5.png", "fig6.png"):
        data = (out / name).read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000
    config = json.loads((out / "config.json").read_text())
    assert config["command"] == "translational" and config["jax_enable_x64"] is True
    results = json.loads((out / "results.json").read_text())
    assert [c["name"] for c in results["conditions"]] == list(PAPER_CONDITIONS)
    header = (out / "trajectories.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,z_m[Normal]")
    assert_columns_described(out, ["trajectories.csv"])


def test_import_has_no_side_effects():
    """Importing inerjax neither switches on float64, nor loads pyplot (the user's
    backend), nor initialises a JAX backend (so that a user can still start
    jax.distributed, as inerjax sweep --distributed does, after importing it)."""
    code = (
        "import sys, jax, inerjax, inerjax.plots, inerjax.cli, inerjax.design\n"
        "from jax._src import xla_bridge\n"
        "assert not jax.config.jax_enable_x64\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
        "assert not xla_bridge._backends, list(xla_bridge._backends)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
