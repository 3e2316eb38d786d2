"""The PETC code path against the linear example of Heemels, Donkers, Teel (2013),
paper-map §11.1 (issue 5, item 6).

Plant and controller of the example::

    dx/dt = A_p x + B_p u + E w,   u = K x_hat (zero-order hold),
    A_p = [[0, 1], [-2, 3]],  B_p = [0; 1],  E = [1; 0],  K = [1, -4],
    h = 0.05 s,  sigma = 0.1,  x0 = [1, -1],  P = [[1, 0.25], [0.25, 1]],  rho = 0.01.

At each monitoring instant l h the trigger decides whether x_hat <- x(l h).
The decision goes through the project's trigger, ``controller.trigger.is_event``
(eq:petc_mechanism) with ``TriggerParams(mode="petc", h=0.05, alpha=sigma,
beta0=1e-6)`` and prescribed time T = h:

* beta(t) = beta0 (T - t) is nonzero only for t < T = h. The only monitoring
  instant in [0, h) is t = 0, which is an event anyway (t_0 = 0, ``first``), so
  beta never enters a decision and the rule is purely relative. Any T <= h does
  this; T = h is the largest such T. beta0 must lie in (0, 1) (the schema), and
  its value is then irrelevant; ``test_beta_never_enters_a_decision`` checks both.
* The transmitted signal is the state: the trigger's ``u_c`` is x(l h) and
  its held ``u`` is x_hat.

Two conventions are simulated:

* ``project``: ``is_event(trig, T, t, u_c=x, u=x_hat)``, i.e.
  ||x_hat - x|| >= sigma ||x_hat|| (relative to the *held* value). As a
  quadratic form in xi = [x; x_hat] this is xi^T Q_P xi >= 0 with
  Q_P = [[I, -I], [-I, (1 - sigma^2) I]]. That is the mirror image of the form
  in paper-map §11.1, which lists neither it nor any other relative-to-held form.
* ``heemels``: ||x_hat - x|| > sigma ||x|| (relative to the *current* state),
  i.e. xi^T Q_H xi > 0 with Q_H = [[(1 - sigma^2) I, -I], [-I, I]], the
  (1 - sigma^2) form of paper-map §11.1 (basboot/WIS-sim). ETCetera's
  (1 - sigma) form is this rule with sigma replaced by sqrt(sigma). The project's
  code expresses it when ``u_c`` and ``u`` are swapped
  (``is_event(trig, T, t, u_c=x_hat, u=x)``: >= instead of >). The simulation
  uses that call and checks at every instant that it agrees with the strict
  rule (no ties occur).

Integration between instants is exact: the augmented system
d/dt [x; u; w] = [[A_p, B_p, E], [0, 0, 0], [0, 0, 0]] [x; u; w] (u, w held)
is discretised with a matrix exponential computed here in numpy (Taylor series
with scaling and squaring; scipy is not in the venv). The exponential is
checked against the eigen-decomposition of A_p and against a fine RK4.

Measured (w = 0, x0 = [1, -1], 20 s = 401 monitoring instants, t = 0 included):

=========================  ============  ===========  ==========  ==========
run                        transmissions  ||x(10 s)||  ||x(20 s)||  max V ratio
=========================  ============  ===========  ==========  ==========
time-triggered (every h)   401            4.2e-3       --           --
PETC sigma 0.1, project    168 (42 %)     1.7e-3       2.0e-6       0.978
PETC sigma 0.1, heemels    173 (43 %)     1.9e-3       2.3e-6       0.978
PETC sigma 0.9, project    38             1.2e-7       1.4e-12      2.42
PETC sigma 0.9, heemels    30             5.7e-5       1.6e-9       1.30
=========================  ============  ===========  ==========  ==========

(max V ratio: the largest V(x((l+1)h)) / V(x(lh)) over 36 initial directions;
below e^{-2 rho h} = 0.9990 means V = x^T P x decays at every instant at least at
the rate rho.) At sigma = 0.9 the loop still converges from x0 (and from every
direction tried), with fewer transmissions, but V = x^T P x no longer decreases
at every instant, the trajectory leaves the periodic one (max deviation 1.0 /
0.40 vs 0.07 / 0.06) and the worst transient peak over directions grows. At
sigma = 0.99 the heemels rule diverges from some initial directions; the
project rule, which the schema caps at alpha < 1, still converged from all 36.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from controller.params import ParamError, TriggerParams
from controller.trigger import beta, is_event, threshold

A_P = np.array([[0.0, 1.0], [-2.0, 3.0]])
B_P = np.array([[0.0], [1.0]])
E = np.array([[1.0], [0.0]])
K = np.array([[1.0, -4.0]])
H = 0.05
SIGMA = 0.1
X0 = (1.0, -1.0)
P = np.array([[1.0, 0.25], [0.25, 1.0]])
RHO = 0.01
T_PRESCRIBED = H  # beta(t) = 0 from the first check after t = 0 on (see the module docstring)
BETA0 = 1e-6
N10 = int(round(10.0 / H))  # 200 steps = 10 s
N20 = int(round(20.0 / H))  # 400 steps = 20 s
DIRECTIONS = tuple((math.cos(th), math.sin(th)) for th in np.linspace(0.0, math.pi, 37)[:-1])  # every 5 deg


def expm(M: np.ndarray, order: int = 20) -> np.ndarray:
    """exp(M): Taylor series of M / 2^s (||M / 2^s||_1 <= 1/2), then s squarings.

    With ||X|| <= 1/2 the truncation error of order 20 is below 0.5^21 / 21! ~ 1e-26.
    """
    M = np.asarray(M, dtype=float)
    nrm = np.linalg.norm(M, 1)
    s = max(0, int(math.ceil(math.log2(nrm / 0.5)))) if nrm > 0 else 0
    X = M / 2.0**s
    R = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, order + 1):
        term = term @ X / k
        R = R + term
    for _ in range(s):
        R = R @ R
    return R


def discretise(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, Bd, Ed) of x((l+1)h) = Ad x(lh) + Bd u + Ed w, u and w held over [lh, (l+1)h)."""
    M = np.zeros((4, 4))
    M[:2, :2] = A_P
    M[:2, 2:3] = B_P
    M[:2, 3:4] = E
    Phi = expm(M * h)
    return Phi[:2, :2], Phi[:2, 2:3], Phi[:2, 3:4]


