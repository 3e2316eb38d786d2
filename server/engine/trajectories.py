"""Joint references q_r(t), q_r'(t) sampled on the loop's time grid.

A preset's ``reference`` section (already validated, as a plain dict) names
one of four kinds:

- ``tricuspid``: the paper's iiwa scenario. A deltoid ("tricuspid",
  paper-map §10.1) of the end effector (the ``ee`` site) in a Cartesian
  plane, turned into joint references by closed-loop inverse kinematics
  (CLIK) on the robot's MJCF, loaded with pinocchio:

      dq_d = J+ (dp_d + k_p (p_d - p(q_d))) + (I - J+ J) k_0 (posture - q_d)

  with the damped least-squares inverse J+ = J^T (J J^T + lambda^2 I)^-1 of
  the 3 x n position Jacobian (a 3-D task: the orientation is left to the
  redundancy, which the posture term keeps near ``posture``). The position
  feedback k_p keeps p(q_d) on the path; nothing drifts.
  The ODE is integrated with RK4 on a coarse grid (``ik_dt``, 1 ms by
  default) and brought to the requested grid by C1 cubic Hermite
  interpolation of (q_d, dq_d) at the knots, so the returned dq_r is exactly
  the time derivative of the returned q_r. Pure-Python CLIK at the base rate
  of 0.1 ms would cost 100 000 Jacobians for a 10 s run; on the coarse grid
  the reference of a 10 s run takes a fraction of a second, and the Hermite
  error (O(ik_dt^4)) is far below the 1e-4 m tolerance, which is checked on
  every sample of the requested grid.
  The integration starts from a static IK solution near ``posture`` that
  puts the ee on p_d(0) (the CLIK's own equilibrium with p_d frozen), so
  q_r(0) is consistent and dq_r(0) is ~0, as the deltoid starts at a cusp.
- ``minjerk``: piecewise rest-to-rest minimum-jerk joint motion
  (:func:`controller.reference.minjerk`).
- ``hold`` and ``sine``: :func:`controller.reference.hold`, ``sine``.

:func:`reference_report` gives the margins of a sampled reference to the
joint position and velocity limits.
"""

from __future__ import annotations

import os
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from controller import reference as _ref

__all__ = [
    "REFERENCE_KINDS",
    "PLANES",
    "ReferenceSpecError",
    "TricuspidIK",
    "sample_reference",
    "tricuspid_ik",
    "ee_positions",
    "load_pin_model",
    "reference_report",
]

REFERENCE_KINDS = ("tricuspid", "minjerk", "hold", "sine")
"""The ``kind`` values a preset's ``reference`` section may take."""

PLANES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "xy": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "yz": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "xz": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
}
"""Plane name -> (e1, e2) in the robot's base frame. The deltoid starts at
the cusp ``center + 3 radius e1``."""

EE_NAME = "ee"
"""Name of the end-effector site in the project's MJCF files."""

P_TOL = 1e-4
"""Largest allowed Cartesian IK error |p(q_r) - p_d| [m] on the sample grid."""


class ReferenceSpecError(ValueError):
    """A reference that cannot be built; the message says what and why.

    (Not ``ReferenceError``: that name is a Python builtin.)
    """


# --------------------------------------------------------------------------
# pinocchio model and kinematics
# --------------------------------------------------------------------------


