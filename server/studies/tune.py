"""Tune a preset's gains for the best trade-off: a multi-objective optuna study of closed-loop runs.

The paper's question is a trade-off: fewer transmissions (the trigger,
eq:petc_mechanism, checked every h) against tracking error, under the state,
input and barrier constraints that must hold (eq:petc_control_policy keeps
||xi|| < omega; eq:petc_saturation_function keeps u in its box). A study
searches the gains with optuna (NSGA-II by default, its TPE as an option);
each trial is one closed-loop run of the preset with the trial's settings on
the compiled loop, or one run per robust-tuning scenario, the worst kept.

    space = build_space(preset)                    # from the schema's metadata
    cfg = TuneConfig(preset=preset, space=space, trials=200, out=Path("out/tune"))
    result = run_study(cfg)                        # local worker processes
    write_outputs(result)                          # trials.csv, pareto.csv, pareto.png, pareto/*.yaml

The pieces:

- :func:`build_space`: the search space (:class:`Dim`) from the schema's
  field metadata (``server.schema.paths.field_meta``), narrowed or widened by
  a space file (:func:`load_space_file`). h is searched as whole multiples of
  ``simulation.dt``; the per-joint K as one scale of the preset's K.
- :data:`OBJECTIVES` by name, :data:`CONSTRAINTS` (optuna's convention:
  feasible when every value is <= 0, so infeasible trials are kept and shown
  apart).
- :class:`LocalPool` (worker processes) and :class:`RayPool` (Ray tasks):
  both run :func:`evaluate`; the study asks a whole population, the workers
  run it, and the results are told in trial-number order, so for a seed the
  trials are the same on either, with any number of workers.
- :func:`run_study` keeps the study in an optuna storage (a journal file, or
  SQLite for a ``.db`` path): an interrupted study keeps its finished trials
  and a rerun with the same settings resumes it.

The command line is ``petc tune`` (server/cli.py); the dashboard's Tune tab
runs :class:`TuneJob` in the background.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import difflib
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.schema import PresetError
from server.schema.paths import PathError, field_meta, leaf_values, read_path, set_path, split_path

if TYPE_CHECKING:
    import optuna
    from matplotlib.figure import Figure

    from server.schema import Preset

__all__ = [
    "CONSTRAINTS",
    "DEFAULT_FIELDS",
    "OBJECTIVES",
    "OPEN_FLOOR",
    "Dim",
    "LocalPool",
    "Objective",
    "RayPool",
    "Scenario",
    "TuneConfig",
    "TuneError",
    "TuneJob",
    "TuneResult",
    "build_space",
    "evaluate",
    "load_scenario",
    "load_space_file",
    "parse_objectives",
    "pareto_presets",
    "plot",
    "run_study",
    "searchable_fields",
    "summary",
    "trial_preset",
    "working_copy",
    "write_outputs",
]

STUDY_NAME = "petc-tune"


def _default_fields() -> tuple[str, ...]:
    from server.schema.paths import iter_fields

    return tuple(m.path for m in iter_fields() if m.tune)


DEFAULT_FIELDS = _default_fields()
"""The fields searched by default: those the schema marks ``tune`` (K, rho, omega, gamma1, gamma2, h, alpha,
beta0); ``controller.K`` is searched as one scale of the preset's per-joint K."""

OPEN_FLOOR = 1e-4
"""A range open at 0 (``trigger.alpha`` (0, 1), ``controller.rho`` (0, 1000]) is searched from
``OPEN_FLOOR`` x its upper bound: a log scale needs a positive lower end."""

LOG_DECADES = 2.0
"""A range is searched on a log scale when it spans at least this many decades (hi / lo >= 100)."""

TUNABLE_SECTIONS = ("controller", "trigger")
"""A space file may search the numeric fields of these sections (the gains); plant, limits and the
reference are the problem, not the answer."""


class TuneError(ValueError):
    """Bad tuning input (a space file, an objective, a scenario, a Ray address, a storage); the message names it."""


# --------------------------------------------------------------------------
# The search space


@dataclass(frozen=True)
class Dim:
    """One searched setting.

    Attributes:
        path: The preset field (``"trigger.alpha"``; ``"controller.K"`` for the K scale).
        kind: ``"float"`` (the value itself), ``"steps"`` (``trigger.h`` = k dt, k whole) or
            ``"scale"`` (per-joint K = scale x the preset's K).
        lo, hi: The searched interval (of k for ``"steps"``, of the scale for ``"scale"``).
        log: Sampled on a log scale.
    """

    path: str
    kind: str
    lo: float
    hi: float
    log: bool

    @property
    def name(self) -> str:
        """The optuna parameter's name (and the CSV's column): the path, ``trigger.h_steps`` or ``controller.K_scale``."""
        return {"steps": f"{self.path}_steps", "scale": f"{self.path}_scale"}.get(self.kind, self.path)

    def suggest(self, trial: optuna.Trial) -> float | int:
        if self.kind == "steps":
            return trial.suggest_int(self.name, int(self.lo), int(self.hi), log=self.log)
        return trial.suggest_float(self.name, self.lo, self.hi, log=self.log)

    def describe(self, dt: float) -> str:
        scale = "log" if self.log else "linear"
        if self.kind == "steps":
            return f"{self.path} = k dt, k in [{int(self.lo)}, {int(self.hi)}] ({self.lo * dt:g} .. {self.hi * dt:g} s, {scale})"
        if self.kind == "scale":
            return f"{self.path} = s x the preset's, s in [{self.lo:.4g}, {self.hi:.4g}] ({scale})"
        return f"{self.path} in [{self.lo:.4g}, {self.hi:.4g}] ({scale})"

    def as_dict(self) -> dict[str, Any]:
        return {"path": self.path, "kind": self.kind, "lo": self.lo, "hi": self.hi, "log": self.log}


def _allowed_interval(path: str, preset: Preset) -> tuple[str, float, float, bool, bool, str]:
    """(kind, lo, hi, lo_open, hi_open, text) of what ``path`` allows in the units searched."""
    try:
        meta = field_meta(path)
    except KeyError:
        raise TuneError(f"unknown field {path!r}") from None
    rng = meta.range
    if rng is None or meta.choices or split_path(path)[0] not in TUNABLE_SECTIONS:
        raise TuneError(f"{path} is not a searchable number")
    dt = float(preset.simulation.dt)
    if path == "trigger.h":
        k_hi = int(math.floor(min(rng.hi, float(preset.simulation.duration)) / dt + 1e-9))
        return "steps", 1, k_hi, False, False, f"whole multiples of dt = {dt:g} s in {rng.describe()} (k = 1 .. {k_hi})"
    if meta.per_joint:
        if path != "controller.K":
            raise TuneError(f"{path} is per joint: only controller.K is searched per joint (as one scale)")
        k = [float(v) for v in preset.controller.K]
        top = rng.hi / max(k)
        return "scale", 0.0, top, True, False, f"a scale s of the preset's K with s K in {rng.describe()}: s in (0, {top:.6g}]"
    return "float", rng.lo, rng.hi, rng.lo_open, rng.hi_open, rng.describe()


