"""Reference trajectories, vectorised over a time grid.

Pure numpy. Every generator takes a time array ``t`` [s] of shape (N,) and
returns arrays sampled on it: joint references ``(q, dq, ddq)`` of shape
(N, n), or the Cartesian deltoid ``(p, dp, ddp)`` of shape (N, 3).

- :func:`minjerk`: piecewise rest-to-rest minimum-jerk (degree 7) joint
  motion through waypoints. A single segment is the septic the paper's
  authors log (paper-map §10.2): q_0 + (q_f - q_0) s(t/T_f) with
  s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7, whose velocity,
  acceleration and jerk vanish at both ends.
- :func:`sine`, :func:`hold`: simple joint references.
- :func:`deltoid`: the "tricuspid" (three-cusped hypocycloid) of the paper's
  iiwa scenario, in Cartesian space (paper-map §10.1). ``server.engine.trajectories``
  turns it into joint references by inverse kinematics.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "minjerk_profile",
    "minjerk",
    "sine",
    "hold",
    "deltoid",
    "TrajectoryError",
]


class TrajectoryError(ValueError):
    """Bad reference arguments; the message names the argument and its shape."""


def _time(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise TrajectoryError(f"t must have shape (N,), got {t.shape}")
    return t


def _vector(name: str, x, n: int | None = None) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or (n is not None and x.shape[0] != n):
        want = "(n,)" if n is None else f"({n},)"
        raise TrajectoryError(f"{name} must have shape {want}, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise TrajectoryError(f"{name} must be finite, got {x}")
    return x


def minjerk_profile(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rest-to-rest minimum-jerk profile and its derivatives in tau.

    s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 on [0, 1]; clipped to
    s = 0 below 0 and s = 1 above 1 (derivatives 0 outside).

    Args:
        tau: Normalised time [-], any shape.

    Returns:
        s, ds/dtau, d2s/dtau2, d3s/dtau3, each of the shape of ``tau``.
    """
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    t2 = tau * tau
    t3 = t2 * tau
    # Horner in tau with the t^3 (or lower) factor taken out: the profile has a
    # fourfold root at 0, so its derivatives do too.
    s = t3 * tau * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    ds = t3 * (140.0 + tau * (-420.0 + tau * (420.0 - 140.0 * tau)))
    dds = t2 * (420.0 + tau * (-1680.0 + tau * (2100.0 - 840.0 * tau)))
    ddds = tau * (840.0 + tau * (-5040.0 + tau * (8400.0 - 4200.0 * tau)))
    return s, ds, dds, ddds


