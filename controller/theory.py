"""The paper's theoretical bounds, as small pure functions (numpy + stdlib only).

What the theory says about a parameter set, next to what a run measures
(``docs/paper-map.md`` §5):

- prescribed bound ``eps_bar`` (Theorem thm:petc_stab),
- the lumped-uncertainty bound ``delta_bar`` (eq "bound on uncer" in the proof
  of thm:petc_stab), the event-error bound ``kappa`` (eq "bound on u"),
- the barrier ratio ``a`` with ``||xi|| < a omega`` (Remark rm2),
- ``l_1 .. l_4``, ``l_M`` and the MIET lower bound ``nu`` (proof of Theorem
  thm:petc_miet, eq:petc_MIET),
- the monitoring-period bound ``h_star`` (Proposition
  thm:petc_upper_bound_h, eq:petc_MXIET).

The model constants (Properties prope2-prope3) are inputs: the controller
never knows them (Assumption ass:parameter); another module estimates them
from the robot model. Two quantities the derivation leaves open are inputs
too, "the value a run implies": ``r`` (a lower bound of lambda_min of the
saturation matrix S, i.e. min over the run of u_c_i / tau_c_i) and ``a_0``
(max over the run of ||xi|| / omega). With measured ``r`` and ``a_0`` the
bounds are a-posteriori figures, not a-priori guarantees.

The paper's derivation takes several shortcuts; each function's docstring
says which one it reproduces, and :func:`bounds` lists the choices made in
``TheoryBounds.notes``. The bounds are expected to be very conservative
(``docs/paper-map.md`` §5).

Units: SI, angles in rad. Norms are Euclidean (the paper's notation section).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .params import Limits, PetcParams
from .tbg import tbg

__all__ = [
    "NORM_J",
    "ModelConstants",
    "TbgPeaks",
    "TheoryBounds",
    "a_bound",
    "bounds",
    "box_norm",
    "d_bar_from",
    "delta_bar",
    "delta_terms",
    "e_r_bars",
    "eps_bar",
    "h_star",
    "initial_error_bounds",
    "kappa",
    "kappa_tight",
    "l_1",
    "l_2",
    "l_3",
    "l_4",
    "l_M",
    "nu",
    "nu_bar_from_limits",
    "tbg_peaks",
    "u_bar_from_limits",
]

NORM_J = math.sqrt(2.0)
"""||J|| for J = [-I_n; I_n] (eq:petc_control_policy)."""


# -- inputs ------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelConstants:
    """Model constants of Properties prope2-prope3.

    Any object with these attributes (or a mapping with these keys) is
    accepted by :func:`bounds`; ``l_lo`` and ``l_bar`` may be omitted and
    then default to 1/m_hi and 1/m_lo.

    Attributes:
        m_lo: [kg m^2] m_lo I <= M(q) (smallest eigenvalue of M over the box).
        m_hi: [kg m^2] M(q) <= m_hi I.
        l_lo: [1/(kg m^2)] l_lo I <= M^-1(q); 1/m_hi.
        l_bar: [1/(kg m^2)] M^-1(q) <= l_bar I, i.e. ||M^-1|| <= l_bar; 1/m_lo.
        c_bar: [kg m^2] ||C(q, dq)|| <= c_bar ||dq||.
        g_bar: [N m] ||G(q)|| <= g_bar.
        f_bar: [N m s/rad] ||F(dq)|| <= f_bar ||dq||.
    """

    m_lo: float
    m_hi: float
    l_lo: float | None = None
    l_bar: float | None = None
    c_bar: float = 0.0
    g_bar: float = 0.0
    f_bar: float = 0.0

    def __post_init__(self) -> None:
        for k in ("m_lo", "m_hi"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"model constant {k} = {v!r} must be finite and > 0")
        if self.l_lo is None:
            object.__setattr__(self, "l_lo", 1.0 / self.m_hi)
        if self.l_bar is None:
            object.__setattr__(self, "l_bar", 1.0 / self.m_lo)
        for k in ("m_lo", "m_hi", "l_lo", "l_bar"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"model constant {k} = {v!r} must be finite and > 0")
        for k in ("c_bar", "g_bar", "f_bar"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"model constant {k} = {v!r} must be finite and >= 0")
        if self.m_lo > self.m_hi:
            raise ValueError(f"m_lo = {self.m_lo:g} exceeds m_hi = {self.m_hi:g}")

    @classmethod
    def coerce(cls, obj: Any) -> ModelConstants:
        """A :class:`ModelConstants` from itself, a mapping, or any object with the attributes."""
        if isinstance(obj, cls):
            return obj
        names = ("m_lo", "m_hi", "l_lo", "l_bar", "c_bar", "g_bar", "f_bar")
        get = obj.get if isinstance(obj, Mapping) else (lambda k, d=None: getattr(obj, k, d))
        missing = [k for k in ("m_lo", "m_hi", "c_bar", "g_bar", "f_bar") if get(k, None) is None]
        if missing:
            raise ValueError(f"model constants lack {', '.join(missing)}")
        kw = {k: get(k, None) for k in names}
        return cls(**{k: (None if v is None else float(v)) for k, v in kw.items()})


def box_norm(lo: Any, hi: Any) -> float:
    """max ||x|| over the box lo <= x <= hi: the Euclidean norm of max(|lo_i|, |hi_i|)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    return float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))