def load_pin_model(xml: str):
    """Build a pinocchio model and the ee frame from MJCF text.

    pinocchio reads MJCF from a file only, so the text goes through a
    temporary file. The model is for kinematics only: the ``<asset>`` section
    and mesh geoms are dropped (relative mesh paths cannot break the load)
    and a body without ``<inertial>`` gets a placeholder one; use another
    loader for dynamics.

    Args:
        xml: MJCF text of the robot.

    Returns:
        (model, frame_id, offset): the pinocchio model, the id of the frame
        the ee hangs on and the ee position [m] in that frame (zero if the
        ``ee`` site is itself a pinocchio frame, else the site's offset in
        its parent body).
    """
    import pinocchio as pin

    root = ET.fromstring(xml)
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "asset" or (child.tag == "geom" and child.get("type") == "mesh"):
                parent.remove(child)
    # pinocchio insists on an inertia for every body, also for a fixed base
    # without <inertial> under inertiafromgeom="false" (the FR3's link0).
    # Kinematics do not depend on it, so a placeholder will do.
    for body in root.iter("body"):
        if body.find("inertial") is None:
            ET.SubElement(body, "inertial", pos="0 0 0", mass="1", diaginertia="1 1 1")
    # The site offset, in case pinocchio does not turn sites into frames.
    site_body, site_pos = None, np.zeros(3)
    for body in root.iter("body"):
        for site in body.findall("site"):
            if site.get("name") == EE_NAME:
                site_body = body.get("name")
                site_pos = np.array([float(x) for x in site.get("pos", "0 0 0").split()])
    fd, path = tempfile.mkstemp(suffix=".xml")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(ET.tostring(root, encoding="unicode"))
        model = pin.buildModelFromMJCF(path)
    finally:
        os.unlink(path)
    if model.existFrame(EE_NAME):
        return model, model.getFrameId(EE_NAME), np.zeros(3)
    if site_body is None or not model.existFrame(site_body):
        names = [f.name for f in model.frames]
        raise ReferenceSpecError(f"no site {EE_NAME!r} in the MJCF (pinocchio frames: {names})")
    return model, model.getFrameId(site_body), site_pos