AD, BD, ED = discretise(H)


def trig_params(sigma: float, mode: str = "petc") -> TriggerParams:
    return TriggerParams(mode=mode, h=H, alpha=sigma, beta0=BETA0)


@functools.cache
def simulate(
    sigma: float,
    convention: str,
    x0: tuple = X0,
    n_steps: int = N20,
    mode: str = "petc",
    beta0: float = BETA0,
    T: float = T_PRESCRIBED,
) -> dict:
    """The PETC loop, w = 0, over n_steps periods; the state at every monitoring instant.

    Returns xs (n_steps+1, 2), x_hat (n_steps+1, 2; the value held on [lh, (l+1)h)),
    events (indices l of the transmissions) and nrm (||x(lh)||).
    """
    trig = TriggerParams(mode=mode, h=H, alpha=sigma, beta0=beta0)
    x = np.array(x0, dtype=float)
    x_hat = np.zeros(2)
    xs, x_hats, events = [], [], []
    for l in range(n_steps + 1):
        t = l * H
        if convention == "project":
            ev = is_event(trig, T, t, x, x_hat, first=(l == 0))
        elif convention == "heemels":
            ev = is_event(trig, T, t, x_hat, x, first=(l == 0))
            if l > 0 and mode == "petc":
                strict = float(np.linalg.norm(x_hat - x)) > sigma * float(np.linalg.norm(x))
                assert ev == strict, f"tie at l = {l}: the >= and > forms disagree"
        else:
            raise ValueError(convention)
        if ev:
            x_hat = x.copy()
            events.append(l)
        xs.append(x.copy())
        x_hats.append(x_hat.copy())
        x = AD @ x + BD @ (K @ x_hat)
    xs = np.array(xs)
    return dict(xs=xs, x_hat=np.array(x_hats), events=np.array(events), nrm=np.linalg.norm(xs, axis=1))


def lyap(xs: np.ndarray) -> np.ndarray:
    return np.einsum("ij,jk,ik->i", xs, P, xs)


def max_v_ratio(run: dict) -> float:
    V = lyap(run["xs"])
    return float(np.max(V[1:] / V[:-1]))


def periodic_closed_loop(x0=X0, n_steps: int = N20) -> np.ndarray:
    """x(lh) under u = K x(lh) at every instant (time-triggered sampled-data loop)."""
    Acl = AD + BD @ K
    xs = [np.array(x0, dtype=float)]
    for _ in range(n_steps):
        xs.append(Acl @ xs[-1])
    return np.array(xs)


CONVENTIONS = ("project", "heemels")


# --- the numerical tools and the mapping onto the project's trigger ----------------------


def test_expm_matches_eigendecomposition_and_rk4():
    # A_p is diagonalisable (eigenvalues 1, 2): exp(A t) = V diag(e^{lambda t}) V^-1
    lam, V = np.linalg.eig(A_P)
    assert np.allclose(np.sort(lam.real), [1.0, 2.0]) and np.allclose(lam.imag, 0.0)
    for t in (H, 1.0, 10.0):
        ref = (V @ np.diag(np.exp(lam * t)) @ np.linalg.inv(V)).real
        assert np.allclose(expm(A_P * t), ref, rtol=1e-12, atol=0.0)
    # the augmented system (with the held input) against RK4 with 1000 steps per h
    u, w = 0.7, -0.3
    x = np.array(X0)
    f = lambda y: A_P @ y + B_P[:, 0] * u + E[:, 0] * w  # noqa: E731
    dt = H / 1000
    for _ in range(1000):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    exact = AD @ np.array(X0) + BD[:, 0] * u + ED[:, 0] * w
    assert np.allclose(exact, x, rtol=0.0, atol=1e-12)


