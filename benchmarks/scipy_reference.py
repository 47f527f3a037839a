"""A NumPy/SciPy reference implementation of the running robot's hybrid model, the
baseline for comparing inerjax with "the way a researcher writes it without inerjax".

    python benchmarks/scipy_reference.py --K 1500 --B 0 [--guess z1 ... z6] [--rtol R --atol A]

prints a JSON object with the gait, its Floquet multipliers, the speed gradient, the
wall time of each part and the number of map evaluations.

It imports only NumPy, SciPy and the standard library, and reimplements (it does not
import) the model of the paper, eqs (1)-(21), with inerjax's conventions
(``src/inerjax/model.py``, ``control.py``, ``hybrid.py``, ``params.py``):

- coordinates ``q = [th1, th2, l1, x1, z1]`` aligned with the slope (x downhill, z
  along its normal, gravity ``g (sin phi, -cos phi)``); ``M_B = M + B e3 e3^T`` in
  every phase; ``lambda = [F_x, F_z]`` the ground force on the foot;
- a step runs from just after one touch-down impact to just after the next; its state
  is ``z = [th1, th2, l1, th1dot, th2dot, l1dot]``, the foot at rest at x1 = z1 = 0;
- stance: the foot is fixed, the hip torque is eq (17). The field lives on the 6-dim
  ``z``; with the foot fixed the (th1, th2, l1) block of ``M_B`` is diagonal
  (``diag(m2 l1^2, I, m2 + B)``), so the accelerations are three divisions, and the
  ground force is the foot rows of eq (4), ``lambda = M_B[foot, :3] qddot - rhs[foot]``;
- lift-off: ``F_z`` crosses zero downward after having been positive. If ``F_z <= 0``
  just after the impact, the stance is first integrated to the upward crossing of
  ``F_z = 0`` (the arming) and then on to the downward one;
- flight: the full 10-dim ``[q, qdot]``, ``lambda = 0``, one 5x5 ``numpy.linalg.solve``
  per evaluation, the hip torque eq (18) with ``alpha`` from eqs (20)-(21) (``L = l0``)
  computed at lift-off from this step's touch-down posture ``z[0], z[2]`` and the
  lift-off posture; ``|c / 2 l0| > 1`` is "alpha out of domain";
- touch-down: ``z1`` reaches 0 moving down once the foot has risen ``ARM_HEIGHT`` =
  1e-9 m: the flight is integrated to the upward crossing of ``z1 = ARM_HEIGHT`` and
  then on to the downward crossing of ``z1 = 0``. A dip of the foot below
  ``-SCUFF_DEPTH`` before the arming is a "scuff" (an event of the first stage;
  inerjax samples the dip at its 2 ms steps). Right after lift-off the foot does
  dip, by ~1e-7 m for ~0.4 ms at the K = 1500 gait, which is why the guard is armed;
- the impact is inelastic (eqs 14-16) with ``M_B``;
- step_length = x1 at touch-down, step_time = stance + flight time,
  speed = step_length / step_time; falls (hip below 0.15 l0), leg collapses
  (l1 < 0.3 l0) and phases longer than 3 s are failures, as in inerjax.

Each phase is one or two calls of ``scipy.integrate.solve_ivp`` with DOP853 (the same
8th-order Dormand-Prince pair whose 8th-order solution inerjax uses with a fixed 2 ms
step) and terminal events (``direction = -1`` for lift-off and touch-down), located by
SciPy's root finder on the dense output. Tolerances: ``RTOL``, ``ATOL``.

On top of the map, as one would without automatic differentiation:

- ``solve_gait``: Newton's method on ``r(z) = P(z) - z`` with a forward-difference
  Jacobian (steps ``JAC_STEP * max(1, |z_i|)``, 6 extra map evaluations per
  iteration) and a halving line search on ``max |r|``;
- ``floquet``: eigenvalues of a central-difference Jacobian of ``P`` at the fixed
  point (steps ``FLOQUET_STEP * max(1, |z_i|)``, 12 map evaluations);
- ``speed_gradient``: d speed/dK and d speed/dB by central differences of the whole
  gait solve (4 gait solves, each warm-started from ``z*``);
- ``solve_design``: all three, with their separate wall times and map evaluations.

The step sizes and tolerances were chosen from measured error curves; see the notes
at the constants below.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from scipy.integrate import solve_ivp

#: The paper's values (Tables I-II, Section V), as in ``inerjax.robot.PAPER_VALUES``.
PAPER_VALUES = {
    "m1": 0.05,  # foot mass [kg]
    "m2": 5.0,  # body mass [kg]
    "l0": 0.8,  # natural leg length [m]
    "K": 1500.0,  # leg spring stiffness [N/m]
    "B": 0.0,  # leg inertance [kg]
    "I": 0.5 * 5.0 * 0.15**2,  # body inertia about the hip [kg m^2]
    "g": 9.8,  # gravity [m/s^2]
    "KP1": 1.0,  # stance body-attitude gain, eq (17) [N m/rad]
    "KD1": 0.1,  # [N m s/rad]
    "KP2": -10.0,  # flight leg-angle gain, eq (18) [N m/rad]
    "KD2": -0.5,  # [N m s/rad]
    "slope": 0.008,  # slope angle phi [rad], downhill is +x
}

#: The paper's initial state (Section V): at rest in stance, th1 = 0.30, l1 = 0.65.
PAPER_INITIAL_STATE = (0.30, 0.0, 0.65, 0.0, 0.0, 0.0)

#: solve_ivp tolerances (DOP853). Measured at K = 1500, B = 0 against inerjax's map
#: (whose own error is ~5e-14): the error of P(z) is 1.7e-10 at (1e-10, 1e-12),
#: 3e-10 at (1e-9, 1e-11), 5e-12 at (1e-11, 1e-13); the gait's speed then agrees
#: with inerjax to 2e-8, 4e-9 and 3e-10 relative. The residual of the Newton solve is
#: not limited by the tolerances: P is smooth enough that max|P(z) - z| reaches
#: 1e-14 (round-off) at every rtol from 1e-7 to 1e-12, so the fixed point's accuracy
#: is set by the map's (smooth) integration error, not by the residual.
RTOL = 1e-10
ATOL = 1e-12

# Failure thresholds, as inerjax's ``Settings`` defaults.
MAX_PHASE_TIME = 3.0  # [s]
ARM_HEIGHT = 1e-9  # [m] the foot must rise this high before touch-down is armed
SCUFF_DEPTH = 1e-3  # [m]
FALL_HEIGHT = 0.15  # hip height, fraction of l0
COLLAPSE_LENGTH = 0.3  # leg length, fraction of l0

#: Forward-difference step of the Newton Jacobian, relative to max(1, |z_i|). Not
#: critical: from z* + 1e-3 Newton takes 3-4 iterations for any step in [1e-8, 1e-4]
#: (the map's noise is ~1e-14); 3 at 1e-6.
JAC_STEP = 1e-6
#: Central-difference step of the Floquet Jacobian, relative to max(1, |z_i|).
#: floquet_max against inerjax's: 1.4e-7 at 1e-4, 1e-8 at 3e-5, 2e-9 at 1e-5 (h^2
#: truncation above), 1e-8 at 1e-6 (noise below).
FLOQUET_STEP = 1e-5
#: Central-difference steps of the speed gradient. The speed is strongly curved in K
#: and B: the truncation error of d speed/dK is 1.4e-6 relative at dK = 0.1 N/m and
#: 1.5e-4 at 1 N/m; that of d speed/dB 8e-6 at dB = 1e-5 kg and 8e-8 at 1e-6 kg. The
#: flat region (error ~3e-8, the integration bias at RTOL) is dK in [1e-3, 3e-2],
#: dB in [1e-8, 1e-6] when the perturbed gaits are solved to ``GRAD_TOL``.
GRAD_STEP_K = 1e-2  # [N/m]
GRAD_STEP_B = 3e-7  # [kg]
#: Newton tolerance of the perturbed gait solves (tighter than a gait's 1e-10: a
#: residual of 1e-10 can move the speed by ~3e-9 m/s, large against 2 dB * 186 m/s/kg).
GRAD_TOL = 1e-12


def params(K: float = PAPER_VALUES["K"], B: float = PAPER_VALUES["B"], **changes) -> dict:
    """The paper's parameters with K, B (and any other field) changed."""
    p = dict(PAPER_VALUES, K=float(K), B=float(B))
    for name, value in changes.items():
        if name not in p:
            raise KeyError(f"unknown parameter {name!r}")
        p[name] = float(value)
    return p