def ee_positions(model, frame_id: int, offset: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """End-effector positions for many configurations (pinocchio forward kinematics).

    Args:
        model: pinocchio model.
        frame_id: Frame the ee hangs on.
        offset: ee position in that frame [m], shape (3,).
        Q: Configurations [rad], shape (N, nq).

    Returns:
        p [m], shape (N, 3), in the base (world) frame.
    """
    import pinocchio as pin

    Q = np.asarray(Q, dtype=float)
    offset = np.asarray(offset, dtype=float)
    data = model.createData()
    out = np.empty((Q.shape[0], 3))
    for k in range(Q.shape[0]):
        pin.framesForwardKinematics(model, data, Q[k])
        out[k] = data.oMf[frame_id].act(offset)
    return out


# --------------------------------------------------------------------------
# tricuspid by CLIK
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class TricuspidIK:
    """Result of :func:`tricuspid_ik`.

    Attributes:
        q: Joint reference q_r [rad], shape (N, n).
        dq: Its time derivative dq_r [rad/s], shape (N, n).
        p_d: Desired ee positions [m], shape (N, 3).
        p: ee positions p(q_r) [m], shape (N, 3).
        p_err_max: max_k |p(q_r(t_k)) - p_d(t_k)| [m].
        q0: Static IK solution q_r(0) [rad], shape (n,).
        seconds: Wall time of the whole computation [s].
    """

    q: np.ndarray
    dq: np.ndarray
    p_d: np.ndarray
    p: np.ndarray
    p_err_max: float
    q0: np.ndarray
    seconds: float


def _hermite(tk: np.ndarray, Qk: np.ndarray, dQk: np.ndarray, t: np.ndarray):
    """C1 cubic Hermite interpolation on a uniform knot grid; dq is its derivative."""
    H = tk[1] - tk[0]
    i = np.clip(np.floor((t - tk[0]) / H).astype(int), 0, len(tk) - 2)
    s = ((t - tk[i]) / H)[:, None]
    s2, s3 = s * s, s * s * s
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = s3 - 2 * s2 + s
    h01 = -2 * s3 + 3 * s2
    h11 = s3 - s2
    q0, q1, m0, m1 = Qk[i], Qk[i + 1], dQk[i] * H, dQk[i + 1] * H
    q = h00 * q0 + h10 * m0 + h01 * q1 + h11 * m1
    dh00 = 6 * s2 - 6 * s
    dh10 = 3 * s2 - 4 * s + 1
    dh01 = -dh00
    dh11 = 3 * s2 - 2 * s
    dq = (dh00 * q0 + dh10 * m0 + dh01 * q1 + dh11 * m1) / H
    return q, dq


def _solve3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a 3 x 3 system by Cramer's rule on Python floats.

    np.linalg.solve costs ~10 us of overhead per call, most of the CLIK's
    time budget; this is ~2 us. A is J J^T + lambda^2 I, symmetric positive
    definite, so det > 0.
    """
    (a, b_, c), (d, e, f), (g, h, i) = A.tolist()
    x, y, z = b.tolist()
    c0 = e * i - f * h
    c1 = f * g - d * i
    c2 = d * h - e * g
    det = a * c0 + b_ * c1 + c * c2
    return np.array(
        (
            (c0 * x + (c * h - b_ * i) * y + (b_ * f - c * e) * z) / det,
            (c1 * x + (a * i - c * g) * y + (c * d - a * f) * z) / det,
            (c2 * x + (b_ * g - a * h) * y + (a * e - b_ * d) * z) / det,
        )
    )


def tricuspid_ik(
    xml: str,
    center,
    radius: float,
    period: float,
    plane: str,
    posture,
    t: np.ndarray,
    *,
    kp: float = 50.0,
    k0: float = 1.0,
    damping: float = 1e-3,
    ik_dt: float = 1e-3,
) -> TricuspidIK:
    """Joint references for the deltoid of the ee by CLIK (see module doc).

    Args:
        xml: MJCF text of the robot (with an ``ee`` site).
        center: Deltoid centre [m] in the base frame, shape (3,).
        radius: Deltoid radius r [m] (cusps at 3 r from the centre).
        period: Time of one loop [s].
        plane: ``"xy"``, ``"yz"`` or ``"xz"`` (:data:`PLANES`).
        posture: Null-space posture [rad], shape (n,); also the static IK's
            initial guess.
        t: Sample times [s], shape (N,), all >= 0.
        kp: CLIK position gain [1/s].
        k0: Null-space posture gain [1/s].
        damping: lambda of the damped least squares [m].
        ik_dt: RK4 step of the CLIK [s] (the knot spacing of the Hermite
            interpolation).

    Returns:
        A :class:`TricuspidIK`.

    Raises:
        ReferenceSpecError: bad arguments, static IK that does not converge, or
            an IK error above :data:`P_TOL` on the sample grid.
    """
    import pinocchio as pin

    wall = time.perf_counter()
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ReferenceSpecError(f"t must have shape (N,) with N >= 1, got {t.shape}")
    if np.min(t) < 0:
        raise ReferenceSpecError(f"t must be >= 0 [s] (the path starts at t = 0), got min {np.min(t)}")
    if plane not in PLANES:
        raise ReferenceSpecError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    e1, e2 = (np.array(v) for v in PLANES[plane])

    model, fid, offset = load_pin_model(xml)
    data = model.createData()
    n = model.nv
    posture = np.asarray(posture, dtype=float)
    if posture.shape != (n,):
        raise ReferenceSpecError(f"posture must have shape ({n},) for this robot, got {posture.shape}")
    lam2 = damping * damping
    I3 = np.eye(3)
    LWA = pin.LOCAL_WORLD_ALIGNED

    has_offset = bool(np.any(offset))

    def kin(q):
        J6 = pin.computeFrameJacobian(model, data, q, fid, LWA)
        oMf = data.oMf[fid]
        if not has_offset:
            return oMf.translation.copy(), J6[:3]
        # A point offset from the frame origin moves with v + w x (R o).
        ro = oMf.rotation @ offset
        return oMf.translation + ro, J6[:3] - np.cross(ro, J6[3:].T).T

    def clik(q, p, J, v, beta):
        """J+ v + (I - J+ J) beta z, z = posture - q, with one 3 x 3 solve:
        = beta z + J^T (J J^T + lambda^2 I)^-1 (v - beta J z)."""
        z = posture - q
        return beta * z + J.T @ _solve3(J @ J.T + lam2 * I3, v - beta * (J @ z))

    # Static IK: the CLIK's equilibrium with p_d frozen at p_d(0), found by
    # Newton steps on the position and a relaxed pull towards the posture.
    # The damping leaves an O(lambda^2) position residual at that
    # equilibrium, so a few plain Newton steps (no posture pull) finish it.
    p_d0 = _ref.deltoid(center, e1, e2, radius, period, np.zeros(1))[0][0]  # the cusp c + 3 r e1
    q = posture.copy()
    for _ in range(500):
        p, J = kin(q)
        dq = clik(q, p, J, p_d0 - p, 0.5)
        q = q + dq
        if np.linalg.norm(dq) < 1e-10:
            break
    for _ in range(5):
        p, J = kin(q)
        q = q + clik(q, p, J, p_d0 - p, 0.0)
    p, _ = kin(q)
    if np.linalg.norm(p_d0 - p) > 1e-9:
        raise ReferenceSpecError(
            f"static IK from the posture did not reach p_d(0) = {p_d0.tolist()} m "
            f"(left {np.linalg.norm(p_d0 - p):.3g} m): is the deltoid within reach?"
        )
    q0 = q.copy()

    # CLIK with RK4 on the knot grid; p_d, dp_d at knots and midpoints at once.
    t_end = float(np.max(t))
    K = max(1, int(np.ceil(t_end / ik_dt - 1e-9)))
    H = t_end / K if t_end > 0 else ik_dt
    tk = np.arange(K + 1) * H
    th = np.arange(2 * K + 1) * (H / 2)
    P, dP, _ = _ref.deltoid(center, e1, e2, radius, period, th)

    def f(q, i):
        p, J = kin(q)
        return clik(q, p, J, dP[i] + kp * (P[i] - p), k0)

    Qk = np.empty((K + 1, n))
    dQk = np.empty((K + 1, n))
    q = q0
    for k in range(K):
        i = 2 * k
        k1 = f(q, i)
        dQk[k] = k1
        Qk[k] = q
        k2 = f(q + 0.5 * H * k1, i + 1)
        k3 = f(q + 0.5 * H * k2, i + 1)
        k4 = f(q + H * k3, i + 2)
        q = q + (H / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    Qk[K] = q
    dQk[K] = f(q, 2 * K)

    q_r, dq_r = _hermite(tk, Qk, dQk, t)
    p_d = _ref.deltoid(center, e1, e2, radius, period, t)[0]
    p_q = ee_positions(model, fid, offset, q_r)
    err = float(np.max(np.linalg.norm(p_q - p_d, axis=1)))
    if err > P_TOL:
        raise ReferenceSpecError(
            f"tricuspid IK error {err:.3g} m exceeds {P_TOL:g} m: the path passes near a "
            "singularity or out of reach; move the centre, shrink the radius or change the posture"
        )
    return TricuspidIK(q_r, dq_r, p_d, p_q, err, q0, time.perf_counter() - wall)


# --------------------------------------------------------------------------
# public entry points
# --------------------------------------------------------------------------


def sample_reference(spec: Mapping, t: np.ndarray, *, xml: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sample a preset's reference on a time grid.

    Args:
        spec: The preset's validated ``reference`` section as a plain dict;
            ``kind`` is one of :data:`REFERENCE_KINDS`:
            ``{kind: tricuspid, center [m] (3,), radius [m], period [s],
            plane, posture [rad] (n,)}``, ``{kind: minjerk, waypoints [rad]
            (m, n), durations [s] (m-1,)}``, ``{kind: hold, q [rad] (n,)}``,
            ``{kind: sine, center [rad], amplitude [rad], frequency_hz [Hz],
            phase [rad]}``.
        t: Sample times [s], shape (N,), e.g. t_k = k dt.
        xml: MJCF text of the robot; required for ``tricuspid``.

    Returns:
        q_r [rad], dq_r [rad/s], each of shape (N, n).

    Raises:
        ReferenceSpecError: unknown kind, missing fields or an infeasible
            tricuspid.
    """
    kind = spec.get("kind")
    if kind not in REFERENCE_KINDS:
        raise ReferenceSpecError(f"reference kind must be one of {list(REFERENCE_KINDS)}, got {kind!r}")
    need = {
        "tricuspid": ("center", "radius", "period", "plane", "posture"),
        "minjerk": ("waypoints", "durations"),
        "hold": ("q",),
        "sine": ("center", "amplitude", "frequency_hz", "phase"),
    }[kind]
    missing = [k for k in need if k not in spec]
    if missing:
        raise ReferenceSpecError(f"reference kind {kind!r} needs {list(need)}; missing {missing}")
    try:
        if kind == "tricuspid":
            if xml is None:
                raise ReferenceSpecError("a tricuspid reference needs the robot's MJCF text (xml=...)")
            r = tricuspid_ik(xml, spec["center"], spec["radius"], spec["period"], spec["plane"], spec["posture"], t)
            return r.q, r.dq
        if kind == "minjerk":
            q, dq, _ = _ref.minjerk(spec["waypoints"], spec["durations"], t)
        elif kind == "hold":
            q, dq, _ = _ref.hold(spec["q"], t)
        else:
            phase = 0.0 if spec["phase"] is None else spec["phase"]  # the schema's null: zeros
            q, dq, _ = _ref.sine(spec["center"], spec["amplitude"], spec["frequency_hz"], phase, t)
    except _ref.TrajectoryError as exc:
        raise ReferenceSpecError(f"reference {kind!r}: {exc}") from exc
    return q, dq


def reference_report(q_r, dq_r, q_lo, q_hi, dq_lo, dq_hi) -> dict:
    """Margins of a sampled reference to the joint limits.

    A margin is the distance to the nearer limit over the whole run; a
    negative margin means the reference itself leaves the box (and the
    prescribed-time problem has no feasible solution).

    Args:
        q_r: Joint reference [rad], shape (N, n).
        dq_r: Its velocity [rad/s], shape (N, n).
        q_lo, q_hi: Position limits [rad], shape (n,).
        dq_lo, dq_hi: Velocity limits [rad/s], shape (n,).

    Returns:
        Plain-Python dict (JSON-ready): per joint lists ``q_margin_lo``,
        ``q_margin_hi``, ``q_margin`` [rad], ``dq_margin_lo``,
        ``dq_margin_hi``, ``dq_margin`` [rad/s], ``q_min``, ``q_max``,
        ``dq_abs_max``; scalars ``q_margin_min``, ``dq_margin_min`` and
        ``inside`` (True if every margin is > 0).
    """
    q_r = np.asarray(q_r, dtype=float)
    dq_r = np.asarray(dq_r, dtype=float)
    if q_r.ndim != 2 or dq_r.shape != q_r.shape:
        raise ReferenceSpecError(f"q_r and dq_r must have the same shape (N, n), got {q_r.shape}, {dq_r.shape}")
    n = q_r.shape[1]
    lim = {}
    for name, v in (("q_lo", q_lo), ("q_hi", q_hi), ("dq_lo", dq_lo), ("dq_hi", dq_hi)):
        a = np.broadcast_to(np.asarray(v, dtype=float), (n,))
        lim[name] = a
    qml = np.min(q_r - lim["q_lo"], axis=0)
    qmh = np.min(lim["q_hi"] - q_r, axis=0)
    dml = np.min(dq_r - lim["dq_lo"], axis=0)
    dmh = np.min(lim["dq_hi"] - dq_r, axis=0)
    qm = np.minimum(qml, qmh)
    dm = np.minimum(dml, dmh)
    return {
        "q_margin_lo": qml.tolist(),
        "q_margin_hi": qmh.tolist(),
        "q_margin": qm.tolist(),
        "dq_margin_lo": dml.tolist(),
        "dq_margin_hi": dmh.tolist(),
        "dq_margin": dm.tolist(),
        "q_min": np.min(q_r, axis=0).tolist(),
        "q_max": np.max(q_r, axis=0).tolist(),
        "dq_abs_max": np.max(np.abs(dq_r), axis=0).tolist(),
        "q_margin_min": float(np.min(qm)),
        "dq_margin_min": float(np.min(dm)),
        "inside": bool(np.all(qm > 0) and np.all(dm > 0)),
    }
