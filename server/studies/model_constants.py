"""Model constants of the paper's Properties prope2-prope3, from the plant's own MJCF.

The PETC law does not know M, C, G or F, but its guarantees (docs/paper-map.md §5:
prescribed bound, MIET lower bound nu, monitoring bound h*) are stated in
terms of the constants of

- Property prope2: m_lo I <= M(q) <= m_hi I and l_lo I <= M(q)^-1 <= l_bar I;
- Property prope3: ||C(q, dq)|| <= c_bar ||dq||, ||G(q)|| <= g_bar,
  ||F(dq)|| <= f_bar ||dq||,

over the constraint box q_lo <= q <= q_hi, dq_lo <= dq <= dq_hi.

**One model, two engines.** pinocchio loads the very MJCF text MuJoCo runs
(:attr:`server.engine.plant.MujocoPlant.xml`, payload included), through
:func:`server.engine.trajectories.load_pin_model`. What had to be matched
(pinocchio 4.1.0, MuJoCo 4.0.1):

- *Armature.* MuJoCo's joint-space inertia (``mj_fullM``) has the joint
  armature on its diagonal. ``pin.buildModelFromMJCF`` fills
  ``model.armature`` from the MJCF and ``pin.crba`` adds it; we still set
  ``armature`` (and ``damping``, ``friction``) from MuJoCo's *compiled* model
  (``dof_armature``, ``dof_damping``, ``dof_frictionloss``) so defaults
  classes or future parser changes cannot make the two differ.
- *Gravity.* pinocchio's MJCF parser ignores ``<option gravity=...>`` (and
  the ``gravity`` disable flag) and always uses (0, 0, -9.81) m/s^2; we set
  ``model.gravity`` from MuJoCo's ``opt.gravity`` (zero when gravity is
  disabled).
- *Gravity compensation.* The FR3 plant uses body ``gravcomp`` with joint
  ``actuatorgravcomp``: MuJoCo puts that force into ``qfrc_gravcomp`` /
  ``qfrc_actuator``, *not* into ``qfrc_bias``, so ``qfrc_bias`` = C dq + G
  with the full G of arm and payload, which is what pinocchio computes.
- *Damping and friction.* Joint damping is in ``qfrc_passive`` (and
  frictionloss in the constraint solver), not in ``qfrc_bias``; neither is
  in C dq + G. The integrator does not enter M, C, G.

:func:`pin_model` checks M and C dq + G against MuJoCo at one state when it
loads a model and raises if they differ, so a model the two engines read
differently (for instance a moving body without ``<inertial>``, which
``load_pin_model`` gives a placeholder inertia) is refused, not silently
used.

**Sampled, not guaranteed.** :func:`estimate_constants` evaluates M, C, G at
uniform random samples of the box. Its extremes are extremes *of the
samples*: the true min/max over the box can lie between samples, so m_lo may
be too large and m_hi, c_bar, g_bar too small. They are estimates for
showing the theory's (very conservative) bounds next to a run, not certified
constants. f_bar is exact (it is read off the model, not sampled).
"""

from __future__ import annotations

import functools
import hashlib
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ModelConstants",
    "ReferenceBounds",
    "constants_from_xml",
    "dynamics",
    "estimate_constants",
    "model_file",
    "pin_model",
    "reference_bounds",
    "sample_box",
]

_CHECK_TOL = 1e-8
"""Absolute tolerance of the load-time check of pinocchio against MuJoCo [N m]."""


def _mj_model(xml: str):
    import mujoco

    return mujoco.MjSpec.from_string(xml).compile()


