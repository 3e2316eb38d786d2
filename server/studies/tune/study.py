"""A study: what it is (:class:`TuneConfig`), where it is stored, and its rounds (:func:`run_study`).

A study searches the gains with optuna (NSGA-II by default, its TPE as an
option). :func:`run_study` asks a whole population (:attr:`TuneConfig.batch`
trials), runs it on a pool (:mod:`server.studies.tune.pools`) and tells the
results in trial-number order, so for a seed the trials are the same on any
pool, with any number of workers. Trial 0 of a new study is the preset as it
is (:func:`start_params`). A trial's objectives and constraints are the
worst over its scenarios.

The study is kept in an optuna storage (:func:`open_study`: a journal file,
or SQLite for a ``.db`` path): an interrupted study keeps its finished
trials, and a rerun with the same settings (:meth:`TuneConfig.identity`)
resumes it, its population kept (a study extended needs no ``--population``).
The rounds run in an in-memory copy of the stored study
(:func:`working_copy`), each finished trial appended to the store whole.

The error cap (:attr:`TuneConfig.max_rmse`, ``--max-rmse``) is a constraint
like the others; a cap given as a multiple of the starting point's RMSE is
resolved when trial 0 is told (the first told) and stored with the study
(:data:`CAP_ATTR`), so a resumed study keeps it.

A resumed study draws exactly the trials of one run through, wherever it was
stopped: each round starts by storing the sampler's random state with the
study (:data:`SAMPLER_ATTR`), and a rerun restarts the last round from it,
its trials already stored told again from the store rather than run.
"""

from __future__ import annotations

import base64
import json
import math
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.schema.paths import read_path
from server.studies.tune.errors import TuneError
from server.studies.tune.objectives import CONSTRAINTS, ErrorCap, Objective, constraint_values, parse_objectives, rmse_of
from server.studies.tune.pools import make_pool
from server.studies.tune.results import TuneResult, collect
from server.studies.tune.space import settings_of

if TYPE_CHECKING:
    import optuna

    from server.schema import Preset
    from server.studies.tune.pools import LocalPool, RayPool
    from server.studies.tune.scenarios import Scenario
    from server.studies.tune.space import Dim


STUDY_NAME = "petc-tune"
"""The optuna study's name in its storage."""

SAMPLER_ATTR = "petc_sampler"
"""The stored study's user attribute holding its sampler's random state at the start of its last round.

``{"at": the round's first trial number, "optuna": the version that drew it, "rngs": [state, ...]}``
(:func:`sampler_state`).
"""

CAP_ATTR = "petc_max_rmse"
"""The stored study's user attribute holding its error cap once resolved: ``{"deg": cap or None, "why": text}``."""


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
    max_rmse: ErrorCap = field(default_factory=ErrorCap)

    @property
    def batch(self) -> int:
        """Trials asked at once: NSGA-II's population, :attr:`population` if given, else min(trials, 40).

        Independent of the workers. A stored study's population is its own
        (:func:`open_study` sets :attr:`population` from it when not given).
        """
        return max(2, self.population if self.population is not None else min(40, self.trials))

    def identity(self) -> dict[str, Any]:
        """What must match for a rerun to resume a stored study (a study without a cap as before caps were)."""
        ident = {
            "preset": self.preset.model_dump(mode="json"),
            "space": [d.as_dict() for d in self.space],
            "objectives": [o.name for o in self.objectives],
            "scenarios": [[s.name, [list(v) for v in s.values]] for s in self.scenarios],
            "sampler": self.sampler,
            "seed": self.seed,
            "batch": self.batch,
            "duration": self.duration,
        }
        if self.max_rmse != ErrorCap():
            ident["max_rmse"] = self.max_rmse.text
        return ident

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
    stored = study.user_attrs.get("petc_tune")
    if stored is not None:
        _keep_population(cfg, int(stored["batch"]), url)
    ident = cfg.identity()
    if stored is None:
        study.set_user_attr("petc_tune", ident)
    elif stored != json.loads(json.dumps(ident)):
        raise TuneError(
            f"--storage {url} holds a study of other settings (they differ in: {', '.join(_diff(stored, ident))}); "
            "give another --storage (or --out), or the same settings to resume it"
        )
    return study


