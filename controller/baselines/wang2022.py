"""Baseline A: wang2022 (re-implemented, structure reconstructed).

Wang, Lam, Guo, Xiao, Li, Su, Yeatman, Burdet, "Adaptive event-triggered
control for nonlinear systems with asymmetric state constraints: a
prescribed-time approach", IEEE TAC 68(6):3625-3632 (the paper's
``\\cite{wang2022adaptive}``). The original text was not available, so this is
the structural reconstruction of ``docs/paper-map.md`` §8.1, with the
parameter mapping of §8.2, **not** a transcription of Wang et al.
Every constant is a field of :class:`Wang2022Params`; every role that
the paper map tags [GUESS] has a switch or a named slot.

Per joint i (paper-map §8.1; y_d = q_r, x1 = q, x2 = dq):

(a) prescribed-time scaling with a guard interval delta_T::

        mu(t) = (T / (T + t0 - t))**h_mu              t0 <= t < t0 + T - delta_T
        mu(t) = mu(t0 + T - delta_T), dmu = 0          afterwards ("practical" PT)
        dmu   = (h_mu / T) mu**(1 + 1/h_mu);           mu = 1 before t0

(b) constraint -k_a^x < x1 < k_b^x with k_a^x = k_c, k_b^x = k_c + delta_kc
    (the paper's Delta k_c = 0: symmetric +-k_c) turned into error bounds
    ``k_a1 = k_a^x + y_d``, ``k_b1 = k_b^x - y_d`` (dk_a1 = dy_d, dk_b1 = -dy_d);

(c) asymmetric log-BLF: ``k = k_b1 if z1 > 0 else k_a1``,
    ``eta1 = z1 / (k**2 - z1**2)``;

(d) ``alpha1 = dy_d + (dk/k) z1 - (c1 + beta1' mu) z1``, ``z2 = x2 - alpha1``
    (an EL plant's step 1 is exact, so the step-1 adaptive terms are dropped,
    as §8.1(d) allows; sigma_a1, sigma_theta1 then have no role);

(e) ``psi = 1 + ||x2||^2 + ||alpha1||^2 + ||dalpha1||`` (the same for every
    joint), ideal control
    ``abar = -(c2 + beta2' mu) z2 - eta1 - theta_hat psi tanh(z2 psi/eps2) - a_hat tanh(z2/eps2)``,
    sigma-modified adaptive laws
    ``dtheta_hat = gamma z2 psi tanh(z2 psi/eps2) - sigma_theta theta_hat``,
    ``da_hat = beta z2 tanh(z2/eps2) - sigma_a a_hat``;

(f) Xing-type relative-threshold trigger, per joint (independent channels)::

        omega = -(1 + alpha) [abar tanh(z2 abar/eps2) + eps1_bar tanh(z2 eps1_bar/eps2)]
        tau   = omega(t_k) on [t_k, t_k+1);  event when |omega - tau| >= alpha |tau| + eps1

and the applied torque is ``u = clip(tau, u_lo, u_hi)`` (saturation at the
physical limits, as for every method; paper-map §12.1). The trigger compares
omega with the *unsaturated* held tau, as in §8.1(f).

Evaluation: :func:`step` is called at every base step dt, i.e. the continuous
ETC is checked at the simulation rate (paper-map §8.3 item 3), so dt is a
hidden lower bound of the observed inter-event time. The adaptive states and
the command filter advance by explicit Euler (filter: exact) over ``dt``
after each evaluation.

dalpha1 (needed only inside psi), switch ``alpha_dot``:

- ``"filtered"`` (default): first-order command filter
  ``tau_f dalpha1f = alpha1 - alpha1f``, ``dalpha1 ~ (alpha1 - alpha1f)/tau_f``,
  with alpha1f(0) = alpha1(0); a state variable (dynamic surface control).
- ``"analytic"``: the derivative of (d) by the chain rule, with ``dz1 = x2 - dy_d``
  exact and ``ddy_d`` (not in :class:`controller.core.Observation`) by a
  backward difference of dy_d over one call (0 at the first call).

The unresolved ``a = 1e-5, b = 1e-4`` of the comparison (paper-map §8.2,
confidence low), switch ``reading_a_b``:

- ``"initial_estimates"`` (default, paper-map §8.3 item 1): a_hat(0) = a,
  theta_hat(0) = b;
- ``"regularisers"``: a_hat(0) = theta_hat(0) = 0, ``a`` is a singularity
  offset in mu, ``mu = (T/(T + t0 - t + a))**h_mu``, and ``b`` a floor of the
  BLF denominator, ``k**2 - z1**2 >= b`` [GUESS].

Either way the denominator is floored (at ``1e-9 k**2`` in the first reading)
so a constraint breach gives a finite, flagged (``breach``) output, not a NaN.

Label every table and plot with :data:`LABEL`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from ..core import Observation
from ..params import ParamError, Range

__all__ = [
    "LABEL",
    "READINGS_A_B",
    "TRIGGERS",
    "ALPHA_DOTS",
    "Wang2022Params",
    "Wang2022State",
    "Wang2022Output",
    "default_params",
    "initial_state",
    "step",
    "mu",
]

LABEL = "wang2022 (re-implemented, structure reconstructed)"
"""The name to show in every table and plot (paper-map §8.3 item 4)."""

READINGS_A_B = ("initial_estimates", "regularisers")
TRIGGERS = ("per_joint", "off")
"""``per_joint``: paper-map §8.1(f), one channel per joint; ``off``: tau = omega at every step (§8.3 item 2)."""
ALPHA_DOTS = ("filtered", "analytic")


def _p(rng: Range, **kw: Any) -> Any:
    return field(metadata={"range": rng}, **kw)


def _vec(x: Any) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Wang2022Params:
    """Every constant of paper-map §8.1, for one run (frozen; n = len(u_lo)).

    Attributes (section of ``docs/paper-map.md`` in brackets):
        u_lo, u_hi: [N m] Torque saturation at the physical limits, (n,) (§12.1).
        dt: [s] Base period; step() is evaluated at every dt (§8.3 item 3).
        T: [s] Prescribed time (§8.1(a)); the proposed controller's T.
        t0: [s] Start of the prescribed-time interval (§8.1(a)).
        h_mu: [-] Exponent h >= 1 of mu(t) (§8.1(a)).
        delta_T: [s] Guard interval: mu is held from t0 + T - delta_T on (§8.1(a)).
        c1, c2: [1/s], [N m s/rad] Backstepping gains of steps 1, 2 (§8.1(d), (e)).
        beta1p, beta2p: [-] Multipliers beta1', beta2' of mu in those gains.
        gamma: [-] Adaptation gain of theta_hat (§8.1(e); the paper's gamma1 = gamma2).
        beta: [-] Adaptation gain of a_hat (§8.1(e); the paper's beta1 = beta2, primary reading of §8.2).
        sigma_theta, sigma_a: [1/s] sigma-modification leakages (§8.1(e)).
        eps1: [N m] Absolute trigger threshold (§8.1(f)).
        eps1_bar: [N m] eps1_bar > eps1/(1 - alpha) in omega (§8.1(f)).
        eps2: [-] tanh smoothing constant (§8.1(e), (f)).
        alpha: [-] Relative trigger threshold, 0 < alpha < 1 (§8.1(f)).
        k_c: [rad] State bound: -k_c < q < k_c + delta_kc (§8.1(b)).
        delta_kc: [rad] Asymmetry of the bound (the paper's Delta k_c = 0).
        a, b: The paper's unresolved a = 1e-5, b = 1e-4; role by ``reading_a_b``.
        reading_a_b: One of :data:`READINGS_A_B`.
        trigger: One of :data:`TRIGGERS`.
        alpha_dot: One of :data:`ALPHA_DOTS`.
        tau_f: [s] Time constant of the alpha1 command filter (``alpha_dot="filtered"``).
    """

    u_lo: np.ndarray
    u_hi: np.ndarray
    dt: float = _p(Range(1e-6, 0.01, unit="s", doc="base period dt"))
    T: float = _p(Range(0.0, 600.0, lo_open=True, unit="s", doc="prescribed time T"))
    t0: float = _p(Range(0.0, 600.0, unit="s", doc="start t0 of the prescribed-time interval"))
    h_mu: float = _p(Range(1.0, 10.0, unit="", doc="exponent h of mu(t) = (T/(T + t0 - t))^h"))
    delta_T: float = _p(Range(0.0, 600.0, lo_open=True, unit="s", doc="guard interval delta_T, 0 < delta_T < T"))
    c1: float = _p(Range(0.0, 1e5, lo_open=True, unit="1/s", doc="step-1 gain c1"))
    c2: float = _p(Range(0.0, 1e5, lo_open=True, unit="N m s/rad", doc="step-2 gain c2"))
    beta1p: float = _p(Range(0.0, 1e5, unit="1/s", doc="mu multiplier beta1' of step 1"))
    beta2p: float = _p(Range(0.0, 1e5, unit="N m s/rad", doc="mu multiplier beta2' of step 2"))
    gamma: float = _p(Range(0.0, 1e3, unit="", doc="adaptation gain gamma of theta_hat"))
    beta: float = _p(Range(0.0, 1e3, unit="", doc="adaptation gain beta of a_hat"))
    sigma_theta: float = _p(Range(0.0, 1e3, unit="1/s", doc="sigma-modification of theta_hat"))
    sigma_a: float = _p(Range(0.0, 1e3, unit="1/s", doc="sigma-modification of a_hat"))
    eps1: float = _p(Range(0.0, 1e3, lo_open=True, unit="N m", doc="absolute trigger threshold eps1"))
    eps1_bar: float = _p(Range(0.0, 1e3, lo_open=True, unit="N m", doc="eps1_bar > eps1/(1 - alpha)"))
    eps2: float = _p(Range(0.0, 1.0, lo_open=True, unit="", doc="tanh smoothing eps2"))
    alpha: float = _p(Range(0.0, 1.0, lo_open=True, hi_open=True, unit="", doc="relative trigger threshold alpha"))
    k_c: float = _p(Range(0.0, 2.0 * math.pi, lo_open=True, unit="rad", doc="state bound k_c"))
    delta_kc: float = _p(Range(-2.0 * math.pi, 2.0 * math.pi, unit="rad", doc="asymmetry: upper bound k_c + delta_kc"))
    a: float = _p(Range(0.0, 1e3, unit="", doc="the paper's a (role: reading_a_b)"))
    b: float = _p(Range(0.0, 1e3, unit="", doc="the paper's b (role: reading_a_b)"))
    reading_a_b: str = "initial_estimates"
    trigger: str = "per_joint"
    alpha_dot: str = "filtered"
    tau_f: float = _p(Range(1e-6, 1.0, unit="s", doc="time constant of the alpha1 command filter"), default=0.005)

    def __post_init__(self) -> None:
        lo, hi = _vec(self.u_lo), _vec(self.u_hi)
        if lo.size == 0 or lo.size != hi.size:
            raise ParamError(f"wang2022.u_lo has {lo.size} values and wang2022.u_hi {hi.size}: need the same n >= 1")
        bad = np.nonzero(~((lo <= 0) & (hi >= 0) & (lo < hi)))[0]
        if bad.size:
            i = int(bad[0])
            raise ParamError(f"wang2022.u_lo[{i}] = {lo[i]:g}, u_hi[{i}] = {hi[i]:g}: need u_lo <= 0 <= u_hi, u_lo < u_hi")
        object.__setattr__(self, "u_lo", lo)
        object.__setattr__(self, "u_hi", hi)
        for f in dataclasses.fields(self):
            if "range" in f.metadata:
                f.metadata["range"].check(f"wang2022.{f.name}", getattr(self, f.name))
        for name, allowed in (("reading_a_b", READINGS_A_B), ("trigger", TRIGGERS), ("alpha_dot", ALPHA_DOTS)):
            if getattr(self, name) not in allowed:
                raise ParamError(f"wang2022.{name} = {getattr(self, name)!r} is not one of {', '.join(allowed)}")
        if not self.delta_T < self.T:
            raise ParamError(f"wang2022.delta_T = {self.delta_T:g} s must be < T = {self.T:g} s (allowed (0, T))")
        need = self.eps1 / (1.0 - self.alpha)
        if not self.eps1_bar > need:
            raise ParamError(f"wang2022.eps1_bar = {self.eps1_bar:g} must be > eps1/(1 - alpha) = {need:g} (paper-map §8.1(f))")
        if not self.k_c + self.delta_kc > 0:
            raise ParamError(f"wang2022.delta_kc = {self.delta_kc:g} must be > -k_c = {-self.k_c:g}")

    @property
    def n(self) -> int:
        return int(self.u_lo.size)

    @property
    def theta0(self) -> float:
        """theta_hat(0): ``b`` in the "initial_estimates" reading, else 0."""
        return self.b if self.reading_a_b == "initial_estimates" else 0.0

    @property
    def a0(self) -> float:
        """a_hat(0): ``a`` in the "initial_estimates" reading, else 0."""
        return self.a if self.reading_a_b == "initial_estimates" else 0.0

    @property
    def mu_offset(self) -> float:
        """[s] Singularity offset in mu: ``a`` in the "regularisers" reading, else 0."""
        return self.a if self.reading_a_b == "regularisers" else 0.0

    @property
    def blf_floor(self) -> float | None:
        """Floor of k^2 - z1^2: ``b`` in the "regularisers" reading, else None (1e-9 k^2)."""
        return self.b if self.reading_a_b == "regularisers" else None


def default_params(
    n: int,
    u_lo: Any = -100.0,
    u_hi: Any = 100.0,
    dt: float = 1e-4,
    T: float = 4.0,
    **overrides: Any,
) -> Wang2022Params:
    """The comparison's values (paper, Results, eq. list after "The control parameters for
    \\cite{wang2022adaptive}") mapped per paper-map §8.2; ``overrides`` replace fields.

    Args:
        n: Number of joints.
        u_lo, u_hi: [N m] Physical torque limits, scalar or (n,) (paper: +-100 N m for the iiwa).
        dt: [s] Base period (paper: 0.1 ms for all experiments).
        T: [s] Prescribed time: the proposed controller's T (paper: 4 s; paper-map §8.2 last row).
    """
    vals: dict[str, Any] = dict(
        u_lo=np.broadcast_to(np.asarray(u_lo, dtype=float), (n,)).copy(),  # paper: u in +-100 N m (all methods)
        u_hi=np.broadcast_to(np.asarray(u_hi, dtype=float), (n,)).copy(),
        dt=dt,  # paper: "simulation step size is 0.1 ms"; continuous ETC checked every dt (paper-map §8.3 item 3)
        T=T,  # not in the list: the proposed controller's T (paper-map §8.2, §8.1(a))
        t0=0.0,  # our choice: the PT interval starts with the run
        h_mu=2.0,  # not in the list: "often h = 2" (paper-map §8.1(a)); our choice
        delta_T=0.02 * T,  # our choice: 2 % of T, the top of paper-map §8.1(a)'s "1-2 %" (mu_max = 50^h = 2500)
        c1=2.0,  # not in the list: our choice (trigger-off validation, tests/controller/test_baseline_wang2022.py)
        c2=20.0,  # not in the list: our choice (idem)
        beta1p=1.0,  # not in the list (mu-gain multiplier; §8.2 reads the paper's beta1 as the a_hat gain): our choice
        beta2p=1.0,  # idem
        gamma=0.25,  # paper: gamma1 = gamma2 = beta, and beta1 = beta2 = alpha = 0.25 (§8.2, low-medium)
        beta=0.25,  # paper: beta1 = beta2 = alpha = 0.25, read as the a_hat gain (§8.2 primary reading, low)
        sigma_theta=3.0,  # paper: sigma_theta1 = sigma_theta2 = 3 (§8.2, medium)
        sigma_a=0.5,  # paper: sigma_a1 = sigma_a2 = 0.5 (§8.2, medium)
        eps1=0.3,  # paper: epsilon_1 = 0.3 -> absolute threshold (§8.2, medium)
        eps1_bar=0.45,  # not in the list: eps1/(1 - alpha) = 0.4 plus margin, paper-map §8.2's example 0.45
        eps2=1e-3,  # paper: epsilon_2 = 1e-3 -> tanh smoothing (§8.2, medium)
        alpha=0.25,  # paper: alpha = 0.25 -> relative threshold (§8.2, medium-high)
        k_c=2.0 * math.pi / 3.0,  # paper: k_c = 2 pi/3 (§8.2, medium-high)
        delta_kc=0.0,  # paper: Delta k_c = 0 -> symmetric bound (our reading of Delta k_c)
        a=1e-5,  # paper: a = 1e-5, unresolved (§8.2, low); default reading: a_hat(0)
        b=1e-4,  # paper: b = 1e-4, unresolved (§8.2, low); default reading: theta_hat(0)
        reading_a_b="initial_estimates",  # paper-map §8.3 item 1
        trigger="per_joint",  # paper-map §8.1(f): per-joint channels
        alpha_dot="filtered",  # paper-map §8.1(e) allows a command filter; see the module docstring
        tau_f=0.005,  # our choice: 50 dt, well below the reference's time scale (seconds)
    )
    vals.update(overrides)
    return Wang2022Params(**vals)


@dataclass(frozen=True)
class Wang2022State:
    """Controller state between calls (one call per base step dt).

    Attributes:
        tau: [N m] Held (unsaturated) torque per joint: omega at its last event, (n,).
        theta_hat: theta_hat per joint at this call, (n,).
        a_hat: a_hat per joint at this call, (n,).
        alpha1_f: [rad/s] Command-filter state alpha1f, (n,) (``alpha_dot="filtered"``).
        dq_r_prev: [rad/s] dy_d at the previous call, (n,) (``alpha_dot="analytic"``).
        t_last_event: [s] Time of each joint's last event, (n,); NaN before the first.
        started: False until the first call (which transmits on every joint and seeds the filter).
    """

    tau: np.ndarray
    theta_hat: np.ndarray
    a_hat: np.ndarray
    alpha1_f: np.ndarray
    dq_r_prev: np.ndarray
    t_last_event: np.ndarray
    started: bool = False


class Wang2022Output(NamedTuple):
    """One evaluation (all arrays (n,) unless said otherwise)."""

    u: np.ndarray
    """[N m] applied torque: clip(tau, u_lo, u_hi), held between events"""
    tau: np.ndarray
    """[N m] held unsaturated torque after this call's events"""
    omega: np.ndarray
    """[N m] triggering-law signal omega (§8.1(f))"""
    alpha_bar: np.ndarray
    """[N m] ideal control (§8.1(e))"""
    event: np.ndarray
    """bool per joint: transmitted at this call"""
    z1: np.ndarray
    z2: np.ndarray
    mu: float
    dmu: float
    eta1: np.ndarray
    alpha1: np.ndarray
    dalpha1: np.ndarray
    psi: float
    """psi (same for every joint)"""
    k: np.ndarray
    """[rad] active error bound (k_b1 if z1 > 0 else k_a1)"""
    theta_hat: np.ndarray
    a_hat: np.ndarray
    dtheta_hat: np.ndarray
    da_hat: np.ndarray
    breach: bool
    """some joint at or beyond its BLF bound (|z1| >= k, or the floor active)"""


def mu(params: Wang2022Params, t: float) -> tuple[float, float]:
    """mu(t) and dmu(t) of paper-map §8.1(a), held from t0 + T - delta_T on."""
    p = params
    s = min(max(t, p.t0), p.t0 + p.T - p.delta_T)
    m = (p.T / (p.T + p.t0 - s + p.mu_offset)) ** p.h_mu
    if t >= p.t0 + p.T - p.delta_T or t < p.t0:
        return m, 0.0
    return m, (p.h_mu / p.T) * m ** (1.0 + 1.0 / p.h_mu)


def initial_state(params: Wang2022Params, obs: Observation) -> Wang2022State:
    """State before the first call: tau = 0, theta_hat = theta0, a_hat = a0 (per ``reading_a_b``)."""
    n = params.n
    return Wang2022State(
        tau=np.zeros(n),
        theta_hat=np.full(n, params.theta0),
        a_hat=np.full(n, params.a0),
        alpha1_f=np.zeros(n),
        dq_r_prev=np.asarray(obs.dq_r, dtype=float).copy(),
        t_last_event=np.full(n, np.nan),
    )


def step(params: Wang2022Params, state: Wang2022State, obs: Observation) -> tuple[Wang2022State, Wang2022Output]:
    """One evaluation at a base step: law (§8.1(a)-(e)), trigger (§8.1(f)), saturation, state update.

    Returns:
        The state for the next call (at obs.t + dt) and this call's output.
    """
    p = params
    q = np.asarray(obs.q, dtype=float)
    dq = np.asarray(obs.dq, dtype=float)
    yd = np.asarray(obs.q_r, dtype=float)
    dyd = np.asarray(obs.dq_r, dtype=float)
    first = not state.started

    m, dm = mu(p, obs.t)
    # (b) error bounds and (c) the active side of the asymmetric BLF
    z1 = q - yd
    k_a1 = p.k_c + yd
    k_b1 = p.k_c + p.delta_kc - yd
    upper = z1 > 0
    k = np.where(upper, k_b1, k_a1)
    dk = np.where(upper, -dyd, dyd)
    den = k * k - z1 * z1
    floor = p.blf_floor if p.blf_floor is not None else 1e-9 * k * k
    breach = bool(np.any(den <= floor) or np.any(k <= 0))
    den = np.maximum(den, floor)
    eta1 = z1 / den
    # (d) virtual velocity
    g1 = p.c1 + p.beta1p * m
    alpha1 = dyd + (dk / k) * z1 - g1 * z1
    z2 = dq - alpha1
    # dalpha1, for psi only
    if p.alpha_dot == "filtered":
        a1f = alpha1.copy() if first else state.alpha1_f
        dalpha1 = (alpha1 - a1f) / p.tau_f
        a1f_next = alpha1 + (a1f - alpha1) * math.exp(-p.dt / p.tau_f)
    else:
        ddyd = np.zeros_like(dyd) if first else (dyd - state.dq_r_prev) / p.dt
        dz1 = dq - dyd
        ddk = np.where(upper, -ddyd, ddyd)
        dalpha1 = ddyd + (ddk / k - (dk / k) ** 2) * z1 + (dk / k) * dz1 - p.beta1p * dm * z1 - g1 * dz1
        a1f_next = state.alpha1_f
    psi = 1.0 + float(dq @ dq) + float(alpha1 @ alpha1) + float(np.linalg.norm(dalpha1))
    # (e) ideal control and adaptive laws
    th, ah = state.theta_hat, state.a_hat
    tz_psi = np.tanh(z2 * psi / p.eps2)
    tz = np.tanh(z2 / p.eps2)
    abar = -(p.c2 + p.beta2p * m) * z2 - eta1 - th * psi * tz_psi - ah * tz
    dth = p.gamma * z2 * psi * tz_psi - p.sigma_theta * th
    dah = p.beta * z2 * tz - p.sigma_a * ah
    # (f) triggering law and the per-joint trigger
    omega = -(1.0 + p.alpha) * (abar * np.tanh(z2 * abar / p.eps2) + p.eps1_bar * np.tanh(z2 * p.eps1_bar / p.eps2))
    if p.trigger == "off" or first:
        event = np.ones(p.n, dtype=bool)
    else:
        event = np.abs(omega - state.tau) >= p.alpha * np.abs(state.tau) + p.eps1
    tau = np.where(event, omega, state.tau)
    u = np.clip(tau, p.u_lo, p.u_hi)

    new_state = Wang2022State(
        tau=tau,
        theta_hat=th + p.dt * dth,
        a_hat=ah + p.dt * dah,
        alpha1_f=a1f_next,
        dq_r_prev=dyd.copy(),
        t_last_event=np.where(event, obs.t, state.t_last_event),
        started=True,
    )
    out = Wang2022Output(
        u=u,
        tau=tau,
        omega=omega,
        alpha_bar=abar,
        event=event,
        z1=z1,
        z2=z2,
        mu=m,
        dmu=dm,
        eta1=eta1,
        alpha1=alpha1,
        dalpha1=dalpha1,
        psi=psi,
        k=k,
        theta_hat=th,
        a_hat=ah,
        dtheta_hat=dth,
        da_hat=dah,
        breach=breach,
    )
    return new_state, out
