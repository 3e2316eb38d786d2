"""A study in the background: the dashboard's Tune tab and REST ``/api/tune`` share one :class:`TuneJob`.

The study runs in a child process (:func:`_drive`) on niced worker
processes, so the server's live loop shares no interpreter lock with its
asking, telling, storage writes and figures; the child reports its progress
and each round's summary (the front, every trial, the importances:
:func:`server.studies.tune.outputs.summary`) over a queue. The studies go
under :func:`default_root`, one folder each. A study set here takes what
``petc tune`` takes: the fields and their ranges, the objectives, a scenario
(a noise scenario, say), the run length and the error cap.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.studies._pool import mp_context
from server.studies.tune.errors import TuneError
from server.studies.tune.objectives import parse_max_rmse, parse_objectives
from server.studies.tune.outputs import summary, trial_preset, write_outputs
from server.studies.tune.pools import LocalPool, _worker_init
from server.studies.tune.scenarios import scenario_of
from server.studies.tune.space import build_space
from server.studies.tune.study import TuneConfig, open_study, run_study

if TYPE_CHECKING:
    from server.schema import Preset


def default_root() -> Path:
    """Where the dashboard's studies go: ``$PETC_TUNE_DIR``, else ``tune/`` beside the user presets folder."""
    env = os.environ.get("PETC_TUNE_DIR")
    if env:
        return Path(env).expanduser()
    from server.schema.store import default_root as presets_root

    return presets_root().parent / "tune"


class _Rounds:
    """Each round's summary, its importances recomputed only when the last are ten times their cost old.

    The rounds wait for :func:`summary` (the workers idle meanwhile), and optuna's importances over
    thousands of trials take a second or two: so they cost a round at most a tenth of its time, and
    between two computations a round reports the last ones.
    """

    def __init__(self) -> None:
        self._imp: Any = None
        self._at = -math.inf
        self._cost = 0.0

    def summary(self, result: Any) -> dict[str, Any]:
        now = time.perf_counter()
        fresh = now - self._at >= 10 * self._cost
        out = summary(result, with_importances=fresh)
        if fresh:
            self._imp, self._at, self._cost = out["importances"], now, time.perf_counter() - now
        else:
            out["importances"] = self._imp
        return out


