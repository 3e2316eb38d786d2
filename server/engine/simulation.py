"""One closed-loop run: preset -> plant, reference, controller -> record and metrics.

:class:`Simulation` owns a run: it builds the plant (``server.engine.plant``), samples
the reference at the base rate before the run (``server.engine.trajectories``), and
advances the loop in segments with one of two engines that produce the same
record:

- ``"compiled"``: ``server.engine.kernel.run_segment``, law + trigger + recording +
  ``mj_step`` in one numba kernel (fast; the default when numba is present);
- ``"python"``: the reference, ``controller.core.step`` at every monitoring
  instant and the plant's :meth:`~server.engine.plant.Plant.apply` holding its
  command until the next one.

The run drives its plant through :class:`server.engine.plant.Plant` only; the
compiled engine is the fast path of a :class:`~server.engine.plant.MujocoPlant`
(it steps MuJoCo's model and data itself). Another plant (``Simulation(plant=...)``)
runs on the reference path by default; asked for ``engine="compiled"``, it gets
the kernel's law one sample at a time, the plant applying each command (a real
arm's 1 kHz budget: ``server.robot``).

Parameters may be replaced between segments (at a monitoring instant), which
is what the dashboard does when a slider moves.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from controller import Observation, PetcParams, PetcState, initial_state, step
from controller.metrics import summarize
from server.engine import kernel as _kernel
from server.engine.plant import MujocoPlant, Plant, PlantConfig, SimulationError
from server.engine.record import RunRecord, Spill, is_spilled, monitor_rows, record_nbytes
from server.engine.trajectories import EE_NAME, sample_reference
from server.schema import Preset, baseline_params

__all__ = [
    "SimulationError",
    "Simulation",
    "RunResult",
    "simulate",
    "ENGINES",
    "reference_inputs",
    "store_reference",
    "run_nbytes",
]

ENGINES = ("auto", "compiled", "python")


@dataclass
class RunResult:
    """A finished run.

    Attributes:
        record: The run record (``record.view()`` for the arrays).
        metrics: :func:`controller.metrics.summarize` plus ``actuator_clips``,
            ``wall_s`` (wall time of the loop), ``sim_s`` (simulated time),
            ``setup_s`` (plant and reference), ``engine``.
        preset: The preset that was run.
    """

    record: RunRecord
    metrics: dict[str, Any]
    preset: Preset


_REFERENCE_CACHE: OrderedDict[tuple[str, float, int, str], tuple[np.ndarray, np.ndarray]] = OrderedDict()
_REFERENCE_CACHE_SIZE = 4


def _kinematics_digest(plant: Plant) -> str:
    """A digest of what the reference's inverse kinematics reads of the arm.

    The tricuspid's IK sees the kinematic chain from the base to the ``ee``
    site only: each body's placement and its joints' type, axis and anchor.
    Damping, armature, a payload (a body hung after the site), gravity
    compensation, the integrator and dt leave it as it is, so a reset after
    changing one of them finds the reference computed already. Without an
    ``ee`` site: the digest of the whole MJCF text.
    """
    m = plant.model
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, EE_NAME)
    h = hashlib.sha1()
    if sid < 0:
        h.update(plant.xml.encode())
        return h.hexdigest()
    h.update(np.int64(m.nq).tobytes())
    h.update(m.site_pos[sid].tobytes() + m.site_quat[sid].tobytes())
    b = int(m.site_bodyid[sid])
    while b > 0:
        h.update(m.body_pos[b].tobytes() + m.body_quat[b].tobytes())
        for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b] + m.body_jntnum[b])):
            h.update(np.int64(m.jnt_type[j]).tobytes() + m.jnt_axis[j].tobytes() + m.jnt_pos[j].tobytes())
        b = int(m.body_parentid[b])
    return h.hexdigest()


def _reference_key(spec: dict[str, Any], dt: float, n_samples: int, plant: Plant) -> tuple[str, float, int, str]:
    return (json.dumps(spec, sort_keys=True), float(dt), int(n_samples), _kinematics_digest(plant))


def _store_reference(key: tuple[str, float, int, str], q_ref: np.ndarray, dq_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q_ref = np.ascontiguousarray(q_ref, dtype=float)
    dq_ref = np.ascontiguousarray(dq_ref, dtype=float)
    q_ref.setflags(write=False)
    dq_ref.setflags(write=False)
    _REFERENCE_CACHE[key] = (q_ref, dq_ref)
    _REFERENCE_CACHE.move_to_end(key)
    while len(_REFERENCE_CACHE) > _REFERENCE_CACHE_SIZE:
        _REFERENCE_CACHE.popitem(last=False)
    return q_ref, dq_ref


def _reference(
    spec: dict[str, Any], dt: float, n_samples: int, plant: Plant, spill: Spill | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """q_r, dq_r on the grid k dt, read-only; the last few are kept (by the
    arm's kinematics, :func:`_kinematics_digest`), since the tricuspid's IK
    takes about a second and the dashboard restarts runs often.

    ``spill``: the kept copy is moved to disk (once; the runs that share it then share the mapped file)."""
    key = _reference_key(spec, dt, n_samples, plant)
    hit = _REFERENCE_CACHE.get(key)
    if hit is not None:
        _REFERENCE_CACHE.move_to_end(key)
    else:
        hit = sample_reference(spec, np.arange(n_samples) * dt, xml=plant.xml)
    if spill is not None and not is_spilled(hit[0]):
        packed = spill.pack({"q_ref": np.asarray(hit[0], dtype=float), "dq_ref": np.asarray(hit[1], dtype=float)})
        hit = (packed["q_ref"], packed["dq_ref"])
    return hit if _REFERENCE_CACHE.get(key) is hit else _store_reference(key, *hit)


def reference_inputs(preset: Preset, plant: Plant) -> tuple[dict[str, Any], float, int, bool]:
    """(spec, dt, n_samples, cached) of the reference a run of ``preset`` on ``plant`` samples.

    With these, ``sample_reference(spec, np.arange(n_samples) * dt, xml=plant.xml)``
    computes it anywhere (another process: the live session's builder), and
    :func:`store_reference` hands it to the next :class:`Simulation` of the same.
    """
    spec = preset.reference.model_dump(mode="json")
    dt = preset.simulation.dt
    n = int(round(preset.simulation.duration / dt))
    return spec, dt, n, _reference_key(spec, dt, n, plant) in _REFERENCE_CACHE


def store_reference(preset: Preset, plant: Plant, q_ref: np.ndarray, dq_ref: np.ndarray) -> None:
    """Keep q_r, dq_r computed elsewhere as the reference of a run of ``preset`` on ``plant`` (:func:`reference_inputs`)."""
    spec, dt, n, _ = reference_inputs(preset, plant)
    if np.shape(q_ref) != (n, plant.n) or np.shape(dq_ref) != (n, plant.n):
        raise ValueError(f"the reference must have shape ({n}, {plant.n}), got {np.shape(q_ref)} and {np.shape(dq_ref)}")
    _store_reference(_reference_key(spec, dt, n, plant), q_ref, dq_ref)


def plant_config(preset: Preset) -> PlantConfig:
    """The plant a preset describes."""
    p = preset.plant
    return PlantConfig(
        model=p.model,
        dt=preset.simulation.dt,
        damping=p.damping,
        armature=p.armature,
        payload_kg=p.payload_kg,
        gravity_compensation=p.gravity_compensation,
        integrator=p.integrator,
        disturbance=None if preset.disturbance.d is None else list(preset.disturbance.d),  # null: zeros
    )


def steps_itself(plant: Plant) -> bool:
    """Whether the compiled kernel steps ``plant``'s MuJoCo data itself (``mj_step`` in the kernel's loop): a
    :class:`MujocoPlant` whose ``apply`` is MujocoPlant's own. Any other plant (a real arm; a MujocoPlant whose
    ``apply`` is overridden, a stand-in for one) sees every command through its ``apply``."""
    return isinstance(plant, MujocoPlant) and type(plant).apply is MujocoPlant.apply


class Simulation:
    """A run being simulated; the loop is the only writer of its state.

    Args:
        preset: A validated preset.
        duration: [s] Overrides ``simulation.duration``.
        engine: One of :data:`ENGINES`.
        plant: The arm to drive (:class:`~server.engine.plant.Plant`); None: the
            :class:`~server.engine.plant.MujocoPlant` the preset describes. It is
            reset to the run's initial state here, unless ``reset_plant`` is False.
        reset_plant: False: leave the plant as it is until :meth:`begin` (a run
            built ahead, off the loop thread, while another run still drives that plant).
        spill: Allocate the record's large arrays (and ``t``, the noise, the shared reference) on disk
            (:class:`~server.engine.record.Spill`, a classroom seat); None: in memory.
    """

    def __init__(
        self,
        preset: Preset,
        *,
        duration: float | None = None,
        engine: str = "auto",
        plant: Plant | None = None,
        reset_plant: bool = True,
        spill: Spill | None = None,
    ) -> None:
        if engine not in ENGINES:
            raise ValueError(f"engine = {engine!r} is not one of {', '.join(ENGINES)}")
        if plant is not None and not steps_itself(plant) and engine == "auto":
            # The compiled kernel steps a MuJoCo plant itself; on another plant (a real arm) it computes the law
            # one sample at a time and the plant does the rest (_advance_compiled_io): asked for, never by default.
            engine = "python"
        if preset.baseline is not None:
            # The comparison controllers run in the plain loop (controller.baselines).
            if engine == "compiled":
                raise SimulationError(
                    f"engine 'compiled' runs the paper's law only; baseline {preset.baseline.kind!r} needs 'python'"
                )
            engine = "python"
        if engine == "auto":
            engine = "compiled" if _kernel.HAVE_NUMBA else "python"
        if engine == "compiled" and not _kernel.HAVE_NUMBA:
            raise SimulationError("engine 'compiled' needs numba, which is not installed; use engine 'python'")
        t0 = time.perf_counter()
        self.engine = engine
        self.preset = preset
        self.params: PetcParams = preset.to_params()
        self.params0: PetcParams = self.params
        """The parameters at the start of the run."""
        self.retunes: list[tuple[int, PetcParams]] = []
        """(first monitoring row, parameters) of each retune, as in ``record.param_changes``."""
        sim = preset.simulation
        self.dt = sim.dt
        self.duration = sim.duration if duration is None else float(duration)
        self.n_samples = int(round(self.duration / self.dt))
        if self.n_samples < 1:
            raise SimulationError(f"duration = {self.duration:g} s is shorter than one base period dt = {self.dt:g} s")
        self.plant: Plant = MujocoPlant(plant_config(preset)) if plant is None else plant
        n = self.plant.n
        if n != self.params.n:
            raise SimulationError(f"the preset has {self.params.n} joints but plant.model {preset.plant.model!r} has {n}")
        self.n = n
        self.spill = spill
        """Where the run's large arrays are (``server.engine.record.Spill``); None: in memory."""
        self.t = np.arange(self.n_samples) * self.dt
        if spill is not None:
            self.t = spill.copy(self.t)
        self.t.setflags(write=False)  # the record's t (one array)
        self.q_ref, self.dq_ref = _reference(preset.reference.model_dump(mode="json"), self.dt, self.n_samples, self.plant, spill)
        self.q0 = self.q_ref[0] + np.broadcast_to(np.asarray(preset.initial.offset, dtype=float), (n,))
        """[rad] The initial joint positions (q_r(0) plus the preset's offset)."""
        self.dq0 = (
            np.zeros(n) if preset.initial.dq is None else np.broadcast_to(np.asarray(preset.initial.dq, dtype=float), (n,)).copy()
        )
        """[rad/s] The initial joint velocities."""

        noise = sim.noise
        self.use_noise = noise.q_std > 0 or noise.dq_std > 0
        rng = np.random.default_rng(sim.seed)
        if self.use_noise:
            self.noise_q = _noise(rng, noise.q_std, (self.n_samples, n), spill)
            self.noise_dq = _noise(rng, noise.dq_std, (self.n_samples, n), spill)
        else:
            self.noise_q = self.noise_dq = np.zeros((0, n))

        self.baseline = None if preset.baseline is None else baseline_params(preset, self.q_ref)
        """(module, parameters) of the comparison controller, or None for the paper's law."""
        # Monitoring rows for this period (a retune to a shorter one grows them, advance());
        # t and the reference are the run's read-only arrays, not copies.
        self.record = RunRecord.allocate(
            self.n_samples,
            monitor_rows(self.n_samples, self.steps_per_monitor),
            n,
            noise=self.use_noise,
            params=preset.resolved(),
            given={"t": self.t, "q_ref": self.q_ref, "dq_ref": self.dq_ref},
            spill=spill,
        )
        # Controller state, shared layout for both engines.
        self._e0 = np.zeros(n)
        self._de0 = np.zeros(n)
        self._chi = np.zeros(2 * n)
        self._xi = np.zeros(n)
        self._u = np.zeros(n)
        self._scal = np.zeros(1)
        self._counters = np.zeros(2, dtype=np.int64)
        self._state: PetcState | None = None
        self._bstate: Any = None
        self.k = 0
        self.k_phase = 0  # the sample where the current monitoring period began
        self._io_entry: tuple[Any, Any] | None = None  # (params, kernel entry point) of _advance_compiled_io
        if engine == "compiled":  # compile or load the cached kernel now, not in the timed loop
            if isinstance(self.plant, MujocoPlant):
                clips = self.plant.clips
                self._advance_compiled(0, 0)
                self.plant.clips = clips  # (a plant another run still drives keeps its count)
            else:
                self._advance_compiled_io(0, 0)  # runs no sample, applies nothing
        if reset_plant:  # last: a real arm's motion starts here, and must not wait for the rest of the setup
            self.begin()
        self.setup_s = time.perf_counter() - t0
        self.wall_s = 0.0

    # -- the loop ---------------------------------------------------------

    def begin(self) -> None:
        """Put the plant at the run's initial state (:attr:`q0`, :attr:`dq0`); the constructor does it unless told not to.

        A plant that takes the preset's limits (a real arm's clip and guard: ``configure(preset)``) is given them
        here, and again at each :meth:`retune`.
        """
        self._configure_plant(self.preset)
        self.plant.reset(self.q0, self.dq0)

    def _configure_plant(self, preset: Preset) -> None:
        configure = getattr(self.plant, "configure", None)  # not part of Plant: a MuJoCo arm's limits are its own
        if configure is not None:
            configure(preset)

    @property
    def done(self) -> bool:
        return self.k >= self.n_samples

    @property
    def steps_per_monitor(self) -> int:
        """Base samples per monitoring period of the controller running: h/dt (1 in cetc mode),
        or a baseline's own check period (chen2023: its h; wang2022: every sample)."""
        if self.baseline is not None:
            return getattr(self.baseline[1], "steps_per_check", 1)  # wang2022 checks every sample
        return self.params.steps_per_monitor

    @property
    def at_instant(self) -> bool:
        """Whether the next sample to simulate, k, is a monitoring instant."""
        return (self.k - self.k_phase) % self.steps_per_monitor == 0

    def steps_to_instant(self, n_steps: int) -> int:
        """The smallest count >= max(n_steps, 1) of samples that ends on a monitoring instant.

        Call it when :attr:`at_instant` holds; parameters can change there.
        """
        spm = self.steps_per_monitor
        return max(1, -(-int(n_steps) // spm)) * spm

    def set_params(self, params: PetcParams) -> None:
        """Use ``params`` from the next sample on, which must be a monitoring instant.

        The monitoring grid restarts there: with a new h the next instants
        are k, k + h'/dt, ... (not the multiples of h'/dt). n and dt apply on
        reset only.

        Raises:
            ValueError: n or dt differ, or sample k is not a monitoring instant.
        """
        if params.n != self.n or params.dt != self.dt:
            raise ValueError("n and dt apply on reset only")
        if not self.at_instant:
            raise ValueError(
                f"parameters change only at a monitoring instant; sample {self.k} is not one "
                f"(advance by steps_to_instant(n) samples)"
            )
        self.params = params
        self.k_phase = self.k

    def retune(self, preset: Preset) -> int:
        """Run on with ``preset``'s controller, trigger, limits and disturbance from the next instant.

        The change is logged in ``record.param_changes`` with the full
        resolved preset; which fields may change live is the schema's field
        metadata (``docs/design.md``, "A new live gain"), applied by the live session. Returns the monitoring row j the change is in force from.
        """
        params = preset.to_params()
        self.set_params(params)
        self.preset = preset
        resolved = preset.resolved()
        self.plant.set_disturbance(resolved["disturbance"]["d"])
        self._configure_plant(preset)
        j = int(self._counters[0])
        self.record.param_changes.append({"mon_index": j, "params": resolved})
        self.retunes.append((j, params))
        return j

    def advance(self, n_steps: int) -> None:
        """Simulate up to ``n_steps`` base samples (stopping at the end of the run)."""
        k0 = self.k
        k1 = min(self.n_samples, k0 + int(n_steps))
        if k1 <= k0:
            return
        t0 = time.perf_counter()
        rows, spm = int(self._counters[0]), self.steps_per_monitor
        if rows + monitor_rows(k1 - k0, spm) > self.record.monitor_capacity:  # a retune shortened the period
            self.record.grow_monitor(rows + monitor_rows(self.n_samples - k0, spm))
        if self.baseline is not None:
            self._advance_baseline(k0, k1)
        elif self.engine == "compiled":
            self._advance_compiled(k0, k1)
        else:
            self._advance_python(k0, k1)
        self.wall_s += time.perf_counter() - t0
        self.k = k1
        self.record.n_samples = k1
        self.record.n_monitor = int(self._counters[0])
        self.plant.check()

    def _advance_compiled(self, k0: int, k1: int) -> None:
        plant = self.plant
        if not steps_itself(plant):
            self._advance_compiled_io(k0, k1)
            return
        m, d = plant.model, plant.data
        args = self._kernel_args(_kernel.mj_step_function(), m._address, d._address, d.qpos, d.qvel, d.ctrl, d.qfrc_gravcomp)
        args[7], args[8] = k0, k1
        _kernel.run_segment(*args)
        plant.clips = int(self._counters[1])

    def _advance_compiled_io(self, k0: int, k1: int) -> None:
        """The compiled law on a plant the kernel does not step (a real arm): one sample per kernel call.

        The kernel reads the state from ``q``, ``dq``, computes and records sample k as on a MuJoCo plant,
        leaves the held command in ``ctrl`` and calls a step that does nothing; the plant then holds that
        command for one base period (:meth:`~server.engine.plant.Plant.apply`) and its next state goes
        into ``q``, ``dq``. The same record as the reference loop (``check_record`` holds both to the law),
        at a few tens of microseconds a sample instead of a few hundred: a 1 kHz robot's budget.
        """
        plant = self.plant
        q, dq = plant.q, plant.dq
        ctrl = np.zeros(self.n)
        no_gravity = np.zeros(self.n)  # the plant compensates gravity itself, if at all
        args = self._kernel_args(_kernel.no_step_function(), 0, 0, q, dq, ctrl, no_gravity, gcomp=False)
        if k1 <= k0:  # load the compiled kernel (the constructor's warm-up), run no sample
            args[7] = args[8] = k0
            _kernel.run_segment(*args)
        # The entry point for these arguments' types (a quarter of a millisecond to find: once, at the warm-up,
        # and again after a retune, never at each segment's first sample).
        if self._io_entry is None or self._io_entry[0] is not self.params:
            self._io_entry = (self.params, _kernel.bound(_kernel.run_segment, args))
        if k1 <= k0:
            return
        run, apply = self._io_entry[1], plant.apply
        k = k0
        try:
            for k in range(k0, k1):
                args[7], args[8] = k, k + 1
                run(*args)
                qs, dqs = apply(ctrl, 1)
                q[:] = qs[0]
                dq[:] = dqs[0]
        except SimulationError:
            # The plant stopped within the segment (a real arm's fault or stop): the record keeps the samples
            # whose command went out, 0 .. k - 1, and is consistent there (check_record holds it).
            self._cut(k)
            raise
        finally:
            self._counters[1] = plant.clips

    def _cut(self, k: int) -> None:
        """End the run's record at sample k (exclusive): the samples and monitoring rows before it."""
        rows = int(np.searchsorted(self.record.arrays["mon_idx"][: int(self._counters[0])], k))
        self._counters[0] = rows
        self.k = k
        self.record.n_samples = k
        self.record.n_monitor = rows

    def _kernel_args(self, mj_step, m_ptr, d_ptr, qpos, qvel, ctrl, qfrc_gravcomp, *, gcomp: bool | None = None) -> list:
        """The kernel's arguments (``server.engine.kernel.run_segment``), k_start and k_end (items 7, 8) left to set."""
        p = self.params
        lp, tp, lim = p.law, p.trigger, p.limits
        plant = self.plant
        a = self.record.arrays
        return [
            mj_step,
            m_ptr,
            d_ptr,
            qpos,
            qvel,
            ctrl,
            qfrc_gravcomp,
            0,
            0,
            self.dt,
            p.steps_per_monitor,
            self.k_phase,
            _kernel.MODE_CODES[tp.mode],
            np.ascontiguousarray(lp.K),
            lp.rho,
            lp.omega,
            lp.gamma1,
            lp.gamma2,
            lp.T,
            tp.alpha,
            tp.beta0,
            lim.q_lo,
            lim.q_hi,
            lim.dq_lo,
            lim.dq_hi,
            lim.u_lo,
            lim.u_hi,
            float(lim.eta),
            plant.torque_lo,
            plant.torque_hi,
            bool(plant.gravity_compensation) if gcomp is None else gcomp,
            self.q_ref,
            self.dq_ref,
            self.noise_q,
            self.noise_dq,
            self.use_noise,
            self._e0,
            self._de0,
            self._chi,
            self._xi,
            self._u,
            self._scal,
            a["q"],
            a["dq"],
            a.get("q_true", self.noise_q),
            a.get("dq_true", self.noise_dq),
            a["u"],
            a["mon_idx"],
            a["u_c"],
            a["chi"],
            a["event"],
            a["xi"],
            a["psi_lo"],
            a["psi_hi"],
            self._counters,
        ]

    def _measure(self, k: int, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the controller sees from sample k on (the plant's state ``q``, ``dq``, plus noise), recorded.

        ``q`` and ``dq`` are one sample, shape (n,), or the samples k, k + 1, ..., shape (m, n).
        """
        a = self.record.arrays
        rows = slice(k, k + len(q)) if np.ndim(q) == 2 else k
        if self.use_noise:
            a["q_true"][rows] = q
            a["dq_true"][rows] = dq
            q = q + self.noise_q[rows]
            dq = dq + self.noise_dq[rows]
        a["q"][rows] = q
        a["dq"][rows] = dq
        return q, dq

    def _advance_python(self, k0: int, k1: int) -> None:
        """The reference loop: the law at each monitoring instant, its command held by the plant until the next."""
        p = self.params
        spm = p.steps_per_monitor
        a = self.record.arrays
        plant = self.plant
        q_k, dq_k = plant.q, plant.dq
        k = k0
        while k < k1:
            q, dq = self._measure(k, q_k, dq_k)
            phase = (k - self.k_phase) % spm
            if phase == 0:
                obs = Observation(k * self.dt, q, dq, self.q_ref[k], self.dq_ref[k])
                if k == 0:
                    self._state = initial_state(p, obs)
                self._state, out = step(p, self._state, obs)
                row = int(self._counters[0])
                a["mon_idx"][row] = k
                a["u_c"][row] = out.u_c
                a["chi"][row] = out.chi
                a["event"][row] = out.event
                a["xi"][row] = out.xi
                a["psi_lo"][row] = out.psi_lo
                a["psi_hi"][row] = out.psi_hi
                self._counters[0] = row + 1
                self._u[:] = out.u
            n = min(spm - phase, k1 - k)  # to the next instant, or the segment's end
            a["u"][k : k + n] = self._u
            qs, dqs = plant.apply(self._u, n)
            if n > 1:
                self._measure(k + 1, qs[:-1], dqs[:-1])
            q_k, dq_k = qs[-1], dqs[-1]
            k += n
        self._counters[1] = plant.clips

    def _advance_baseline(self, k0: int, k1: int) -> None:
        """The comparison controller at every base sample (it keeps its own check clock).

        Recorded like the paper's law, where meaningful: a monitoring row at
        each sample the controller evaluated its trigger (every sample for
        wang2022's continuous ETC, every h for chen2023's PETC), with
        ``u_c`` = its command omega clipped to the torque limits and ``event``
        = some joint transmitted. ``chi``, ``xi``, ``psi_lo``, ``psi_hi``
        belong to the paper's law and stay zero.
        """
        mod, bp = self.baseline
        a = self.record.arrays
        plant = self.plant
        lim = self.params.limits
        q_k, dq_k = plant.q, plant.dq
        for k in range(k0, k1):
            q, dq = self._measure(k, q_k, dq_k)
            obs = Observation(k * self.dt, q, dq, self.q_ref[k], self.dq_ref[k])
            if self._bstate is None:
                self._bstate = mod.initial_state(bp, obs)
            self._bstate, out = mod.step(bp, self._bstate, obs)
            if getattr(out, "monitored", True):
                row = int(self._counters[0])
                a["mon_idx"][row] = k
                a["u_c"][row] = np.clip(out.omega, lim.u_lo, lim.u_hi)
                a["event"][row] = bool(np.any(out.event))
                self._counters[0] = row + 1
            self._u[:] = out.u
            a["u"][k] = self._u
            qs, dqs = plant.apply(self._u, 1)
            q_k, dq_k = qs[0], dqs[0]
        self._counters[1] = plant.clips

    def run(self, *, progress: Callable[[float], None] | None = None, chunk_s: float = 0.25) -> RunResult:
        """Simulate to the end; ``progress(fraction)`` is called after each chunk."""
        chunk = max(1, int(round(chunk_s / self.dt)))
        while not self.done:
            self.advance(chunk)
            if progress is not None:
                progress(self.k / self.n_samples)
        return self.result()

    def metrics(self) -> dict[str, Any]:
        """Metrics of what has been simulated so far."""
        m = summarize(self.record.view(), self.params0, changes=self.retunes)
        m["actuator_clips"] = int(self.plant.clips)
        m["wall_s"] = self.wall_s
        m["sim_s"] = self.k * self.dt
        m["setup_s"] = self.setup_s
        m["engine"] = self.engine
        m["mujoco_warnings"] = self.plant.warnings
        return m

    def result(self) -> RunResult:
        return RunResult(record=self.record, metrics=self.metrics(), preset=self.preset)


def _noise(rng: np.random.Generator, std: float, shape: tuple[int, int], spill: Spill | None) -> np.ndarray:
    """Measurement noise of ``std`` (zeros for 0), drawn as ``rng.normal(0, std, shape)`` draws it; spilled with ``spill``."""
    if spill is None:
        return rng.normal(0.0, std, shape) if std > 0 else np.zeros(shape)
    out = spill.zeros(shape)
    if std > 0:
        rng.standard_normal(out=out)  # the same draws as rng.normal(0, std) (0 + std z)
        out *= std
    return out


def run_nbytes(preset: Preset) -> int:
    """[bytes] What a run of ``preset`` holds in memory for its whole duration: its record
    (:func:`server.engine.record.record_nbytes`, the reference included) and its noise."""
    params = preset.to_params()
    sim = preset.simulation
    n_samples = int(round(sim.duration / sim.dt))
    noise = sim.noise.q_std > 0 or sim.noise.dq_std > 0
    spm = 1 if preset.baseline is not None else params.steps_per_monitor  # a baseline: at most every sample
    return record_nbytes(n_samples, params.n, spm, noise=noise) + (2 * n_samples * params.n * 8 if noise else 0)


def simulate(
    preset: Preset,
    *,
    duration: float | None = None,
    engine: str = "auto",
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Run ``preset`` to the end; see :class:`Simulation`."""
    return Simulation(preset, duration=duration, engine=engine).run(progress=progress)