def u_bar_from_limits(limits: Limits) -> float:
    """[N m] u_bar with ||u|| <= u_bar for u in [u_lo, u_hi] (eq:petc_saturation_function).

    The Euclidean norm of the per-joint max |u| limits: the smallest bound on
    ||u|| the box implies (the paper writes "||u|| <= u_bar" without saying
    which; a per-joint max would under-bound ||u|| by up to sqrt(n)).
    iiwa14_paper: 100 sqrt(7) = 264.58 N m.
    """
    return box_norm(limits.u_lo, limits.u_hi)


def nu_bar_from_limits(limits: Limits) -> float:
    """[rad/s] The paper's bar nu as it enters l_1: a bound on ||dq||.

    In the proof of thm:petc_miet, bar nu replaces ||dq|| in
    ||C(q, dq)|| <= c_bar ||dq|| (Property prope3), so it must bound the
    Euclidean norm of the velocity vector: the norm of the per-joint
    max(|dq_lo_i|, |dq_hi_i|) (not the max over joints, which would
    under-bound ||dq|| by up to sqrt(n)). iiwa14_paper: pi/3 sqrt(7) = 2.771 rad/s.
    """
    return box_norm(limits.dq_lo, limits.dq_hi)


def d_bar_from(d: Any) -> float:
    """[N m] d_bar = ||d|| of a constant disturbance (Assumption ass:disturbance)."""
    return float(np.linalg.norm(np.asarray(d, dtype=float)))


def initial_error_bounds(limits: Limits) -> tuple[float, float]:
    """([rad], [rad/s]) worst-case ||e(0)|| and ||e'(0)|| over the constraint box.

    q and q_r both lie in [q_lo, q_hi] (eq:petc_SI_constraints, Assumption
    ass:trajectory), so |e_i(0)| <= q_hi_i - q_lo_i; likewise for e'(0) with
    the velocity limits. The conservative default of :func:`bounds` when the
    run's own e(0), e'(0) are not given.
    """
    return (
        float(np.linalg.norm(limits.q_hi - limits.q_lo)),
        float(np.linalg.norm(limits.dq_hi - limits.dq_lo)),
    )


# -- Theorem thm:petc_stab ------------------------------------------------------------


def eps_bar(K_min: float, K_max: float, omega: float) -> float:
    """Prescribed bound on ||[e; e']|| for t >= T (Theorem thm:petc_stab).

    eps_bar = ((omega/K_min)^2 + (omega (K_max/K_min + 1))^2)^(1/2)

    The project's reading (``docs/paper-map.md`` §5 and §13). The paper's theorem
    statement has unbalanced parentheses, ``((omega/K)^2+omega(K̄/K+1))^2)^{1/2}``,
    and its proof a p-norm with p left open; the project takes p = 2 and the
    parentheses as above. Mixed units: a norm of [e [rad]; e' [rad/s]].

    Args:
        K_min, K_max: [1/s] Smallest and largest filter gain (eq:petc_filter).
        omega: [rad/s] Barrier radius.
    """
    _pos(K_min=K_min, K_max=K_max, omega=omega)
    return math.hypot(omega / K_min, omega * (K_max / K_min + 1.0))