def _default_dim(path: str, preset: Preset) -> Dim:
    kind, lo, hi, lo_open, hi_open, _ = _allowed_interval(path, preset)
    if kind == "steps":
        return Dim(path, kind, lo, hi, hi / lo >= 10**LOG_DECADES)
    if lo_open and lo <= 0:
        lo = OPEN_FLOOR * hi
    if hi_open:
        hi = hi * (1 - 1e-9)
    return Dim(path, kind, lo, hi, lo > 0 and hi / lo >= 10**LOG_DECADES)


def _dim_from_spec(path: str, spec: Any, preset: Preset) -> Dim | None:
    """The Dim of one space-file entry (None: ``fixed``); refuses a range outside the schema's."""
    kind, a_lo, a_hi, lo_open, hi_open, allowed = _allowed_interval(path, preset)
    if spec == "fixed" or spec is False:
        return None
    log = None
    if isinstance(spec, (list, tuple)) and len(spec) == 2:
        lo, hi = spec
    elif isinstance(spec, Mapping) and set(spec) <= {"lo", "hi", "log"} and {"lo", "hi"} <= set(spec):
        lo, hi, log = spec["lo"], spec["hi"], spec.get("log")
    else:
        raise TuneError(f"{path}: expected [lo, hi], {{lo: .., hi: .., log: true|false}} or fixed, got {spec!r}")
    for what, v in (("lo", lo), ("hi", hi)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TuneError(f"{path}: {what} = {v!r} is not a number; allowed: {allowed}")
    if log is not None and not isinstance(log, bool):
        raise TuneError(f"{path}: log = {log!r}; allowed: true, false")
    lo, hi = float(lo), float(hi)
    if not lo < hi:
        raise TuneError(f"{path}: lo = {lo:g} must be below hi = {hi:g}")
    if kind == "steps":
        dt = float(preset.simulation.dt)
        k_lo, k_hi = round(lo / dt), round(hi / dt)
        if abs(k_lo * dt - lo) > 1e-6 * dt or abs(k_hi * dt - hi) > 1e-6 * dt:
            raise TuneError(f"{path}: [{lo:g}, {hi:g}] s must be whole multiples of dt = {dt:g} s; allowed: {allowed}")
        if k_lo < a_lo or k_hi > a_hi:
            raise TuneError(f"{path}: [{lo:g}, {hi:g}] s is outside the allowed range: {allowed}")
        return Dim(path, kind, k_lo, k_hi, bool(log) if log is not None else k_hi / k_lo >= 10**LOG_DECADES)
    bad_lo = lo <= a_lo if lo_open else lo < a_lo
    bad_hi = hi >= a_hi if hi_open else hi > a_hi
    if bad_lo or bad_hi:
        raise TuneError(f"{path}: [{lo:g}, {hi:g}] is outside the allowed range {allowed}")
    if log is True and lo <= 0:
        raise TuneError(f"{path}: a log scale needs lo > 0, got {lo:g}")
    return Dim(path, kind, lo, hi, bool(log) if log is not None else (lo > 0 and hi / lo >= 10**LOG_DECADES))


def build_space(
    preset: Preset, spec: Mapping[str, Any] | None = None, *, fields: Sequence[str] | None = None, source: str = "space"
) -> list[Dim]:
    """The search space: ``fields`` (default :data:`DEFAULT_FIELDS`) over their allowed ranges, then ``spec``.

    A field's default range is the schema's (``field_meta(path).range``), an
    open 0 raised to :data:`OPEN_FLOOR` x the upper bound, on a log scale
    when it spans :data:`LOG_DECADES` decades; ``trigger.h`` is k dt with k
    from 1 to the schema's bound (or the run's length); ``controller.K`` is
    one scale of the preset's K, up to the schema's bound over its largest
    element. ``spec`` (a space file's mapping, :func:`load_space_file`)
    gives a field ``[lo, hi]``, ``{lo, hi, log}`` (h in seconds) or
    ``fixed`` (kept at the preset's value); a field it names that is not in
    ``fields`` is added. ``source`` begins the messages (``"--space FILE"``).

    Raises:
        TuneError: an unknown or unsearchable field, a range outside the schema's, an empty space.
    """
    if preset.baseline is not None:
        raise TuneError(
            f"preset {preset.name!r} runs the comparison controller {preset.baseline.kind!r}; petc tune tunes the paper's law"
        )
    dims: dict[str, Dim | None] = {p: _default_dim(p, preset) for p in (DEFAULT_FIELDS if fields is None else fields)}
    for path, s in (spec or {}).items():
        if not isinstance(path, str):
            raise TuneError(f"a space file's keys are field paths (e.g. trigger.alpha), got {path!r}")
        try:
            dims[path] = _dim_from_spec(path, s, preset)
        except TuneError as e:
            hint = ""
            if str(e).startswith("unknown field"):
                near = difflib.get_close_matches(path, searchable_fields(), n=1)
                hint = (f" (did you mean {near[0]}?)" if near else "") + f"; searchable: {', '.join(searchable_fields())}"
            raise TuneError(f"{source}: {e}{hint}") from None
    out = [d for d in dims.values() if d is not None]
    if not out:
        raise TuneError("the search space is empty: every field is fixed")
    return out


def searchable_fields() -> list[str]:
    """The fields a space file may name."""
    from server.schema.paths import iter_fields

    out = []
    for m in iter_fields():
        if split_path(m.path)[0] in TUNABLE_SECTIONS and m.range is not None and not m.choices:
            if not m.per_joint or m.path == "controller.K":
                out.append(m.path)
    return out


def load_space_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A space file: a mapping of field path -> ``[lo, hi]``, ``{lo, hi, log}`` or ``fixed`` (see :func:`build_space`)."""
    from server.schema.yaml_io import parse_yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise TuneError(f"--space {path}: cannot read it: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise TuneError(f"--space {path}: not UTF-8 text") from None
    try:
        data = parse_yaml(text, str(path))
    except PresetError as e:
        raise TuneError(f"--space {e}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise TuneError(f"--space {path}: expected a mapping of field -> [lo, hi] | {{lo, hi, log}} | fixed")
    return dict(data)


# --------------------------------------------------------------------------
# Objectives and constraints


@dataclass(frozen=True)
class Objective:
    """An objective by name: ``value(metrics)`` of one run, to ``direction``."""

    name: str
    label: str
    direction: str
    value: Callable[[Mapping[str, Any]], float]

    def __reduce__(self) -> tuple[Any, ...]:  # by name: the study's process rebuilds it from OBJECTIVES
        return (_objective, (self.name,))


def _objective(name: str) -> Objective:
    return OBJECTIVES[name]


def _finite_max(xs: Sequence[float]) -> float:
    vals = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return max(vals) if vals else math.nan


OBJECTIVES: dict[str, Objective] = {
    o.name: o
    for o in (
        Objective("transmission", "transmission [%]", "minimize", lambda m: float(m["transmission_pct"])),
        Objective("rmse", "max steady-state RMSE of q [deg]", "minimize", lambda m: _finite_max(m["rmse_q_deg"])),
        Objective("rmse_dq", "max steady-state RMSE of dq [deg/s]", "minimize", lambda m: _finite_max(m["rmse_dq_deg_s"])),
        Objective("iet", "mean inter-event time [s]", "maximize", lambda m: float(m["iet_mean_s"] or 0.0)),
        Objective("energy", "control effort sum ||u||^2 dt [N^2 m^2 s]", "minimize", lambda m: float(m["u_energy"])),
        Objective(
            "settle",
            "settling time ||e|| < 1 deg [s]",
            "minimize",
            lambda m: float(m["settle_s"]) if m["settle_s"] is not None else float(m["sim_s"]),
        ),
        Objective(
            "max_error",
            "max steady-state |e| [deg]",
            "minimize",
            lambda m: float(m["max_abs_e_steady_deg"]) if m["max_abs_e_steady_deg"] is not None else math.nan,
        ),
    )
}
"""The objectives by name. ``settle`` counts a run that never settles as its whole length."""

CONSTRAINTS = ("q_after_T", "dq_after_T", "u_after_T", "barrier_breaches", "miet_below_h")
"""The constraint values of a run, each feasible when <= 0: samples at t >= T out of the q, dq, u
limits; monitoring instants with ||xi|| >= omega (all the run); h - MIET [s] (0 with fewer than two events)."""


def constraint_values(m: Mapping[str, Any], h: float) -> list[float]:
    vs = m["violations_steady"]
    miet = m["iet_min_s"]
    return [
        float(vs["q"]),
        float(vs["dq"]),
        float(vs["u"]),
        float(m["barrier_breaches"]),
        0.0 if miet is None else max(0.0, float(h) - float(miet) - 1e-9 * h),
    ]


def parse_objectives(text: str | Sequence[str]) -> list[Objective]:
    """``"transmission,rmse"`` -> the objectives; an unknown or repeated name raises :class:`TuneError`."""
    names = [s.strip() for s in (text.split(",") if isinstance(text, str) else text)]
    if not names or any(not n for n in names):
        raise TuneError(f"--objectives {text!r}: a comma list of names; allowed: {', '.join(OBJECTIVES)}")
    for n in names:
        if n not in OBJECTIVES:
            raise TuneError(f"--objectives: unknown objective {n!r}; allowed: {', '.join(OBJECTIVES)}")
    if len(set(names)) != len(names):
        raise TuneError(f"--objectives {text!r}: an objective is named twice")
    return [OBJECTIVES[n] for n in names]


# --------------------------------------------------------------------------
# Scenarios (robust tuning)


@dataclass(frozen=True)
class Scenario:
    """One plant condition a trial is run under: field path -> value, applied over the preset."""

    name: str
    values: tuple[tuple[str, Any], ...]


def load_scenario(path: str | os.PathLike[str], preset: Preset, space: Sequence[Dim]) -> Scenario:
    """A scenario file: a mapping of field path (or nested sections) -> value, e.g. ``plant.payload_kg: 1.0``.

    Raises:
        TuneError: unreadable, an unknown field, a bad value (checked on the preset), or a searched field.
    """
    from server.schema.yaml_io import parse_yaml

    p = Path(path)
    try:
        data = parse_yaml(p.read_text(encoding="utf-8"), str(path))
    except OSError as e:
        raise TuneError(f"--scenario {path}: cannot read it: {e.strerror or e}") from None
    except (PresetError, UnicodeDecodeError) as e:
        raise TuneError(f"--scenario {e}") from None
    if not isinstance(data, Mapping) or not data:
        raise TuneError(f"--scenario {path}: expected a mapping of field -> value, e.g. plant.payload_kg: 1.0")
    values = tuple(leaf_values(data).items())
    searched = {d.path for d in space}
    for k, _ in values:
        if k in searched:
            raise TuneError(f"--scenario {path}: {k} is searched by the study; a scenario sets what it does not search")
    sc = Scenario(p.stem, values)
    try:
        _preset_with(preset, sc, {})
    except PresetError as e:
        raise TuneError(f"--scenario {path}: {e}") from None
    return sc


def _data_with(base: Mapping[str, Any], scenario: Scenario | None, settings: Mapping[str, Any]) -> dict[str, Any]:
    data = copy.deepcopy(dict(base))
    for k, v in scenario.values if scenario is not None else ():
        try:
            set_path(data, k, v)
        except PathError as e:
            raise PresetError.one(f"{k}: {e}") from None
    for k, v in settings.items():
        set_path(data, k, v)
    return data


def _preset_with(preset: Preset, scenario: Scenario | None, settings: Mapping[str, Any]) -> Preset:
    from server.schema.loading import preset_from_dict

    data = _data_with(preset.model_dump(mode="json"), scenario, settings)
    return preset_from_dict(data, source=scenario.name if scenario else preset.name)


def settings_of(space: Sequence[Dim], params: Mapping[str, Any], preset: Preset) -> dict[str, Any]:
    """The preset fields a trial's optuna parameters set (h in seconds, K per joint)."""
    dt = float(preset.simulation.dt)
    out: dict[str, Any] = {}
    for d in space:
        v = params[d.name]
        if d.kind == "steps":
            out[d.path] = round(int(v) * dt, 12)
        elif d.kind == "scale":
            out[d.path] = [float(v) * float(k) for k in read_path(preset, d.path)]
        else:
            out[d.path] = float(v)
    return out


# --------------------------------------------------------------------------
# One trial's runs (in a worker process or a Ray task)

_METRIC_KEYS = (
    "transmission_pct",
    "events",
    "iet_min_s",
    "iet_mean_s",
    "rmse_q_deg",
    "rmse_dq_deg_s",
    "violations",
    "violations_steady",
    "barrier_breaches",
    "max_xi_over_omega",
    "u_energy",
    "settle_s",
    "sim_s",
    "max_abs_e_steady_deg",
    "wall_s",
)


def evaluate(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one trial: the preset data ``task["base"]`` with ``task["settings"]``, once per scenario.

    Returns ``{"runs": [metrics of each scenario], "error": ""}``, or an
    ``error`` (the physics diverged, a preset refused) and no runs. Pure
    function of the task: the local pool and Ray give the same numbers.
    """
    from server.engine.simulation import SimulationError, simulate
    from server.schema.loading import preset_from_dict

    runs = []
    scenarios = [Scenario(s[0], tuple((k, v) for k, v in s[1])) for s in task["scenarios"]] or [None]
    try:
        for sc in scenarios:
            data = _data_with(task["base"], sc, task["settings"])
            preset = preset_from_dict(data, source=sc.name if sc else "trial")
            m = simulate(preset, duration=task.get("duration")).metrics
            runs.append({k: m[k] for k in _METRIC_KEYS})
    except (SimulationError, PresetError) as e:
        return {"runs": [], "error": f"{sc.name + ': ' if sc else ''}{e}"}
    return {"runs": runs, "error": ""}


def _worker_init(nice: int) -> None:
    import signal

    # Ctrl+C reaches the whole process group: the study (the parent) stops the round and tells what
    # finished; a worker that died of it would break the pool instead.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker whose study process is gone (killed, or ended before the pool was shut down) exits
    # instead of idling forever on its task queue.
    parent = multiprocessing.parent_process()
    if parent is not None:

        def watch() -> None:
            multiprocessing.connection.wait([parent.sentinel])
            os._exit(0)

        threading.Thread(target=watch, name="petc-tune-parent", daemon=True).start()
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)


class LocalPool:
    """Trials on ``jobs`` local worker processes (1: in this process), at niceness ``nice``."""

    def __init__(self, jobs: int, *, nice: int = 0, in_process: bool = True) -> None:
        from server.studies._pool import mp_context

        self.jobs = max(1, int(jobs))
        self.where = f"{self.jobs} local worker{'s' if self.jobs > 1 else ''}"
        self._pool = None
        if self.jobs > 1 or not in_process:
            self._pool = ProcessPoolExecutor(
                max_workers=self.jobs, mp_context=mp_context(), initializer=_worker_init, initargs=(nice,)
            )

    def map(
        self,
        tasks: Sequence[Mapping[str, Any]],
        on_result: Callable[[int, dict[str, Any]], None] | None = None,
        stop: threading.Event | None = None,
    ) -> list[dict[str, Any] | None]:
        """The results of ``tasks`` in order; None for a task not run because ``stop`` was set.

        ``on_result(i, result)`` is called in this thread as each task finishes (in the order they finish).
        """
        if self._pool is None:
            out: list[dict[str, Any] | None] = []
            for i, t in enumerate(tasks):
                out.append(None if stop is not None and stop.is_set() else evaluate(t))
                if on_result is not None and out[-1] is not None:
                    on_result(i, out[-1])
            return out
        futures = [self._pool.submit(evaluate, t) for t in tasks]
        index = {f: i for i, f in enumerate(futures)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                if on_result is not None:
                    for f in sorted(done, key=index.__getitem__):
                        on_result(index[f], f.result())
                if stop is not None and stop.is_set():
                    for f in pending:
                        f.cancel()
                    break
        except BaseException:
            for f in pending:
                f.cancel()
            raise
        return [f.result() if f.done() and not f.cancelled() else None for f in futures]

    def close(self) -> None:
        """Stop the workers: queued trials are dropped, a running one is waited for (a trial lasts seconds)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _reachable(address: str) -> None:
    """Refuse, in seconds rather than Ray's minutes, a ``host:port`` that nothing answers."""
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise TuneError(f"--ray {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=3.0).close()
    except OSError as e:
        raise TuneError(
            f"--ray {address}: no Ray cluster answers there ({e.strerror or e}); start one with `ray start --head`"
        ) from None


class RayPool:
    """Trials as Ray tasks (one CPU each) on the cluster at ``address`` (``auto``: the one running here).

    A Ray instance already started in this process (``ray.init(...)``) is used as it is.
    """

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise TuneError("--ray needs Ray, which is not installed: pip install '.[cluster]'") from None
        self._ray = ray
        if not ray.is_initialized():
            if address != "auto":
                _reachable(address)
            try:
                ray.init(address=address, log_to_driver=False, include_dashboard=False)
            except Exception as e:  # ConnectionError, RuntimeError, ValueError: Ray's own words
                raise TuneError(f"--ray {address}: cannot connect ({type(e).__name__}: {str(e).splitlines()[0][:300]})") from None
            self._owned = True
        else:
            self._owned = False
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.jobs = max(1, cpus)
        self.where = f"Ray ({cpus} CPUs)"
        self._remote = ray.remote(num_cpus=1)(evaluate)

    def map(
        self,
        tasks: Sequence[Mapping[str, Any]],
        on_result: Callable[[int, dict[str, Any]], None] | None = None,
        stop: threading.Event | None = None,
    ) -> list[dict[str, Any] | None]:
        """As :meth:`LocalPool.map`."""
        ray = self._ray
        refs = [self._remote.remote(dict(t)) for t in tasks]
        index = {r: i for i, r in enumerate(refs)}
        results: list[dict[str, Any] | None] = [None] * len(refs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=0.2)
            for r in sorted(done, key=index.__getitem__):
                results[index[r]] = ray.get(r)
                if on_result is not None:
                    on_result(index[r], results[index[r]])
            if stop is not None and stop.is_set():
                for r in pending:
                    ray.cancel(r, force=True)
                break
        return results

    def close(self) -> None:
        if self._owned:
            self._ray.shutdown()


# --------------------------------------------------------------------------
# The study


@dataclass
class TuneConfig:
    """What a study is: the preset, the space, objectives, scenarios, budget, sampler and where it lives."""

    preset: Preset
    space: list[Dim]
    objectives: list[Objective] = field(default_factory=lambda: parse_objectives("transmission,rmse"))
    scenarios: list[Scenario] = field(default_factory=list)
    trials: int = 100
    population: int | None = None
    sampler: str = "nsga2"
    seed: int = 0
    jobs: int | None = None
    ray: str | None = None
    storage: str | None = None
    out: Path = Path("out/tune")
    duration: float | None = None
    nice: int = 0

    @property
    def batch(self) -> int:
        """Trials asked at once: NSGA-II's population (default min(trials, 40)); independent of the workers."""
        return max(2, min(self.population or 40, self.trials))

    def identity(self) -> dict[str, Any]:
        """What must match for a rerun to resume a stored study."""
        return {
            "preset": self.preset.model_dump(mode="json"),
            "space": [d.as_dict() for d in self.space],
            "objectives": [o.name for o in self.objectives],
            "scenarios": [[s.name, [list(v) for v in s.values]] for s in self.scenarios],
            "sampler": self.sampler,
            "seed": self.seed,
            "batch": self.batch,
            "duration": self.duration,
        }

    def storage_url(self) -> str:
        return self.storage or str(Path(self.out) / "study.journal")


def _storage(url: str) -> Any:

    if url.startswith(("sqlite:", "postgresql:", "mysql:")):
        return url
    if url.endswith((".db", ".sqlite", ".sqlite3")):
        return f"sqlite:///{Path(url).resolve()}"
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    Path(url).parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(url)))


def _sampler(cfg: TuneConfig) -> Any:
    import optuna

    # The constraints are the trials' own (Trial.set_constraint): both samplers read them.
    if cfg.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(population_size=cfg.batch, seed=cfg.seed)
    if cfg.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=cfg.seed, multivariate=True)
    raise TuneError(f"--sampler {cfg.sampler!r}; allowed: nsga2, tpe")