# -- the model: eqs (1)-(12), (17)-(21) ------------------------------------------------


def mass_matrix_B(th1: float, l1: float, p: dict) -> np.ndarray:
    """M_B(q) of eqs (4)-(5), the inerter on the leg-length entry."""
    s, c = math.sin(th1), math.cos(th1)
    m2, mt = p["m2"], p["m1"] + p["m2"]
    return np.array(
        [
            [m2 * l1 * l1, 0.0, 0.0, m2 * l1 * c, -m2 * l1 * s],
            [0.0, p["I"], 0.0, 0.0, 0.0],
            [0.0, 0.0, m2 + p["B"], m2 * s, m2 * c],
            [m2 * l1 * c, 0.0, m2 * s, mt, 0.0],
            [-m2 * l1 * s, 0.0, m2 * c, 0.0, mt],
        ]
    )


def _rhs(th1: float, l1: float, th1d: float, l1d: float, u1: float, p: dict) -> np.ndarray:
    """S (u + tau_K) - H(q, qdot) of eq (4)."""
    s, c = math.sin(th1), math.cos(th1)
    m2, mt, g, phi = p["m2"], p["m1"] + p["m2"], p["g"], p["slope"]
    fk = -p["K"] * (l1 - p["l0"])
    ax = 2.0 * l1d * th1d * c - l1 * th1d * th1d * s
    az = -2.0 * l1d * th1d * s - l1 * th1d * th1d * c
    return np.array(
        [
            -u1 - (2.0 * m2 * l1 * l1d * th1d - m2 * g * l1 * math.sin(th1 + phi)),
            u1,
            fk - (-m2 * l1 * th1d * th1d + m2 * g * math.cos(th1 + phi)),
            -(m2 * ax - mt * g * math.sin(phi)),
            -(m2 * az + mt * g * math.cos(phi)),
        ]
    )


