"""Baseline B: a Chen-class controller, re-implemented (``docs/paper-map.md`` §9).

Chen, Zhang, Liu, Wang, Wang, "Adaptive prescribed settling time periodic
event-triggered control for uncertain robotic manipulators with state
constraints", Neural Networks 166:1-10, 2023 (the paper's
``[chen2023adaptive]``). Its text was not available: this module implements
the *structural reconstruction* of paper-map §9.1 [RECON] with the
parameter mapping of §9.2 [GUESS]; label it :data:`LABEL` wherever it
is shown. Every constant is a field of :class:`Chen2023Params`, and every
role that paper-map §9.2 marks as a guess has a switch.

The law (per joint i; paper-map §9.1, with §8.1(e) for step 2)
-----------------------------------------------------------
Step 1, position (paper-map §9.1(a), (b)):

    z1 = q - q_d
    pst in {"B2", "B2+B1"} (option B2, shrinking barrier):
        rho(t) = (rho0 - rho_inf)(1 - t/T_s)^nu + rho_inf  (t < T_s),  rho_inf after
        k1(t)  = min(k_c1 - q_d_sup, rho(t))      (the hard min of §9.1(b); k1' = rho' on the rho branch)
    pst = "B1": k1 = k_c1 - q_d_sup (constant)
    D1 = k1^2 - z1^2,  eta1 = z1/D1,  V1 = 1/2 ln(k1^2/D1)
    alpha1 = dq_d + (k1'/k1) z1 - c1 z1  [ - (pi/(chi T_s)) (V1^(1-chi/2) + V1^(1+chi/2))/eta1   if pst = "B1" ]

Step 2, velocity (paper-map §9.1(a), (c); inertia-weighted as in §8.1(e), so M^-1 is never used):

    z2 = dq - alpha1
    velocity barrier (``kb2_mode``):
        "asymmetric" (default): z2 in (-(k_c2 + alpha1), k_c2 - alpha1), i.e. exactly |dq| < k_c2,
            the asymmetric log-BLF of §8.1(c) with k2 = k_c2 - alpha1 if z2 > 0 else k_c2 + alpha1;
            feasible iff |alpha1| < k_c2 (the feasibility condition of §9.1(a), checked every step)
        "constant": k2 = k_b2 (paper-map §9.1(a) literally: k_b2 = k_c2 - sup|alpha1|, a constant)
    D2 = k2^2 - z2^2,  eta2 = z2/D2,  V2 = 1/2 ln(k2^2/D2)
    kappa = (pi/(chi T_s)) (V2^(1-chi/2) + V2^(1+chi/2))/eta2     (pst "B1" or "B2+B1"; 0 for "B2";
                                                                  0 when |z2| < 1e-12)
    omega = -c2 z2 - kappa - D2 eta1 - W^T S(Z) - eps_hat tanh(z2/eps)
    W'    = Gamma (S(Z) eta2 - sigma_W W)        (sigma-modification; S z2/D2 = S eta2)

    The term -z2 k2'/k2 of the time-varying velocity barrier would need M (it
    sits behind M in the inertia-weighted step); its arguments (dq, alpha1,
    alpha1') are all in the NN input, so it is left to the NN.

RBF network (paper-map §9.1(c), §9.3 item 1): per-joint inputs
``Z_i = [q_i, dq_i, alpha1_i, alpha1'_i]``, ``S_j(Z_i) = exp(-||Z_i - c_j||^2 / b_w^2)``,
one weight vector W_i (N nodes) per joint, the same centres for every joint.
The weights are integrated with explicit Euler at every base step dt, after
omega is computed from the weights in force.

alpha1' (``alpha_dot``): "filtered": a first-order command filter
``a_f' = (alpha1 - a_f)/tau_f``, alpha1' := (alpha1 - a_f)/tau_f, a_f a state
variable started at alpha1(0) (so alpha1'(0) = 0), advanced with exact
discretisation over dt; "analytic": the derivative of the step-1 law with
q_d'' from the backward difference of dq_r over dt (0 at the first step).

Periodic event trigger (paper-map §9.1(d), §12.3(b)): ``step`` is called at every
base step dt; the controller (omega, NN, filter) runs at every call, and the
controller->actuator channel is checked only at s_j = j h (every h/dt calls,
counted by the state). At s_0 = 0 there is always an event. At s_j > 0:

    channels = "any" (default): event iff |omega_i - tau_i| >= beta_trig |omega_i| + d_i for some i;
                                then every joint takes tau = omega (one channel, as the proposed
                                method's vector trigger eq:petc_mechanism)
    channels = "per_joint":     joint i updates iff its own condition holds
    heartbeat: with k_max set, an event is forced when k_max check instants have passed without one

Between events tau is held; the applied input is u = clip(tau, u_lo, u_hi)
(the actuator limits; the design itself has no input constraint). The test
compares omega with the held *unsaturated* tau. ``trigger = "off"``: tau =
omega at every base step (the continuous design, paper-map §12.3(a)).
MIET >= h by construction.

Parameter roles that are guesses (paper-map §9.2), with switches:

- ``beta_role``: "trigger" (default): the paper's beta is the relative trigger
  coefficient and Gamma is ours; "learning_rate": Gamma = beta and the
  relative coefficient is ``beta_alt``.
- ``sigma_role``: "rbf_width" (default): b_w = sigma, sigma_W is ours;
  "sigma_modification": sigma_W = sigma, b_w is ours.
- ``pst``: "B2+B1" (default): the combination of §9.2's consistency rule that
  gives all of chi, nu, rho a role (B2 barrier at step 1 with nu, rho0; B1's
  chi term at step 2); "B2" (nu, rho only); "B1" (chi only, both steps).

Numerical guard: if |z| reaches its barrier (a BLF violation, which the
design excludes), z is clipped to (1 - 1e-9) of it inside the barrier
terms so nothing is NaN, and ``breach`` is set.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from ..core import Observation
from ..params import ParamError, Range, format_number, monitor_steps

__all__ = [
    "LABEL",
    "BETA_ROLES",
    "SIGMA_ROLES",
    "PST_OPTIONS",
    "TRIGGERS",
    "ALPHA_DOTS",
    "CHANNELS",
    "KB2_MODES",
    "Chen2023Params",
    "Chen2023State",
    "Chen2023Output",
    "grid_centres",
    "default_params",
    "initial_state",
    "step",
    "rbf",
]

LABEL = "chen2023 (re-implemented, structure reconstructed: PST and trigger form)"

BETA_ROLES = ("trigger", "learning_rate")
SIGMA_ROLES = ("rbf_width", "sigma_modification")
PST_OPTIONS = ("B2+B1", "B2", "B1")
TRIGGERS = ("petc", "off")
ALPHA_DOTS = ("filtered", "analytic")
CHANNELS = ("any", "per_joint")
KB2_MODES = ("asymmetric", "constant")

_CHOICES = {
    "beta_role": BETA_ROLES,
    "sigma_role": SIGMA_ROLES,
    "pst": PST_OPTIONS,
    "trigger": TRIGGERS,
    "alpha_dot": ALPHA_DOTS,
    "channels": CHANNELS,
    "kb2_mode": KB2_MODES,
}

_GUARD = 1.0 - 1e-9
_Z_ZERO = 1e-12


def _r(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False, unit: str = "", doc: str = "") -> Any:
    return field(metadata={"range": Range(lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, doc=doc)})


def _vec(name: str, x: Any, n: int | None) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    if n is not None and a.size == 1:
        a = np.full(n, float(a[0]))
    if n is not None and a.size != n:
        raise ParamError(f"chen2023.{name} has {a.size} values, expected {n} (one per joint)")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Chen2023Params:
    """Every constant of the re-implemented Chen et al. controller (paper-map §9.1, §9.2).

    Vectors are per joint, shape (n,); n is set by ``u_lo``. A scalar given for
    a per-joint field (``d``, ``q_d_sup``, ``k_b2``) is broadcast.
    """

    u_lo: np.ndarray
    """[N m] Lower torque limit of the applied u, (n,)."""
    u_hi: np.ndarray
    """[N m] Upper torque limit, (n,)."""
    centres: np.ndarray
    """RBF centres c_j over Z_i = [q_i, dq_i, alpha1_i, alpha1'_i], shape (N, 4), shared by all joints."""
    d: np.ndarray
    """[N m] Absolute trigger thresholds d_i, (n,), each > 0."""
    q_d_sup: np.ndarray
    """[rad] sup_t |q_d,i(t)| (paper-map §9.1(a): k_b1,i = k_c1 - sup|q_d,i|), (n,), each in [0, k_c1)."""
    k_b2: np.ndarray
    """[rad/s] Constant velocity barrier k_b2,i, used only with ``kb2_mode = "constant"``, (n,)."""
    c1: float = _r(0.0, 1e4, lo_open=True, unit="1/s", doc="step-1 gain c1")
    c2: float = _r(0.0, 1e5, lo_open=True, unit="N m s/rad", doc="step-2 gain c2")
    k_c1: float = _r(0.0, 2 * math.pi, lo_open=True, unit="rad", doc="position bound |q_i| < k_c1")
    k_c2: float = _r(0.0, 100.0, lo_open=True, unit="rad/s", doc="velocity bound |dq_i| < k_c2")
    chi: float = _r(0.0, 1.0, lo_open=True, hi_open=True, unit="", doc="PST exponent chi of option B1, 0 < chi < 1")
    nu: float = _r(1.0, 100.0, lo_open=True, unit="", doc="PST exponent nu of option B2, nu > 1 (C1 barrier)")
    rho0: float = _r(0.0, 2 * math.pi, lo_open=True, unit="rad", doc="initial width rho0 of the B2 barrier")
    rho_inf: float = _r(0.0, 2 * math.pi, lo_open=True, unit="rad", doc="final width rho_inf of the B2 barrier, < rho0")
    T_s: float = _r(0.0, 600.0, lo_open=True, unit="s", doc="prescribed settling time T_s")
    beta: float = _r(0.0, 1e4, unit="", doc="the paper's beta (role: beta_role)")
    beta_alt: float = _r(0.0, 1.0, hi_open=True, unit="", doc="relative trigger coefficient when beta is the learning rate")
    Gamma: float = _r(0.0, 1e7, unit="", doc="NN learning gain when beta is the trigger coefficient")
    sigma: float = _r(0.0, 1e4, lo_open=True, unit="", doc="the paper's sigma (role: sigma_role)")
    b_w: float = _r(0.0, 1e4, lo_open=True, unit="", doc="RBF width when sigma is the sigma-modification")
    sigma_W: float = _r(0.0, 1e4, unit="1/s", doc="sigma-modification leakage when sigma is the RBF width")
    eps_hat: float = _r(0.0, 1e4, unit="N m", doc="robust-term amplitude eps_hat (bound on the NN error)")
    eps: float = _r(0.0, 1e3, lo_open=True, unit="rad/s", doc="robust-term smoothing eps of tanh(z2/eps)")
    tau_f: float = _r(0.0, 1.0, lo_open=True, unit="s", doc="time constant of the alpha1 command filter")
    h: float = _r(0.0, 1.0, lo_open=True, unit="s", doc="PETC monitoring period h, a whole multiple of dt")
    dt: float = _r(1e-6, 0.01, unit="s", doc="base period dt of the loop")
    k_max: int | None = None
    """Heartbeat: force an event after this many check instants without one (None: off)."""
    beta_role: str = "trigger"
    sigma_role: str = "rbf_width"
    pst: str = "B2+B1"
    trigger: str = "petc"
    alpha_dot: str = "filtered"
    channels: str = "any"
    kb2_mode: str = "asymmetric"

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            v = getattr(self, name)
            if v not in allowed:
                raise ParamError(f"chen2023.{name} = {v!r} is not one of {', '.join(allowed)}")
        u_lo = _vec("u_lo", self.u_lo, None)
        n = u_lo.size
        if n < 1:
            raise ParamError("chen2023.u_lo must have at least one joint")
        object.__setattr__(self, "u_lo", u_lo)
        for name in ("u_hi", "d", "q_d_sup", "k_b2"):
            object.__setattr__(self, name, _vec(name, getattr(self, name), n))
        bad = np.nonzero(~(self.u_lo < self.u_hi))[0]
        if bad.size:
            i = int(bad[0])
            raise ParamError(f"chen2023.u_lo[{i}] = {self.u_lo[i]:g} must be below chen2023.u_hi[{i}] = {self.u_hi[i]:g}")
        c = np.array(self.centres, dtype=float)
        if c.ndim != 2 or c.shape[1] != 4 or c.shape[0] < 1 or not np.all(np.isfinite(c)):
            raise ParamError(f"chen2023.centres must be a finite (N, 4) array over [q, dq, alpha1, alpha1'], got shape {c.shape}")
        c.setflags(write=False)
        object.__setattr__(self, "centres", c)
        for f in dataclasses.fields(self):
            rng = f.metadata.get("range")
            if rng is not None:
                rng.check(f"chen2023.{f.name}", getattr(self, f.name))
        Range(0.0, math.inf, lo_open=True, unit="N m").check("chen2023.d", self.d)
        Range(0.0, self.k_c1, hi_open=True, unit="rad", doc="").check("chen2023.q_d_sup", self.q_d_sup)
        Range(0.0, self.k_c2, lo_open=True, hi_open=True, unit="rad/s").check("chen2023.k_b2", self.k_b2)
        if not self.rho_inf < self.rho0:
            raise ParamError(
                f"chen2023.rho_inf = {format_number(self.rho_inf)} must be below chen2023.rho0 = {format_number(self.rho0)}"
            )
        if self.beta_role == "trigger" and not self.beta < 1.0:
            raise ParamError(
                f"chen2023.beta = {format_number(self.beta)} is outside the allowed range [0, 1) (the relative trigger coefficient)"
            )
        if self.k_max is not None and (int(self.k_max) != self.k_max or self.k_max < 1):
            raise ParamError(f"chen2023.k_max = {self.k_max!r} must be None or an integer >= 1")
        _ = self.steps_per_check  # validates h against dt

    @property
    def n(self) -> int:
        return int(self.u_lo.size)

    @property
    def n_nodes(self) -> int:
        """RBF nodes per joint."""
        return int(self.centres.shape[0])

    @property
    def steps_per_check(self) -> int:
        """h/dt, an integer (refuses an h that is not a whole multiple of dt)."""
        return monitor_steps(self.h, self.dt, names=("chen2023.h", "chen2023.dt"))

    @property
    def beta_trigger(self) -> float:
        """Relative trigger coefficient in force (paper-map §9.2, beta_role)."""
        return self.beta if self.beta_role == "trigger" else self.beta_alt

    @property
    def learning_gain(self) -> float:
        """NN learning gain Gamma in force (paper-map §9.2, beta_role)."""
        return self.Gamma if self.beta_role == "trigger" else self.beta

    @property
    def rbf_width(self) -> float:
        """RBF width b_w in force (paper-map §9.2, sigma_role)."""
        return self.sigma if self.sigma_role == "rbf_width" else self.b_w

    @property
    def leakage(self) -> float:
        """sigma-modification sigma_W in force (paper-map §9.2, sigma_role)."""
        return self.sigma_W if self.sigma_role == "rbf_width" else self.sigma


def grid_centres(*axes: Any) -> np.ndarray:
    """The Cartesian grid of the per-dimension centre lists, shape (prod len, len(axes))."""
    return np.array(list(itertools.product(*[list(map(float, a)) for a in axes])), dtype=float)


def default_params(n: int, u_lo: Any, u_hi: Any, dt: float, T: float, **overrides: Any) -> Chen2023Params:
    """The paper's comparison values (Results, ``[chen2023adaptive]``) mapped per paper-map §9.2.

    Args:
        n: Joints.
        u_lo, u_hi: [N m] Torque limits (scalar or (n,)).
        dt: [s] Base period.
        T: [s] The proposed controller's prescribed time; T_s = T (paper-map §9.2).
        overrides: Any field of :class:`Chen2023Params`, e.g. ``q_d_sup=...``
            (the reference's sup |q_d,i|, which the caller knows; default 0).
    """
    k_c1 = 2 * math.pi / 3  # paper: k_c1 = 2 pi/3 * 1_7 (paper-map §9.2: position bound)
    k_c2 = math.pi / 3  # paper: k_c2 = pi/3 * 1_7 (paper-map §9.2: velocity bound)
    c1 = 10.0  # paper: c_1 = 10 (paper-map §9.2: step-1 gain)
    kw: dict[str, Any] = dict(
        u_lo=np.broadcast_to(np.asarray(u_lo, dtype=float), (n,)),
        u_hi=np.broadcast_to(np.asarray(u_hi, dtype=float), (n,)),
        # not in the paper: our choice. 3 centres per input dimension (paper-map §9.3 item 1),
        # spanning q in +-k_c1, dq and alpha1 in +-k_c2, alpha1' in +-c1 k_c2 (alpha1' ~ -c1 dz1).
        centres=grid_centres((-k_c1, 0.0, k_c1), (-k_c2, 0.0, k_c2), (-k_c2, 0.0, k_c2), (-c1 * k_c2, 0.0, c1 * k_c2)),
        d=np.full(n, 0.0241),  # paper: d = [0.0241, 0.0241, 0.0241]^T (three entries for a 7-DOF arm: broadcast)
        q_d_sup=np.zeros(n),  # the reference's; the caller should pass it (paper-map §9.1(a))
        k_b2=np.full(n, 0.5 * k_c2),  # not in the paper: our choice; only for kb2_mode = "constant"
        c1=c1,
        c2=26.0,  # paper: c_2 = 26 (paper-map §9.2: step-2 gain)
        k_c1=k_c1,
        k_c2=k_c2,
        chi=0.2,  # paper: chi = 0.2 (paper-map §9.2: B1 exponent)
        nu=2.6,  # paper: nu = 2.6 (paper-map §9.2: B2 exponent)
        rho0=0.8,  # paper: rho = 0.8 (paper-map §9.2: rho0 of B2) [rad]
        rho_inf=0.05,  # not in the paper: our choice [rad] (about 2.9 deg, 1/16 of rho0)
        T_s=float(T),  # paper-map §9.2: T_s = the proposed controller's T
        beta=0.01,  # paper: beta = 0.01 (paper-map §9.2: relative trigger coefficient)
        beta_alt=0.0,  # not in the paper: relative coefficient if beta is read as the learning rate
        Gamma=200.0,  # not in the paper: our choice (NN learning gain)
        sigma=1.0,  # paper: sigma = 1 (paper-map §9.2: RBF width b_w)
        b_w=1.0,  # not in the paper: RBF width if sigma is read as the sigma-modification
        sigma_W=1e-3,  # not in the paper: our choice (sigma-modification leakage) [1/s]
        eps_hat=0.1,  # not in the paper: our choice [N m] (~ the paper's largest disturbance entry)
        eps=0.01,  # not in the paper: our choice [rad/s]
        tau_f=0.002,  # not in the paper: our choice [s] (alpha1 command filter)
        h=0.0029,  # paper: mu = 0.0029 (paper-map §9.2: PETC monitoring period h) = 29 dt at dt = 1e-4
        k_max=None,  # not in the paper: no heartbeat
        dt=float(dt),
    )
    kw.update(overrides)
    return Chen2023Params(**kw)


@dataclass(frozen=True)
class Chen2023State:
    """Controller state between base steps.

    Attributes:
        W: NN weights, shape (n, N).
        a_f: [rad/s] Command-filter state of alpha1 (n,).
        tau: [N m] Held (unsaturated) torque, the last transmitted omega (n,).
        dq_r_prev: [rad/s] Previous dq_r (for q_d'' in ``alpha_dot = "analytic"``), (n,).
        k: Base steps taken so far (the next call is base step k).
        since_event: Check instants since the last event (for the heartbeat).
        first: True until the first call (t = 0), which is always an event.
    """

    W: np.ndarray
    a_f: np.ndarray
    tau: np.ndarray
    dq_r_prev: np.ndarray
    k: int = 0
    since_event: int = 0
    first: bool = True


class Chen2023Output(NamedTuple):
    """What one base step produces."""

    u: np.ndarray
    """[N m] applied input clip(tau, u_lo, u_hi)"""
    tau: np.ndarray
    """[N m] held (unsaturated) torque after this step's trigger decision"""
    omega: np.ndarray
    """[N m] the law's output now"""
    event: bool
    """some joint was updated at this step"""
    event_joint: np.ndarray
    """(n,) bool, which joints were updated"""
    monitored: bool
    """this step is a check instant s_j = j h (always True with trigger "off")"""
    z1: np.ndarray
    z2: np.ndarray
    alpha1: np.ndarray
    dalpha1: np.ndarray
    k1: np.ndarray
    """[rad] position barrier k_b1,i(t)"""
    k2: np.ndarray
    """[rad/s] velocity barrier on the side z2 lies on"""
    S: np.ndarray
    """(n, N) RBF activations S(Z_i)"""
    breach: bool
    """some |z| reached its barrier (clipped numerically)"""
    feasible: bool
    """|alpha1_i| < k_c2 and |q_d,i| <= q_d_sup_i for all i (paper-map §9.1(a))"""


def rbf(Z: np.ndarray, centres: np.ndarray, b_w: float) -> np.ndarray:
    """S_j(Z_i) = exp(-||Z_i - c_j||^2 / b_w^2) for Z of shape (n, 4): shape (n, N)."""
    diff = Z[:, None, :] - centres[None, :, :]
    return np.exp(-np.sum(diff * diff, axis=2) / (b_w * b_w))


def _rho(p: Chen2023Params, t: float) -> tuple[float, float, float]:
    """rho(t), rho'(t), rho''(t) of option B2 (paper-map §9.1(b))."""
    if t >= p.T_s:
        return p.rho_inf, 0.0, 0.0
    s = 1.0 - t / p.T_s
    a = p.rho0 - p.rho_inf
    return (
        a * s**p.nu + p.rho_inf,
        -a * p.nu / p.T_s * s ** (p.nu - 1.0),
        a * p.nu * (p.nu - 1.0) / p.T_s**2 * s ** (p.nu - 2.0),
    )


def _barrier(z: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Clipped z, D = k^2 - z^2, eta = z/D, V = 1/2 ln(k^2/D), and whether z was clipped."""
    lim = _GUARD * k
    breach = bool(np.any(np.abs(z) >= lim))
    zc = np.clip(z, -lim, lim)
    D = k * k - zc * zc
    return zc, D, zc / D, 0.5 * np.log(k * k / D), breach


def _pst_term(p: Chen2023Params, z: np.ndarray, eta: np.ndarray, V: np.ndarray) -> np.ndarray:
    """(pi/(chi T_s)) (V^(1-chi/2) + V^(1+chi/2)) / eta (option B1), 0 where |z| < 1e-12."""
    out = np.zeros_like(z)
    m = np.abs(z) >= _Z_ZERO
    g = math.pi / (p.chi * p.T_s)
    Vm = np.maximum(V[m], 0.0)
    out[m] = g * (Vm ** (1.0 - p.chi / 2) + Vm ** (1.0 + p.chi / 2)) / eta[m]
    return out


def _pst_term_dz(p: Chen2023Params, z: np.ndarray, k: np.ndarray) -> np.ndarray:
    """d/dz of :func:`_pst_term` for constant k (for the analytic alpha1' under B1)."""
    out = np.zeros_like(z)
    m = np.abs(z) >= _Z_ZERO
    zz, kk = z[m], k[m]
    D = kk * kk - zz * zz
    eta = zz / D
    V = 0.5 * np.log(kk * kk / D)
    deta = (kk * kk + zz * zz) / (D * D)
    a, b = 1.0 - p.chi / 2, 1.0 + p.chi / 2
    g = math.pi / (p.chi * p.T_s)
    out[m] = g * ((a * V ** (a - 1) + b * V ** (b - 1)) - (V**a + V**b) * deta / (eta * eta))
    return out


def _step1(p: Chen2023Params, obs: Observation) -> dict[str, Any]:
    """z1, the position barrier and alpha1 (paper-map §9.1(a), (b); §8.1(d))."""
    z1 = np.asarray(obs.q, dtype=float) - np.asarray(obs.q_r, dtype=float)
    k_static = p.k_c1 - p.q_d_sup
    if p.pst == "B1":
        k1, dk1, ddk1 = k_static, np.zeros(p.n), np.zeros(p.n)
    else:
        r, dr, ddr = _rho(p, float(obs.t))
        on_rho = r < k_static
        k1 = np.where(on_rho, r, k_static)
        dk1 = np.where(on_rho, dr, 0.0)
        ddk1 = np.where(on_rho, ddr, 0.0)
    zc, D1, eta1, V1, breach = _barrier(z1, k1)
    g = dk1 / k1 - p.c1
    alpha1 = np.asarray(obs.dq_r, dtype=float) + g * zc
    if p.pst == "B1":
        alpha1 = alpha1 - _pst_term(p, zc, eta1, V1)
    return dict(z1=z1, zc1=zc, k1=k1, dk1=dk1, ddk1=ddk1, D1=D1, eta1=eta1, V1=V1, g=g, alpha1=alpha1, breach=breach)


def initial_state(params: Chen2023Params, obs: Observation) -> Chen2023State:
    """State before the first call (t = 0): W = 0, the filter at alpha1(0), tau = 0."""
    s1 = _step1(params, obs)
    n = params.n
    return Chen2023State(
        W=np.zeros((n, params.n_nodes)),
        a_f=s1["alpha1"].copy(),
        tau=np.zeros(n),
        dq_r_prev=np.asarray(obs.dq_r, dtype=float).copy(),
    )


def step(params: Chen2023Params, state: Chen2023State, obs: Observation) -> tuple[Chen2023State, Chen2023Output]:
    """One base step dt: law, NN update, filter, and (at s_j = j h) the trigger.

    Args:
        params: Parameters.
        state: State after the previous call (or :func:`initial_state`).
        obs: Measurement and reference now (t = k dt).

    Returns:
        The new state and this step's output.
    """
    p = params
    n = p.n
    q = np.asarray(obs.q, dtype=float)
    dq = np.asarray(obs.dq, dtype=float)
    dq_r = np.asarray(obs.dq_r, dtype=float)
    s1 = _step1(p, obs)
    alpha1, eta1 = s1["alpha1"], s1["eta1"]

    # alpha1' (filtered or analytic), paper-map §8.1(e) / §12.4
    if p.alpha_dot == "filtered":
        dalpha1 = (alpha1 - state.a_f) / p.tau_f
        a_f_new = alpha1 + (state.a_f - alpha1) * math.exp(-p.dt / p.tau_f)
    else:
        ddq_r = np.zeros(n) if state.first else (dq_r - state.dq_r_prev) / p.dt
        dz1 = dq - dq_r
        dg = s1["ddk1"] / s1["k1"] - (s1["dk1"] / s1["k1"]) ** 2
        dalpha1 = ddq_r + dg * s1["zc1"] + s1["g"] * dz1
        if p.pst == "B1":
            dalpha1 = dalpha1 - _pst_term_dz(p, s1["zc1"], s1["k1"]) * dz1
        a_f_new = state.a_f

    # step 2: velocity barrier, RBF network, control (paper-map §9.1(c))
    z2 = dq - alpha1
    if p.kb2_mode == "asymmetric":
        k2 = np.where(z2 > 0, p.k_c2 - alpha1, p.k_c2 + alpha1)
        feasible_a = bool(np.all(np.abs(alpha1) < p.k_c2))
        k2 = np.maximum(k2, 1e-9)  # infeasible alpha1: the barrier collapses, breach is set
    else:
        k2 = p.k_b2.copy()
        feasible_a = bool(np.all(np.abs(alpha1) < p.k_c2))
    zc2, D2, eta2, V2, breach2 = _barrier(z2, k2)
    Z = np.stack([q, dq, alpha1, dalpha1], axis=1)
    S = rbf(Z, p.centres, p.rbf_width)
    kappa = np.zeros(n) if p.pst == "B2" else _pst_term(p, zc2, eta2, V2)
    nn = np.sum(state.W * S, axis=1)
    omega = -p.c2 * zc2 - kappa - D2 * eta1 - nn - p.eps_hat * np.tanh(zc2 / p.eps)
    W_new = state.W + p.dt * p.learning_gain * (S * eta2[:, None] - p.leakage * state.W)

    # periodic event trigger (paper-map §9.1(d))
    spc = p.steps_per_check
    if p.trigger == "off":
        monitored = True
        upd = np.ones(n, dtype=bool)
    else:
        monitored = state.k % spc == 0
        if not monitored:
            upd = np.zeros(n, dtype=bool)
        elif state.first:
            upd = np.ones(n, dtype=bool)
        else:
            viol = np.abs(omega - state.tau) >= p.beta_trigger * np.abs(omega) + p.d
            if p.k_max is not None and state.since_event + 1 >= p.k_max:
                viol = np.ones(n, dtype=bool)
            upd = np.full(n, bool(np.any(viol))) if p.channels == "any" else viol
    tau = np.where(upd, omega, state.tau)
    event = bool(np.any(upd))
    since = state.since_event
    if monitored and p.trigger == "petc":
        since = 0 if event else since + 1
    u = np.clip(tau, p.u_lo, p.u_hi)
    feasible = feasible_a and bool(np.all(np.abs(np.asarray(obs.q_r, dtype=float)) <= p.q_d_sup + 1e-12))

    new_state = replace(
        state, W=W_new, a_f=a_f_new, tau=tau, dq_r_prev=dq_r.copy(), k=state.k + 1, since_event=since, first=False
    )
    out = Chen2023Output(
        u=u,
        tau=tau,
        omega=omega,
        event=event,
        event_joint=upd,
        monitored=monitored,
        z1=s1["z1"],
        z2=z2,
        alpha1=alpha1,
        dalpha1=dalpha1,
        k1=s1["k1"],
        k2=k2,
        S=S,
        breach=bool(s1["breach"] or breach2),
        feasible=feasible,
    )
    return new_state, out