def _diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    return [k for k in sorted(set(a) | set(b)) if json.dumps(a.get(k), sort_keys=True) != json.dumps(b.get(k), sort_keys=True)]


def open_study(cfg: TuneConfig) -> optuna.Study:
    """The study in ``cfg``'s storage: created, or the stored one if it was made with the same settings.

    Raises:
        TuneError: the storage holds a study of other settings, or cannot be opened.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    url = cfg.storage_url()
    try:
        storage = _storage(url)
        study = optuna.create_study(
            study_name=STUDY_NAME,
            storage=storage,
            sampler=_sampler(cfg),
            directions=[o.direction for o in cfg.objectives],
            load_if_exists=True,
        )
    except (OSError, ValueError, ImportError) as e:
        if isinstance(e, TuneError):
            raise
        raise TuneError(f"--storage {url}: cannot open it ({type(e).__name__}: {str(e).splitlines()[0][:200]})") from None
    ident = cfg.identity()
    stored = study.user_attrs.get("petc_tune")
    if stored is None:
        study.set_user_attr("petc_tune", ident)
    elif stored != json.loads(json.dumps(ident)):
        raise TuneError(
            f"--storage {url} holds a study of other settings (they differ in: {', '.join(_diff(stored, ident))}); "
            "give another --storage (or --out), or the same settings to resume it"
        )
    return study


def working_copy(cfg: TuneConfig, durable: optuna.Study) -> optuna.Study:
    """An in-memory copy of the stored study, with its finished trials, that the rounds run in.

    Each trial finished in the copy is appended to the stored study whole, in one write
    (``durable.add_trial``): a journal write is a locked, fsync'ed append, and asking and
    telling a trial in place takes about eighteen of them. The stored study holds every
    finished trial, in order, so a rerun resumes from it.
    """
    import optuna

    mem = optuna.create_study(
        study_name=STUDY_NAME,
        storage=optuna.storages.InMemoryStorage(),
        sampler=_sampler(cfg),
        directions=[o.direction for o in cfg.objectives],
    )
    for k, v in durable.user_attrs.items():
        mem.set_user_attr(k, v)
    mem.add_trials([t for t in durable.get_trials(deepcopy=False) if t.state.is_finished()])
    return mem


def _counted(study: optuna.Study) -> int:
    """Trials that count toward the budget: finished, and not stopped part way."""
    from optuna.trial import TrialState

    return sum(
        1
        for t in study.get_trials(deepcopy=False)
        if t.state in (TrialState.COMPLETE, TrialState.FAIL) and not t.user_attrs.get("interrupted")
    )


def _aggregate(cfg: TuneConfig, res: Mapping[str, Any], h: float) -> tuple[list[float], list[float]]:
    """(objective values, constraint values) of a trial: the worst over its scenarios."""
    values, cons = [], [0.0] * len(CONSTRAINTS)
    for o in cfg.objectives:
        per = [o.value(m) for m in res["runs"]]
        if any(not math.isfinite(v) for v in per):
            raise ValueError(f"{o.name} is undefined (a run ends before T = {cfg.preset.controller.T:g} s?)")
        values.append(max(per) if o.direction == "minimize" else min(per))
    for m in res["runs"]:
        cons = [max(a, b) for a, b in zip(cons, constraint_values(m, h))]
    return values, cons


@dataclass
class TuneResult:
    """A study's outcome: every trial as a row, the Pareto front, the starting preset's row."""

    config: TuneConfig
    study: optuna.Study
    rows: list[dict[str, Any]]
    front: list[dict[str, Any]]
    start: dict[str, Any] | None
    wall_s: float = 0.0
    trials_run: int = 0
    where: str = ""
    interrupted: bool = False


def _row(cfg: TuneConfig, t: Any, front_ids: set[int]) -> dict[str, Any]:
    from optuna.trial import TrialState

    r: dict[str, Any] = {"number": t.number, "state": t.state.name}
    for d in cfg.space:
        r[d.name] = t.params.get(d.name)
        if d.kind == "steps" and d.name in t.params:
            r[d.path] = round(int(t.params[d.name]) * float(cfg.preset.simulation.dt), 12)
    vals = t.values if t.state == TrialState.COMPLETE else None
    for i, o in enumerate(cfg.objectives):
        r[o.name] = vals[i] if vals else math.nan
    got = t.constraints
    cons = [got[c] for c in CONSTRAINTS] if all(c in got for c in CONSTRAINTS) else None
    for i, c in enumerate(CONSTRAINTS):
        r[c] = cons[i] if cons else math.nan
    r["feasible"] = bool(cons) and all(c <= 0 for c in cons) and vals is not None
    r["pareto"] = t.number in front_ids
    r["wall_s"] = t.user_attrs.get("wall_s", math.nan)
    r["error"] = t.user_attrs.get("error", "")
    return r


def collect(cfg: TuneConfig, study: optuna.Study) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, Any] | None]:
    """(rows of every trial, the feasible Pareto front sorted along the first objective, the start's row)."""
    from optuna.trial import TrialState

    trials = [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state in (TrialState.COMPLETE, TrialState.FAIL) and not t.user_attrs.get("interrupted")
    ]
    best = study.best_trials if any(t.state == TrialState.COMPLETE for t in trials) else []
    front_ids = {t.number for t in best if t.constraints and all(c <= 0 for c in t.constraints.values())}
    rows = [_row(cfg, t, front_ids) for t in trials]
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: [r[o.name] for o in cfg.objectives])
    start = study.user_attrs.get("start")
    for r, t in zip(rows, trials):
        if t.user_attrs.get("start"):
            start = {**r, "number": t.number}
    return rows, front, start