def minjerk(waypoints, durations, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Piecewise rest-to-rest minimum-jerk motion through waypoints.

    Segment j (from waypoint j to j + 1, duration T_j) starts at
    t_j = T_0 + ... + T_{j-1}; on it q = q_j + (q_{j+1} - q_j) s((t - t_j)/T_j)
    with :func:`minjerk_profile`. The arm comes to rest (dq = ddq = 0, zero
    jerk) at every waypoint. Before t = 0 the first waypoint is held, after
    the last segment the last one.

    Args:
        waypoints: Joint positions [rad], shape (m, n), m >= 1.
        durations: Segment durations [s], shape (m - 1,), each > 0.
        t: Time grid [s], shape (N,).

    Returns:
        q [rad], dq [rad/s], ddq [rad/s^2], each of shape (N, n).

    Raises:
        TrajectoryError: on bad shapes, non-finite values or durations <= 0.
    """
    t = _time(t)
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[0] < 1:
        raise TrajectoryError(f"waypoints must have shape (m, n) with m >= 1, got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise TrajectoryError("waypoints must be finite")
    m, n = W.shape
    D = np.asarray(durations, dtype=float).reshape(-1)
    if D.shape != (m - 1,):
        raise TrajectoryError(f"durations must have shape ({m - 1},) for {m} waypoints, got {D.shape}")
    if np.any(~np.isfinite(D)) or np.any(D <= 0.0):
        raise TrajectoryError(f"durations must be finite and > 0 [s], got {D.tolist()}")

    N = t.shape[0]
    if m == 1:
        return np.tile(W[0], (N, 1)), np.zeros((N, n)), np.zeros((N, n))

    starts = np.concatenate(([0.0], np.cumsum(D)))  # (m,)
    # Segment index of each sample; samples outside [0, end] are clamped to
    # the first / last segment, where the profile's clipping holds the ends.
    j = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, m - 2)
    Tj = D[j]
    s, ds, dds, _ = minjerk_profile((t - starts[j]) / Tj)
    dW = (W[1:] - W[:-1])[j]  # (N, n)
    q = W[j] + dW * s[:, None]
    dq = dW * (ds / Tj)[:, None]
    ddq = dW * (dds / (Tj * Tj))[:, None]
    return q, dq, ddq


def sine(center, amplitude, frequency_hz, phase, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-joint sinusoid q = c + a sin(2 pi f t + phi).

    Args:
        center: c [rad], shape (n,).
        amplitude: a [rad], shape (n,).
        frequency_hz: f [Hz], scalar or shape (n,).
        phase: phi [rad], scalar or shape (n,).
        t: Time grid [s], shape (N,).

    Returns:
        q [rad], dq [rad/s], ddq [rad/s^2], each of shape (N, n).
    """
    t = _time(t)
    c = _vector("center", center)
    n = c.shape[0]
    a = _vector("amplitude", amplitude, n)
    f = _vector("frequency_hz", np.broadcast_to(np.asarray(frequency_hz, float), (n,)), n)
    phi = _vector("phase", np.broadcast_to(np.asarray(phase, float), (n,)), n)
    w = 2.0 * np.pi * f
    arg = t[:, None] * w + phi
    sn, cs = np.sin(arg), np.cos(arg)
    return c + a * sn, a * w * cs, -a * w * w * sn


def hold(q, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant joint reference.

    Args:
        q: Held position [rad], shape (n,).
        t: Time grid [s], shape (N,).

    Returns:
        q [rad], dq = 0 [rad/s], ddq = 0 [rad/s^2], each of shape (N, n).
    """
    t = _time(t)
    q = _vector("q", q)
    N, n = t.shape[0], q.shape[0]
    return np.tile(q, (N, 1)), np.zeros((N, n)), np.zeros((N, n))


def deltoid(center, e1, e2, radius, period, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deltoid ("tricuspid", Steiner's three-cusped hypocycloid) path.

    With theta = 2 pi t / period (paper-map §10.1):
    p = c + r (2 cos theta + cos 2 theta) e1 + r (2 sin theta - sin 2 theta) e2.
    It starts at the cusp c + 3 r e1 with zero speed; the speed is
    |dp| = 4 r omega |sin(3 theta / 2)|, zero at the three cusps (radius 3 r)
    and 4 r omega at the inner sides' midpoints (radius r).

    Args:
        center: c [m], shape (3,).
        e1: First in-plane unit vector [-], shape (3,).
        e2: Second in-plane unit vector [-], shape (3,), orthogonal to e1.
        radius: r [m] > 0 (the rolling circle's radius; cusps at 3 r).
        period: Time of one full loop [s] > 0.
        t: Time grid [s], shape (N,).

    Returns:
        p [m], dp [m/s], ddp [m/s^2], each of shape (N, 3).

    Raises:
        TrajectoryError: on bad shapes, r or period <= 0, or e1, e2 not
            orthonormal (to 1e-9).
    """
    t = _time(t)
    c = _vector("center", center, 3)
    e1 = _vector("e1", e1, 3)
    e2 = _vector("e2", e2, 3)
    if abs(np.dot(e1, e1) - 1) > 1e-9 or abs(np.dot(e2, e2) - 1) > 1e-9 or abs(np.dot(e1, e2)) > 1e-9:
        raise TrajectoryError(f"e1, e2 must be orthonormal, got e1={e1.tolist()}, e2={e2.tolist()}")
    r = float(radius)
    period = float(period)
    if not (np.isfinite(r) and r > 0):
        raise TrajectoryError(f"radius must be > 0 [m], got {radius}")
    if not (np.isfinite(period) and period > 0):
        raise TrajectoryError(f"period must be > 0 [s], got {period}")
    w = 2.0 * np.pi / period
    th = w * t
    c1, s1 = np.cos(th), np.sin(th)
    c2, s2 = np.cos(2 * th), np.sin(2 * th)
    a1 = r * (2 * c1 + c2)
    a2 = r * (2 * s1 - s2)
    da1 = -2 * r * w * (s1 + s2)
    da2 = 2 * r * w * (c1 - c2)
    dda1 = -2 * r * w * w * (c1 + 2 * c2)
    dda2 = -2 * r * w * w * (s1 - 2 * s2)
    p = c + a1[:, None] * e1 + a2[:, None] * e2
    dp = da1[:, None] * e1 + da2[:, None] * e2
    ddp = dda1[:, None] * e1 + dda2[:, None] * e2
    return p, dp, ddp
