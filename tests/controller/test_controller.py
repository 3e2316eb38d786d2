"""The pure controller core against numbers derived by hand from the paper.

Expected values are written out from the equations (eq:petc_TBG,
eq:petc_filter, eq:petc_control_policy, eq:petc_saturation_function,
eq:petc_mechanism), not computed by the code under test.
"""

from __future__ import annotations

import ast
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import controller as c
from controller import law, trigger
from controller.tbg import tbg

CONTROLLER_DIR = pathlib.Path(c.__file__).parent
FORBIDDEN = {"mujoco", "pinocchio", "pin", "viser", "fastapi", "rerun", "pydantic", "numba", "yaml", "uvicorn", "starlette"}


def make_params(
    n=2,
    *,
    K=(2.0, 3.0),
    rho=1.0,
    omega=10.0,
    gamma1=1.0,
    gamma2=0.5,
    T=4.0,
    mode="petc",
    h=0.002,
    alpha=0.5,
    beta0=0.25,
    u=100.0,
    dt=0.001,
):
    return c.PetcParams(
        law=c.LawParams(K=list(K)[:n], rho=rho, omega=omega, gamma1=gamma1, gamma2=gamma2, T=T),
        trigger=c.TriggerParams(mode=mode, h=h, alpha=alpha, beta0=beta0),
        limits=c.Limits(q_lo=[-2.0] * n, q_hi=[2.0] * n, dq_lo=[-1.0] * n, dq_hi=[1.0] * n, u_lo=[-u] * n, u_hi=[u] * n),
        dt=dt,
    )


# -- the core stays pure ----------------------------------------------------------


def test_controller_imports_only_numpy_and_stdlib():
    offenders = []
    for path in CONTROLLER_DIR.rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {nm}" for nm in names if nm.split(".")[0] in FORBIDDEN]
    assert not offenders, offenders