def _task(cfg: TuneConfig, base: Mapping[str, Any], settings: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "base": base,
        "settings": dict(settings),
        "scenarios": [[s.name, [list(v) for v in s.values]] for s in cfg.scenarios],
        "duration": cfg.duration,
    }


def make_pool(cfg: TuneConfig, *, in_process: bool = True) -> LocalPool | RayPool:
    """The workers ``cfg`` asks for: Ray at ``cfg.ray``, else ``cfg.jobs`` local processes (default: all cores)."""
    if cfg.ray:
        return RayPool(cfg.ray)
    return LocalPool(cfg.jobs or os.cpu_count() or 1, nice=cfg.nice, in_process=in_process)


def run_study(
    cfg: TuneConfig,
    *,
    pool: LocalPool | RayPool | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_batch: Callable[[TuneResult], None] | None = None,
    stop: threading.Event | None = None,
) -> TuneResult:
    """Run ``cfg``'s study up to ``cfg.trials`` counted trials (resuming a stored one).

    Each round asks :attr:`TuneConfig.batch` trials, runs them on ``pool``
    (default :func:`make_pool`), and tells them in trial-number order: the
    trials depend on the seed, not on the workers. ``progress(done, total)``
    is called as trials finish, ``on_batch(result so far)`` after each round.
    ``stop`` set (or Ctrl+C) ends the study after telling what finished; the
    trials cut short are marked failed with ``interrupted`` and do not count (nor are they
    stored). The rounds run in an in-memory copy of the stored study
    (:func:`working_copy`); each finished trial is appended to the store as it is told.
    A run whose physics diverged is a failed trial with its ``error``.
    """
    from optuna.trial import TrialState

    durable = open_study(cfg)
    study = working_copy(cfg, durable)

    def keep(number: int) -> None:
        durable.add_trial(study.get_trials(deepcopy=False)[number])  # (study.trials deep-copies them all)

    base = cfg.preset.model_dump(mode="json")
    h0 = float(cfg.preset.trigger.h)
    own_pool = pool is None
    if pool is None:
        pool = make_pool(cfg)
    t0 = time.perf_counter()
    run = 0
    interrupted = False
    done_before = _counted(study)
    finished = [done_before]

    def tick() -> None:
        finished[0] += 1
        if progress is not None:
            progress(min(finished[0], cfg.trials), cfg.trials)

    try:
        p0 = start_params(cfg)
        if not study.get_trials(deepcopy=False) and p0 is not None:
            study.enqueue_trial(p0, user_attrs={"start": True})  # trial 0: the preset as it is
        elif p0 is None and "start" not in study.user_attrs:  # outside the space: run it apart, for the figure
            res = pool.map([_task(cfg, base, {})], stop=stop)[0]
            if res is not None:
                study.set_user_attr("start", _start_row(cfg, res, h0))
                durable.set_user_attr("start", study.user_attrs["start"])
        while _counted(study) < cfg.trials and not (stop is not None and stop.is_set()):
            # an enqueued trial (the preset itself) joins the round but not NSGA-II's population
            queued = len(study.get_trials(deepcopy=False, states=(TrialState.WAITING,)))
            n = min(cfg.batch + queued, cfg.trials - _counted(study))
            trials = [study.ask() for _ in range(n)]
            settings = [settings_of(cfg.space, {d.name: d.suggest(tr) for d in cfg.space}, cfg.preset) for tr in trials]
            got: dict[int, dict[str, Any]] = {}
            told = [0]

            def on_result(i: int, res: dict[str, Any]) -> None:
                # Told in trial order as soon as the trials before are in: the tells overlap the runs
                # still going, and the order (what the sampler sees) does not depend on the workers.
                got[i] = res
                tick()
                while told[0] < n and told[0] in got:
                    k = told[0]
                    _tell(cfg, study, trials[k], settings[k], got.pop(k), h0)
                    keep(trials[k].number)
                    told[0] += 1

            try:
                pool.map([_task(cfg, base, s) for s in settings], on_result=on_result, stop=stop)
            except KeyboardInterrupt:
                interrupted = True
            run += told[0]
            for tr in trials[told[0] :]:  # stopped, or after one that was not run: cut short
                tr.set_user_attr("interrupted", True)
                study.tell(tr, state=TrialState.FAIL)
            if interrupted:
                break
            if on_batch is not None:
                rows, front, start = collect(cfg, study)
                on_batch(TuneResult(cfg, study, rows, front, start, time.perf_counter() - t0, run, pool.where))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if own_pool:
            pool.close()
    rows, front, start = collect(cfg, study)
    return TuneResult(
        cfg, study, rows, front, start, time.perf_counter() - t0, run, pool.where, interrupted or bool(stop and stop.is_set())
    )