@functools.lru_cache(maxsize=32)
def pin_model(xml: str):
    """The pinocchio model of an MJCF text, matched to MuJoCo's reading of it (cached).

    Built by :func:`server.engine.trajectories.load_pin_model` (which writes the text
    to a temporary file, as pinocchio reads MJCF from a path only), then:
    ``armature``, ``damping``, ``friction`` (Coulomb level) and ``gravity``
    are set from the model MuJoCo compiles from the same text (see the
    module docstring: pinocchio ignores ``<option gravity>``). Finally M(q)
    and C(q, dq) dq + G(q) are compared with MuJoCo's ``mj_fullM`` and
    ``qfrc_bias`` at one fixed pseudo-random state.

    The model is cached by the text and shared: do not modify it; make a
    ``pin.Data(model)`` per thread.

    Args:
        xml: MJCF text (e.g. ``MujocoPlant(config).xml`` or
            :func:`server.engine.plant.plant_mjcf`). It needs the project's ``ee``
            site (``load_pin_model`` looks for it) and only 1-DoF joints.

    Returns:
        pinocchio.Model with nq = nv = MuJoCo's nv, joints in MuJoCo's order.

    Raises:
        ValueError: the two engines disagree on the joints or the dynamics.
        server.engine.trajectories.ReferenceSpecError: no ``ee`` site.
    """
    import mujoco

    from server.engine.trajectories import load_pin_model

    model, _, _ = load_pin_model(xml)
    mj = _mj_model(xml)
    if model.nq != mj.nq or model.nv != mj.nv or mj.nq != mj.nv:
        raise ValueError(
            f"pinocchio nq={model.nq}, nv={model.nv}; MuJoCo nq={mj.nq}, nv={mj.nv}: only 1-DoF joints are supported"
        )
    pin_names = [model.names[i] for i in range(1, model.njoints)]
    mj_names = [mj.joint(i).name for i in range(mj.njnt)]
    if pin_names != mj_names:
        raise ValueError(f"joint order differs: pinocchio {pin_names}, MuJoCo {mj_names}")
    model.armature = mj.dof_armature.copy()
    model.damping = mj.dof_damping.copy()
    model.friction = mj.dof_frictionloss.copy()
    gravity_off = bool(mj.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    model.gravity.linear = np.zeros(3) if gravity_off else mj.opt.gravity.copy()

    # One state, checked against MuJoCo.
    rng = np.random.default_rng(12345)
    q = rng.uniform(-1.0, 1.0, mj.nq)
    dq = rng.uniform(-1.0, 1.0, mj.nv)
    M, C, G = dynamics(model, None, q, dq)
    M_mj, bias_mj = _mujoco_dynamics(mj, q, dq)
    err_M = float(np.max(np.abs(M - M_mj)))
    err_b = float(np.max(np.abs(C @ dq + G - bias_mj)))
    if err_M > _CHECK_TOL or err_b > _CHECK_TOL:
        raise ValueError(
            f"pinocchio and MuJoCo read this MJCF differently: max |M - M_mj| = {err_M:.3g}, "
            f"max |C dq + G - qfrc_bias| = {err_b:.3g} (tolerance {_CHECK_TOL:g}); "
            "is there a moving body without <inertial>?"
        )
    return model


def _mujoco_dynamics(mj, q, dq):
    """(M, qfrc_bias) of a compiled MuJoCo model at (q, dq), after mj_forward."""
    import mujoco

    data = mujoco.MjData(mj)
    data.qpos[:] = q
    data.qvel[:] = dq
    mujoco.mj_forward(mj, data)
    M = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, data, M)
    return M, data.qfrc_bias.copy()