def _drive(cfg: TuneConfig, stop: Any, queue: Any) -> None:
    """The study of a :class:`TuneJob`, in its own process: rounds, figures and outputs, reported on ``queue``."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server's Ctrl+C stops it through ``stop``
    _worker_init(cfg.nice)
    pool = None
    rounds = _Rounds()
    try:
        pool = LocalPool(cfg.jobs or 1, nice=0, in_process=False)  # niced already: the workers inherit it
        res = run_study(
            cfg,
            pool=pool,
            progress=lambda done, total: queue.put(("progress", done, total)),
            on_batch=lambda r: queue.put(("round", rounds.summary(r))),
            stop=stop,
        )
        error = ""
        try:
            write_outputs(res)
        except OSError as e:
            error = f"cannot write into {cfg.out}: {e.strerror or e}"
        queue.put(("end", summary(res), "stopped" if res.interrupted else "done", error))
    except Exception as e:  # shown on the page and in GET /api/tune
        queue.put(("end", None, "failed", f"{type(e).__name__}: {e}"))
    finally:
        if pool is not None:
            pool.close()


class TuneJob:
    """One study at a time, driven by a child process on niced worker processes.

    The study's asking, telling, storage writes and figures all run in the
    child, so the server's live loop shares no interpreter lock with them;
    the child reports its progress and each round's summary over a queue,
    which a thread of this process reads.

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
        scenario: Mapping[str, Any] | None = None,
        duration: float | None = None,
        max_rmse: str | float | None = "10x",
    ) -> TuneConfig:
        """A study of ``preset`` in a new folder under :attr:`root` (raises :class:`TuneError` on bad input).

        As ``petc tune`` takes them: ``space`` the ranges (a ``--space`` file's mapping), ``scenario`` one
        scenario's field -> value (``{"simulation.noise.dq_std": 0.02}``; each trial runs under it),
        ``duration`` the run length [s] (default the preset's), ``max_rmse`` the error cap
        (:func:`~server.studies.tune.objectives.parse_max_rmse`: degrees, ``"10x"`` the starting point's,
        or None).
        """
        dims = build_space(preset, space, fields=fields)
        cap = parse_max_rmse(max_rmse, "max_rmse")
        if duration is not None:
            _check_duration(preset, duration)
        scenarios = [scenario_of("scenario", scenario, preset, dims, source="scenario")] if scenario else []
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
            scenarios=scenarios,
            duration=None if duration is None else float(duration),
            max_rmse=cap,
        )

    def start(self, cfg: TuneConfig) -> None:
        """Start ``cfg``'s study (its storage opened here: a bad one raises :class:`TuneError` now)."""
        with self._lock:
            if self.running:
                raise TuneError("a study is running: stop it first (DELETE /api/tune, or Stop in the Tune tab)")
            cfg.nice, cfg.jobs = self.nice, cfg.jobs or self.jobs
            open_study(cfg)  # refuse a storage of other settings before starting
            ctx = mp_context()
            self._stop, queue = ctx.Event(), ctx.Queue()
            self._config, self._summary, self._error = cfg, None, ""
            self._done, self._total, self._state = 0, cfg.trials, "running"
            self._version += 1
            # Not a daemon: the driver has worker processes of its own.
            self._proc = ctx.Process(target=_drive, args=(cfg, self._stop, queue), name="petc-tune", daemon=False)
            self._proc.start()
            self._thread = threading.Thread(target=self._listen, args=(self._proc, queue), name="petc-tune-listen", daemon=True)
            self._thread.start()

    def _listen(self, proc: Any, queue: Any) -> None:
        import queue as queue_mod

        end: tuple[str, str] | None = None
        while end is None:
            try:
                msg = queue.get(timeout=0.5)
            except queue_mod.Empty:
                if not proc.is_alive():
                    break
                continue
            if msg[0] == "progress":
                self._done, self._total = msg[1], msg[2]
            elif msg[0] == "round":
                self._summary = msg[1]
                self._version += 1
            elif msg[0] == "end":
                if msg[1] is not None:
                    self._summary = msg[1]
                end = (msg[2], msg[3])
        proc.join(10.0)
        # The state changes once the process has ended: a study read as done or stopped is no longer running.
        if end is None:
            end = ("failed", f"the study's process ended unexpectedly (exit code {proc.exitcode})")
        self._state, self._error = end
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
        """State, progress and the front (JSON-safe): what GET /api/tune answers.

        Beside the front: ``selected`` (the point offered first), ``units``, the error cap
        (``max_rmse`` [deg], ``max_rmse_text``), ``noise``, the paper's point and note, the
        ``importances``, the searched ``space`` and the study's ``duration`` and ``scenarios``
        (:func:`server.studies.tune.outputs.summary`); every trial is :meth:`trials`.
        """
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
            "selected": summ.get("selected"),
            "units": summ.get("units", {o.name: o.unit for o in cfg.objectives} if cfg else {}),
            "max_rmse": summ.get("max_rmse"),
            "max_rmse_text": summ.get("max_rmse_text", cfg.max_rmse.describe(None) if cfg else ""),
            "noise": summ.get("noise"),
            "paper": summ.get("paper"),
            "paper_note": summ.get("paper_note", ""),
            "importances": summ.get("importances"),
            "space": summ.get("space", [{**d.as_dict(), "name": d.name} for d in cfg.space] if cfg else []),
            "dt": summ.get("dt", float(cfg.preset.simulation.dt) if cfg else None),
            "duration": (cfg.duration if cfg.duration is not None else float(cfg.preset.simulation.duration)) if cfg else None,
            "scenarios": [{"name": s.name, "values": dict(s.values)} for s in cfg.scenarios] if cfg else [],
        }

    def trials(self) -> list[dict[str, Any]]:
        """Every counted trial of the study so far (number, state, feasible, pareto, objectives, settings,
        the constraints it violates, error): the Tune tab's table and GET /api/tune/trials."""
        return list((self._summary or {}).get("rows", []))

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


def _check_duration(preset: Preset, duration: float) -> None:
    """A run length a study can measure: past T by ten samples, and within the schema's range.

    Raises:
        TuneError: naming ``duration`` and what is allowed.
    """
    from server.schema import PresetError
    from server.studies.tune.scenarios import _preset_with

    floor = float(preset.controller.T) + 10 * float(preset.simulation.dt)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration):
        raise TuneError(f"duration = {duration!r}: allowed: a number of seconds >= T + 10 dt = {floor:g} s")
    if duration < floor:
        raise TuneError(
            f"duration = {duration:g} s ends before T = {preset.controller.T:g} s (+ 10 dt): no steady state to measure; "
            f"allowed: >= {floor:g} s"
        )
    try:
        _preset_with(preset, None, {"simulation.duration": float(duration)})
    except PresetError as e:
        raise TuneError(f"duration = {duration:g} s: {e}") from None