def kappa(u_bar: float, T: float) -> float:
    """[N m] kappa of eq "bound on u": ||u_c - u|| < alpha ||u|| + beta(t) < u_bar + T.

    As the paper writes it. The shortcut: alpha < 1 gives alpha ||u|| < u_bar,
    and beta(t) = beta0 (T - t) <= beta0 T < T since beta0 < 1 (so "T" stands
    for 1 N m/s times T). :func:`kappa_tight` is the bound before the shortcut.

    Args:
        u_bar: [N m] Bound on ||u||.
        T: [s] Prescribed time.
    """
    return u_bar + T


def kappa_tight(alpha: float, beta0: float, u_bar: float, T: float) -> float:
    """[N m] alpha u_bar + beta0 T: the bound of eq "bound on u" before the paper's shortcut."""
    return alpha * u_bar + beta0 * T


@dataclass(frozen=True)
class TbgPeaks:
    """Maxima over t >= 0 of |p1'|, |p2'|, |p1''|, |p2''| of eq:petc_TBG, for a given T.

    Closed forms (s = t/T): |p1'| <= 15/(8T) at s = 1/2; |p2'| <= 1 at s = 0;
    |p1''| <= 10/(sqrt(3) T^2) at s = 1/2 -+ 1/(2 sqrt 3);
    |p2''| <= 3.9400/T at s = (16 - sqrt 76)/30.
    """

    dp1: float
    """[1/s]"""
    dp2: float
    """[-]"""
    ddp1: float
    """[1/s^2]"""
    ddp2: float
    """[1/s]"""


def tbg_peaks(T: float) -> TbgPeaks:
    """Peaks of the TBG's derivatives (eq:petc_TBG), evaluated with :func:`controller.tbg.tbg`
    at the endpoints and the interior critical points of each polynomial."""
    _pos(T=T)
    r3 = 1.0 / (2.0 * math.sqrt(3.0))
    s76 = math.sqrt(76.0)
    cand = (0.0, 0.5, 0.5 - r3, 0.5 + r3, (16.0 - s76) / 30.0, (16.0 + s76) / 30.0, 0.6, 1.0)
    g = [tbg(s * T, T) for s in cand]
    return TbgPeaks(
        dp1=max(abs(x.dp1) for x in g),
        dp2=max(abs(x.dp2) for x in g),
        ddp1=max(abs(x.ddp1) for x in g),
        ddp2=max(abs(x.ddp2) for x in g),
    )


def e_r_bars(e0_norm: float, de0_norm: float, T: float) -> tuple[float, float]:
    """(e_r1_bar [rad/s], e_r2_bar [rad/s^2]) of the proof of thm:petc_stab.

    e_r1_bar = max_t ||p1' e(0) + p2' e'(0)||, e_r2_bar = max_t ||p1'' e(0) + p2'' e'(0)||
    (the paper prints ``p2' e''(0)`` in e_r2_bar; the second derivative of
    p1 e(0) + p2 e'(0) is p1'' e(0) + p2'' e'(0), which we use). Bounded by the
    triangle inequality: e_r1_bar <= max|p1'| ||e(0)|| + max|p2'| ||e'(0)||, and
    likewise for e_r2_bar -- conservative, and needs only the norms.
    """
    pk = tbg_peaks(T)
    return pk.dp1 * e0_norm + pk.dp2 * de0_norm, pk.ddp1 * e0_norm + pk.ddp2 * de0_norm