def dynamics(model, data, q, dq) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M(q), C(q, dq) and G(q) of the Euler-Lagrange model (eq:ptcuel_eom).

    ``pin.crba`` (which fills the upper triangle only; mirrored here, so M
    is exactly symmetric; armature included), ``pin.computeCoriolisMatrix``
    (the C with M' - 2 C skew-symmetric, Property prope1) and
    ``pin.computeGeneralizedGravity``.

    Args:
        model: pinocchio model (from :func:`pin_model`).
        data: ``pin.Data(model)`` to work in, or None for a fresh one.
        q: Joint positions [rad], shape (n,).
        dq: Joint velocities [rad/s], shape (n,).

    Returns:
        (M [kg m^2] (n, n), C [kg m^2/s] (n, n), G [N m] (n,)), new arrays.
    """
    import pinocchio as pin

    if data is None:
        data = pin.Data(model)
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    M = np.array(pin.crba(model, data, q))
    M = np.triu(M) + np.triu(M, 1).T
    C = np.array(pin.computeCoriolisMatrix(model, data, q, dq))
    G = np.array(pin.computeGeneralizedGravity(model, data, q))
    return M, C, G


def sample_box(lo, hi, samples: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform samples of the box lo <= x <= hi, shape (samples, n)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    return lo + (hi - lo) * rng.random((samples, lo.size))


@dataclass(frozen=True)
class ModelConstants:
    """Sampled estimates of the constants of Properties prope2-prope3.

    A sampled estimate is **not** a guaranteed bound: the true extremes over
    the box can lie between samples (m_lo may be too large; m_hi, c_bar,
    g_bar too small). f_bar and f_coulomb are exact, read off the model.

    Attributes:
        m_lo: [kg m^2] min over the samples of lambda_min(M(q)) (prope2).
        m_hi: [kg m^2] max over the samples of lambda_max(M(q)) (prope2).
        l_lo: [1/(kg m^2)] 1 / m_hi, lower bound of M^-1 (prope2).
        l_bar: [1/(kg m^2)] 1 / m_lo, upper bound of M^-1 (prope2).
        c_bar: [kg m^2] max over the samples of ||C(q, dq)||_2 / ||dq||
            (prope3; C is linear in dq, so this depends on the direction of
            dq only).
        g_bar: [N m] max over the samples of ||G(q)|| (prope3), the full
            gravity of the plant (arm and payload).
        f_bar: [N m s] max joint damping: F = D dq with D diagonal, so
            ||F(dq)|| <= f_bar ||dq|| exactly (prope3).
        f_coulomb: [N m] ||(frictionloss_1, ..., frictionloss_n)||, the bound of
            the Coulomb (dry) friction force of the MJCF. It is not covered
            by ||F|| <= f_bar ||dq|| (it does not vanish with dq), so it is
            reported apart; zero if the model has none.
        g_bar_compensated: [N m] for a plant that adds G_arm(q) of the arm
            without payload (``gravity_compensation``): max over the samples
            of ||G(q) - G_arm(q)||, the gravity the law actually sees (zero
            without payload). None when the plant compensates nothing.
        samples: Number of (q, dq) samples.
        seed: Seed of ``numpy.random.default_rng``.
        model: The robot model name (``plant.model``).
        model_path: The MJCF file with the dynamics used: the shipped
            ``server/engine/models/<model>.xml`` when the plant has no damping,
            armature or payload override (the plant text then differs from
            it only in timestep, integrator and gravcomp attributes, none of
            which enters M, C, G, F); else the plant's MJCF, written by
            :func:`model_file` to a content-addressed file in the temporary
            directory (kept, so the path stays valid).
        q_m_lo: [rad] the sample where m_lo occurred.
        q_m_hi: [rad] the sample where m_hi occurred.
        q_c_bar: [rad] q of the sample where c_bar occurred.
        dq_c_bar: [rad/s] dq of the sample where c_bar occurred.
        q_g_bar: [rad] the sample where g_bar occurred.
        seconds: [s] wall time of the estimate.
    """

    m_lo: float
    m_hi: float
    l_lo: float
    l_bar: float
    c_bar: float
    g_bar: float
    f_bar: float
    f_coulomb: float
    g_bar_compensated: float | None
    samples: int
    seed: int
    model: str
    model_path: str
    q_m_lo: tuple[float, ...]
    q_m_hi: tuple[float, ...]
    q_c_bar: tuple[float, ...]
    dq_c_bar: tuple[float, ...]
    q_g_bar: tuple[float, ...]
    seconds: float


def model_file(xml: str, name: str) -> Path:
    """Write an MJCF text to ``<tmp>/petc_model_bounds/<name>-<sha256[:12]>.xml`` (once) and return the path."""
    digest = hashlib.sha256(xml.encode("utf-8")).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / "petc_model_bounds" / f"{name}-{digest}.xml"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{digest}.tmp")
        tmp.write_text(xml, encoding="utf-8")
        tmp.replace(path)
    return path


def _sample_constants(model, Q: np.ndarray, dQ: np.ndarray, model_arm=None):
    """Per-sample pinocchio, batched linear algebra. Returns a dict of raw results."""
    import pinocchio as pin

    N, n = Q.shape
    data = pin.Data(model)
    Ms = np.empty((N, n, n))
    Cs = np.empty((N, n, n))
    Gs = np.empty((N, n))
    crba = pin.crba
    cor = pin.computeCoriolisMatrix
    grav = pin.computeGeneralizedGravity
    for k in range(N):
        q = Q[k]
        Ms[k] = crba(model, data, q)
        Cs[k] = cor(model, data, q, dQ[k])
        Gs[k] = grav(model, data, q)
    iu = np.triu_indices(n, 1)
    Ms[:, iu[1], iu[0]] = Ms[:, iu[0], iu[1]]  # mirror the upper triangle
    eig = np.linalg.eigvalsh(Ms)  # ascending, (N, n)
    c_ratio = np.linalg.norm(Cs, ord=2, axis=(1, 2)) / np.linalg.norm(dQ, axis=1)
    g_norm = np.linalg.norm(Gs, axis=1)
    out = {"eig_lo": eig[:, 0], "eig_hi": eig[:, -1], "c_ratio": c_ratio, "g_norm": g_norm}
    if model_arm is not None:
        data_arm = pin.Data(model_arm)
        G_arm = np.empty((N, n))
        for k in range(N):
            G_arm[k] = grav(model_arm, data_arm, Q[k])
        out["g_res"] = np.linalg.norm(Gs - G_arm, axis=1)
    return out


def constants_from_xml(
    xml: str,
    q_lo,
    q_hi,
    dq_lo,
    dq_hi,
    *,
    samples: int = 10_000,
    seed: int = 0,
    model: str = "",
    model_path: str = "",
    xml_arm: str | None = None,
) -> ModelConstants:
    """Estimate the constants of Properties prope2-prope3 of an MJCF over a box.

    The engine of :func:`estimate_constants`, for any MJCF (e.g. a test
    model). Draws ``samples`` uniform q in [q_lo, q_hi] [rad], then
    ``samples`` uniform dq in [dq_lo, dq_hi] [rad/s], from
    ``numpy.random.default_rng(seed)``; pinocchio per sample (crba, Coriolis
    matrix, gravity), eigenvalues and norms batched with numpy. A sampled
    estimate is not a guaranteed bound: the true extremes over the box can
    lie between samples.

    Args:
        xml: MJCF text (see :func:`pin_model`).
        q_lo, q_hi: [rad] (n,) position box.
        dq_lo, dq_hi: [rad/s] (n,) velocity box.
        samples: Number of samples, >= 1.
        seed: Seed of the sampler; the same seed gives the same constants.
        model: Name recorded in the result.
        model_path: File recorded in the result.
        xml_arm: MJCF of the arm alone whose G(q) the plant adds to the
            command (gravity compensation), for ``g_bar_compensated``; None
            if the plant compensates nothing.

    Returns:
        The :class:`ModelConstants`.
    """
    if isinstance(samples, bool) or int(samples) != samples or samples < 1:
        raise ValueError(f"samples = {samples!r} must be a whole number >= 1")
    samples = int(samples)
    t0 = time.perf_counter()
    pm = pin_model(xml)
    pm_arm = pin_model(xml_arm) if xml_arm is not None else None
    n = pm.nv
    box = [np.asarray(x, dtype=float) for x in (q_lo, q_hi, dq_lo, dq_hi)]
    if any(b.shape != (n,) for b in box):
        raise ValueError(f"the box needs ({n},) vectors, got {[b.shape for b in box]}")
    if np.any(box[0] > box[1]) or np.any(box[2] > box[3]):
        raise ValueError("the box needs q_lo <= q_hi and dq_lo <= dq_hi")
    rng = np.random.default_rng(seed)
    Q = sample_box(box[0], box[1], samples, rng)
    dQ = sample_box(box[2], box[3], samples, rng)
    r = _sample_constants(pm, Q, dQ, pm_arm)
    i_lo = int(np.argmin(r["eig_lo"]))
    i_hi = int(np.argmax(r["eig_hi"]))
    i_c = int(np.argmax(r["c_ratio"]))
    i_g = int(np.argmax(r["g_norm"]))
    m_lo = float(r["eig_lo"][i_lo])
    m_hi = float(r["eig_hi"][i_hi])
    return ModelConstants(
        m_lo=m_lo,
        m_hi=m_hi,
        l_lo=1.0 / m_hi,
        l_bar=1.0 / m_lo,
        c_bar=float(r["c_ratio"][i_c]),
        g_bar=float(r["g_norm"][i_g]),
        f_bar=float(np.max(pm.damping)) if n else 0.0,
        f_coulomb=float(np.linalg.norm(pm.friction)),
        g_bar_compensated=float(np.max(r["g_res"])) if "g_res" in r else None,
        samples=samples,
        seed=int(seed),
        model=model,
        model_path=str(model_path),
        q_m_lo=tuple(map(float, Q[i_lo])),
        q_m_hi=tuple(map(float, Q[i_hi])),
        q_c_bar=tuple(map(float, Q[i_c])),
        dq_c_bar=tuple(map(float, dQ[i_c])),
        q_g_bar=tuple(map(float, Q[i_g])),
        seconds=time.perf_counter() - t0,
    )


def estimate_constants(preset, *, samples: int = 10_000, seed: int = 0) -> ModelConstants:
    """Estimate the constants of Properties prope2-prope3 for a preset's plant.

    Samples the preset's constraint box (``limits.q_lo..q_hi`` [rad],
    ``limits.dq_lo..dq_hi`` [rad/s]) on the plant's own MJCF
    (:func:`server.engine.plant.plant_mjcf`: payload and overrides included), with
    :func:`constants_from_xml`. 10 000 samples take about 0.1 s on a 7-DoF
    arm (``benchmarks/bench_bounds.py``). For a plant with gravity
    compensation, ``g_bar_compensated`` is also estimated against the arm
    without payload.

    A sampled estimate is not a guaranteed bound: the true extremes over the
    box can lie between samples.

    Args:
        preset: A validated preset (:func:`server.schema.load_preset`).
        samples: Number of samples, >= 1.
        seed: Seed of the sampler; the same seed gives the same constants.

    Returns:
        The :class:`ModelConstants`; ``model_path`` as described there.
    """
    from server.engine import robots
    from server.engine.plant import plant_mjcf
    from server.engine.simulation import plant_config

    config = plant_config(preset)
    xml = plant_mjcf(config)
    if config.damping is None and config.armature is None and config.payload_kg == 0:
        path = robots.model_path(config.model)
    else:
        path = model_file(xml, config.model)
    lim = preset.limits
    return constants_from_xml(
        xml,
        lim.q_lo,
        lim.q_hi,
        lim.dq_lo,
        lim.dq_hi,
        samples=samples,
        seed=seed,
        model=config.model,
        model_path=str(path),
        xml_arm=plant_mjcf(config, payload=False) if config.gravcomp else None,
    )


@dataclass(frozen=True)
class ReferenceBounds:
    """Bounds of a sampled reference (Assumption ass:trajectory).

    Attributes:
        dq_r_max: [rad/s] max_k ||dq_r(t_k)||.
        ddq_r_max: [rad/s^2] max_k ||ddq_r(t_k)||, ddq_r by finite
            differences of dq_r on the grid (see :func:`reference_bounds`).
        q_r_max: [rad] max_k ||q_r(t_k)||.
    """

    dq_r_max: float
    ddq_r_max: float
    q_r_max: float


def reference_bounds(q_ref, dq_ref, dt: float) -> ReferenceBounds:
    """Max norms of a reference and its derivatives on a uniform grid.

    The acceleration is ``numpy.gradient(dq_ref, dt, axis=0)``: second-order
    central differences (dq_{k+1} - dq_{k-1}) / (2 dt) inside, first-order
    one-sided differences at the two ends. Error O(dt^2 |dddq_r|) inside; a
    reference whose acceleration jumps (e.g. at a minimum-jerk waypoint it
    does not, at a Hermite knot it may) is smoothed over one step. Like the
    sampled model constants, these are maxima over the grid points.

    Args:
        q_ref: [rad] (N, n) reference positions at t_k = k dt.
        dq_ref: [rad/s] (N, n) reference velocities.
        dt: [s] grid step, > 0.

    Returns:
        The :class:`ReferenceBounds`.
    """
    q_ref = np.asarray(q_ref, dtype=float)
    dq_ref = np.asarray(dq_ref, dtype=float)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r} must be finite and > 0 s")
    if q_ref.ndim != 2 or dq_ref.shape != q_ref.shape:
        raise ValueError(f"q_ref {q_ref.shape} and dq_ref {dq_ref.shape} must both be (N, n)")
    if q_ref.shape[0] < 2:
        raise ValueError("need at least 2 samples for the acceleration")
    ddq = np.gradient(dq_ref, dt, axis=0)
    return ReferenceBounds(
        dq_r_max=float(np.max(np.linalg.norm(dq_ref, axis=1))),
        ddq_r_max=float(np.max(np.linalg.norm(ddq, axis=1))),
        q_r_max=float(np.max(np.linalg.norm(q_ref, axis=1))),
    )