def _keep_population(cfg: TuneConfig, stored: int, url: str) -> None:
    """A stored study keeps its population: taken when not given, a different one refused.

    Raises:
        TuneError: ``cfg.population`` is given and is not the stored study's.
    """
    if cfg.population is None:
        cfg.population = stored
    elif cfg.batch != stored:
        raise TuneError(
            f"--population {cfg.population}: the study in --storage {url} has population {stored}; "
            f"drop --population (or give {stored}) to resume or extend it, or give another --storage (or --out)"
        )


def _rngs(sampler: optuna.samplers.BaseSampler) -> list[Any]:
    """The numpy random states ``sampler`` draws from: its own and its random sampler's.

    optuna keeps them private (``_rng`` and ``_random_sampler._rng``, each a
    ``LazyRandomState``, in both NSGAIISampler and TPESampler; NSGA-II's child
    generation shares the first) and has no public way to read or set them:
    ``reseed_rng`` reseeds at random, and its recipe of pickling the sampler
    fails for NSGAIISampler (it holds a ``threading.Lock``). The states
    themselves are numpy's (``get_state``, ``set_state``).
    """
    try:
        return [sampler._rng.rng, sampler._random_sampler._rng.rng]  # type: ignore[attr-defined]
    except AttributeError:
        raise TuneError(f"{type(sampler).__name__} of this optuna keeps its random state elsewhere: cannot store it") from None


def sampler_state(sampler: optuna.samplers.BaseSampler, at: int) -> dict[str, Any]:
    """``sampler``'s random state (JSON-safe, as :data:`SAMPLER_ATTR` holds it) before trial ``at`` is asked."""
    import optuna

    rngs = []
    for rs in _rngs(sampler):
        kind, keys, pos, has_gauss, gauss = rs.get_state(legacy=True)
        rngs.append(
            {
                "kind": kind,
                "keys": base64.b64encode(keys.astype("<u4").tobytes()).decode("ascii"),
                "pos": int(pos),
                "has_gauss": int(has_gauss),
                "gauss": float(gauss),
            }
        )
    return {"at": at, "optuna": optuna.__version__, "rngs": rngs}


def set_sampler_state(sampler: optuna.samplers.BaseSampler, state: Mapping[str, Any]) -> None:
    """Put ``sampler``'s random state back as :func:`sampler_state` gave it."""
    import numpy as np

    for rs, s in zip(_rngs(sampler), state["rngs"], strict=True):
        keys = np.frombuffer(base64.b64decode(s["keys"]), dtype="<u4").astype(np.uint32)
        rs.set_state((s["kind"], keys, s["pos"], s["has_gauss"], s["gauss"]))


def _checkpoint(durable: optuna.Study) -> dict[str, Any] | None:
    """The stored sampler state to resume from, or None (none stored, or drawn by another optuna)."""
    import optuna

    state = durable.user_attrs.get(SAMPLER_ATTR)
    if state is not None and state.get("optuna") != optuna.__version__:
        warnings.warn(
            f"the study's trials were drawn with optuna {state.get('optuna')} and this is optuna {optuna.__version__}: "
            "it resumes without its sampler's state, so its next trials may differ from one run through",
            stacklevel=3,
        )
        return None
    return state