def stance_torque(th2: float, th2d: float, p: dict) -> float:
    """u1 in stance, eq (17)."""
    return -p["KP1"] * th2 - p["KD1"] * th2d


def flight_torque(th1: float, th1d: float, alpha: float, p: dict) -> float:
    """u1 in flight, eq (18)."""
    return -p["KP2"] * (th1 - alpha) - p["KD2"] * th1d


def desired_leg_angle(th_td: float, l_td: float, th_lo: float, l_lo: float, p: dict):
    """(alpha, in_domain) of eqs (20)-(21) with L = l0."""
    ratio = (l_td * math.sin(-th_td) + l_lo * math.sin(th_lo)) / (2.0 * p["l0"])
    if abs(ratio) > 1.0:
        return math.nan, False
    return -math.asin(ratio), True


def stance_dynamics(y: np.ndarray, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """(d/dt y, lambda) in stance for y = [th1, th2, l1, th1dot, th2dot, l1dot]."""
    th1, th2, l1, th1d, th2d, l1d = y
    rhs = _rhs(th1, l1, th1d, l1d, stance_torque(th2, th2d, p), p)
    m2 = p["m2"]
    # The (th1, th2, l1) block of M_B is diag(m2 l1^2, I, m2 + B).
    qdd = rhs[:3] / np.array([m2 * l1 * l1, p["I"], m2 + p["B"]])
    s, c = math.sin(th1), math.cos(th1)
    lam_x = m2 * l1 * c * qdd[0] + m2 * s * qdd[2] - rhs[3]
    lam_z = -m2 * l1 * s * qdd[0] + m2 * c * qdd[2] - rhs[4]
    return np.concatenate([y[3:], qdd]), np.array([lam_x, lam_z])


def flight_field(y: np.ndarray, alpha: float, p: dict) -> np.ndarray:
    """d/dt [q, qdot] in flight (lambda = 0)."""
    th1, _, l1, _, _, th1d, _, l1d, _, _ = y
    rhs = _rhs(th1, l1, th1d, l1d, flight_torque(th1, th1d, alpha, p), p)
    return np.concatenate([y[5:], np.linalg.solve(mass_matrix_B(th1, l1, p), rhs)])


def impact_map(q: np.ndarray, qd_minus: np.ndarray, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Post-impact velocity (eq 16) and impulse (eq 15) of the inelastic touch-down."""
    minv_jt = np.linalg.solve(mass_matrix_B(q[0], q[2], p), np.eye(5)[:, 3:])
    impulse = -np.linalg.solve(minv_jt[3:, :], qd_minus[3:])
    return qd_minus + minv_jt @ impulse, impulse


# -- the step map -----------------------------------------------------------------------


def _event(fn, direction: float, terminal: bool = True):
    """A solve_ivp event function: ``fn`` wrapped, so that one function can serve as
    two events with different directions (the attributes are set on the wrapper)."""

    def event(t, y):
        return fn(t, y)

    event.direction = direction
    event.terminal = terminal
    return event


def _integrate(field, y0, t_max, events, rtol, atol):
    """solve_ivp to the first terminal event; (sol, index of the event or None)."""
    sol = solve_ivp(field, (0.0, t_max), y0, method="DOP853", rtol=rtol, atol=atol, events=events)
    if sol.status == -1:
        return sol, None
    for i, t in enumerate(sol.t_events):
        if len(t):
            return sol, i
    return sol, None


def _phase(field, y0, stages, rtol, atol):
    """Integrate from y0 through ``stages``, a list of ``(event, failures)``: each stage
    runs to its terminal ``event`` unless one of its ``failures`` (a dict of named
    terminal events) comes first. The arming of a guard is a first stage.

    Returns (status, time, y at the last event, number of field evaluations); status
    is "ok", "timeout", "solver failure" or the name of a failure event.
    """
    t, y, nfev = 0.0, y0, 0
    for event, failures in stages:
        sol, hit = _integrate(field, y, MAX_PHASE_TIME - t, [event, *failures.values()], rtol, atol)
        nfev += sol.nfev
        if sol.status == -1:
            return "solver failure", t, None, nfev
        if hit is None:
            return "timeout", t, None, nfev
        if hit > 0:
            return list(failures)[hit - 1], t, None, nfev
        t, y = t + sol.t_events[0][0], sol.y_events[0][0]
    return "ok", t, y, nfev


def step_map(
    z: np.ndarray, p: dict, rtol: float | None = None, atol: float | None = None
) -> tuple[np.ndarray, dict]:
    """One running step from the post-impact state ``z`` to the next one.

    Returns ``(z_next, info)``; ``info["status"]`` is "ok" or the failure ("no
    lift-off", "no touch-down", "fall", "leg collapse", "scuff", "alpha out of
    domain", "non-finite state", "solver failure"), in which case ``z_next`` and the numbers are NaN.
    ``info["nfev"]`` counts the vector-field evaluations. ``rtol``, ``atol`` default
    to the module's ``RTOL``, ``ATOL`` (read at call time).
    """
    rtol = RTOL if rtol is None else rtol
    atol = ATOL if atol is None else atol
    z = np.asarray(z, dtype=float)
    nan = math.nan
    info = {
        "status": "ok",
        "speed": nan,
        "step_length": nan,
        "step_time": nan,
        "stance_time": nan,
        "flight_time": nan,
        "alpha": nan,
        "nfev": 0,
    }
    fail = lambda status: (np.full(6, nan), {**info, "status": status})
    if not np.all(np.isfinite(z)):
        return fail("non-finite state")
    l0 = p["l0"]

    # Stance, on the 6-dim z with the foot fixed at (0, 0).
    stance = lambda t, y: stance_dynamics(y, p)[0]
    normal_force = lambda t, y: stance_dynamics(y, p)[1][1]
    failures = {
        "fall": _event(lambda t, y: y[2] * math.cos(y[0]) - FALL_HEIGHT * l0, -1.0),
        "leg collapse": _event(lambda t, y: y[2] - COLLAPSE_LENGTH * l0, -1.0),
    }
    stages = [(_event(normal_force, -1.0), failures)]
    if normal_force(0.0, z) <= 0.0:
        # The ground pulls just after the impact: F_z must turn positive first.
        stages.insert(0, (_event(normal_force, 1.0), failures))
    status, t_stance, y_lo, nfev = _phase(stance, z, stages, rtol, atol)
    info["nfev"] += nfev
    if status != "ok":
        return fail("no lift-off" if status == "timeout" else status)

    # Eqs (20)-(21) at lift-off, from this stance's touch-down and lift-off postures.
    alpha, in_domain = desired_leg_angle(z[0], z[2], y_lo[0], y_lo[2], p)
    if not in_domain:
        return fail("alpha out of domain")

    # Flight, on the full [q, qdot], from the foot at rest on the ground.
    y0 = np.concatenate([y_lo[:3], [0.0, 0.0], y_lo[3:], [0.0, 0.0]])
    flight = lambda t, y: flight_field(y, alpha, p)
    failures = {
        "fall": _event(lambda t, y: y[4] + y[2] * math.cos(y[0]) - FALL_HEIGHT * l0, -1.0),
        "leg collapse": _event(lambda t, y: y[2] - COLLAPSE_LENGTH * l0, -1.0),
    }
    # Before the guard is armed (the foot ARM_HEIGHT up) a dip below -SCUFF_DEPTH is
    # a scuff; after it, reaching z1 = 0 is the touch-down.
    scuff = {"scuff": _event(lambda t, y: y[4] + SCUFF_DEPTH, -1.0)}
    stages = [
        (_event(lambda t, y: y[4] - ARM_HEIGHT, 1.0), {**failures, **scuff}),
        (_event(lambda t, y: y[4], -1.0), failures),
    ]
    status, t_flight, y_td, nfev = _phase(flight, y0, stages, rtol, atol)
    info["nfev"] += nfev
    if status != "ok":
        return fail("no touch-down" if status == "timeout" else status)

    # Touch-down impact, eqs (14)-(16).
    qd_plus, _ = impact_map(y_td[:5], y_td[5:], p)
    step_time = t_stance + t_flight
    info.update(
        stance_time=float(t_stance),
        flight_time=float(t_flight),
        step_time=float(step_time),
        step_length=float(y_td[3]),
        speed=float(y_td[3] / step_time),
        alpha=alpha,
    )
    return np.concatenate([y_td[:3], qd_plus[:3]]), info


def default_guess(p: dict, steps: int = 30) -> np.ndarray:
    """The state after ``steps`` steps from the paper's initial state (inerjax's default
    guess). Raises ``RuntimeError`` if a step fails."""
    z = np.array(PAPER_INITIAL_STATE)
    for _ in range(steps):
        z, info = step_map(z, p)
        if info["status"] != "ok":
            raise RuntimeError(f"rollout from the paper's initial state: {info['status']}")
    return z


# -- gaits --------------------------------------------------------------------------------


def _jacobian(f, z, fz, step):
    """Forward-difference Jacobian of ``f`` at ``z`` (``fz = f(z)``); None on failure."""
    jac = np.empty((6, 6))
    for i in range(6):
        h = step * max(1.0, abs(z[i]))
        zh = z.copy()
        zh[i] += h
        fh = f(zh)
        if fh is None:
            return None
        jac[:, i] = (fh - fz) / ((z[i] + h) - z[i])
    return jac


def solve_gait(
    K: float,
    B: float,
    z_guess,
    tol: float = 1e-10,
    max_iter: int = 30,
    p: dict | None = None,
    rtol: float | None = None,
    atol: float | None = None,
) -> dict:
    """The 1-periodic gait: Newton's method on ``r(z) = P(z) - z``.

    Each iteration takes a forward-difference Jacobian of P (6 map evaluations) and
    the Newton step ``dz = (I - dP/dz)^-1 r``, halved (up to 10 times) until
    ``max |r|`` decreases or the step succeeds; converged when ``max |r| <= tol``.
    ``p`` overrides the parameters (K and B are set from the arguments).
    Returns z, speed, step_length, step_time, stance_time, flight_time, residual,
    iterations, map_evals, status ("converged", "not converged" or "step failure: ...")
    and wall_time [s].
    """
    t0 = time.perf_counter()
    p = params(K, B) if p is None else {**p, "K": float(K), "B": float(B)}
    evals = 0
    infos = {}

    def P(z):
        nonlocal evals
        evals += 1
        z_next, info = step_map(z, p, rtol, atol)
        infos["last"] = info
        return z_next if info["status"] == "ok" else None

    def result(status, z, fz, info, iterations):
        res = np.max(np.abs(fz - z)) if fz is not None else math.nan
        out = {
            "status": status,
            "z": [float(v) for v in z],
            "residual": float(res),
            "iterations": iterations,
            "map_evals": evals,
            "wall_time": time.perf_counter() - t0,
        }
        for key in ("speed", "step_length", "step_time", "stance_time", "flight_time"):
            out[key] = float(info[key]) if status == "converged" else math.nan
        return out

    z = np.array(z_guess, dtype=float)
    fz = P(z)
    if fz is None:
        return result("step failure: " + infos["last"]["status"], z, None, infos["last"], 0)
    info = infos["last"]
    res = np.max(np.abs(fz - z))
    for it in range(max_iter + 1):
        if res <= tol:
            return result("converged", z, fz, info, it)
        if it == max_iter:
            break
        jac = _jacobian(P, z, fz, JAC_STEP)
        if jac is None:
            return result("step failure: " + infos["last"]["status"], z, fz, info, it)
        dz = np.linalg.solve(np.eye(6) - jac, fz - z)
        for _ in range(11):
            f_new = P(z + dz)
            if f_new is not None and np.max(np.abs(f_new - z - dz)) < res:
                break
            dz = 0.5 * dz
        else:
            break  # no decrease along the Newton direction (the residual floor)
        z, fz, info = z + dz, f_new, infos["last"]
        res = np.max(np.abs(fz - z))
    return result("not converged", z, fz, info, it)


def floquet(z_star, p: dict, step: float = FLOQUET_STEP, rtol=None, atol=None):
    """Floquet multipliers at the fixed point: eigenvalues of the central-difference
    Jacobian of P (12 map evaluations, steps ``step * max(1, |z_i|)``).
    Returns (eigenvalues, floquet_max, map_evals)."""
    z_star = np.asarray(z_star, dtype=float)
    jac = np.empty((6, 6))
    for i in range(6):
        h = step * max(1.0, abs(z_star[i]))
        zp, zm = z_star.copy(), z_star.copy()
        zp[i] += h
        zm[i] -= h
        fp, ip = step_map(zp, p, rtol, atol)
        fm, im = step_map(zm, p, rtol, atol)
        if ip["status"] != "ok" or im["status"] != "ok":
            return np.full(6, math.nan, complex), math.nan, 2 * i + 2
        jac[:, i] = (fp - fm) / (zp[i] - zm[i])
    eig = np.linalg.eigvals(jac)
    return eig, float(np.max(np.abs(eig))), 12


def speed_gradient(
    K: float,
    B: float,
    z_star,
    dK: float = GRAD_STEP_K,
    dB: float = GRAD_STEP_B,
    p: dict | None = None,
    tol: float = GRAD_TOL,
    rtol: float | None = None,
    atol: float | None = None,
) -> dict:
    """d speed/dK [(m/s)/(N/m)] and d speed/dB [(m/s)/kg] by central differences of
    the whole gait solve, each of the 4 perturbed solves warm-started from ``z_star``
    and converged to ``tol``. At B = 0 the step B - dB is a small negative inertance:
    the model is smooth through B = 0 (m2 + B > 0), so this is the two-sided derivative.
    Returns the two derivatives, map_evals, the Newton iterations and status of each
    solve and wall_time [s]."""
    t0 = time.perf_counter()
    solves = {}
    for name, (k, b) in {
        "K+": (K + dK, B),
        "K-": (K - dK, B),
        "B+": (K, B + dB),
        "B-": (K, B - dB),
    }.items():
        solves[name] = solve_gait(k, b, z_star, tol=tol, p=p, rtol=rtol, atol=atol)
    ok = all(s["status"] == "converged" for s in solves.values())
    return {
        "dspeed_dK": (solves["K+"]["speed"] - solves["K-"]["speed"]) / (2 * dK) if ok else math.nan,
        "dspeed_dB": (solves["B+"]["speed"] - solves["B-"]["speed"]) / (2 * dB) if ok else math.nan,
        "map_evals": sum(s["map_evals"] for s in solves.values()),
        "newton_iterations": {n: s["iterations"] for n, s in solves.items()},
        "solve_status": {n: s["status"] for n, s in solves.items()},
        "wall_time": time.perf_counter() - t0,
    }


def solve_design(
    K: float,
    B: float,
    z_guess=None,
    p: dict | None = None,
    rtol: float | None = None,
    atol: float | None = None,
) -> dict:
    """Gait, Floquet multipliers and speed gradient of one design, with the wall time
    of each part (time_gait, time_floquet, time_gradient, time_total [s]) and the
    total number of map evaluations. ``z_guess`` defaults to the rollout of
    ``default_guess`` (its time is time_guess, its 30 map evaluations not counted)."""
    rtol = RTOL if rtol is None else rtol
    atol = ATOL if atol is None else atol
    t0 = time.perf_counter()
    pp = params(K, B) if p is None else {**p, "K": float(K), "B": float(B)}
    if z_guess is None:
        z_guess = default_guess(pp)
    t_guess = time.perf_counter() - t0
    gait = solve_gait(K, B, z_guess, p=pp, rtol=rtol, atol=atol)
    out = {"K": float(K), "B": float(B), "rtol": rtol, "atol": atol}
    out.update(guess=[float(v) for v in z_guess], **gait)
    out["time_guess"] = t_guess
    out["time_gait"] = gait.pop("wall_time")
    out.pop("wall_time")
    if gait["status"] != "converged":
        out["map_evals_total"] = gait["map_evals"]
        return out
    t1 = time.perf_counter()
    eig, fmax, n_floquet = floquet(gait["z"], pp, rtol=rtol, atol=atol)
    out["time_floquet"] = time.perf_counter() - t1
    out["floquet"] = [[float(e.real), float(e.imag)] for e in eig]
    out["floquet_max"] = fmax
    grad = speed_gradient(K, B, gait["z"], p=pp, rtol=rtol, atol=atol)
    out["time_gradient"] = grad.pop("wall_time")
    out["dspeed_dK"], out["dspeed_dB"] = grad["dspeed_dK"], grad["dspeed_dB"]
    out["gradient_solves"] = grad
    out["map_evals_total"] = gait["map_evals"] + n_floquet + grad["map_evals"]
    out["time_total"] = out["time_gait"] + out["time_floquet"] + out["time_gradient"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--K", type=float, default=PAPER_VALUES["K"], help="[N/m]")
    ap.add_argument("--B", type=float, default=PAPER_VALUES["B"], help="[kg]")
    ap.add_argument(
        "--guess", type=float, nargs=6, metavar="Z", help="z guess (default: 30-step rollout)"
    )
    ap.add_argument(
        "--rtol", type=float, default=RTOL, help="solve_ivp rtol (default: %(default)g)"
    )
    ap.add_argument(
        "--atol", type=float, default=ATOL, help="solve_ivp atol (default: %(default)g)"
    )
    args = ap.parse_args()
    out = solve_design(args.K, args.B, args.guess, rtol=args.rtol, atol=args.atol)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