def test_beta_never_enters_a_decision():
    trig = trig_params(SIGMA)
    x_hat = np.array([0.3, -0.4])
    for l in range(1, N20 + 1):
        t = l * H
        assert beta(t, BETA0, T_PRESCRIBED) == 0.0
        assert threshold(trig, T_PRESCRIBED, t, x_hat) == pytest.approx(SIGMA * 0.5, rel=1e-15)
    assert beta(0.0, BETA0, T_PRESCRIBED) > 0.0  # only at t = 0, which is always an event
    # beta0 is irrelevant: its largest allowed values give the same events
    ref = simulate(SIGMA, "project")["events"]
    assert np.array_equal(simulate(SIGMA, "project", beta0=0.999)["events"], ref)
    # ... and the schema refuses beta0 = 0, which is why T (not beta0) switches beta off
    with pytest.raises(ParamError):
        TriggerParams(mode="petc", h=H, alpha=SIGMA, beta0=0.0)


def test_quadratic_forms_of_the_two_conventions():
    """Which Q of paper-map §11.1 (xi^T Q xi > 0, xi = [x; x_hat]) each rule is."""
    I2 = np.eye(2)
    s2 = SIGMA**2
    Q_H = np.block([[(1 - s2) * I2, -I2], [-I2, I2]])  # Heemels / WIS-sim form
    Q_P = np.block([[I2, -I2], [-I2, (1 - s2) * I2]])  # the project's relative-to-held form
    Q_E = np.block([[(1 - SIGMA) * I2, -I2], [-I2, I2]])  # ETCetera's form
    rng = np.random.default_rng(0)
    for _ in range(200):
        x, xh = rng.normal(size=2), rng.normal(size=2)
        xi = np.concatenate([x, xh])
        e2 = float(np.sum((xh - x) ** 2))
        assert xi @ Q_H @ xi == pytest.approx(e2 - s2 * (x @ x), abs=1e-12)
        assert xi @ Q_P @ xi == pytest.approx(e2 - s2 * (xh @ xh), abs=1e-12)
        assert xi @ Q_E @ xi == pytest.approx(e2 - SIGMA * (x @ x), abs=1e-12)
        trig = trig_params(SIGMA)
        assert is_event(trig, T_PRESCRIBED, 1.0, x, xh, first=False) == (xi @ Q_P @ xi >= 0)
        assert is_event(trig, T_PRESCRIBED, 1.0, xh, x, first=False) == (xi @ Q_H @ xi >= 0)


