"""controller.theory: each formula against hand arithmetic, the properties the
bounds must have, and the composition in ``bounds`` (issue 4, item 7)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

import controller as c
from controller import theory as th
from controller.tbg import tbg

SQ2 = math.sqrt(2.0)
SQ7 = math.sqrt(7.0)

# placeholder model constants (not a robot's estimate)
CONST = dict(m_lo=0.03, m_hi=5.93, c_bar=10.0, g_bar=83.7, f_bar=0.5)


def small_params(
    *, K=(2.0, 6.0), rho=2.0, omega=4.0, gamma1=2.0, gamma2=0.5, T=4.0, h=0.002, alpha=0.5, beta0=0.25, u=(3.0, 4.0)
):
    n = len(K)
    return c.PetcParams(
        law=c.LawParams(K=list(K), rho=rho, omega=omega, gamma1=gamma1, gamma2=gamma2, T=T),
        trigger=c.TriggerParams(mode="petc", h=h, alpha=alpha, beta0=beta0),
        limits=c.Limits(
            q_lo=[-1.0] * n, q_hi=[2.0] * n, dq_lo=[-0.6, -0.8], dq_hi=[0.5, 0.8], u_lo=[-u[0], -1.0], u_hi=[2.0, u[1]]
        ),
        dt=0.001,
    )


@pytest.fixture(scope="module")
def iiwa():
    from server.schema import load_preset

    return load_preset("iiwa14_paper").to_params()


# -- eps_bar (thm:petc_stab, p = 2 reading) ---------------------------------------------


@pytest.mark.parametrize(
    "K_min, K_max, omega, expected",
    [
        # iiwa: 25/128 = 0.1953125; 25 (8000/128 + 1) = 25 * 63.5 = 1587.5
        (128.0, 8000.0, 25.0, math.sqrt(0.1953125**2 + 1587.5**2)),
        # FR3: 5/64 = 0.078125; 5 (340/64 + 1) = 5 * 6.3125 = 31.5625
        (64.0, 340.0, 5.0, math.sqrt(0.078125**2 + 31.5625**2)),
        # 1/1 = 1; 1 (1 + 1) = 2 -> sqrt(1 + 4)
        (1.0, 1.0, 1.0, math.sqrt(5.0)),
        # 2/4 = 0.5; 2 (8/4 + 1) = 6 -> sqrt(0.25 + 36)
        (4.0, 8.0, 2.0, math.sqrt(36.25)),
    ],
)
def test_eps_bar_by_hand(K_min, K_max, omega, expected):
    assert th.eps_bar(K_min, K_max, omega) == pytest.approx(expected, rel=1e-14)


def test_eps_bar_iiwa_value():
    # sqrt(0.03814697265625 + 2520156.25) = 1587.50001201...
    assert th.eps_bar(128, 8000, 25) == pytest.approx(1587.5000120148, rel=1e-12)


def test_eps_bar_grows_with_omega_and_K_ratio():
    om = [0.5, 1.0, 5.0, 25.0, 100.0]
    vals = [th.eps_bar(128, 8000, w) for w in om]
    assert all(b > a for a, b in zip(vals, vals[1:]))
    assert th.eps_bar(128, 9000, 25) > th.eps_bar(128, 8000, 25)
    assert th.eps_bar(256, 8000, 25) < th.eps_bar(128, 8000, 25)


@pytest.mark.parametrize("bad", [dict(K_min=0.0), dict(omega=-1.0), dict(K_max=math.nan)])
def test_eps_bar_rejects_nonpositive(bad):
    kw = dict(K_min=1.0, K_max=2.0, omega=3.0) | bad
    with pytest.raises(ValueError):
        th.eps_bar(**kw)


# -- kappa (eq "bound on u") -------------------------------------------------------------


@pytest.mark.parametrize("u_bar, T, expected", [(100.0, 4.0, 104.0), (100 * SQ7, 4.0, 264.5751311064591 + 4.0), (6.0, 0.5, 6.5)])
def test_kappa_paper_shortcut(u_bar, T, expected):
    assert th.kappa(u_bar, T) == pytest.approx(expected, rel=1e-14)


def test_kappa_tight_is_below_the_shortcut():
    # 0.0029 * 100 + 0.0241 * 4 = 0.29 + 0.0964 = 0.3864
    assert th.kappa_tight(0.0029, 0.0241, 100.0, 4.0) == pytest.approx(0.3864, rel=1e-12)
    for alpha in (0.01, 0.5, 0.99):
        for beta0 in (0.01, 0.99):
            assert th.kappa_tight(alpha, beta0, 100.0, 4.0) < th.kappa(100.0, 4.0)


# -- norms of the limit boxes -------------------------------------------------------------


def test_box_norms_small():
    p = small_params()
    # u: max(|-3|, 2) = 3, max(|-1|, 4) = 4 -> 5
    assert th.u_bar_from_limits(p.limits) == pytest.approx(5.0)
    # dq: max(0.6, 0.5) = 0.6, max(0.8, 0.8) = 0.8 -> 1.0
    assert th.nu_bar_from_limits(p.limits) == pytest.approx(1.0)
    # e0: q_hi - q_lo = 3 on both -> 3 sqrt2; de0: 1.1 and 1.6 -> sqrt(1.21 + 2.56)
    e0, de0 = th.initial_error_bounds(p.limits)
    assert e0 == pytest.approx(3 * SQ2)
    assert de0 == pytest.approx(math.sqrt(3.77))
    # ||(3, 4, 12)|| = 13
    assert th.d_bar_from([3.0, -4.0, 12.0]) == pytest.approx(13.0)


def test_box_norms_iiwa(iiwa):
    assert th.u_bar_from_limits(iiwa.limits) == pytest.approx(100 * SQ7)
    assert th.nu_bar_from_limits(iiwa.limits) == pytest.approx(math.pi / 3 * SQ7)


# -- TBG peaks and e_r bars -------------------------------------------------------------


@pytest.mark.parametrize("T", [0.5, 2.0, 4.0])
def test_tbg_peaks_closed_form(T):
    pk = th.tbg_peaks(T)
    s = (16 - math.sqrt(76)) / 30
    assert pk.dp1 == pytest.approx(30 / 16 / T, rel=1e-12)  # 30 s^2 (1-s)^2 at s = 1/2
    assert pk.dp2 == pytest.approx(1.0, rel=1e-12)  # at s = 0
    assert pk.ddp1 == pytest.approx(10 / math.sqrt(3) / T**2, rel=1e-12)
    assert pk.ddp2 == pytest.approx(12 * (5 * s**3 - 8 * s**2 + 3 * s) / T, rel=1e-12)
    assert pk.ddp2 * T == pytest.approx(3.94023, abs=1e-5)


@pytest.mark.parametrize("T", [0.5, 4.0])
def test_tbg_peaks_against_dense_sampling(T):
    t = np.linspace(0.0, 1.2 * T, 60001)
    g = np.abs(np.array([tbg(x, T) for x in t]))
    pk = th.tbg_peaks(T)
    for got, col in ((pk.dp1, 1), (pk.dp2, 4), (pk.ddp1, 2), (pk.ddp2, 5)):
        assert g[:, col].max() <= got * (1 + 1e-12)
        assert g[:, col].max() == pytest.approx(got, rel=1e-6)


def test_e_r_bars_by_hand_and_as_bounds():
    # T = 2: max|p1'| = 0.9375, max|p2'| = 1, max|p1''| = 10/(4 sqrt3), max|p2''| = 3.94023/2
    e1, e2 = th.e_r_bars(2.0, 3.0, 2.0)
    assert e1 == pytest.approx(0.9375 * 2 + 1.0 * 3, rel=1e-12)
    assert e2 == pytest.approx(10 / (4 * math.sqrt(3)) * 2 + th.tbg_peaks(2.0).ddp2 * 3, rel=1e-12)
    rng = np.random.default_rng(1)
    T = 2.0
    ts = np.linspace(0, T, 4001)
    for _ in range(20):
        e0, de0 = rng.normal(size=7), rng.normal(size=7)
        b1, b2 = th.e_r_bars(np.linalg.norm(e0), np.linalg.norm(de0), T)
        g = [tbg(t, T) for t in ts]
        m1 = max(np.linalg.norm(x.dp1 * e0 + x.dp2 * de0) for x in g)
        m2 = max(np.linalg.norm(x.ddp1 * e0 + x.ddp2 * de0) for x in g)
        assert m1 <= b1 * (1 + 1e-12) and m2 <= b2 * (1 + 1e-12)


# -- delta_bar (eq "bound on uncer") ---------------------------------------------------


@pytest.mark.parametrize(
    "kw, terms, expected",
    [
        # w = 1 + 0.5 = 1.5
        # d1 = 2 (2 + 1) + 3 * 1.5^2 + 0.5 * 1.5 + 5 + 0.1 = 6 + 6.75 + 0.75 + 5.1 = 18.6
        # d2 = 3 * 1.5 * 10 = 45;  d3 = 2 * 10 + 3 * 1.5 + 0.5 = 25;  d0 = 3 * 10 = 30
        (dict(K_max=10.0), (30.0, 18.6, 45.0, 25.0), 45.0),
        # K_max = 1: d1 = 18.6; d2 = 4.5; d3 = 2 + 4.5 + 0.5 = 7; d0 = 3
        (dict(K_max=1.0), (3.0, 18.6, 4.5, 7.0), 18.6),
        # c_bar = 0, K_max = 10: d1 = 6 + 0 + 0.75 + 5.1 = 11.85; d2 = 0; d3 = 20.5; d0 = 0
        (dict(K_max=10.0, c_bar=0.0), (0.0, 11.85, 0.0, 20.5), 20.5),
    ],
)
def test_delta_by_hand(kw, terms, expected):
    args = (
        dict(
            m_hi=2.0,
            c_bar=3.0,
            g_bar=5.0,
            f_bar=0.5,
            d_bar=0.1,
            K_max=10.0,
            dq_r_max=1.0,
            ddq_r_max=2.0,
            e_r1_bar=0.5,
            e_r2_bar=1.0,
        )
        | kw
    )
    assert th.delta_terms(**args) == pytest.approx(terms, rel=1e-12)
    assert th.delta_bar(**args) == pytest.approx(expected, rel=1e-12)


def _spd(rng, n, lo, hi):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return Q @ np.diag(rng.uniform(lo, hi, n)) @ Q.T


def _scaled(rng, shape, norm):
    X = rng.normal(size=shape)
    return X * (norm / (np.linalg.norm(X, 2) if X.ndim == 2 else np.linalg.norm(X)))


def test_delta_bar_times_upsilon_bounds_the_lumped_uncertainty():
    """||delta|| <= delta_bar Upsilon for delta = C (xi - dq) + M (-ddq_r - dde_r + K deps) - G - F - d,
    with every model term at its bound (Properties prope2-prope3) and random errors."""
    rng = np.random.default_rng(7)
    n = 7
    m_lo, m_hi, c_bar, g_bar, f_bar, d_bar = 0.5, 3.0, 2.0, 40.0, 0.7, 0.3
    dq_r_max, ddq_r_max, e_r1, e_r2 = 0.4, 0.9, 0.6, 1.1
    worst = 0.0
    for _ in range(400):
        K = rng.uniform(1.0, 50.0, n)
        db = th.delta_bar(m_hi, c_bar, g_bar, f_bar, d_bar, K.max(), dq_r_max, ddq_r_max, e_r1, e_r2)
        scale = 10.0 ** rng.uniform(-3, 1)
        eps, deps = rng.normal(size=n) * scale, rng.normal(size=n) * scale * 10
        dq_r, de_r = _scaled(rng, n, dq_r_max), _scaled(rng, n, e_r1)
        ddq_r, dde_r = _scaled(rng, n, ddq_r_max), _scaled(rng, n, e_r2)
        dq = dq_r + de_r + deps
        xi = deps + K * eps
        M = _spd(rng, n, m_lo, m_hi)
        C = _scaled(rng, (n, n), c_bar * np.linalg.norm(dq))
        G, F, d = _scaled(rng, n, g_bar), _scaled(rng, n, f_bar * np.linalg.norm(dq)), _scaled(rng, n, d_bar)
        delta = C @ (xi - dq) + M @ (-ddq_r - dde_r + K * deps) - G - F - d
        ne, nd = np.linalg.norm(eps), np.linalg.norm(deps)
        ups = 4 * max(1.0, ne, nd, ne * nd)
        worst = max(worst, np.linalg.norm(delta) / (db * ups))
    assert worst <= 1.0
    assert worst > 0.05  # the check is not vacuous


# -- a (Remark rm2) ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "delta_bar, kappa, r, rho, gamma2, expected",
    [
        # x = 1 + 4/4 = 2, r rho = 1: max(2/3, 0.4/1.4) = 2/3
        (1.0, 4.0, 0.5, 2.0, 0.4, 2.0 / 3.0),
        # x = 0 + 0.4/4 = 0.1: max(0.1/1.1, 0.4/1.4) = 0.4/1.4
        (0.0, 0.4, 0.5, 2.0, 0.4, 0.4 / 1.4),
        # r = 0: both terms 1
        (1.0, 4.0, 0.0, 2.0, 0.4, 1.0),
        # x = 10 + 26 = 36, r rho = 12.5 * 0.8 = 10: 36/46
        (10.0, 104.0, 0.8, 12.5, 0.4, 36.0 / 46.0),
    ],
)
def test_a_by_hand(delta_bar, kappa, r, rho, gamma2, expected):
    assert th.a_bound(delta_bar, kappa, r, rho, gamma2) == pytest.approx(expected, rel=1e-14)


def test_a_monotone_and_range():
    base = dict(delta_bar=3.0, kappa=10.0, r=0.5, rho=12.5, gamma2=0.4)
    a0 = th.a_bound(**base)
    assert 0 < a0 < 1
    assert th.a_bound(**(base | dict(delta_bar=30.0))) > a0
    assert th.a_bound(**(base | dict(r=0.9))) < a0
    assert th.a_bound(**(base | dict(rho=50.0))) < a0
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError):
            th.a_bound(**(base | dict(r=bad)))


# -- l_1 .. l_M, nu (thm:petc_miet), h* (thm:petc_upper_bound_h) ---------------------------


def test_l_1_by_hand():
    # 2 * (10 + 3 * 0.5 * 4 + 7) = 2 * (10 + 6 + 7) = 46
    assert th.l_1(2.0, 10.0, 3.0, 0.5, 4.0, 7.0) == pytest.approx(46.0)
    # 1/0.03 * (264.575 + 10 * 2.7706 * 25 + 1000)
    assert th.l_1(1 / 0.03, 100 * SQ7, 10.0, math.pi / 3 * SQ7, 25.0, 1000.0) == pytest.approx(
        (100 * SQ7 + 250 * math.pi / 3 * SQ7 + 1000) / 0.03, rel=1e-12
    )


@pytest.mark.parametrize("rho, l1, a_0, expected", [(2.0, 46.0, 0.5, 368.0), (12.5, 1.0, 0.0, 12.5), (1.0, 9.0, 0.7, 100.0)])
def test_l_2_by_hand(rho, l1, a_0, expected):
    # 2 * 46 / 0.25 = 368;  12.5 / 1;  9 / 0.09 = 100
    assert th.l_2(rho, l1, a_0) == pytest.approx(expected, rel=1e-12)


def test_l_2_infinite_at_the_barrier():
    assert math.isinf(th.l_2(1.0, 1.0, 1.0)) and math.isinf(th.l_2(1.0, 1.0, 1.2))


@pytest.mark.parametrize("g1, g2, omega, expected", [(2.0, 0.5, 4.0, 8 + 4 * SQ2), (1.0, 0.4, 25.0, 25 + 10 * SQ2)])
def test_l_3_by_hand(g1, g2, omega, expected):
    # 2*4 + 2*0.5*sqrt2*4 = 8 + 4 sqrt2;  25 + 0.4*sqrt2*25 = 25 + 10 sqrt2
    assert th.l_3(g1, g2, omega) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize(
    "omega, l1, K_min, K_max, expected",
    [
        # 4*46/2 = 92; k = 3: 16 * 4 * 7 = 448 -> 540
        (4.0, 46.0, 2.0, 6.0, 540.0),
        # 25*100/128 = 19.53125; k = 62.5: 625 * 63.5 * 126 = 5000625 -> 5000644.53125
        (25.0, 100.0, 128.0, 8000.0, 5000644.53125),
    ],
)
def test_l_4_by_hand(omega, l1, K_min, K_max, expected):
    assert th.l_4(omega, l1, K_min, K_max) == pytest.approx(expected, rel=1e-14)


def test_l_M_by_hand():
    # 368 (4 + 4 sqrt2) + 2/(1-0.5) (4*540 + sqrt2 (8 + 4 sqrt2))
    # = 1472 + 1472 sqrt2 + 4 (2160 + 8 sqrt2 + 8) = 10144 + 1504 sqrt2
    got = th.l_M(368.0, 8 + 4 * SQ2, 540.0, 2.0, 0.5, 4.0)
    assert got == pytest.approx(10144 + 1504 * SQ2, rel=1e-14)
    assert math.isinf(th.l_M(368.0, 1.0, 1.0, 2.0, 1.0, 4.0))
    assert math.isinf(th.l_M(math.inf, 1.0, 1.0, 2.0, 0.5, 4.0))


@pytest.mark.parametrize(
    "alpha, u_bar, beta0, T, lM, expected",
    [
        (0.5, 10.0, 0.25, 4.0, 12.0, 0.5),  # (5 + 1)/12
        (0.0029, 100.0, 0.0241, 4.0, 1e3, 0.3864e-3),  # (0.29 + 0.0964)/1000
    ],
)
def test_nu_by_hand(alpha, u_bar, beta0, T, lM, expected):
    assert th.nu(alpha, u_bar, beta0, T, lM) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "a, omega, l1, expected", [(0.5, 4.0, 46.0, 2.0 / 46.0), (0.0, 25.0, 1e4, 2.5e-3), (0.9, 5.0, 10.0, 0.05)]
)
def test_h_star_by_hand(a, omega, l1, expected):
    # 0.5*4/46;  25/1e4;  0.1*5/10
    assert th.h_star(a, omega, l1) == pytest.approx(expected, rel=1e-12)


def test_h_star_decreases_as_l_1_grows():
    vals = [th.h_star(0.6, 25.0, l1) for l1 in (1.0, 10.0, 1e3, 1e6)]
    assert all(b < a for a, b in zip(vals, vals[1:]))
    vals = [th.h_star(a, 25.0, 100.0) for a in (0.0, 0.3, 0.9, 0.999)]
    assert all(b < a for a, b in zip(vals, vals[1:]))
    assert th.h_star(1.0, 25.0, 100.0) <= 0


def test_nu_grows_with_alpha_and_beta0():
    vals = [th.nu(al, 100.0, 0.02, 4.0, 50.0) for al in (0.001, 0.01, 0.5)]
    assert all(b > a for a, b in zip(vals, vals[1:]))
    vals = [th.nu(0.01, 100.0, b0, 4.0, 50.0) for b0 in (0.001, 0.02, 0.9)]
    assert all(b > a for a, b in zip(vals, vals[1:]))


# -- ModelConstants ------------------------------------------------------------------------


@dataclass(frozen=True)
class PinConstants:  # what the pinocchio side might pass
    m_lo: float
    m_hi: float
    l_lo: float
    l_bar: float
    c_bar: float
    g_bar: float
    f_bar: float
    samples: int = 0


def test_model_constants_coerce():
    mc = th.ModelConstants.coerce(CONST)
    assert mc.l_bar == pytest.approx(1 / 0.03) and mc.l_lo == pytest.approx(1 / 5.93)
    other = th.ModelConstants.coerce(PinConstants(0.03, 5.93, 0.2, 40.0, 10.0, 83.7, 0.5, samples=100))
    assert other.l_bar == 40.0 and other.l_lo == 0.2 and other.g_bar == 83.7
    assert th.ModelConstants.coerce(other) is other
    with pytest.raises(ValueError, match="g_bar"):
        th.ModelConstants.coerce({k: v for k, v in CONST.items() if k != "g_bar"})
    with pytest.raises(ValueError):
        th.ModelConstants(m_lo=6.0, m_hi=5.0)
    with pytest.raises(ValueError):
        th.ModelConstants(m_lo=0.0, m_hi=5.0)


# -- bounds: the composition ------------------------------------------------------------


def by_hand(p, const, *, d_bar, dq_r_max, ddq_r_max, r, a_0, e0_norm, de0_norm, u_bar, nu_bar):
    law, trig = p.law, p.trigger
    Kmin, Kmax = float(min(law.K)), float(max(law.K))
    l_bar = const.get("l_bar", 1 / const["m_lo"])
    e1, e2 = th.e_r_bars(e0_norm, de0_norm, law.T)
    db = th.delta_bar(const["m_hi"], const["c_bar"], const["g_bar"], const["f_bar"], d_bar, Kmax, dq_r_max, ddq_r_max, e1, e2)
    kap = th.kappa(u_bar, law.T)
    a = th.a_bound(db, kap, r, law.rho, law.gamma2)
    L1 = th.l_1(l_bar, u_bar, const["c_bar"], nu_bar, law.omega, db)
    L2 = th.l_2(law.rho, L1, a_0)
    L3 = th.l_3(law.gamma1, law.gamma2, law.omega)
    L4 = th.l_4(law.omega, L1, Kmin, Kmax)
    LM = th.l_M(L2, L3, L4, law.rho, a, law.omega)
    return dict(
        eps_bar=th.eps_bar(Kmin, Kmax, law.omega),
        delta_bar=db,
        kappa=kap,
        a=a,
        l_1=L1,
        l_2=L2,
        l_3=L3,
        l_4=L4,
        l_M=LM,
        nu=th.nu(trig.alpha, u_bar, trig.beta0, law.T, LM),
        h_star=th.h_star(a, law.omega, L1),
        e_r1_bar=e1,
        e_r2_bar=e2,
    )


@pytest.mark.parametrize("run_e0", [False, True])
def test_bounds_equals_composition_iiwa14_paper(iiwa, run_e0):
    d_bar = th.d_bar_from([0.02, 0.1, 0.1, 0.1, 0.02, 0.02, 0.002])
    kw = dict(d_bar=d_bar, dq_r_max=0.19, ddq_r_max=0.21, r=0.5, a_0=0.7)
    extra = dict(e0_norm=0.05 * SQ7, de0_norm=0.0) if run_e0 else {}
    b = th.bounds(iiwa, CONST, **kw, **extra)
    e0 = extra.get("e0_norm", 4 * math.pi / 3 * SQ7)
    de0 = extra.get("de0_norm", 2 * math.pi / 3 * SQ7)
    want = by_hand(iiwa, CONST, **kw, e0_norm=e0, de0_norm=de0, u_bar=100 * SQ7, nu_bar=math.pi / 3 * SQ7)
    for k, v in want.items():
        assert getattr(b, k) == pytest.approx(v, rel=1e-12), k
    assert (b.K_min, b.K_max) == (128.0, 8000.0)
    assert b.u_bar == pytest.approx(100 * SQ7) and b.nu_bar == pytest.approx(math.pi / 3 * SQ7)
    assert b.e0_norm == pytest.approx(e0) and b.de0_norm == pytest.approx(de0)
    assert b.xi_bound == pytest.approx(b.a * 25.0)
    assert b.Pi_bound == pytest.approx(12.5 * b.a / (1 - b.a))
    assert b.h == pytest.approx(0.0002) and b.h_below_h_star is (0.0002 < b.h_star)
    assert not b.a_ge_1
    # the paper's parameters with these constants: bounds far below h (expected: very conservative)
    assert 0 < b.h_star < b.h and 0 < b.nu < b.h
    joined = " ".join(b.notes)
    for word in ("u_bar", "nu_bar", "kappa", "r = 0.5", "a_0 = 0.7", "e_r2_bar", "K deps"):
        assert word in joined, word


def test_bounds_small_case_hand_numbers():
    """A full chain on numbers small enough to follow by hand."""
    p = small_params()
    const = dict(m_lo=0.5, m_hi=2.0, c_bar=1.0, g_bar=3.0, f_bar=0.5)
    b = th.bounds(p, const, d_bar=0.5, dq_r_max=0.5, ddq_r_max=1.0, r=1.0, a_0=0.5, e0_norm=0.0, de0_norm=0.0)
    # e_r = 0 -> w = 0.5: d1 = 2*1 + 0.25 + 0.25 + 3 + 0.5 = 6; d2 = 0.5*6 = 3; d3 = 12 + 0.5 + 0.5 = 13; d0 = 6
    assert b.delta_terms == pytest.approx((6.0, 6.0, 3.0, 13.0))
    assert b.delta_bar == pytest.approx(13.0)
    # u_bar = 5, kappa = 5 + 4 = 9; x = 13 + 2.25 = 15.25; r rho = 2: a = max(15.25/17.25, 0.5/2.5)
    assert b.kappa == pytest.approx(9.0)
    assert b.a == pytest.approx(15.25 / 17.25)
    # l_1 = 2 (5 + 1*1*4 + 13) = 44; h* = (2/17.25) * 4 / 44
    assert b.l_1 == pytest.approx(44.0)
    assert b.h_star == pytest.approx((2 / 17.25) * 4 / 44)
    # l_2 = 2*44/0.25 = 352; l_3 = 8 + 4 sqrt2; l_4 = 4*44/2 + 16*4*7 = 88 + 448 = 536
    assert b.l_2 == pytest.approx(352.0)
    assert b.l_4 == pytest.approx(536.0)
    # l_M = 352 (4 + 4 sqrt2) + 2/(2/17.25) (4*536 + sqrt2 (8 + 4 sqrt2))
    lM = 352 * (4 + 4 * SQ2) + 17.25 * (2144 + SQ2 * (8 + 4 * SQ2))
    assert b.l_M == pytest.approx(lM, rel=1e-12)
    # nu = (0.5*5 + 0.25*4)/l_M = 3.5/l_M
    assert b.nu == pytest.approx(3.5 / lM, rel=1e-12)
    # eps_bar: 4/2 = 2; 4 (3 + 1) = 16 -> sqrt(260)
    assert b.eps_bar == pytest.approx(math.sqrt(260.0))


def test_bounds_a_ge_1_gives_no_h_star():
    p = small_params()
    b = th.bounds(p, CONST, d_bar=0.1, dq_r_max=0.1, ddq_r_max=0.1, r=0.0, a_0=0.3)
    assert b.a_ge_1 and b.a == 1.0
    assert b.h_star is None and b.nu is None and b.l_M is None and b.Pi_bound is None and b.h_below_h_star is None
    assert any(">= 1" in n and "no bound" in n for n in b.notes)
    ok = th.bounds(p, CONST, d_bar=0.1, dq_r_max=0.1, ddq_r_max=0.1, r=0.5, a_0=0.3)
    assert not ok.a_ge_1 and ok.h_star is not None and ok.h_star > 0 and ok.nu is not None


def test_bounds_a_0_at_barrier_gives_no_nu_but_h_star():
    p = small_params()
    b = th.bounds(p, CONST, d_bar=0.1, dq_r_max=0.1, ddq_r_max=0.1, r=0.5, a_0=1.1)
    assert math.isinf(b.l_2) and b.l_M is None and b.nu is None
    assert b.h_star is not None and b.h_star > 0
    assert any("a_0 = 1.1 >= 1" in n for n in b.notes)
    assert any("exceeds a" in n for n in b.notes)


def test_bounds_nu_grows_with_alpha_and_beta0(iiwa):
    kw = dict(d_bar=0.18, dq_r_max=0.19, ddq_r_max=0.21, r=0.5, a_0=0.7)

    def nu_for(alpha, beta0):
        trig = dataclasses.replace(iiwa.trigger, alpha=alpha, beta0=beta0)
        return th.bounds(dataclasses.replace(iiwa, trigger=trig), CONST, **kw).nu

    assert nu_for(0.0029, 0.0241) < nu_for(0.01, 0.0241) < nu_for(0.1, 0.0241)
    assert nu_for(0.0029, 0.0241) < nu_for(0.0029, 0.1) < nu_for(0.0029, 0.5)


def test_bounds_h_star_decreases_with_model_constants(iiwa):
    kw = dict(d_bar=0.18, dq_r_max=0.19, ddq_r_max=0.21, r=0.5, a_0=0.7, e0_norm=0.13, de0_norm=0.0)
    hs = [th.bounds(iiwa, CONST | dict(c_bar=cb), **kw).h_star for cb in (0.1, 1.0, 10.0)]
    assert hs[0] > hs[1] > hs[2] > 0
    # a smaller m_lo (larger l_bar) grows l_1 and shrinks h*
    assert th.bounds(iiwa, CONST | dict(m_lo=0.01), **kw).h_star < th.bounds(iiwa, CONST, **kw).h_star


def test_bounds_explicit_norms_override_limits():
    p = small_params()
    b = th.bounds(
        p, CONST, u_bar=7.0, nu_bar=2.0, d_bar=0.1, dq_r_max=0.1, ddq_r_max=0.1, r=0.5, a_0=0.3, e0_norm=0.0, de0_norm=0.0
    )
    assert b.u_bar == 7.0 and b.nu_bar == 2.0 and b.kappa == pytest.approx(11.0)
    assert b.e_r1_bar == 0.0 and b.e_r2_bar == 0.0
    with pytest.raises(ValueError):
        th.bounds(p, CONST, d_bar=-1.0, dq_r_max=0.1, ddq_r_max=0.1, r=0.5, a_0=0.3)
