"""Baseline B, chen2023 (controller/baselines/chen2023.py; docs/paper-map.md §9).

(1) the law against arithmetic written out by hand (n = 2); (2) the PETC
invariant of paper-map §12.3(b) and the zero-order hold; (3) MIET >= h;
(4) the trigger-off validation of paper-map §12.3(a) on the project's iiwa plant.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.baselines import chen2023 as ch
from controller.core import Observation
from controller.params import ParamError


def _params2(**kw):
    """n = 2, two RBF nodes, round numbers."""
    base = dict(
        u_lo=[-50.0, -50.0],
        u_hi=[50.0, 50.0],
        centres=[[0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 0.0, -1.0]],
        d=[0.02, 0.03],
        q_d_sup=[0.5, 1.5],
        k_b2=[0.5, 0.5],
        c1=10.0,
        c2=26.0,
        k_c1=2 * math.pi / 3,
        k_c2=math.pi / 3,
        chi=0.2,
        nu=2.6,
        rho0=0.8,
        rho_inf=0.05,
        T_s=4.0,
        beta=0.01,
        beta_alt=0.0,
        Gamma=100.0,
        sigma=1.0,
        b_w=1.0,
        sigma_W=0.01,
        eps_hat=0.1,
        eps=0.01,
        tau_f=0.002,
        h=0.0005,
        dt=0.0001,
        alpha_dot="analytic",
        trigger="off",
    )
    base.update(kw)
    return ch.Chen2023Params(**base)


# -- (1) the law by hand ---------------------------------------------------------


def test_law_by_hand_n2_pst_b2_b1():
    p = _params2()
    t = 1.0
    q = np.array([0.3, -0.2])
    dq = np.array([0.1, -0.05])
    q_r = np.array([0.25, -0.1])
    dq_r = np.array([0.05, 0.0])
    obs = Observation(t, q, dq, q_r, dq_r)
    st = ch.initial_state(p, obs)
    W0 = np.array([[1.0, -2.0], [0.5, 3.0]])
    st = dataclasses.replace(st, W=W0)
    st1, out = ch.step(p, st, obs)

    # barrier of step 1 (option B2): s = 1 - t/T_s = 0.75
    s = 0.75
    rho = 0.75 * s**2.6 + 0.05  # (rho0 - rho_inf) s^nu + rho_inf
    drho = -0.75 * 2.6 / 4.0 * s**1.6
    ddrho = 0.75 * 2.6 * 1.6 / 16.0 * s**0.6
    # k_c1 - q_d_sup = 2.0944 - 0.5 = 1.5944 (> rho: rho branch), 2.0944 - 1.5 = 0.5944 (> rho = 0.4050: rho branch)
    assert rho == pytest.approx(0.404994, abs=1e-6)  # 0.75^2.6 = exp(2.6 ln 0.75) = 0.473325
    k1 = np.array([rho, rho])
    dk1 = np.array([drho, drho])
    z1 = np.array([0.05, -0.1])
    D1 = k1**2 - z1**2
    eta1 = z1 / D1
    g = dk1 / k1 - 10.0  # k1'/k1 - c1
    alpha1 = dq_r + g * z1
    # analytic alpha1' at the first call: q_d'' = 0, d/dt(k1'/k1) = k1''/k1 - (k1'/k1)^2
    dz1 = dq - dq_r
    dalpha1 = (ddrho / rho - (drho / rho) ** 2) * z1 + g * dz1
    np.testing.assert_allclose(out.z1, z1, atol=1e-15)
    np.testing.assert_allclose(out.k1, k1, rtol=1e-14)
    np.testing.assert_allclose(out.alpha1, alpha1, rtol=1e-13)
    np.testing.assert_allclose(out.dalpha1, dalpha1, rtol=1e-12)
    # numbers: alpha1 = [0.05 + g*0.05, 0 - g*0.1]
    assert alpha1[0] == pytest.approx(0.05 + (drho / rho - 10) * 0.05)

    # step 2, asymmetric velocity barrier
    z2 = dq - alpha1
    k2 = np.where(z2 > 0, math.pi / 3 - alpha1, math.pi / 3 + alpha1)
    D2 = k2**2 - z2**2
    eta2 = z2 / D2
    V2 = 0.5 * np.log(k2**2 / D2)
    kappa = math.pi / (0.2 * 4.0) * (V2**0.9 + V2**1.1) / eta2  # option B1 term at step 2
    np.testing.assert_allclose(out.z2, z2, rtol=1e-13)
    np.testing.assert_allclose(out.k2, k2, rtol=1e-13)

    # RBF activations S_j(Z_i) = exp(-||Z_i - c_j||^2 / 1^2), Z_i = [q_i, dq_i, alpha1_i, alpha1'_i]
    S = np.zeros((2, 2))
    for i in range(2):
        Zi = (q[i], dq[i], alpha1[i], dalpha1[i])
        for j, c in enumerate(([0, 0, 0, 0], [1.0, 0.5, 0.0, -1.0])):
            S[i, j] = math.exp(-sum((a - b) ** 2 for a, b in zip(Zi, c)))
    np.testing.assert_allclose(out.S, S, rtol=1e-13)
    assert S[0, 0] == pytest.approx(math.exp(-(0.3**2 + 0.1**2 + alpha1[0] ** 2 + dalpha1[0] ** 2)))

    # the control and the applied (saturated) input
    omega = -26.0 * z2 - kappa - D2 * eta1 - (W0 * S).sum(axis=1) - 0.1 * np.tanh(z2 / 0.01)
    np.testing.assert_allclose(out.omega, omega, rtol=1e-12)
    np.testing.assert_allclose(out.u, np.clip(omega, -50, 50), rtol=1e-12)
    assert out.event and out.monitored  # trigger "off": tau = omega every step
    # weight update, explicit Euler over dt: W + dt Gamma (S eta2 - sigma_W W)
    W1 = W0 + 1e-4 * 100.0 * (S * eta2[:, None] - 0.01 * W0)
    np.testing.assert_allclose(st1.W, W1, rtol=1e-13)
    assert not out.breach


def test_law_by_hand_pst_b1_constant_barriers_and_filter():
    """Option B1 at both steps, kb2 constant, filtered alpha1' (first call: alpha1' = 0)."""
    p = _params2(pst="B1", kb2_mode="constant", k_b2=[1.0, 1.0], alpha_dot="filtered", Gamma=0.0)
    q = np.array([0.3, -0.12])
    dq = np.array([0.1, -0.05])
    q_r = np.array([0.25, -0.1])
    dq_r = np.array([0.05, 0.0])
    obs = Observation(0.5, q, dq, q_r, dq_r)
    st = ch.initial_state(p, obs)
    st1, out = ch.step(p, st, obs)
    k1 = 2 * math.pi / 3 - np.array([0.5, 1.5])  # constant k_b1 = k_c1 - sup|q_d|
    z1 = np.array([0.05, -0.02])
    D1 = k1**2 - z1**2
    eta1 = z1 / D1
    V1 = 0.5 * np.log(k1**2 / D1)
    gpst = math.pi / (0.2 * 4.0)
    alpha1 = dq_r - 10.0 * z1 - gpst * (V1**0.9 + V1**1.1) / eta1
    np.testing.assert_allclose(out.alpha1, alpha1, rtol=1e-13)
    np.testing.assert_allclose(out.dalpha1, 0.0, atol=1e-12)
    z2 = dq - alpha1
    k2 = np.array([1.0, 1.0])
    assert np.all(np.abs(z2) < k2)  # z2 ~ [0.76, -0.33]
    D2 = k2**2 - z2**2
    eta2 = z2 / D2
    V2 = 0.5 * np.log(k2**2 / D2)
    omega = -26.0 * z2 - gpst * (V2**0.9 + V2**1.1) / eta2 - D2 * eta1 - 0.1 * np.tanh(z2 / 0.01)
    np.testing.assert_allclose(out.omega, omega, rtol=1e-12)
    # the filter: a_f(dt) = alpha1 + (a_f(0) - alpha1) e^{-dt/tau_f} = alpha1 (started at alpha1)
    np.testing.assert_allclose(st1.a_f, alpha1, rtol=1e-13)


def test_pst_b2_has_no_kappa_and_roles_switch():
    p = _params2(pst="B2")
    obs = Observation(1.0, np.array([0.3, -0.2]), np.array([0.1, -0.05]), np.array([0.25, -0.1]), np.array([0.05, 0.0]))
    _, out = ch.step(p, ch.initial_state(p, obs), obs)
    z2 = out.z2
    k2 = out.k2
    eta1 = out.z1 / (out.k1**2 - out.z1**2)
    np.testing.assert_allclose(out.omega, -26 * z2 - (k2**2 - z2**2) * eta1 - 0.1 * np.tanh(z2 / 0.01), rtol=1e-12)
    q = _params2(beta_role="learning_rate", sigma_role="sigma_modification", b_w=2.0, beta_alt=0.1)
    assert (q.learning_gain, q.beta_trigger, q.rbf_width, q.leakage) == (0.01, 0.1, 2.0, 1.0)
    r = _params2()
    assert (r.learning_gain, r.beta_trigger, r.rbf_width, r.leakage) == (100.0, 0.01, 1.0, 0.01)


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(h=0.00025), "chen2023.h"),
        (dict(chi=1.0), "chen2023.chi"),
        (dict(nu=1.0), "chen2023.nu"),
        (dict(rho_inf=0.9), "chen2023.rho_inf"),
        (dict(pst="B3"), "chen2023.pst"),
        (dict(beta_role="x"), "chen2023.beta_role"),
        (dict(d=[0.0, 0.1]), "chen2023.d[0]"),
        (dict(q_d_sup=[0.5, 2.5]), "chen2023.q_d_sup[1]"),
        (dict(centres=[[0.0, 0.0]]), "chen2023.centres"),
        (dict(k_max=0), "chen2023.k_max"),
        (dict(c2=-1.0), "chen2023.c2"),
    ],
)
def test_params_refuse_out_of_range(kw, needle):
    with pytest.raises(ParamError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        _params2(**kw)


def test_default_params_are_the_papers_values():
    p = ch.default_params(7, -100, 100, 1e-4, 4.0)
    assert (p.c1, p.c2, p.beta, p.sigma, p.chi, p.nu, p.rho0, p.h, p.T_s) == (10, 26, 0.01, 1, 0.2, 2.6, 0.8, 0.0029, 4.0)
    assert p.k_c1 == pytest.approx(2 * math.pi / 3) and p.k_c2 == pytest.approx(math.pi / 3)
    np.testing.assert_array_equal(p.d, 0.0241)
    assert p.steps_per_check == 29 and p.n_nodes == 81
    assert (p.pst, p.beta_role, p.sigma_role, p.trigger, p.channels) == ("B2+B1", "trigger", "rbf_width", "petc", "any")
    assert "re-implemented" in ch.LABEL


# -- (2), (3) the periodic trigger on a toy plant ---------------------------------------


def _toy_run(p, n_steps=4000, seed=0):
    """Unit-inertia double integrators with a sinusoidal load, driven by the baseline."""
    rng = np.random.default_rng(seed)
    n = p.n
    q = rng.uniform(-0.05, 0.05, n)
    dq = np.zeros(n)
    rows = []
    st = None
    for k in range(n_steps):
        t = k * p.dt
        q_r = 0.1 * np.sin(t * np.arange(1, n + 1))
        dq_r = 0.1 * np.arange(1, n + 1) * np.cos(t * np.arange(1, n + 1))
        obs = Observation(t, q, dq, q_r, dq_r)
        if st is None:
            st = ch.initial_state(p, obs)
        tau_before = st.tau.copy()
        st, out = ch.step(p, st, obs)
        rows.append((k, tau_before, out))
        ddq = out.u - 2.0 * np.sin(3 * t) - 0.5 * dq
        dq = dq + p.dt * ddq
        q = q + p.dt * dq
    return rows


@pytest.mark.parametrize("channels", ["any", "per_joint"])
def test_trigger_invariant_and_hold(channels):
    p = _params2(trigger="petc", channels=channels, h=0.0005, d=[0.05, 0.08], beta=0.05, alpha_dot="filtered")
    spc = p.steps_per_check
    assert spc == 5
    rows = _toy_run(p)
    n_ev = 0
    for k, tau_b, out in rows:
        assert out.monitored == (k % spc == 0)
        if not out.monitored:
            np.testing.assert_array_equal(out.tau, tau_b)  # held between check instants
            assert not out.event and not out.event_joint.any()
            continue
        if k == 0:
            assert out.event_joint.all()
            continue
        viol = np.abs(out.omega - tau_b) >= 0.05 * np.abs(out.omega) + p.d
        if channels == "any":
            assert out.event == bool(viol.any())  # an event exactly when violated for some i
            assert out.event_joint.all() == out.event  # every joint takes omega
        else:
            np.testing.assert_array_equal(out.event_joint, viol)  # joint i updates exactly when its own test fails
        # after the decision, the invariant holds at the check instant for every joint
        after = np.abs(out.omega - out.tau) < 0.05 * np.abs(out.omega) + p.d
        assert after.all()
        np.testing.assert_array_equal(out.tau[out.event_joint], out.omega[out.event_joint])
        np.testing.assert_array_equal(out.tau[~out.event_joint], tau_b[~out.event_joint])
        np.testing.assert_allclose(out.u, np.clip(out.tau, p.u_lo, p.u_hi))
        n_ev += out.event
    assert 5 < n_ev < len(rows) // spc  # the trigger both fires and skips on this run


def test_miet_at_least_h_and_heartbeat():
    p = _params2(trigger="petc", h=0.0005, d=[0.05, 0.08], beta=0.05)
    rows = _toy_run(p)
    ks = np.array([k for k, _, out in rows if out.event])
    gaps = np.diff(ks)
    assert gaps.min() >= p.steps_per_check and np.all(gaps % p.steps_per_check == 0)  # MIET >= h, IETs multiples of h
    # heartbeat: with huge thresholds the only events are the forced ones, every k_max checks
    q = _params2(trigger="petc", h=0.0005, d=[1e3, 1e3], beta=0.5, k_max=4)
    ks = np.array([k for k, _, out in _toy_run(q, 1000) if out.event])
    np.testing.assert_array_equal(np.diff(ks), 4 * 5)


# -- (4) validation with the trigger off on the project's iiwa plant (paper-map §12.3(a)) --------

VAL_DT = 5e-5
"""[s] The continuous design is validated at dt = 5e-5 s. At the project's 1e-4 s
the sampled velocity loop of joint 7 is unstable on its own: its inertia is
M_77 ~ 1e-3 kg m^2, so c2 dt / M_77 = 26 * 1e-4 / 1e-3 = 2.6 > 2 (zero-order hold
of -c2 z2 on an inertia); at 5e-5 it is 1.3 < 2."""


@pytest.fixture(scope="module")
def iiwa_trigger_off():
    from server.engine.plant import MujocoPlant
    from server.engine.simulation import plant_config
    from server.engine.trajectories import sample_reference
    from server.schema import load_preset

    preset = load_preset("iiwa14_paper")
    plant = MujocoPlant(dataclasses.replace(plant_config(preset), dt=VAL_DT))
    n = plant.n
    duration = 4.5
    N = int(round(duration / VAL_DT))
    t = np.arange(N) * VAL_DT
    q_r, dq_r = sample_reference(preset.reference.model_dump(mode="json"), t, xml=plant.xml)
    T = preset.controller.T
    p = ch.default_params(
        n,
        preset.limits.u_lo,
        preset.limits.u_hi,
        VAL_DT,
        T,
        q_d_sup=np.abs(q_r).max(axis=0) + 1e-3,
        trigger="off",
    )
    q0 = q_r[0] + np.broadcast_to(np.asarray(preset.initial.offset, dtype=float), (n,))
    plant.reset(q0, np.zeros(n))
    E = np.zeros((N, n))
    Q = np.zeros((N, n))
    DQ = np.zeros((N, n))
    A1 = np.zeros((N, n))
    breach = 0
    st = None
    for k in range(N):
        q, dq = plant.q, plant.dq
        obs = Observation(t[k], q, dq, q_r[k], dq_r[k])
        if st is None:
            st = ch.initial_state(p, obs)
        st, out = ch.step(p, st, obs)
        E[k] = q - q_r[k]
        Q[k] = q
        DQ[k] = dq
        A1[k] = out.alpha1
        breach += out.breach
        plant.step(out.u)
    return dict(t=t, E=E, Q=Q, DQ=DQ, A1=A1, breach=breach, p=p, T=T)


def test_trigger_off_validation_iiwa(iiwa_trigger_off):
    r = iiwa_trigger_off
    p, t, E = r["p"], r["t"], r["E"]
    assert np.all(np.isfinite(E)) and np.all(np.isfinite(r["DQ"]))
    assert r["breach"] == 0  # no BLF ever reached its barrier
    # state constraints throughout
    assert np.abs(r["Q"]).max() < p.k_c1
    assert np.abs(r["DQ"]).max() < p.k_c2
    # by construction of option B2 the error stays inside the shrinking barrier rho(t); at T_s
    # it is inside rho_inf = 0.05 rad; the band asserted from T_s on is 0.01 rad (0.57 deg)
    after = t >= r["T"]
    assert np.abs(E[after]).max() < 0.01
    rmse_deg = np.degrees(np.sqrt(np.mean(E[after] ** 2, axis=0)))
    assert rmse_deg.max() < 0.5
    # feasibility condition sup|alpha1| < k_c2 (paper-map §9.1(a)): it holds from t = 1 s on; in the
    # gravity transient of joint 2 (t ~ 0.33 s, z1 ~ 0.12 rad) |alpha1_2| reaches ~1.3 rad/s > k_c2,
    # and only the asymmetric velocity barrier (kb2_mode "asymmetric") keeps |dq| < k_c2 there
    late = t >= 1.0
    assert np.abs(r["A1"][late]).max() < p.k_c2
    early_sup = np.abs(r["A1"][~late]).max(axis=0)
    assert early_sup[1] > p.k_c2 and np.all(np.delete(early_sup, 1) < p.k_c2)