# --- (1) stability at h = 0.05, sigma = 0.1 ------------------------------------------------


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_closed_loop_converges(convention):
    run = simulate(SIGMA, convention)
    nrm = run["nrm"]
    n0 = nrm[0]
    assert nrm[N10] < 2e-3 * n0  # measured 1.2e-3 (project), 1.3e-3 (heemels)
    assert nrm[N20] < 1e-5 * n0  # measured 1.4e-6, 1.6e-6
    rate = -math.log(nrm[N20] / nrm[N20 // 4]) / (15.0)  # on [5 s, 20 s]
    assert rate > 0.5  # measured 0.64; Heemels' certificate only promises rho = 0.01
    # V = x^T P x decreases at every monitoring instant (hence also from event to
    # event), by at least the factor e^{-2 rho h} that the decay rate rho implies
    V = lyap(run["xs"])
    bound = math.exp(-2 * RHO * H)
    assert np.all(V[1:] <= bound * V[:-1])
    Vev = V[run["events"]]
    assert np.all(Vev[1:] < Vev[:-1])
    # the same from 36 initial directions, not just from x0 (measured max ratio 0.978)
    for d in DIRECTIONS:
        r = simulate(SIGMA, convention, x0=d)
        assert max_v_ratio(r) <= bound
        assert r["nrm"][N20] < 1e-4


# --- (2) inter-event times -----------------------------------------------------------------


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_inter_event_times_are_multiples_of_h(convention):
    run = simulate(SIGMA, convention)
    ev = run["events"]
    assert ev[0] == 0
    t_k = ev * H
    iet = np.diff(t_k)
    assert np.all(iet >= H - 1e-12)
    assert np.allclose(iet / H, np.round(iet / H), rtol=0.0, atol=1e-9)
    assert iet.min() == pytest.approx(2 * H)  # measured: 2h..4h at sigma = 0.1
    # x_hat is x at the events and held (zero-order hold) in between
    x_hat, xs = run["x_hat"], run["xs"]
    assert np.array_equal(x_hat[ev], xs[ev])
    held = np.setdiff1d(np.arange(len(xs)), ev)
    assert np.array_equal(x_hat[held], x_hat[held - 1])
    # and at a held instant the rule was not met
    x_prev = x_hat[held - 1]
    if convention == "project":
        assert np.all(np.linalg.norm(xs[held] - x_prev, axis=1) < SIGMA * np.linalg.norm(x_prev, axis=1))
    else:
        assert np.all(np.linalg.norm(xs[held] - x_prev, axis=1) <= SIGMA * np.linalg.norm(xs[held], axis=1))


# --- (3) fewer transmissions than time-triggered sampling -----------------------------------


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_fewer_transmissions_than_periodic(convention):
    n_inst = N20 + 1
    timed = simulate(SIGMA, convention, mode="time")
    assert len(timed["events"]) == n_inst  # mode="time": every instant transmits
    assert np.allclose(timed["xs"], periodic_closed_loop(), rtol=0.0, atol=1e-12)
    n_petc = len(simulate(SIGMA, convention)["events"])
    assert n_petc <= 0.5 * n_inst  # measured 168 (project) and 173 (heemels) of 401
    assert n_petc >= 0.3 * n_inst


# --- (4) the test is not vacuous: the open loop diverges ------------------------------------


def test_open_loop_diverges():
    x0 = np.array(X0)
    # x(t) = 3 e^t [1, 1] - 2 e^{2t} [1, 2] for x0 = [1, -1]
    for t in (1.0, 5.0, 10.0):
        ana = 3 * math.exp(t) * np.array([1.0, 1.0]) - 2 * math.exp(2 * t) * np.array([1.0, 2.0])
        assert np.allclose(expm(A_P * t) @ x0, ana, rtol=1e-12)
    x = x0.copy()
    for _ in range(N10):
        x = AD @ x  # u = 0
    assert np.linalg.norm(x) > 1e8 * np.linalg.norm(x0)
    # feedback that transmits only at t = 0 (u held at K x0 = 5 for ever) also diverges:
    # the re-transmissions of the trigger are what stabilises the loop
    x = x0.copy()
    u0 = K @ x0
    assert u0 == pytest.approx([5.0])
    for _ in range(N10):
        x = AD @ x + BD @ u0
    assert np.linalg.norm(x) > 1e6


# --- (5) a large sigma degrades the loop ----------------------------------------------------


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_large_sigma_degrades(convention):
    small, big = simulate(SIGMA, convention), simulate(0.9, convention)
    # from x0 it still converges (a fact of this example, not a guarantee) with fewer transmissions
    assert big["nrm"][N20] < 1e-5 * big["nrm"][0]
    assert len(big["events"]) < 0.5 * len(small["events"])  # 38 / 30 against 168 / 173
    # but V = x^T P x is no longer a Lyapunov function of the sampled loop:
    # over the 36 directions it grows over some period (measured max ratio 2.42 / 1.30)
    worst = max(max_v_ratio(simulate(0.9, convention, x0=d)) for d in DIRECTIONS)
    assert worst > 1.2
    # the trajectory leaves the time-triggered one (measured 1.03 / 0.40 against 0.07 / 0.06)
    tt = periodic_closed_loop()
    dev_small = np.max(np.linalg.norm(small["xs"] - tt, axis=1))
    dev_big = np.max(np.linalg.norm(big["xs"] - tt, axis=1))
    assert dev_small < 0.1 and dev_big > 0.3
    # and the worst transient peak over unit initial directions grows (1.00 -> 1.34 / 1.89)
    peak_small = max(simulate(SIGMA, convention, x0=d)["nrm"].max() for d in DIRECTIONS)
    peak_big = max(simulate(0.9, convention, x0=d)["nrm"].max() for d in DIRECTIONS)
    assert peak_small < 1.01 and peak_big > 1.3


def test_sigma_near_one_heemels_rule_diverges():
    """At sigma = 0.99 the relative-to-state rule loses stability from some directions
    (10 of 36 diverge over 30 s); the relative-to-held rule still converged from all of them."""
    n = int(round(30.0 / H))
    diverged = [d for d in DIRECTIONS if simulate(0.99, "heemels", x0=d, n_steps=n)["nrm"][-1] > 1.0]
    assert len(diverged) >= 5
    assert max(simulate(0.99, "heemels", x0=d, n_steps=n)["nrm"].max() for d in DIRECTIONS) > 100.0
    assert all(simulate(0.99, "project", x0=d, n_steps=n)["nrm"][-1] < 1e-3 for d in DIRECTIONS)
