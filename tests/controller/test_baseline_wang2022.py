"""Baseline A, wang2022 (re-implemented, structure reconstructed): controller/baselines/wang2022.py.

(1) the law against values worked out by hand (paper-map §8.1(a)-(f)) for n = 2;
(2) the trigger invariant of paper-map §12.3(b) over a closed-loop run;
(3) no Zeno below dt (paper-map §12.3(c)), with the count of inter-event times equal to dt;
(4) the continuous design with the trigger off (paper-map §12.3(a), §8.3 item 2) on the
    project's iiwa14_paper plant and reference.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.baselines import wang2022 as w
from controller.core import Observation
from controller.params import ParamError

# -- (1) the law by hand -----------------------------------------------------------


def _hand_params(**kw):
    # The comparison's values (alpha 0.25, eps1 0.3, eps1_bar 0.45, sigma_theta 3,
    # sigma_a 0.5, gamma = beta = 0.25, c1 2, c2 20, beta' 1, h 2, T 4) with
    # k_c = 2 and eps2 = 0.05 (so that the tanh's are not all +-1), tau_f = 0.01.
    base = dict(k_c=2.0, eps2=0.05, tau_f=0.01, u_lo=[-100.0, -12.0], u_hi=[100.0, 12.0])
    base.update(kw)
    return w.default_params(2, dt=1e-4, T=4.0, **base)


def test_defaults_are_the_mapped_comparison_values():
    p = w.default_params(7, -100.0, 100.0, 1e-4, 4.0)
    assert (p.alpha, p.eps1, p.eps1_bar, p.eps2) == (0.25, 0.3, 0.45, 1e-3)
    assert (p.sigma_a, p.sigma_theta, p.gamma, p.beta) == (0.5, 3.0, 0.25, 0.25)
    assert p.k_c == pytest.approx(2 * math.pi / 3) and p.delta_kc == 0.0
    assert (p.a, p.b, p.reading_a_b) == (1e-5, 1e-4, "initial_estimates")
    assert (p.a0, p.theta0, p.mu_offset, p.blf_floor) == (1e-5, 1e-4, 0.0, None)
    assert (p.T, p.trigger, p.alpha_dot, p.n) == (4.0, "per_joint", "filtered", 7)
    assert "re-implemented, structure reconstructed" in w.LABEL


def test_mu_and_its_guard_by_hand():
    p = _hand_params()  # T = 4, t0 = 0, h = 2, delta_T = 0.08
    assert w.mu(p, 0.0) == pytest.approx((1.0, 0.5))  # (4/4)^2 = 1; (2/4) 1^1.5
    assert w.mu(p, 2.0) == pytest.approx((4.0, 4.0))  # (4/2)^2 = 4; (2/4) 4^1.5 = 0.5*8
    assert w.mu(p, 3.0) == pytest.approx((16.0, 32.0))  # (4/1)^2; 0.5*64
    # held from t0 + T - delta_T = 3.92 s on: (4/0.08)^2 = 2500, dmu = 0
    assert w.mu(p, 3.92) == pytest.approx((2500.0, 0.0))
    assert w.mu(p, 10.0) == pytest.approx((2500.0, 0.0))
    # "regularisers" reading: a = 1e-5 is an offset, (4/(2 + 1e-5))^2
    r = _hand_params(reading_a_b="regularisers")
    assert w.mu(r, 2.0)[0] == pytest.approx((4.0 / 2.00001) ** 2, rel=1e-12)
    assert (r.a0, r.theta0, r.mu_offset, r.blf_floor) == (0.0, 0.0, 1e-5, 1e-4)


# One state, n = 2, t = 2 s (mu = 4, dmu = 4):
T_HAND = 2.0
Q_R = np.array([0.5, -1.0])
DQ_R = np.array([0.1, 0.2])
Q = np.array([0.6, -1.2])
DQ = np.array([-0.5, 1.0])
STATE = w.Wang2022State(
    tau=np.array([-3.2, 10.0]),
    theta_hat=np.array([0.5, 0.2]),
    a_hat=np.array([0.1, 0.3]),
    alpha1_f=np.array([-0.5, 1.3]),
    dq_r_prev=np.array([0.1 - 1e-5, 0.2 + 2e-5]),  # ddy_d = [0.1, -0.2] by backward difference over dt = 1e-4
    t_last_event=np.array([1.0, 1.5]),
    started=True,
)


def test_law_by_hand_n2():
    p = _hand_params()
    s, o = w.step(p, STATE, Observation(T_HAND, Q, DQ, Q_R, DQ_R))
    # mu(2) = (4/(4-2))^2 = 4
    assert o.mu == pytest.approx(4.0) and o.dmu == pytest.approx(4.0)
    # z1 = q - y_d = [0.1, -0.2]
    np.testing.assert_allclose(o.z1, [0.1, -0.2], atol=1e-15)
    # joint 1: z1 > 0 -> k = k_b1 = k_c - y_d = 2 - 0.5 = 1.5, dk = -dy_d = -0.1
    # joint 2: z1 < 0 -> k = k_a1 = k_c + y_d = 2 - 1 = 1.0, dk = +dy_d = 0.2
    np.testing.assert_allclose(o.k, [1.5, 1.0])
    # eta1 = z1/(k^2 - z1^2) = [0.1/2.24, -0.2/0.96]
    np.testing.assert_allclose(o.eta1, [0.1 / 2.24, -0.2 / 0.96], rtol=1e-12)
    # alpha1 = dy_d + (dk/k) z1 - (c1 + beta1' mu) z1, c1 + beta1' mu = 2 + 4 = 6
    #   j1: 0.1 + (-0.1/1.5)(0.1) - 6(0.1) = -0.50666...;  j2: 0.2 + (0.2)(-0.2) + 1.2 = 1.36
    a1 = np.array([0.1 - 0.01 / 1.5 - 0.6, 1.36])
    np.testing.assert_allclose(o.alpha1, a1, rtol=1e-12)
    # z2 = dq - alpha1 = [0.0066667, -0.36]
    z2 = DQ - a1
    np.testing.assert_allclose(o.z2, [1.0 / 150.0, -0.36], rtol=1e-9)
    # filtered dalpha1 = (alpha1 - alpha1f)/tau_f = [(-0.50667 + 0.5)/0.01, (1.36 - 1.3)/0.01] = [-0.66667, 6]
    da1 = (a1 - np.array([-0.5, 1.3])) / 0.01
    np.testing.assert_allclose(o.dalpha1, [-2.0 / 3.0, 6.0], rtol=1e-9)
    # psi = 1 + ||dq||^2 + ||alpha1||^2 + ||dalpha1|| = 1 + 1.25 + 2.106311 + 6.036923 = 10.393234
    psi = 1.0 + 1.25 + (a1[0] ** 2 + 1.36**2) + math.sqrt(da1[0] ** 2 + 36.0)
    assert o.psi == pytest.approx(psi, rel=1e-12) and psi == pytest.approx(10.393234, abs=1e-6)
    # ideal control, c2 + beta2' mu = 24, eps2 = 0.05, per joint in scalars:
    abar, dth, dah, omega = [], [], [], []
    for i, (th, ah) in enumerate(zip([0.5, 0.2], [0.1, 0.3])):
        zz, e1 = z2[i], o.eta1[i]
        t_psi = math.tanh(zz * psi / 0.05)  # j1: tanh(1.38576) = 0.88224; j2: tanh(-74.8) = -1
        t_1 = math.tanh(zz / 0.05)  # j1: tanh(0.13333) = 0.13255; j2: tanh(-7.2) = -0.999999
        ab = -24.0 * zz - e1 - th * psi * t_psi - ah * t_1
        abar.append(ab)
        dth.append(0.25 * zz * psi * t_psi - 3.0 * th)
        dah.append(0.25 * zz * t_1 - 0.5 * ah)
        omega.append(-1.25 * (ab * math.tanh(zz * ab / 0.05) + 0.45 * math.tanh(zz * 0.45 / 0.05)))
    # abar ~ [-0.16 - 0.04464 - 4.58465 - 0.01326, 8.64 + 0.20833 + 2.07865 + 0.3] = [-4.80255, 11.22698]
    np.testing.assert_allclose(abar, [-4.80255, 11.22698], atol=1e-4)
    np.testing.assert_allclose(o.alpha_bar, abar, rtol=1e-12)
    # dtheta_hat ~ [0.01528 - 1.5, 0.93539 - 0.6]; da_hat ~ [0.000221 - 0.05, 0.09 - 0.15]
    np.testing.assert_allclose(dth, [-1.48472, 0.33539], atol=1e-4)
    np.testing.assert_allclose(dah, [-0.049779, -0.06], atol=1e-5)
    np.testing.assert_allclose(o.dtheta_hat, dth, rtol=1e-12)
    np.testing.assert_allclose(o.da_hat, dah, rtol=1e-12)
    # omega = -(1.25)[abar tanh(z2 abar/eps2) + 0.45 tanh(z2 0.45/eps2)]
    #   j1: -1.25 (-4.80255 * tanh(-0.64034) + 0.45 tanh(0.06)) = -1.25 (2.71452 + 0.02697) = -3.4269
    #   j2: -1.25 (11.22698 * (-1) + 0.45 tanh(-3.24)) = -1.25 (-11.22698 - 0.44863) = 14.5945
    np.testing.assert_allclose(omega, [-3.4269, 14.5945], atol=1e-3)
    np.testing.assert_allclose(o.omega, omega, rtol=1e-12)
    # trigger: j1 |omega - tau| = 0.2269 < 0.25*3.2 + 0.3 = 1.1 -> hold -3.2;
    #          j2 |14.5945 - 10| = 4.5945 >= 0.25*10 + 0.3 = 2.8 -> event, tau = 14.5945
    np.testing.assert_array_equal(o.event, [False, True])
    np.testing.assert_allclose(o.tau, [-3.2, omega[1]], rtol=1e-12)
    # saturation at u_hi[1] = 12
    np.testing.assert_allclose(o.u, [-3.2, 12.0], rtol=1e-12)
    assert not o.breach
    # the next state: Euler over dt = 1e-4, filter exact, event times
    np.testing.assert_allclose(s.theta_hat, np.array([0.5, 0.2]) + 1e-4 * np.array(dth), rtol=1e-12)
    np.testing.assert_allclose(s.a_hat, np.array([0.1, 0.3]) + 1e-4 * np.array(dah), rtol=1e-12)
    np.testing.assert_allclose(s.alpha1_f, a1 + (np.array([-0.5, 1.3]) - a1) * math.exp(-1e-4 / 0.01), rtol=1e-12)
    np.testing.assert_allclose(s.t_last_event, [1.0, 2.0])
    np.testing.assert_allclose(s.tau, o.tau)


def test_analytic_alpha_dot_by_hand_and_against_a_difference_quotient():
    p = _hand_params(alpha_dot="analytic")
    _, o = w.step(p, STATE, Observation(T_HAND, Q, DQ, Q_R, DQ_R))
    # dalpha1 = ddy_d + (ddk/k - (dk/k)^2) z1 + (dk/k) dz1 - beta1' dmu z1 - (c1 + beta1' mu) dz1,
    # dz1 = dq - dy_d = [-0.6, 0.8], ddy_d = [0.1, -0.2], dmu = 4
    #   j1 (k_b1, ddk = -0.1): 0.1 + (-0.066667 - 0.0044444)(0.1) + 0.04 - 0.4 + 3.6 = 3.3328889
    #   j2 (k_a1, ddk = -0.2): -0.2 + (-0.2 - 0.04)(-0.2) + 0.16 + 0.8 - 4.8 = -3.992
    np.testing.assert_allclose(o.dalpha1, [3.3328889, -3.992], atol=2e-7)

    # and along a smooth motion it is d/dt alpha1 (central difference, alpha_dot irrelevant to alpha1)
    def obs(t):
        return Observation(
            t,
            np.array([0.6 + 0.1 * t, -1.2 + 0.05 * t**2]),
            np.array([0.1, 0.1 * t]),
            np.array([0.5 + 0.1 * np.sin(t), -1.0]),
            np.array([0.1 * np.cos(t), 0.0]),
        )

    dt = p.dt
    st = replace(STATE, dq_r_prev=obs(1.0 - dt).dq_r)
    _, o1 = w.step(p, st, obs(1.0))
    _, om = w.step(p, st, obs(1.0 - dt))
    _, op = w.step(p, st, obs(1.0 + dt))
    fd = (op.alpha1 - om.alpha1) / (2 * dt)
    np.testing.assert_allclose(o1.dalpha1, fd, rtol=1e-3)


def test_first_call_transmits_everywhere_and_seeds_the_filter():
    p = _hand_params()
    obs = Observation(0.0, Q, DQ, Q_R, DQ_R)
    s0 = w.initial_state(p, obs)
    np.testing.assert_array_equal(s0.theta_hat, [1e-4, 1e-4])  # b
    np.testing.assert_array_equal(s0.a_hat, [1e-5, 1e-5])  # a
    s1, o = w.step(p, s0, obs)
    assert o.event.all() and np.array_equal(o.tau, o.omega)
    np.testing.assert_array_equal(o.dalpha1, [0.0, 0.0])
    np.testing.assert_allclose(s1.alpha1_f, o.alpha1)


def test_trigger_off_transmits_omega_at_every_call():
    p = _hand_params(trigger="off")
    _, o = w.step(p, STATE, Observation(T_HAND, Q, DQ, Q_R, DQ_R))
    assert o.event.all()
    np.testing.assert_allclose(o.tau, o.omega)


def test_breach_is_finite_and_flagged():
    p = _hand_params()
    _, o = w.step(p, STATE, Observation(T_HAND, np.array([2.5, -1.2]), DQ, Q_R, DQ_R))  # z1 = 2 > k_b1 = 1.5
    assert o.breach and np.all(np.isfinite(o.u))


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(alpha=1.0), ["wang2022.alpha", "(0, 1)"]),
        (dict(eps1_bar=0.35), ["wang2022.eps1_bar", "must be > eps1/(1 - alpha) = 0.4"]),
        (dict(delta_T=4.0), ["wang2022.delta_T", "(0, T)"]),
        (dict(h_mu=0.5), ["wang2022.h_mu", "[1, 10]"]),
        (dict(eps2=0.0), ["wang2022.eps2", "(0, 1]"]),
        (dict(trigger="any"), ["wang2022.trigger", "per_joint, off"]),
        (dict(reading_a_b="x"), ["wang2022.reading_a_b", "initial_estimates, regularisers"]),
        (dict(alpha_dot="x"), ["wang2022.alpha_dot", "filtered, analytic"]),
        (dict(u_lo=[1.0, -1.0]), ["wang2022.u_lo[0]"]),
        (dict(c1=0.0), ["wang2022.c1", "(0, 100000]"]),
    ],
)
def test_post_init_names_field_and_range(kw, words):
    with pytest.raises(ParamError) as ei:
        _hand_params(**kw)
    for word in words:
        assert word in str(ei.value)


# -- closed loop on the project's plant -------------------------------------------------

DURATION = 5.0  # [s]: T = 4 s plus a 1 s steady window


def _closed_loop(trigger: str):
    from server.engine.plant import MujocoPlant
    from server.engine.simulation import plant_config
    from server.engine.trajectories import sample_reference
    from server.schema import load_preset

    preset = load_preset("iiwa14_paper")
    plant = MujocoPlant(plant_config(preset))
    dt = preset.simulation.dt  # 1e-4 s
    N = int(round(DURATION / dt))
    t = np.arange(N) * dt
    q_r, dq_r = sample_reference(preset.reference.model_dump(mode="json"), t, xml=plant.xml)
    n = plant.n
    q0 = q_r[0] + np.broadcast_to(np.asarray(preset.initial.offset, dtype=float), (n,))  # as server/engine/simulation.py
    plant.reset(q0, np.zeros(n))
    # saturation at the physical limits (the motors' ctrlrange), as for every method
    p = w.default_params(n, plant.torque_lo, plant.torque_hi, dt, preset.controller.T, trigger=trigger)
    keys = ("q", "u", "tau", "omega", "event", "breach")
    rec = {k: [] for k in keys}
    st = None
    for k in range(N):
        q, dq = plant.q, plant.dq
        obs = Observation(t[k], q, dq, q_r[k], dq_r[k])
        if st is None:
            st = w.initial_state(p, obs)
        st, out = w.step(p, st, obs)
        rec["q"].append(q)
        rec["u"].append(out.u)
        rec["tau"].append(out.tau)
        rec["omega"].append(out.omega)
        rec["event"].append(out.event)
        rec["breach"].append(out.breach)
        plant.step(out.u)
    r = {k: np.array(v) for k, v in rec.items()}
    r.update(t=t, q_r=q_r, p=p)
    return r


@pytest.fixture(scope="module")
def run_off():
    return _closed_loop("off")


@pytest.fixture(scope="module")
def run_on():
    return _closed_loop("per_joint")


BAND_DEG = 0.2  # [deg] the steady band asserted on t in [T, end], every joint
RMSE_DEG = 0.05  # [deg]


def test_trigger_off_reaches_a_small_band_by_T(run_off):
    r = run_off
    p = r["p"]
    assert np.all(np.isfinite(r["q"])) and np.all(np.isfinite(r["u"]))
    e_deg = np.degrees(r["q"] - r["q_r"])
    steady = r["t"] >= p.T
    rmse = np.sqrt(np.mean(e_deg[steady] ** 2, axis=0))
    peak = np.abs(e_deg[steady]).max(axis=0)
    print(
        f"\n{w.LABEL}, trigger off: steady RMSE [deg] on [T, {DURATION:g}] s = {np.round(rmse, 4).tolist()}, "
        f"max |e| [deg] = {np.round(peak, 4).tolist()}, max |q| = {np.abs(r['q']).max():.4f} rad"
    )
    assert np.all(peak < BAND_DEG), peak
    assert np.all(rmse < RMSE_DEG), rmse
    # the start is not already in the band (0.05 rad = 2.9 deg offset): the band is reached, not kept
    assert np.abs(e_deg[0]).max() > 10 * BAND_DEG
    assert np.abs(r["q"]).max() < p.k_c and not r["breach"].any()
    assert r["event"].all()


def test_trigger_invariant_in_closed_loop(run_on):
    """paper-map §12.3(b): between events |omega_i - tau_i| < alpha |tau_i| + eps1; an event exactly when violated."""
    r = run_on
    p = r["p"]
    assert np.all(np.isfinite(r["q"])) and np.all(np.isfinite(r["u"]))
    omega, tau, ev = r["omega"], r["tau"], r["event"]
    assert ev[0].all()
    held = tau[:-1]  # tau before the call k (k >= 1)
    violated = np.abs(omega[1:] - held) >= p.alpha * np.abs(held) + p.eps1
    np.testing.assert_array_equal(ev[1:], violated)
    hold = ~ev[1:]
    np.testing.assert_array_equal(tau[1:][hold], held[hold])
    assert np.all((np.abs(omega - tau) < p.alpha * np.abs(tau) + p.eps1)[1:][hold])
    np.testing.assert_array_equal(tau[ev], omega[ev])
    np.testing.assert_array_equal(r["u"], np.clip(tau, p.u_lo, p.u_hi))
    assert np.abs(r["q"]).max() < p.k_c and not r["breach"].any()
    # the trigger does hold the torque somewhere (it is not "off" in disguise)
    assert hold.sum() > 0


def test_no_zeno_below_dt(run_on):
    """paper-map §12.3(c): every inter-event time is a whole number >= 1 of dt; report how many equal dt."""
    r = run_on
    p = r["p"]
    ev = r["event"]
    n_steps = ev.shape[0]
    any_ev = ev.any(axis=1)
    lines = [f"\n{w.LABEL}, per-joint trigger, dt = {p.dt:g} s, {n_steps} steps"]
    lines.append(f"  transmissions (a step where any joint fires): {int(any_ev.sum())} = {100 * any_ev.mean():.2f} %")
    for i in range(ev.shape[1]):
        k = np.nonzero(ev[:, i])[0]
        iet = np.diff(r["t"][k])
        steps = np.diff(k)
        assert np.all(steps >= 1)
        np.testing.assert_allclose(iet, steps * p.dt, rtol=0, atol=1e-9)
        assert iet.size == 0 or iet.min() >= p.dt - 1e-12
        lines.append(
            f"  joint {i + 1}: events {k.size} ({100 * k.size / n_steps:.2f} %), IET = dt: {int(np.sum(steps == 1))}, "
            f"max IET {iet.max() if iet.size else float('nan'):.4f} s"
        )
    print("\n".join(lines))