def working_copy(cfg: TuneConfig, durable: optuna.Study) -> optuna.Study:
    """An in-memory copy of the stored study up to the start of its last round, its sampler as it was then.

    The rounds run in it. The last round's stored trials are left out (the
    sampler draws them again from its stored state, :data:`SAMPLER_ATTR`, and
    :func:`run_study` tells them from the store): so a resumed study draws
    what one run through would. A study stored without that state is copied
    whole, with a new sampler.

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
        if k != SAMPLER_ATTR:
            mem.set_user_attr(k, v)
    finished = [t for t in durable.get_trials(deepcopy=False) if t.state.is_finished()]
    state = _checkpoint(durable)
    if state is not None:
        set_sampler_state(mem.sampler, state)
        finished = [t for t in finished if t.number < state["at"]]
    mem.add_trials(finished)
    return mem


def _counted(study: optuna.Study) -> int:
    """Trials that count toward the budget: finished, and not stopped part way."""
    from optuna.trial import TrialState

    return sum(
        1
        for t in study.get_trials(deepcopy=False)
        if t.state in (TrialState.COMPLETE, TrialState.FAIL) and not t.user_attrs.get("interrupted")
    )


def cap_of(cfg: TuneConfig, study: optuna.Study) -> float | None:
    """The study's error cap [deg]: given, resolved from the starting point (:data:`CAP_ATTR`), or None."""
    if cfg.max_rmse.deg is not None:
        return cfg.max_rmse.deg
    if cfg.max_rmse.times is None:
        return None
    return (study.user_attrs.get(CAP_ATTR) or {}).get("deg")


def _settle_cap(cfg: TuneConfig, study: optuna.Study, res: Mapping[str, Any]) -> None:
    """Resolve a cap relative to the starting point from its run ``res`` (once; none if it has no RMSE)."""
    times = cfg.max_rmse.times
    if times is None or CAP_ATTR in study.user_attrs:
        return
    rmse = max((rmse_of(m) for m in res["runs"]), default=math.nan) if not res["error"] else math.nan
    if math.isfinite(rmse) and rmse > 0:
        study.set_user_attr(CAP_ATTR, {"deg": times * rmse, "why": f"{times:g}x the starting point's {rmse:.4g} deg"})
    else:
        study.set_user_attr(CAP_ATTR, {"deg": None, "why": "none: the starting point has no RMSE (its run failed)"})


def _aggregate(cfg: TuneConfig, res: Mapping[str, Any], h: float, cap: float | None = None) -> tuple[list[float], list[float]]:
    """(objective values, constraint values) of a trial: the worst over its scenarios, under the error cap ``cap`` [deg]."""
    values, cons = [], [0.0] * len(CONSTRAINTS)
    for o in cfg.objectives:
        per = [o.value(m) for m in res["runs"]]
        if any(not math.isfinite(v) for v in per):
            raise ValueError(f"{o.name} is undefined (a run ends before T = {cfg.preset.controller.T:g} s?)")
        values.append(max(per) if o.direction == "minimize" else min(per))
    for m in res["runs"]:
        cons = [max(a, b) for a, b in zip(cons, constraint_values(m, h, cap))]
    return values, cons


