"""The plant: the arm a run drives, behind a narrow interface, and its MuJoCo implementation.

The plant realises the robot side of eq:ptcuel_eom,

    M(q) q'' + C(q, q') q' + G(q) + F(q') + d = u  (+ G_arm(q) on the FR3),

with the controller's command ``u`` as motor torques, a constant disturbance
``d`` entering as ``qfrc_applied = -d`` (docs/conventions.md), an optional
payload at the flange that the controller does not know about, and, as the
real FR3's torque interface does, the gravity torque of the arm *without*
payload added on top of the command.

:class:`Plant` is the interface a run (``server.engine.simulation.Simulation``)
drives: reset to a state, apply a torque for n base periods, read q, dq and
the time. :class:`MujocoPlant` is today's one implementation. A run of the
paper's law on a :class:`MujocoPlant` may take the compiled fast path
(``server/engine/kernel.py``), which steps :attr:`MujocoPlant.model` and
:attr:`MujocoPlant.data` itself; :meth:`MujocoPlant.step` is the reference it
must match, including the clip count (see :meth:`MujocoPlant.step`). Any other
plant runs through :class:`Plant` alone: on the reference path, or with the
kernel's law a sample at a time (``engine="compiled"``: a real arm).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np

from controller.params import ParamError
from server.engine import robots
from server.engine.robots import mjcf_number as _num
from server.engine.robots import mjcf_vector as _vec

__all__ = ["INTEGRATORS", "PAYLOAD_RADIUS", "Plant", "SimulationError", "PlantConfig", "MujocoPlant", "plant_mjcf"]

INTEGRATORS: dict[str, str] = {
    "euler": "Euler",
    "implicitfast": "implicitfast",
    "implicit": "implicit",
    "rk4": "RK4",
}
"""Accepted ``PlantConfig.integrator`` names and their MJCF spelling."""

PAYLOAD_RADIUS = 0.04
"""[m] Radius of the payload sphere (its inertia is 2/5 m r^2)."""


class SimulationError(RuntimeError):
    """The plant cannot go on (the physics diverged; for a real arm, a fault or a lost link), or a run could not be set up.

    The one error type of a run, whatever its plant (``server.engine.simulation`` re-exports it).
    """


@runtime_checkable
class Plant(Protocol):
    """The arm a run drives: torques in, sampled joint state out.

    The contract (what a run relies on, whatever the arm behind it):

    - **Who calls it.** One run (``server.engine.simulation.Simulation``) at a
      time, from one thread: the live session's runner thread, or the thread
      of ``petc simulate``. Nothing else writes it; other threads read only
      the run's snapshots, never the plant.
    - **At what rate.** :meth:`apply` once per monitoring period h of the
      paper's law (the command is held between instants, eq:petc_mechanism), or
      once per base period dt for the comparison controllers. A simulated plant
      is called as fast as the run is computed (many times real time, in
      segments of up to 0.1 s of simulated time); a real arm is called at its
      own rate (1 kHz for the FR3) and paces the run itself.
    - **What it may block on.** :meth:`reset` may take seconds (a real arm moves
      to the start posture). :meth:`apply` returns when the n periods have been
      applied: at once for a simulated plant, after about n dt of wall time for
      a real one (it waits for the arm's state packets); between two calls a
      real arm's driver holds the last command within its own control loop.
      The live session's runner calls :meth:`apply` while it holds the
      session's state lock, in segments of at most 0.05 s of simulated time at
      1x (``server.live.session.runner``): a settings change waits for the
      segment's end. A real arm (``server.live.session.arm``) is driven without
      that lock, in segments of 10 ms back to back, and its :meth:`reset` runs
      off the lock too, so that neither a settings change nor the page waits for
      the arm's cycles, nor the arm for them.
    - **Errors.** :class:`SimulationError` from :meth:`check` (or from any call)
      when the plant cannot go on; the run stops and says why.

    Attributes:
        n: Joints (= actuated dofs), base to flange.
        joint_names: Joint names, base to flange.
        dt: [s] The base period: one sample of the state, one held command.
        torque_lo, torque_hi: [N m] The arm's total torque limits, shape (n,).
        xml: The MJCF of the arm (for the reference's inverse kinematics, the
            3D scene and pinocchio's bounds).
        model: The ``mujoco.MjModel`` compiled from :attr:`xml` (the scene draws
            it; only a simulated plant steps it).
        clips: Base periods since :meth:`reset` in which the arm limited the
            torque it applied.
    """

    n: int
    joint_names: tuple[str, ...]
    torque_lo: np.ndarray
    torque_hi: np.ndarray
    xml: str
    model: mujoco.MjModel
    clips: int

    @property
    def dt(self) -> float: ...

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """Start over at (q0 [rad], dq0 [rad/s]), shape (n,) each, at time 0 with a zero command."""

    def apply(self, u: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """Hold the command ``u`` [N m], shape (n,), for ``n_samples`` base periods.

        Returns:
            q [rad] and dq [rad/s] after each period, shape (n_samples, n) each
            (row i: the state at the start of period i + 1 after the call began).
        """

    @property
    def q(self) -> np.ndarray:
        """[rad] The joint positions now, shape (n,) (a copy)."""

    @property
    def dq(self) -> np.ndarray:
        """[rad/s] The joint velocities now, shape (n,) (a copy)."""

    @property
    def time(self) -> float:
        """[s] Time since :meth:`reset`: whole base periods applied times dt."""

    def set_disturbance(self, d: np.ndarray | None, extra: np.ndarray | None = None) -> None:
        """Add the constant disturbance d of eq:ptcuel_eom (and a transient ``extra``) from the next period on."""

    def check(self) -> None:
        """Raise :class:`SimulationError` if the plant cannot go on."""

    @property
    def warnings(self) -> dict[str, int]:
        """The plant's own warnings since :meth:`reset`, by name (counts; empty if none)."""


def _per_joint(name: str, value: float | Sequence[float] | None, n: int, model: str, *, allow_scalar: bool):
    """Validate a per-joint override: None, a scalar (if allowed) or n finite values >= 0."""
    if value is None:
        return None
    if np.ndim(value) == 0:
        if not allow_scalar:
            raise ParamError(f"{name} must be a sequence of {n} values (one per joint of {model}), got a scalar")
        v = float(value)  # type: ignore[arg-type]
        vals: tuple[float, ...] = (v,)
        out: float | tuple[float, ...] = v
    else:
        vals = tuple(float(x) for x in np.asarray(value, dtype=float).reshape(-1))
        if len(vals) != n or np.ndim(value) != 1:
            raise ParamError(f"{name} has {len(vals)} values, expected {n} (one per joint of {model})")
        out = vals
    return vals, out


@dataclass(frozen=True)
class PlantConfig:
    """What the plant is: model, base period and the perturbations of the study.

    Sequences are stored as tuples of float (so a config is hashable and
    cannot change under a running plant).
    """

    model: str
    """One of :data:`server.engine.robots.MODELS`: ``iiwa14``, ``iiwa14_authors`` or ``fr3``."""
    dt: float
    """[s] Base period = MuJoCo timestep."""
    damping: float | Sequence[float] | None = None
    """[N m s/rad] Viscous joint damping, overriding the model's (a scalar applies to all joints); None: the model's own."""
    armature: float | Sequence[float] | None = None
    """[kg m^2] Reflected rotor inertia, overriding the model's; None: the model's own."""
    payload_kg: float = 0.0
    """[kg] Point-like mass at the flange (site ``ee``): an unmodeled load, not gravity-compensated."""
    gravity_compensation: bool | None = None
    """Add G(q) of the arm without payload to the command (as the real FR3 does). None: True for ``fr3`` only."""
    integrator: str = "implicitfast"
    """One of :data:`INTEGRATORS`."""
    disturbance: Sequence[float] | None = None
    """[N m] Constant d of eq:ptcuel_eom, shape (n,), applied as ``qfrc_applied = -d``; None: zero."""

    def __post_init__(self) -> None:
        robots.check_model_name(self.model)
        n = robots.robot_facts(self.model).n
        try:
            dt = float(self.dt)
        except (TypeError, ValueError):
            dt = math.nan
        if not (math.isfinite(dt) and dt > 0):
            raise ParamError(f"dt = {self.dt!r} must be a finite time step > 0 s")
        object.__setattr__(self, "dt", dt)
        if self.integrator not in INTEGRATORS:
            raise ParamError(f"unknown integrator {self.integrator!r}; valid names: {', '.join(INTEGRATORS)}")
        if not (math.isfinite(self.payload_kg) and self.payload_kg >= 0):
            raise ParamError(f"payload_kg = {self.payload_kg!r} must be finite and >= 0 kg")
        object.__setattr__(self, "payload_kg", float(self.payload_kg))
        for name in ("damping", "armature"):
            checked = _per_joint(name, getattr(self, name), n, self.model, allow_scalar=True)
            if checked is not None:
                vals, out = checked
                if not all(math.isfinite(v) and v >= 0 for v in vals):
                    raise ParamError(f"{name} = {list(vals)} must be finite and >= 0")
                object.__setattr__(self, name, out)
        checked = _per_joint("disturbance", self.disturbance, n, self.model, allow_scalar=False)
        if checked is not None:
            vals, _ = checked
            if not all(math.isfinite(v) for v in vals):
                raise ParamError(f"disturbance = {list(vals)} must be finite")
            object.__setattr__(self, "disturbance", vals)
        if self.gravity_compensation is not None:
            object.__setattr__(self, "gravity_compensation", bool(self.gravity_compensation))

    @property
    def gravcomp(self) -> bool:
        """Whether gravity compensation is on (``gravity_compensation`` with its default resolved)."""
        if self.gravity_compensation is None:
            return self.model == "fr3"
        return self.gravity_compensation


def _broadcast(value: float | tuple[float, ...], n: int) -> tuple[float, ...]:
    return (float(value),) * n if isinstance(value, float) else tuple(value)


def plant_mjcf(config: PlantConfig, *, payload: bool = True) -> str:
    """The MJCF of a plant: the committed model file with the config's overrides.

    The overrides are made on the XML tree and the plant compiles exactly this
    text, so the string can be handed to pinocchio and describes the very same
    model, to the last digit (``MjSpec.to_xml`` rounds to 6 digits).

    Args:
        config: The plant configuration.
        payload: False to leave the payload out (the arm alone, for G_arm(q)).
    """
    rf = robots.robot_facts(config.model)
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(robots.model_path(config.model).read_text(encoding="utf-8"), parser=parser)
    notes = [f"dt={_num(config.dt)}", f"integrator={config.integrator}"]

    opt = root.find("option")
    if opt is None:
        opt = ET.SubElement(root, "option")
    opt.set("timestep", _num(config.dt))
    opt.set("integrator", INTEGRATORS[config.integrator])

    joints = {j.get("name"): j for j in root.iter("joint")}
    bodies = {b.get("name"): b for b in root.iter("body")}
    motors = {a.get("joint"): a for a in root.iter("motor")}
    for field in ("damping", "armature"):
        value = getattr(config, field)
        if value is not None:
            notes.append(f"{field}={_vec(_broadcast(value, rf.n))}")
            for jname, v in zip(rf.joint_names, _broadcast(value, rf.n)):
                joints[jname].set(field, _num(v))

    if config.gravcomp:
        notes.append("gravity compensation of the arm (MuJoCo gravcomp, actuatorgravcomp)")
        for lk, lim in zip(rf.links, rf.torque_limit):
            bodies[lk.name].set("gravcomp", "1")
            j = joints[lk.joint]
            # G(q) goes into qfrc_actuator, so the joint clamp below limits the
            # total torque (command + G), as on the real robot.
            j.set("actuatorgravcomp", "true")
            j.set("actuatorfrclimited", "true")
            j.set("actuatorfrcrange", f"{_num(-lim)} {_num(lim)}")
            # The command alone is not clamped: clip(u) + G could differ from
            # clip(u + G) when |u| exceeds the limit and G opposes it.
            motors[lk.joint].set("ctrllimited", "false")

    if payload and config.payload_kg > 0:
        m = config.payload_kg
        inertia = 0.4 * m * PAYLOAD_RADIUS**2
        notes.append(f"payload={_num(m)} kg at site ee")
        parent = bodies[rf.ee_link]
        # After the site (and any geoms) of the last link, as MJCF wants bodies last.
        pb = ET.SubElement(parent, "body", {"name": "payload", "pos": _vec(rf.ee_pos), "gravcomp": "0"})
        ET.SubElement(pb, "inertial", {"pos": "0 0 0", "mass": _num(m), "diaginertia": _vec((inertia,) * 3)})
        ET.SubElement(
            pb,
            "geom",
            {
                "name": "payload",
                "type": "sphere",
                "size": _num(PAYLOAD_RADIUS),
                "contype": "0",
                "conaffinity": "0",
                "rgba": "0.15 0.35 0.85 1",
            },
        )
    root.insert(0, ET.Comment(f" server.engine.plant overrides: {'; '.join(notes)} "))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


class MujocoPlant:
    """One simulated arm (a :class:`Plant`): MuJoCo model and data, torque limits and a clip counter.

    Starts at the model's ``home`` keyframe, at rest. Not thread-safe: one
    writer (the simulation loop) at a time.

    Attributes:
        config: The configuration it was built from.
        model: The compiled ``mujoco.MjModel`` (timestep = ``config.dt``).
        data: Its ``mujoco.MjData``.
        n: Number of joints (= actuators = dofs).
        joint_names: Joint names, base to flange.
        xml: The MJCF text that was compiled (overrides included); pinocchio
            can load it (``pinocchio.buildModelFromMJCF(path)``) and gets the
            very same model, payload included.
        torque_lo: [N m] Lower total torque limit per joint, shape (n,).
        torque_hi: [N m] Upper total torque limit per joint, shape (n,).
        q_range: [rad] Joint ranges, shape (n, 2).
        q_home: [rad] The ``home`` keyframe, shape (n,).
        gravity_compensation: Whether MuJoCo adds G_arm(q) to the command.
        clips: Number of steps since :meth:`reset` in which some joint's total
            torque was clipped (the rule is in :meth:`step`).
    """

    def __init__(self, config: PlantConfig):
        self.config = config
        self.xml = plant_mjcf(config)
        self.model = mujoco.MjSpec.from_string(self.xml).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.n = int(m.nu)
        if not (m.nq == m.nv == m.njnt == self.n):
            raise RuntimeError(f"{config.model}: expected one hinge per actuator, got nq={m.nq} nv={m.nv} nu={m.nu}")
        # The clip rule indexes ctrl and dofs alike: actuator i must drive dof i.
        if not np.array_equal(m.actuator_trnid[:, 0], np.arange(self.n)):
            raise RuntimeError(f"{config.model}: actuator i does not drive joint i")
        self.joint_names = tuple(m.joint(i).name for i in range(m.njnt))
        self.torque_lo = m.actuator_ctrlrange[:, 0].copy()
        self.torque_hi = m.actuator_ctrlrange[:, 1].copy()
        self.q_range = m.jnt_range.copy()
        self.q_home = m.key("home").qpos.copy()
        for a in (self.torque_lo, self.torque_hi, self.q_range, self.q_home):
            a.setflags(write=False)
        self.gravity_compensation = config.gravcomp
        d = np.zeros(self.n) if config.disturbance is None else np.asarray(config.disturbance, dtype=float)
        self._qfrc_applied = -d
        # G(q) of the arm alone: without payload, on its own model and data.
        if config.payload_kg > 0:
            self._arm_model = mujoco.MjSpec.from_string(plant_mjcf(config, payload=False)).compile()
        else:
            self._arm_model = self.model
        self._arm_data = mujoco.MjData(self._arm_model)
        self.clips = 0
        self.reset(self.q_home, np.zeros(self.n))

    def _check(self, name: str, x, shape: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(x, dtype=float)
        if a.shape != shape:
            raise ValueError(f"{name} has shape {a.shape}, expected {shape} (one value per joint of {self.config.model})")
        return a

    def reset(self, q0, dq0) -> None:
        """Start over at rest state (q0, dq0), time 0, ctrl 0, and zero the clip counter.

        Args:
            q0: [rad] Joint positions, shape (n,).
            dq0: [rad/s] Joint velocities, shape (n,).
        """
        q0 = self._check("q0", q0, (self.n,))
        dq0 = self._check("dq0", dq0, (self.n,))
        m, d = self.model, self.data
        # Also clears warm starts and other solver state, so runs repeat exactly.
        mujoco.mj_resetData(m, d)
        d.qpos[:] = q0
        d.qvel[:] = dq0
        d.ctrl[:] = 0.0
        d.qfrc_applied[:] = self._qfrc_applied
        self.clips = 0
        mujoco.mj_forward(m, d)

    def set_disturbance(self, d, extra=None) -> None:
        """Change the constant disturbance d (eq:ptcuel_eom) from the next step on.

        Args:
            d: [N m] The new constant d, shape (n,), or None for zeros; kept
                by :meth:`reset`.
            extra: [N m] A transient torque added to d until the next call
                (the dashboard's "kick"), shape (n,), or None.
        """
        base = np.zeros(self.n) if d is None else self._check("d", d, (self.n,))
        if not np.all(np.isfinite(base)):
            raise ValueError(f"d = {base.tolist()} must be finite")
        self._qfrc_applied = -base
        total = base if extra is None else base + self._check("extra", extra, (self.n,))
        self.data.qfrc_applied[:] = -total

    def step(self, u) -> None:
        """Advance one base period ``dt`` (one ``mj_step``) with ``ctrl = u``.

        Clip rule (the fast loop replicates it exactly): the step counts as
        clipped iff for some joint i, ``u_i + g_i`` lies outside
        ``[torque_lo_i, torque_hi_i]``, where ``g = data.qfrc_gravcomp`` after
        the ``mj_step`` (MuJoCo computed it at the start-of-step state, i.e.
        ``g = G_arm(q_k)``) when gravity compensation is on, else ``g = 0``.
        MuJoCo applies ``clip(u + g, torque_lo, torque_hi)``: with gravity
        compensation through the joint's ``actuatorfrcrange`` (the command
        alone is not clamped), without it through the motor's ``ctrlrange``.
        With ``rk4`` the forces after the step are those of the last stage,
        and MuJoCo clamps at every stage, so the count is approximate there.

        Args:
            u: [N m] The controller's command, shape (n,) (without G: the FR3
                adds it itself).
        """
        m, d = self.model, self.data
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        tau = d.ctrl + d.qfrc_gravcomp if self.gravity_compensation else d.ctrl
        if np.any(tau < self.torque_lo) or np.any(tau > self.torque_hi):
            self.clips += 1

    def apply(self, u, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """Hold ``ctrl = u`` for ``n_samples`` base periods (:meth:`step` each, same clip rule).

        Args:
            u: [N m] The command, shape (n,).
            n_samples: Base periods, >= 1.

        Returns:
            q [rad] and dq [rad/s] after each period, shape (n_samples, n) each.
        """
        n_samples = int(n_samples)
        if n_samples < 1:
            raise ValueError(f"n_samples = {n_samples} must be >= 1")
        d = self.data
        q, dq = np.empty((n_samples, self.n)), np.empty((n_samples, self.n))
        for i in range(n_samples):
            self.step(u)
            q[i] = d.qpos
            dq[i] = d.qvel
        return q, dq

    @property
    def dt(self) -> float:
        """[s] The base period (MuJoCo's timestep)."""
        return self.config.dt

    def check(self) -> None:
        """Raise :class:`SimulationError` if the physics diverged (MuJoCo reset a bad acceleration, or q is not finite)."""
        d = self.data
        bad = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        if bad or not np.all(np.isfinite(d.qpos)):
            raise SimulationError(
                f"the physics diverged at t = {d.time:.4f} s (MuJoCo reset the state {bad} times); "
                "try a smaller simulation.dt, or gains that keep the loop stable"
            )

    @property
    def warnings(self) -> dict[str, int]:
        """MuJoCo's warnings since :meth:`reset` (``mjWARN_*`` name: count), those that occurred."""
        warn = self.data.warning
        return {
            name: int(warn[int(w)].number)
            for name, w in mujoco.mjtWarning.__members__.items()
            if int(w) < len(warn) and warn[int(w)].number
        }

    @property
    def q(self) -> np.ndarray:
        """[rad] Joint positions, shape (n,) (a copy)."""
        return self.data.qpos.copy()

    @property
    def dq(self) -> np.ndarray:
        """[rad/s] Joint velocities, shape (n,) (a copy)."""
        return self.data.qvel.copy()

    @property
    def time(self) -> float:
        """[s] Simulation time since :meth:`reset`."""
        return float(self.data.time)

    def gravity(self, q) -> np.ndarray:
        """G(q) of the arm without payload (with the model's current gravity vector).

        Args:
            q: [rad] Joint positions, shape (n,).

        Returns:
            [N m] Shape (n,); the torque that holds the bare arm at q.
        """
        q = self._check("q", q, (self.n,))
        m, d = self._arm_model, self._arm_data
        if m is not self.model:
            # Follow the live gravity setting of the plant (tests switch it off).
            m.opt.gravity[:] = self.model.opt.gravity
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        out = np.empty(self.n)
        # With qvel = 0 the bias force C(q, 0) 0 + G(q) is G(q) alone.
        mujoco.mj_rne(m, d, 0, out)
        return out