def delta_terms(
    m_hi: float,
    c_bar: float,
    g_bar: float,
    f_bar: float,
    d_bar: float,
    K_max: float,
    dq_r_max: float,
    ddq_r_max: float,
    e_r1_bar: float,
    e_r2_bar: float,
) -> tuple[float, float, float, float]:
    """(delta_0, delta_1, delta_2, delta_3) [N m] of the proof of thm:petc_stab.

    With w = dq_r_max + e_r1_bar (the paper's q_r1_bar + e_r1_bar):

        delta_1 = m_hi (ddq_r_max + e_r2_bar) + c_bar w^2 + f_bar w + g_bar + d_bar
        delta_2 = c_bar w K_max
        delta_3 = m_hi K_max + c_bar w + f_bar
        delta_0 = c_bar K_max

    They are the coefficients of 1, ||eps||, ||deps||, ||eps|| ||deps|| in a
    bound of ||delta||, delta = C (xi - dq) + M (-ddq_r - dde_r + K deps) - G - F - d.
    The paper's delta writes ``K e'``; the derivation (M xi' with
    xi = deps + K eps) gives K deps, and only with deps do these four terms
    bound ||delta||: xi - dq = K eps - (dq_r + de_r) and
    ||dq|| <= w + ||deps||. (With e' literally, delta_1 would gain m_hi K_max e_r1_bar.)
    """
    w = dq_r_max + e_r1_bar
    d1 = m_hi * (ddq_r_max + e_r2_bar) + c_bar * w * w + f_bar * w + g_bar + d_bar
    d2 = c_bar * w * K_max
    d3 = m_hi * K_max + c_bar * w + f_bar
    d0 = c_bar * K_max
    return d0, d1, d2, d3


def delta_bar(
    m_hi: float,
    c_bar: float,
    g_bar: float,
    f_bar: float,
    d_bar: float,
    K_max: float,
    dq_r_max: float,
    ddq_r_max: float,
    e_r1_bar: float,
    e_r2_bar: float,
) -> float:
    """[N m] delta_bar = max{delta_0, delta_1, delta_2, delta_3} of eq "bound on uncer".

    ||delta|| <= delta_bar Upsilon with Upsilon = 4 max{1, ||eps||, ||deps||,
    ||eps|| ||deps||} (eq:petc_control_policy), because the sum of the four
    terms of :func:`delta_terms` times 1, ||eps||, ||deps||, ||eps|| ||deps||
    is at most 4 max{...} max{delta_i}.

    Args:
        m_hi: [kg m^2] Property prope2.
        c_bar, g_bar, f_bar: Property prope3.
        d_bar: [N m] ||d|| <= d_bar (Assumption ass:disturbance).
        K_max: [1/s] Largest filter gain.
        dq_r_max: [rad/s] ||dq_r|| <= dq_r_max (the paper's q_r1_bar, Assumption ass:trajectory).
        ddq_r_max: [rad/s^2] ||ddq_r|| <= ddq_r_max (the paper's q_r2_bar).
        e_r1_bar, e_r2_bar: see :func:`e_r_bars`.
    """
    return max(delta_terms(m_hi, c_bar, g_bar, f_bar, d_bar, K_max, dq_r_max, ddq_r_max, e_r1_bar, e_r2_bar))


def a_bound(delta_bar: float, kappa: float, r: float, rho: float, gamma2: float) -> float:
    """[-] a of Remark rm2: ||xi|| < a omega for all t.

    a = max{(delta_bar + kappa/4) / (r rho + delta_bar + kappa/4), gamma2 / (r rho + gamma2)}

    (from eq "norm of chi" in the proof of thm:petc_stab). a < 1 whenever
    r rho > 0; r = 0 gives a = 1 (no bound). In floating point a rounds to 1
    when delta_bar + kappa/4 dwarfs r rho.

    Args:
        delta_bar: [N m] eq "bound on uncer".
        kappa: [N m] eq "bound on u".
        r: [-] 0 <= r <= lambda_min(S) <= 1 (S of eq:petc_saturation_function).
            The paper only says such an r > 0 exists; we take "the value a run
            implies", min over the run of u_c_i / tau_c_i (1 if never saturated).
        rho: [N m] Barrier gain.
        gamma2: [-] Adaptation gain.
    """
    if not (0.0 <= r <= 1.0):
        raise ValueError(f"r = {r!r} must lie in [0, 1] (a lower bound of lambda_min(S))")
    x = delta_bar + kappa / 4.0
    return max(x / (r * rho + x), gamma2 / (r * rho + gamma2))


# -- Theorem thm:petc_miet ------------------------------------------------------------