def _task(cfg: TuneConfig, base: Mapping[str, Any], settings: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "base": base,
        "settings": dict(settings),
        "scenarios": [[s.name, [list(v) for v in s.values]] for s in cfg.scenarios],
        "duration": cfg.duration,
    }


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

    Each round first stores the sampler's random state with the study
    (:data:`SAMPLER_ATTR`). A resumed study restarts its last round from it:
    the round's trials already stored are drawn again and told from the store
    (not run), the rest are run, so the trials are those of one run through.
    """
    import optuna
    from optuna.trial import TrialState

    durable = open_study(cfg)
    study = working_copy(cfg, durable)
    stored = durable.get_trials(deepcopy=False)[len(study.get_trials(deepcopy=False)) :]  # the last round's
    saved = durable.user_attrs.get(SAMPLER_ATTR)

    cap_unsaved = [cfg.max_rmse.times is not None and CAP_ATTR not in durable.user_attrs]

    def keep(number: int) -> None:
        if cap_unsaved[0] and CAP_ATTR in study.user_attrs:  # resolved by trial 0: stored before the trials it judged
            durable.set_user_attr(CAP_ATTR, study.user_attrs[CAP_ATTR])
            cap_unsaved[0] = False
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
                _settle_cap(cfg, study, res)
                study.set_user_attr("start", _start_row(cfg, res, h0, cap_of(cfg, study)))
                durable.set_user_attr("start", study.user_attrs["start"])
        while _counted(study) < cfg.trials and not (stop is not None and stop.is_set()):
            at = len(study.get_trials(deepcopy=False))
            if saved is None or (saved["at"], saved["optuna"]) != (at, optuna.__version__):
                saved = sampler_state(study.sampler, at)  # before the round's asks: a rerun restarts it from here
                durable.set_user_attr(SAMPLER_ATTR, saved)
            # an enqueued trial (the preset itself) joins the round but not NSGA-II's population
            queued = len(study.get_trials(deepcopy=False, states=(TrialState.WAITING,)))
            n = min(cfg.batch + queued, cfg.trials - _counted(study))
            trials = [study.ask() for _ in range(n)]
            settings = [settings_of(cfg.space, {d.name: d.suggest(tr) for d in cfg.space}, cfg.preset) for tr in trials]
            told = [0]
            while stored and told[0] < n:  # a resumed round: what the store holds is told from it
                _retell(study, trials[told[0]], stored.pop(0))
                tick()
                told[0] += 1
            first = told[0]
            got: dict[int, dict[str, Any]] = {}

            def on_result(i: int, res: dict[str, Any]) -> None:
                # Told in trial order as soon as the trials before are in: the tells overlap the runs
                # still going, and the order (what the sampler sees) does not depend on the workers.
                got[first + i] = res
                tick()
                while told[0] < n and told[0] in got:
                    k = told[0]
                    _tell(cfg, study, trials[k], settings[k], got.pop(k), h0)
                    keep(trials[k].number)
                    told[0] += 1

            try:
                if first < n:
                    pool.map([_task(cfg, base, s) for s in settings[first:]], on_result=on_result, stop=stop)
            except KeyboardInterrupt:
                interrupted = True
            run += told[0] - first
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
    if stored:  # stored trials not drawn again (stopped first, or fewer trials asked now): shown all the same
        study.add_trials(stored)
    rows, front, start = collect(cfg, study)
    return TuneResult(
        cfg, study, rows, front, start, time.perf_counter() - t0, run, pool.where, interrupted or bool(stop and stop.is_set())
    )


def _retell(study: optuna.Study, tr: optuna.Trial, stored: optuna.trial.FrozenTrial) -> None:
    """Tell ``tr`` as the stored trial it is drawn again as (a resumed round): its values, constraints, attributes.

    Raises:
        TuneError: ``tr`` is not drawn with the stored trial's settings (the stored state does not reproduce it).
    """
    from optuna.trial import TrialState

    if tr.params != stored.params:
        raise TuneError(
            f"trial {stored.number} is stored with {stored.params} but is drawn again as {tr.params}: "
            "the sampler state stored with the study does not reproduce it; give another --storage (or --out)"
        )
    for k, v in stored.user_attrs.items():
        tr.set_user_attr(k, v)
    for k, c in stored.constraints.items():
        tr.set_constraint(k, c)
    if stored.state == TrialState.COMPLETE:
        study.tell(tr, stored.values)
    else:
        study.tell(tr, state=stored.state)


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
    """Tell one trial: its objectives and constraints, or a failure with its error (trial 0 resolves a relative cap)."""
    from optuna.trial import TrialState

    if tr.user_attrs.get("start"):
        _settle_cap(cfg, study, res)
    tr.set_user_attr("wall_s", sum(m["wall_s"] for m in res["runs"]))
    if res["error"]:
        tr.set_user_attr("error", res["error"][:500])
        study.tell(tr, state=TrialState.FAIL)
        return
    try:
        values, cons = _aggregate(cfg, res, s.get("trigger.h", h0), cap_of(cfg, study))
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


def _start_row(cfg: TuneConfig, res: Mapping[str, Any], h: float, cap: float | None) -> dict[str, Any]:
    if res["error"]:
        return {"error": res["error"][:500]}
    try:
        values, cons = _aggregate(cfg, res, h, cap)
    except ValueError as e:
        return {"error": str(e)}
    out: dict[str, Any] = {o.name: v for o, v in zip(cfg.objectives, values)}
    out.update(zip(CONSTRAINTS, cons))
    out["feasible"] = all(c <= 0 for c in cons)
    out["error"] = ""
    return out