def start_params(cfg: TuneConfig) -> dict[str, Any] | None:
    """The optuna parameters of the preset as it is (trial 0 of a new study), or None if the space leaves it out."""
    dt = float(cfg.preset.simulation.dt)
    out: dict[str, Any] = {}
    for d in cfg.space:
        if d.kind == "steps":
            v: float = int(round(float(cfg.preset.trigger.h) / dt))
        elif d.kind == "scale":
            v = 1.0
        else:
            v = float(read_path(cfg.preset, d.path))
        if not d.lo <= v <= d.hi:
            return None
        out[d.name] = v
    return out


def _tell(
    cfg: TuneConfig, study: optuna.Study, tr: optuna.Trial, s: Mapping[str, Any], res: Mapping[str, Any], h0: float
) -> None:
    """Tell one trial: its objectives and constraints, or a failure with its error."""
    from optuna.trial import TrialState

    tr.set_user_attr("wall_s", sum(m["wall_s"] for m in res["runs"]))
    if res["error"]:
        tr.set_user_attr("error", res["error"][:500])
        study.tell(tr, state=TrialState.FAIL)
        return
    try:
        values, cons = _aggregate(cfg, res, s.get("trigger.h", h0))
    except ValueError as e:
        tr.set_user_attr("error", str(e))
        study.tell(tr, state=TrialState.FAIL)
        return
    for name, c in zip(CONSTRAINTS, cons):
        tr.set_constraint(name, c)
    if cfg.scenarios:
        tr.set_user_attr("scenarios", [_scenario_summary(cfg, m) for m in res["runs"]])
    study.tell(tr, values)