def l_1(l_bar: float, u_bar: float, c_bar: float, nu_bar: float, omega: float, delta_bar: float) -> float:
    """[rad/s^2] l_1 = l_bar u_bar + l_bar c_bar nu_bar omega + l_bar delta_bar, ||xi'|| <= l_1
    (eq "bound on chidot" in the proof of thm:petc_miet).

    As the paper writes it, from M xi' = u - C xi + delta. The paper's
    shortcut: it uses delta_bar for ||delta||, although eq "bound on uncer"
    gives ||delta|| <= delta_bar Upsilon with Upsilon >= 4.
    """
    return l_bar * (u_bar + c_bar * nu_bar * omega + delta_bar)


def l_2(rho: float, l_1: float, a_0: float) -> float:
    """[N m rad/s^2, as the paper] l_2 = rho l_1 / (1 - a_0)^2 >= ||K_1'|| (eq "bound of Kdot").

    As the paper writes it. From the paper's own first inequality,
    ||K_1'|| <= rho omega ||xi'|| / (omega - ||xi||)^2 with ||xi|| = a_0 omega,
    the bound is rho l_1 / (omega (1 - a_0)^2): the paper's l_2 is omega times
    that, conservative for omega >= 1 only. a_0 >= 1 gives inf.

    Args:
        a_0: [-] The paper's "0 < a_0 < a with ||xi|| = a_0 omega"; we take the
            value a run implies, max over the run of ||xi|| / omega.
    """
    if a_0 >= 1.0:
        return math.inf
    return rho * l_1 / (1.0 - a_0) ** 2


def l_3(gamma1: float, gamma2: float, omega: float) -> float:
    """[rad/s^2] l_3 = gamma1 omega + gamma1 gamma2 ||J|| omega >= ||chi'||, ||J|| = sqrt(2)
    (proof of thm:petc_miet; uses ||chi|| < omega and ||xi|| < omega)."""
    return gamma1 * omega * (1.0 + gamma2 * NORM_J)


def l_4(omega: float, l_1: float, K_min: float, K_max: float) -> float:
    """l_4 = omega l_1 / K_min + omega^2 (1 + K_max/K_min) (1 + 2 K_max/K_min), |Upsilon'| <= 4 l_4
    (proof of thm:petc_miet, as the paper writes it; the paper's
    ``(1+K̄/K+K̄/K)`` is read as 1 + 2 K_max/K_min). Mixed units as in the paper."""
    k = K_max / K_min
    return omega * l_1 / K_min + omega**2 * (1.0 + k) * (1.0 + 2.0 * k)


def l_M(l_2: float, l_3: float, l_4: float, rho: float, a: float, omega: float) -> float:
    """l_M = l_2 (4 + sqrt(2) omega) + rho/(1 - a) (4 l_4 + sqrt(2) l_3), d||u_e||/dt < l_M
    (eq:petc_uedot_bound).

    As the paper writes it. Its shortcuts: Upsilon is taken as 4 (it is >= 4),
    ||chi|| ||J|| <= sqrt(2) omega, the saturation's S' tau_c is dropped
    (harmless: a saturated u_c_i is constant). inf when a >= 1 or l_2 is inf.
    """
    if a >= 1.0 or math.isinf(l_2):
        return math.inf
    return l_2 * (4.0 + NORM_J * omega) + rho / (1.0 - a) * (4.0 * l_4 + NORM_J * l_3)


def nu(alpha: float, u_bar: float, beta0: float, T: float, l_M: float) -> float:
    """[s] MIET lower bound nu = (alpha u_bar + beta0 T) / l_M (eq:petc_MIET; ``docs/paper-map.md`` §5).

    As the paper writes it. Caveat: the threshold alpha ||u|| + beta(t)
    is bounded *above* by alpha u_bar + beta0 T, whereas a lower bound on the
    IET needs a lower bound of the threshold (which is 0 at u = 0, t >= T).
    In PETC the IET is at least h anyway. 0 when l_M is inf.
    """
    return (alpha * u_bar + beta0 * T) / l_M


# -- Proposition thm:petc_upper_bound_h ------------------------------------------------