def test_importing_controller_loads_no_heavy_package():
    code = (
        f"import sys, controller, controller.metrics; print(sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=str(CONTROLLER_DIR.parent))
    assert out.stdout.strip() == "[]"


# -- time-base generator (eq:petc_TBG) ---------------------------------------------


@pytest.mark.parametrize("T", [0.5, 4.0, 7.3])
def test_tbg_boundary_conditions(T):
    g0 = tbg(0.0, T)
    assert (g0.p1, g0.dp1, g0.p2, g0.dp2) == (1.0, 0.0, 0.0, 1.0)
    gT = tbg(T, T)
    for v in gT:
        assert abs(v) < 1e-12
    assert tbg(T + 1e-9, T) == (0.0,) * 6
    assert tbg(3 * T, T) == (0.0,) * 6


def test_tbg_midpoint_by_hand():
    # s = 1/2: p1 = -6/32 + 15/16 - 10/8 + 1 = 0.5 ; p2 = T(-3/32 + 8/16 - 6/8 + 1/2) = 5T/32
    T = 4.0
    g = tbg(2.0, T)
    assert g.p1 == pytest.approx(0.5, abs=1e-15)
    assert g.p2 == pytest.approx(5 * T / 32, abs=1e-15)
    # dp1 = (-30/16 + 60/8 - 30/4)/T = -1.875/T ; dp2 = -15/16 + 32/8 - 18/4 + 1 = -0.4375
    assert g.dp1 == pytest.approx(-1.875 / T, abs=1e-15)
    assert g.dp2 == pytest.approx(-0.4375, abs=1e-15)


def test_tbg_derivatives_match_finite_differences():
    T, hstep = 4.0, 1e-6
    for t in np.linspace(0.01, 3.99, 17):
        g, gp, gm = tbg(t, T), tbg(t + hstep, T), tbg(t - hstep, T)
        assert g.dp1 == pytest.approx((gp.p1 - gm.p1) / (2 * hstep), abs=1e-7)
        assert g.dp2 == pytest.approx((gp.p2 - gm.p2) / (2 * hstep), abs=1e-7)
        assert g.ddp1 == pytest.approx((gp.dp1 - gm.dp1) / (2 * hstep), abs=1e-6)
        assert g.ddp2 == pytest.approx((gp.dp2 - gm.dp2) / (2 * hstep), abs=1e-6)


# -- filtered error and the law ------------------------------------------------------


def test_xi_is_zero_at_t0_for_any_initial_error():
    rng = np.random.default_rng(3)
    p = make_params(n=7, K=[1600, 8000, 2200, 4000, 800, 1200, 128])
    for _ in range(5):
        q, dq, qr, dqr = (rng.normal(size=7) for _ in range(4))
        obs = c.Observation(0.0, q, dq, qr, dqr)
        s0 = c.initial_state(p, obs)
        _, out = c.step(p, s0, obs)
        assert np.all(out.xi == 0.0) and np.all(out.eps == 0.0) and np.all(out.deps == 0.0)
        assert np.all(out.u_c == 0.0) and out.event  # first instant: event, u = u_c(0) = 0


def test_eps_equals_e_after_T():
    p = make_params()
    err = law.filtered_error(
        p.law,
        5.0,
        np.array([0.1, -0.2]),
        np.array([0.3, 0.1]),
        np.zeros(2),
        np.zeros(2),
        np.array([0.7, 0.9]),
        np.array([-1.0, 2.0]),
    )
    assert np.array_equal(err.eps, err.e) and np.array_equal(err.deps, err.de)


def test_barrier_law_by_hand():
    # t > T so eps = e = (0.1, -0.2), deps = (0.3, 0.1); K = (2, 3):
    # xi = (0.3 + 0.2, 0.1 - 0.6) = (0.5, -0.5), ||xi|| = sqrt(0.5)
    # Upsilon = 4 max(1, 0.2236, 0.3162, 0.0707) = 4 ; ||chi|| = 1
    # tau_c = -rho (4 + sqrt2 * 1) xi / (10 - sqrt(0.5))
    p = make_params(rho=1.0, omega=10.0)
    err = law.filtered_error(
        p.law, 5.0, np.array([0.1, -0.2]), np.array([0.3, 0.1]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    )
    np.testing.assert_allclose(err.xi, [0.5, -0.5], rtol=0, atol=1e-15)
    tau, breach = law.barrier_torque(p.law, err, np.array([1.0, 0.0, 0.0, 0.0]))
    g = (4 + math.sqrt(2)) / (10 - math.sqrt(0.5))
    np.testing.assert_allclose(tau, [-0.5 * g, 0.5 * g], rtol=1e-14)
    assert not breach


def test_barrier_law_upsilon_product_term_and_rho():
    # eps = (3, 0), deps = (0, 2) -> Upsilon = 4 * max(1, 3, 2, 6) = 24 ; xi = (0 + 2*3, 2) = (6, 2)
    p = make_params(rho=2.0, omega=10.0)
    err = law.filtered_error(
        p.law, 5.0, np.array([3.0, 0.0]), np.array([0.0, 2.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    )
    tau, breach = law.barrier_torque(p.law, err, np.zeros(4))
    g = 2.0 * 24.0 / (10.0 - math.sqrt(40.0))
    np.testing.assert_allclose(tau, [-6 * g, -2 * g], rtol=1e-14)
    assert not breach


def test_barrier_breach_is_flagged_and_finite():
    p = make_params(rho=1.0, omega=1.0)
    err = law.filtered_error(
        p.law, 5.0, np.array([1.0, 0.0]), np.array([0.0, 0.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    )
    tau, breach = law.barrier_torque(p.law, err, np.zeros(4))  # ||xi|| = 2 >= omega = 1
    assert breach
    # denominator floored at 1e-3 omega: tau = -1 * 4 * xi / 1e-3
    np.testing.assert_allclose(tau, [-4.0 * 2.0 / 1e-3, 0.0])


def test_saturation_is_S_tau_times_tau():
    lim = c.Limits(q_lo=[-1] * 3, q_hi=[1] * 3, dq_lo=[-1] * 3, dq_hi=[1] * 3, u_lo=[-5, -2, -1], u_hi=[6, 3, 1])
    tau = np.array([10.0, -4.0, 0.5])
    # S_i = u_hi/tau (tau > u_hi), 1 (inside), u_lo/tau (tau < u_lo)
    S = np.array([6.0 / 10.0, -2.0 / -4.0, 1.0])
    np.testing.assert_allclose(law.saturate(tau, lim), S * tau, rtol=0, atol=1e-15)


def test_chi_update_is_the_exact_solution_of_its_ode():
    p = make_params(gamma1=3.0, gamma2=0.4)
    chi0 = np.array([0.3, -0.1, 0.2, 0.5])
    xi = np.array([0.7, -1.1])
    delta = 0.25
    # Independent: RK4 on chi' = -g1 chi + g1 g2 J xi with J xi = (-xi, xi)
    Jxi = np.array([-0.7, 1.1, 0.7, -1.1])
    f = lambda x: -3.0 * x + 3.0 * 0.4 * Jxi
    x, hs = chi0.copy(), delta / 2000
    for _ in range(2000):
        k1 = f(x)
        k2 = f(x + hs / 2 * k1)
        k3 = f(x + hs / 2 * k2)
        k4 = f(x + hs * k3)
        x = x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(law.chi_update(chi0, xi, delta, p.law), x, rtol=0, atol=1e-12)
    # and the closed form by hand
    a = math.exp(-0.75)
    np.testing.assert_allclose(law.chi_update(chi0, xi, delta, p.law), a * chi0 + (1 - a) * 0.4 * Jxi, atol=1e-15)


def test_chi_used_at_an_instant_comes_from_the_previous_xi():
    p = make_params(gamma1=2.0, gamma2=0.5, h=0.002, dt=0.001)
    z = np.zeros(2)
    s = c.initial_state(p, c.Observation(0.0, z, z, z, z))
    s, o0 = c.step(p, s, c.Observation(0.0, z, z, z, z))
    assert np.all(o0.chi == 0.0)
    s, o1 = c.step(p, s, c.Observation(0.002, np.array([0.01, 0.0]), np.array([0.1, 0.0]), z, z))
    assert np.all(o1.chi == 0.0)  # xi(0) = 0 so chi stays 0 over the first period
    s, o2 = c.step(p, s, c.Observation(0.004, np.array([0.02, 0.0]), np.array([0.1, 0.0]), z, z))
    a = math.exp(-2.0 * 0.002)
    np.testing.assert_allclose(o2.chi, (1 - a) * 0.5 * np.concatenate([-o1.xi, o1.xi]), atol=1e-16)


# -- trigger (eq:petc_mechanism) ----------------------------------------------------


def test_beta_decays_to_zero_at_T():
    assert trigger.beta(1.0, 0.25, 4.0) == 0.75
    assert trigger.beta(4.0, 0.25, 4.0) == 0.0
    assert trigger.beta(9.0, 0.25, 4.0) == 0.0


def test_event_exactly_at_the_threshold():
    tp = c.TriggerParams(mode="petc", h=0.002, alpha=0.5, beta0=0.25)
    u = np.array([2.0, 0.0])  # alpha ||u|| = 1 ; beta(2) = 0.25 * (4 - 2) = 0.5 ; threshold 1.5
    assert trigger.is_event(tp, 4.0, 2.0, np.array([3.5, 0.0]), u, first=False)  # ||u_c - u|| = 1.5 >= 1.5
    assert not trigger.is_event(tp, 4.0, 2.0, np.array([3.4999, 0.0]), u, first=False)
    assert trigger.is_event(tp, 4.0, 2.0, u, u, first=True)


def test_time_triggered_mode_transmits_at_every_instant():
    tp = c.TriggerParams(mode="time", h=0.002, alpha=0.9, beta0=0.9)
    u = np.array([2.0, 0.0])
    assert trigger.is_event(tp, 4.0, 1.0, u, u, first=False)


def test_applied_input_is_the_last_transmitted_u_c():
    p = make_params(n=2, K=(5.0, 5.0), rho=1.0, omega=10.0, alpha=0.2, beta0=0.05, T=0.5)
    rng = np.random.default_rng(0)
    z = np.zeros(2)
    s = c.initial_state(p, c.Observation(0.0, z, z, z, z))
    last_uc, events = None, 0
    for l in range(400):
        t = l * 0.002
        obs = c.Observation(t, 0.05 * np.sin(3 * t) + 0.001 * rng.normal(size=2), 0.15 * np.cos(3 * t) * np.ones(2), z, z)
        s, out = c.step(p, s, obs)
        if out.event:
            last_uc = out.u_c.copy()
            events += 1
        else:
            # not triggered: the inequality eq:petc_not_triggered_value holds
            assert np.linalg.norm(out.u_c - out.u) < 0.2 * np.linalg.norm(out.u) + trigger.beta(t, 0.05, 0.5)
        assert np.array_equal(out.u, last_uc)
    assert 1 < events < 400


# -- parameters -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(alpha=1.0), r"trigger\.alpha = 1 is outside the allowed range \(0, 1\)"),
        (dict(beta0=0.0), r"trigger\.beta0 = 0 is outside the allowed range \(0, 1\)"),
        (dict(h=0.0015), r"trigger\.h = 0\.0015 s is not a whole multiple of simulation\.dt = 0\.001 s"),
        (dict(rho=-1.0), r"controller\.rho = -1 is outside the allowed range \(0, 1000\]"),
        (dict(gamma2=0.8), r"controller\.gamma2 = 0\.8 is outside the allowed range \(0, 0\.707107\]"),
    ],
)
def test_parameters_outside_their_range_are_refused(kw, match):
    with pytest.raises(c.ParamError, match=match):
        make_params(**kw)


def test_steps_per_monitor():
    assert make_params(h=0.003, dt=0.001).steps_per_monitor == 3
    assert make_params(mode="cetc", h=0.003, dt=0.001).steps_per_monitor == 1