def _scenario_summary(cfg: TuneConfig, m: Mapping[str, Any]) -> dict[str, float]:
    return {o.name: o.value(m) for o in cfg.objectives}


def _start_row(cfg: TuneConfig, res: Mapping[str, Any], h: float) -> dict[str, Any]:
    if res["error"]:
        return {"error": res["error"][:500]}
    try:
        values, cons = _aggregate(cfg, res, h)
    except ValueError as e:
        return {"error": str(e)}
    out: dict[str, Any] = {o.name: v for o, v in zip(cfg.objectives, values)}
    out.update(zip(CONSTRAINTS, cons))
    out["feasible"] = all(c <= 0 for c in cons)
    out["error"] = ""
    return out


# --------------------------------------------------------------------------
# Outputs


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if v is None:
        return ""
    return str(v)


def _columns(cfg: TuneConfig) -> list[str]:
    cols = ["number", "state", "feasible", "pareto"]
    for d in cfg.space:
        cols.append(d.name)
        if d.kind == "steps":
            cols.append(d.path)
    cols += [o.name for o in cfg.objectives] + list(CONSTRAINTS) + ["wall_s", "error"]
    return cols


def _write_csv(path: Path, cols: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in cols])
    return path


def pareto_presets(result: TuneResult) -> list[tuple[str, Preset]]:
    """(file name, preset) of every Pareto point: the starting preset with the trial's settings."""
    cfg = result.config
    out = []
    trials = {t.number: t for t in result.study.get_trials(deepcopy=False)}
    for r in result.front:
        t = trials[r["number"]]
        what = ", ".join(f"{o.name} {r[o.name]:.4g}" for o in cfg.objectives)
        worst = f" (worst of {len(cfg.scenarios)} scenarios)" if cfg.scenarios else ""
        preset = trial_preset(cfg, t.number, t.params, f"petc tune of {cfg.preset.name}, trial {t.number}: {what}{worst}")
        out.append((f"{preset.name}.yaml", preset))
    return out


def trial_preset(cfg: TuneConfig, number: int, params: Mapping[str, Any], description: str | None = None) -> Preset:
    """The starting preset with trial ``number``'s settings (and the study's run length), named ``<preset>_t<N>``."""
    settings = settings_of(cfg.space, params, cfg.preset)
    if cfg.duration is not None:
        settings["simulation.duration"] = float(cfg.duration)
    settings["name"] = f"{cfg.preset.name}_t{number}"[:64]
    if description is not None:
        settings["description"] = description[:200]
    return _preset_with(cfg.preset, None, settings)