def h_star(a: float, omega: float, l_1: float) -> float:
    """[s] Upper bound of the monitoring period, h* = (1 - a) omega / l_1 (eq:petc_MXIET).

    <= 0 when a >= 1: then the proposition gives no bound (see :func:`bounds`).
    """
    return (1.0 - a) * omega / l_1


# -- composed -------------------------------------------------------------------------


@dataclass(frozen=True)
class TheoryBounds:
    """The theory's figures for one parameter set and one set of model constants.

    Fields that the theory leaves undefined (a >= 1, or a_0 >= 1) are None;
    ``notes`` says why.
    """

    # inputs, as used
    K_min: float
    """[1/s] min_i K_i (eq:petc_filter)."""
    K_max: float
    """[1/s] max_i K_i."""
    u_bar: float
    """[N m] ||u|| <= u_bar (default: :func:`u_bar_from_limits`)."""
    nu_bar: float
    """[rad/s] ||dq|| <= nu_bar, the paper's bar nu (default: :func:`nu_bar_from_limits`)."""
    d_bar: float
    """[N m] ||d|| <= d_bar (Assumption ass:disturbance)."""
    dq_r_max: float
    """[rad/s] ||dq_r|| <= dq_r_max (Assumption ass:trajectory, q_r1_bar)."""
    ddq_r_max: float
    """[rad/s^2] ||ddq_r|| <= ddq_r_max (q_r2_bar)."""
    e0_norm: float
    """[rad] ||e(0)|| used in e_r1_bar, e_r2_bar (default: worst case over the box)."""
    de0_norm: float
    """[rad/s] ||e'(0)|| used likewise."""
    r: float
    """[-] Lower bound of lambda_min(S) (proof of thm:petc_stab): the value a run implies."""
    a_0: float
    """[-] ||xi|| / omega in eq "bound of Kdot": the value a run implies (max over the run)."""
    h: float
    """[s] The monitoring period in force (``PetcParams.h_eff``)."""
    # Theorem thm:petc_stab, Remark rm2
    eps_bar: float
    """[rad, rad/s (norm of [e; e'])] Prescribed bound (thm:petc_stab, p = 2 reading)."""
    e_r1_bar: float
    """[rad/s] max_t ||p1' e(0) + p2' e'(0)|| (triangle-inequality bound)."""
    e_r2_bar: float
    """[rad/s^2] max_t ||p1'' e(0) + p2'' e'(0)|| (triangle-inequality bound)."""
    delta_terms: tuple[float, float, float, float]
    """[N m] (delta_0, delta_1, delta_2, delta_3) of the proof of thm:petc_stab."""
    delta_bar: float
    """[N m] max of delta_terms; ||delta|| <= delta_bar Upsilon (eq "bound on uncer")."""
    kappa: float
    """[N m] u_bar + T (eq "bound on u", the paper's shortcut)."""
    kappa_tight: float
    """[N m] alpha u_bar + beta0 T (eq "bound on u" before the shortcut; informative, unused)."""
    a: float
    """[-] ||xi|| < a omega (Remark rm2)."""
    xi_bound: float
    """[rad/s] a omega (Remark rm2)."""
    Pi_bound: float | None
    """[N m] rho a / (1 - a) >= Pi (Remark rm2); None if a >= 1."""
    # Theorem thm:petc_miet
    l_1: float
    """[rad/s^2] ||xi'|| <= l_1 (eq "bound on chidot")."""
    l_2: float
    """[paper's units] ||K_1'|| < l_2 (eq "bound of Kdot"); inf if a_0 >= 1."""
    l_3: float
    """[rad/s^2] ||chi'|| < l_3."""
    l_4: float
    """[mixed] |Upsilon'| <= 4 l_4."""
    l_M: float | None
    """[N m/s] d||u_e||/dt < l_M (eq:petc_uedot_bound); None if a >= 1 or a_0 >= 1."""
    nu: float | None
    """[s] MIET lower bound (eq:petc_MIET); None if l_M is None."""
    # Proposition thm:petc_upper_bound_h
    h_star: float | None
    """[s] h < h_star keeps ||xi|| < omega (eq:petc_MXIET); None if a >= 1."""
    h_below_h_star: bool | None
    """h < h_star; None if h_star is None."""
    a_ge_1: bool
    """True if a >= 1: the theory then gives no h_star, nu or l_M."""
    notes: tuple[str, ...]
    """Each choice made where the paper is open, and why a field is None."""


def bounds(
    params: PetcParams,
    constants: Any,
    *,
    u_bar: float | None = None,
    nu_bar: float | None = None,
    d_bar: float,
    dq_r_max: float,
    ddq_r_max: float,
    r: float,
    a_0: float,
    e0_norm: float | None = None,
    de0_norm: float | None = None,
) -> TheoryBounds:
    """Compose the paper's bounds for ``params`` and the model ``constants``.

    Args:
        params: The controller's parameters (K, rho, omega, gamma1, gamma2, T;
            alpha, beta0, h; the limits).
        constants: :class:`ModelConstants`, a mapping, or any object with
            attributes m_lo, m_hi, l_lo, l_bar, c_bar, g_bar, f_bar.
        u_bar: [N m] None: :func:`u_bar_from_limits` (norm of per-joint max |u|).
        nu_bar: [rad/s] None: :func:`nu_bar_from_limits` (norm of per-joint max |dq|).
        d_bar: [N m] ||d|| bound.
        dq_r_max, ddq_r_max: [rad/s], [rad/s^2] Bounds of ||dq_r||, ||ddq_r||.
        r: [-] In [0, 1]; the value a run implies (min over the run of u_c_i/tau_c_i).
        a_0: [-] >= 0; the value a run implies (max over the run of ||xi||/omega).
        e0_norm, de0_norm: [rad], [rad/s] ||e(0)||, ||e'(0)||; None: the worst
            case over the constraint box (:func:`initial_error_bounds`).
    """
    mc = ModelConstants.coerce(constants)
    law, trig, lim = params.law, params.trigger, params.limits
    for k, v in dict(d_bar=d_bar, dq_r_max=dq_r_max, ddq_r_max=ddq_r_max, a_0=a_0).items():
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{k} = {v!r} must be finite and >= 0")
    notes: list[str] = []
    K_min, K_max = float(np.min(law.K)), float(np.max(law.K))

    if u_bar is None:
        u_bar = u_bar_from_limits(lim)
        notes.append(f"u_bar = {u_bar:g} N m: Euclidean norm of the per-joint max |u| limits (||u|| over the saturation box).")
    else:
        notes.append(f"u_bar = {u_bar:g} N m: given by the caller.")
    if nu_bar is None:
        nu_bar = nu_bar_from_limits(lim)
        notes.append(
            f"nu_bar = {nu_bar:g} rad/s: Euclidean norm of the per-joint max |dq| limits, since in l_1 it "
            "bounds ||dq|| (Property prope3's ||C|| <= c_bar ||dq||)."
        )
    else:
        notes.append(f"nu_bar = {nu_bar:g} rad/s: given by the caller.")
    if e0_norm is None or de0_norm is None:
        box_e0, box_de0 = initial_error_bounds(lim)
        if e0_norm is None:
            e0_norm = box_e0
        if de0_norm is None:
            de0_norm = box_de0
        notes.append(
            f"||e(0)|| = {e0_norm:g} rad, ||e'(0)|| = {de0_norm:g} rad/s in e_r1_bar, e_r2_bar: "
            "a value not given is the worst case over the constraint box (conservative)."
        )
    e_r1, e_r2 = e_r_bars(e0_norm, de0_norm, law.T)
    notes.append(
        "e_r1_bar, e_r2_bar: max|p1'| ||e(0)|| + max|p2'| ||e'(0)|| (triangle inequality); "
        "e_r2_bar uses p2'' e'(0) where the paper prints p2' e''(0)."
    )
    notes.append("delta: the paper's 'K e'' read as K deps, as the derivation gives and delta_0..3 require.")

    terms = delta_terms(mc.m_hi, mc.c_bar, mc.g_bar, mc.f_bar, d_bar, K_max, dq_r_max, ddq_r_max, e_r1, e_r2)
    db = max(terms)
    kap = kappa(u_bar, law.T)
    notes.append(
        "kappa = u_bar + T as the paper writes it (alpha < 1, beta0 < 1); alpha u_bar + beta0 T "
        f"= {kappa_tight(trig.alpha, trig.beta0, u_bar, law.T):g} N m before the shortcut."
    )
    a = a_bound(db, kap, r, law.rho, law.gamma2)
    notes.append(f"r = {r:g}: the value a run implies (min of u_c_i/tau_c_i); the paper only says some r > 0 exists.")
    notes.append(f"a_0 = {a_0:g}: the value a run implies (max ||xi||/omega); the paper only says 0 < a_0 < a.")
    a_ge_1 = a >= 1.0
    if a_0 > a and not a_ge_1:
        notes.append(f"a_0 = {a_0:g} exceeds a = {a:g}: the run left the region ||xi|| < a omega the theory assumes.")

    L1 = l_1(mc.l_bar, u_bar, mc.c_bar, nu_bar, law.omega, db)
    notes.append("l_1 uses delta_bar for ||delta|| as the paper does (eq 'bound on uncer' has delta_bar Upsilon, Upsilon >= 4).")
    L2 = l_2(law.rho, L1, a_0)
    notes.append(
        "l_2 = rho l_1/(1-a_0)^2 as the paper writes it; its own first inequality gives rho l_1/(omega (1-a_0)^2)"
        + (" (the paper's form is then NOT conservative: omega < 1)." if law.omega < 1 else ".")
    )
    L3 = l_3(law.gamma1, law.gamma2, law.omega)
    L4 = l_4(law.omega, L1, K_min, K_max)
    notes.append("l_M as the paper writes it: Upsilon taken as 4 in l_2 (4 + sqrt2 omega), though Upsilon >= 4.")
    notes.append(
        "nu = (alpha u_bar + beta0 T)/l_M as the paper writes it; the threshold's upper bound stands "
        "where a lower bound is needed, so nu is the paper's figure, not a proven MIET (PETC's IET >= h anyway)."
    )

    LM: float | None
    NU: float | None
    HS: float | None
    PI: float | None
    if a_ge_1:
        LM = NU = HS = PI = None
        notes.append(
            f"a = {a:g} >= 1 (r rho = {r * law.rho:g} N m against delta_bar + kappa/4 = {db + kap / 4:g} N m): "
            "the theory gives no bound; h*, nu, l_M, Pi_bound are None."
        )
    else:
        PI = law.rho * a / (1.0 - a)
        HS = h_star(a, law.omega, L1)
        lm = l_M(L2, L3, L4, law.rho, a, law.omega)
        if math.isinf(lm):
            LM = NU = None
            notes.append(f"a_0 = {a_0:g} >= 1 (the run reached the barrier): l_2 is infinite; l_M and nu are None.")
        else:
            LM = lm
            NU = nu(trig.alpha, u_bar, trig.beta0, law.T, lm)

    h = params.h_eff
    return TheoryBounds(
        K_min=K_min,
        K_max=K_max,
        u_bar=float(u_bar),
        nu_bar=float(nu_bar),
        d_bar=float(d_bar),
        dq_r_max=float(dq_r_max),
        ddq_r_max=float(ddq_r_max),
        e0_norm=float(e0_norm),
        de0_norm=float(de0_norm),
        r=float(r),
        a_0=float(a_0),
        h=h,
        eps_bar=eps_bar(K_min, K_max, law.omega),
        e_r1_bar=e_r1,
        e_r2_bar=e_r2,
        delta_terms=terms,
        delta_bar=db,
        kappa=kap,
        kappa_tight=kappa_tight(trig.alpha, trig.beta0, u_bar, law.T),
        a=a,
        xi_bound=a * law.omega,
        Pi_bound=PI,
        l_1=L1,
        l_2=L2,
        l_3=L3,
        l_4=L4,
        l_M=LM,
        nu=NU,
        h_star=HS,
        h_below_h_star=None if HS is None else bool(h < HS),
        a_ge_1=a_ge_1,
        notes=tuple(notes),
    )


def _pos(**kw: float) -> None:
    for k, v in kw.items():
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{k} = {v!r} must be finite and > 0")