def write_outputs(result: TuneResult, out: str | os.PathLike[str] | None = None) -> list[Path]:
    """trials.csv, pareto.csv, pareto.png and pareto/<preset>_t<N>.yaml in ``out`` (default the config's)."""
    cfg = result.config
    out = Path(out if out is not None else cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = _columns(cfg)
    paths = [_write_csv(out / "trials.csv", cols, result.rows), _write_csv(out / "pareto.csv", cols, result.front)]
    paths.append(plot(result, out / "pareto.png"))
    pdir = out / "pareto"
    pdir.mkdir(exist_ok=True)
    for old in pdir.glob(f"{cfg.preset.name}_t*.yaml"):
        old.unlink()
    for name, preset in pareto_presets(result):
        p = pdir / name
        p.write_text(preset.to_yaml(), encoding="utf-8")
        paths.append(p)
    return paths


def paper_point(cfg: TuneConfig) -> list[float] | None:
    """The paper's published values of the first two objectives, where it gives both."""
    paper = cfg.preset.paper
    if paper is None:
        return None
    known = {
        "transmission": paper.transmission_pct,
        "rmse": max(paper.rmse_q_deg) if paper.rmse_q_deg else None,
        "rmse_dq": max(paper.rmse_dq_deg_s) if paper.rmse_dq_deg_s else None,
        "iet": paper.iet_mean_s,
    }
    vals = [known.get(o.name) for o in cfg.objectives[:2]]
    return [float(v) for v in vals] if len(vals) == 2 and all(v is not None for v in vals) else None


def figure(result: TuneResult, *, size: tuple[float, float] = (8.0, 5.6), dpi: int = 130) -> Figure:
    """The first two objectives: the feasible Pareto front, dominated and infeasible trials apart, the start and the paper."""
    from matplotlib.figure import Figure

    cfg = result.config
    objs = cfg.objectives
    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    ax = fig.subplots()
    done = [r for r in result.rows if r["state"] == "COMPLETE"]
    failed = len(result.rows) - len(done)
    if len(objs) == 1:
        o = objs[0]
        x = lambda r: r["number"]  # noqa: E731
        y = lambda r: r[o.name]  # noqa: E731
        ax.set_xlabel("trial")
        ax.set_ylabel(o.label)
    else:
        x = lambda r: r[objs[0].name]  # noqa: E731
        y = lambda r: r[objs[1].name]  # noqa: E731
        ax.set_xlabel(objs[0].label + ("" if objs[0].direction == "minimize" else " (maximized)"))
        ax.set_ylabel(objs[1].label + ("" if objs[1].direction == "minimize" else " (maximized)"))
    infeasible = [r for r in done if not r["feasible"]]
    dominated = [r for r in done if r["feasible"] and not r["pareto"]]
    front = sorted(result.front, key=x)
    if infeasible:
        ax.scatter(
            [x(r) for r in infeasible],
            [y(r) for r in infeasible],
            marker="x",
            s=22,
            color="tab:red",
            alpha=0.55,
            label=f"infeasible ({len(infeasible)}: a limit after T, a breach or MIET < h)",
        )
    if dominated:
        ax.scatter(
            [x(r) for r in dominated],
            [y(r) for r in dominated],
            s=16,
            color="0.6",
            alpha=0.8,
            label=f"feasible, dominated ({len(dominated)})",
        )
    if front:
        ax.plot(
            [x(r) for r in front],
            [y(r) for r in front],
            "o-",
            color="tab:blue",
            ms=6,
            lw=1.2,
            label=f"Pareto front ({len(front)}: pareto/*.yaml)",
            zorder=4,
        )
    start = result.start
    if start and not start.get("error") and len(objs) >= 2:
        ax.scatter(
            [start[objs[0].name]],
            [start[objs[1].name]],
            marker="*",
            s=220,
            color="black",
            zorder=6,
            label=f"starting preset {cfg.preset.name}" + ("" if start.get("feasible") else " (infeasible)"),
        )
    pp = paper_point(cfg)
    if pp is not None:
        ax.scatter(
            [pp[0]],
            [pp[1]],
            marker="D",
            s=70,
            color="tab:orange",
            edgecolors="black",
            zorder=6,
            label="the paper's published values",
        )
    pos = [y(r) for r in done if math.isfinite(y(r)) and y(r) > 0]
    if len(objs) >= 2 and len(pos) >= 2 and max(pos) > 30 * min(pos):
        ax.set_yscale("log")
    posx = [x(r) for r in done if math.isfinite(x(r)) and x(r) > 0]
    if len(objs) >= 2 and len(posx) >= 2 and max(posx) > 30 * min(posx):
        ax.set_xscale("log")
    ax.grid(True, alpha=0.3, which="both")
    where = f", {len(cfg.scenarios)} scenarios (worst kept)" if cfg.scenarios else ""
    ax.set_title(
        f"petc tune {cfg.preset.name}: {len(result.rows)} trials ({failed} failed), {cfg.sampler}, seed {cfg.seed}{where}",
        fontsize="medium",
    )
    if not done:
        ax.text(0.5, 0.5, "no finished trial yet", transform=ax.transAxes, ha="center", va="center", color="grey")
    else:  # below the axes: the points reach every corner
        fig.legend(loc="outside lower center", ncols=2, fontsize="small", frameon=False)
    return fig


def plot(result: TuneResult, path: str | os.PathLike[str]) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure(result)).print_png(str(path))
    return path


def figure_rgb(result: TuneResult, *, size: tuple[float, float] = (6.0, 5.2), dpi: int = 90) -> Any:
    """:func:`figure` as an RGB image array (H, W, 3), uint8: the dashboard's picture of the front."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(figure(result, size=size, dpi=dpi))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def format_front(result: TuneResult, limit: int = 20) -> str:
    """The front as a table, sorted along the first objective."""
    cfg = result.config
    lines = []
    head = ["trial"] + [o.name for o in cfg.objectives] + [d.name for d in cfg.space]
    lines.append("  ".join(f"{h:>14}" for h in head))
    for r in result.front[:limit]:
        cells = [f"{r['number']:>14d}"] + [f"{r[o.name]:>14.5g}" for o in cfg.objectives]
        cells += [f"{r[d.name]:>14.5g}" if isinstance(r[d.name], (int, float)) else f"{'':>14}" for d in cfg.space]
        lines.append("  ".join(cells))
    if len(result.front) > limit:
        lines.append(f"... {len(result.front) - limit} more in pareto.csv")
    return "\n".join(lines)


# --------------------------------------------------------------------------
# A study in the background (the dashboard's Tune tab, REST /api/tune)


def default_root() -> Path:
    """Where the dashboard's studies go: ``$PETC_TUNE_DIR``, else ``tune/`` beside the user presets folder."""
    env = os.environ.get("PETC_TUNE_DIR")
    if env:
        return Path(env).expanduser()
    from server.schema.store import default_root as presets_root

    return presets_root().parent / "tune"


def summary(result: TuneResult) -> dict[str, Any]:
    """What the dashboard shows of a study (JSON-safe): counts, the front with each point's settings, the start."""
    cfg = result.config
    front = []
    for r in result.front:
        point = {"number": r["number"], **{o.name: r[o.name] for o in cfg.objectives}}
        point["settings"] = {d.name: r[d.name] for d in cfg.space}
        front.append(point)
    return {
        "trials": len(result.rows),
        "feasible": sum(1 for r in result.rows if r["feasible"]),
        "front": front,
        "start": result.start,
    }


def _drive(cfg: TuneConfig, stop: Any, queue: Any) -> None:
    """The study of a :class:`TuneJob`, in its own process: rounds, figures and outputs, reported on ``queue``."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server's Ctrl+C stops it through ``stop``
    _worker_init(cfg.nice)
    pool = None
    try:
        pool = LocalPool(cfg.jobs or 1, nice=0, in_process=False)  # niced already: the workers inherit it
        res = run_study(
            cfg,
            pool=pool,
            progress=lambda done, total: queue.put(("progress", done, total)),
            on_batch=lambda r: queue.put(("round", summary(r), figure_rgb(r))),
            stop=stop,
        )
        error = ""
        try:
            write_outputs(res)
        except OSError as e:
            error = f"cannot write into {cfg.out}: {e.strerror or e}"
        queue.put(("end", summary(res), figure_rgb(res), "stopped" if res.interrupted else "done", error))
    except Exception as e:  # shown on the page and in GET /api/tune
        queue.put(("end", None, None, "failed", f"{type(e).__name__}: {e}"))
    finally:
        if pool is not None:
            pool.close()


class TuneJob:
    """One study at a time, driven by a child process on niced worker processes.

    The study's asking, telling, storage writes and figures all run in the
    child, so the server's live loop shares no interpreter lock with them;
    the child reports its progress, each round's front and figure over a
    queue, which a thread of this process reads.

    Args:
        root: Where each study gets its folder (``<preset>-<date>-<time>``: the storage and the outputs).
        jobs: Worker processes (default: all cores but one, so that the live arm keeps real time).
        nice: Their niceness (default 10: the live loop comes first).
    """

    def __init__(self, root: str | os.PathLike[str] | None = None, *, jobs: int | None = None, nice: int = 10) -> None:
        self.root = Path(root) if root is not None else default_root()
        self.jobs = jobs or max(1, (os.cpu_count() or 2) - 1)
        self.nice = nice
        self._lock = threading.Lock()
        self._proc: Any = None
        self._thread: threading.Thread | None = None
        self._stop: Any = None
        self._state = "idle"
        self._error = ""
        self._done = self._total = 0
        self._summary: dict[str, Any] | None = None
        self._image: Any = None
        self._config: TuneConfig | None = None
        self._version = 0

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def configure(
        self,
        preset: Preset,
        *,
        fields: Sequence[str] | None = None,
        space: Mapping[str, Any] | None = None,
        objectives: str | Sequence[str] = "transmission,rmse",
        trials: int = 100,
        population: int | None = None,
        seed: int = 0,
        sampler: str = "nsga2",
    ) -> TuneConfig:
        """A study of ``preset`` in a new folder under :attr:`root` (raises :class:`TuneError` on bad input)."""
        dims = build_space(preset, space, fields=fields)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = self.root / f"{preset.name}-{stamp}"
        k = 1
        while out.exists():
            k += 1
            out = self.root / f"{preset.name}-{stamp}-{k}"
        if sampler not in ("nsga2", "tpe"):
            raise TuneError(f"sampler = {sampler!r}; allowed: nsga2, tpe")
        return TuneConfig(
            preset=preset,
            space=dims,
            objectives=parse_objectives(objectives),
            trials=trials,
            population=population,
            seed=seed,
            sampler=sampler,
            jobs=self.jobs,
            out=out,
            nice=self.nice,
        )

    def image(self) -> Any:
        """The front as an RGB array (:func:`figure_rgb`), redrawn after each round; None before the first."""
        return self._image

    def start(self, cfg: TuneConfig) -> None:
        """Start ``cfg``'s study (its storage opened here: a bad one raises :class:`TuneError` now)."""
        from server.studies._pool import mp_context

        with self._lock:
            if self.running:
                raise TuneError("a study is running: stop it first (DELETE /api/tune, or Stop in the Tune tab)")
            cfg.nice, cfg.jobs = self.nice, cfg.jobs or self.jobs
            open_study(cfg)  # refuse a storage of other settings before starting
            ctx = mp_context()
            self._stop, queue = ctx.Event(), ctx.Queue()
            self._config, self._summary, self._error, self._image = cfg, None, "", None
            self._done, self._total, self._state = 0, cfg.trials, "running"
            self._version += 1
            # Not a daemon: the driver has worker processes of its own.
            self._proc = ctx.Process(target=_drive, args=(cfg, self._stop, queue), name="petc-tune", daemon=False)
            self._proc.start()
            self._thread = threading.Thread(target=self._listen, args=(self._proc, queue), name="petc-tune-listen", daemon=True)
            self._thread.start()

    def _listen(self, proc: Any, queue: Any) -> None:
        import queue as queue_mod

        ended = False
        while not ended:
            try:
                msg = queue.get(timeout=0.5)
            except queue_mod.Empty:
                if not proc.is_alive():
                    break
                continue
            if msg[0] == "progress":
                self._done, self._total = msg[1], msg[2]
            elif msg[0] == "round":
                self._summary, self._image = msg[1], msg[2]
                self._version += 1
            elif msg[0] == "end":
                if msg[1] is not None:
                    self._summary, self._image = msg[1], msg[2]
                self._state, self._error = msg[3], msg[4]
                ended = True
        if not ended:
            self._state = "failed"
            self._error = f"the study's process ended unexpectedly (exit code {proc.exitcode})"
        proc.join(10.0)
        self._version += 1

    def stop(self, wait_s: float = 2.0, *, terminate_after_s: float | None = None) -> bool:
        """Ask the running study to stop (what finished is kept); False if none was running.

        Waits up to ``wait_s`` for it to end (the state reads ``stopping`` until
        it has written its outputs). With ``terminate_after_s``, a study still
        running after that long is terminated (its storage keeps what it told).
        """
        t, proc = self._thread, self._proc
        if t is None or not t.is_alive():
            return False
        self._stop.set()
        if self._state == "running":
            self._state = "stopping"
            self._version += 1
        t.join(wait_s if terminate_after_s is None else terminate_after_s)
        if terminate_after_s is not None and proc is not None and proc.is_alive():
            proc.terminate()
            proc.join(5.0)
        return True

    @property
    def version(self) -> int:
        """Changes when the state or the front changes."""
        return self._version

    def status(self) -> dict[str, Any]:
        """State, progress and the front (JSON-safe): what GET /api/tune answers."""
        cfg, summ = self._config, self._summary or {}
        return {
            "state": self._state,
            "done": self._done,
            "total": self._total,
            "error": self._error,
            "preset": cfg.preset.name if cfg else None,
            "objectives": [o.name for o in cfg.objectives] if cfg else [],
            "fields": [d.path for d in cfg.space] if cfg else [],
            "out": str(cfg.out) if cfg else None,
            "trials": summ.get("trials", 0),
            "feasible": summ.get("feasible", 0),
            "front": summ.get("front", []),
            "start": summ.get("start"),
        }

    def preset_of(self, number: int) -> Preset:
        """The starting preset with trial ``number``'s settings (a point of the front, or any finished trial).

        Raises:
            TuneError: no study, or no finished trial of that number.
        """
        from optuna.trial import TrialState

        cfg = self._config
        if cfg is None:
            raise TuneError("no study has been started")
        t = next((t for t in open_study(cfg).get_trials(deepcopy=False) if t.number == number), None)
        if t is None or t.state != TrialState.COMPLETE:
            done = [p["number"] for p in (self._summary or {}).get("front", [])]
            raise TuneError(f"trial {number} is not a finished trial of the study; the front's: {done}")
        return trial_preset(cfg, number, t.params)
