"""The background study: start one over the configured settings, follow its front, stop it, load a point.

``POST /api/tune`` starts a study (``server.studies.tune.TuneJob``) of the
session's configured preset on niced worker processes, so that the live arm
keeps real time; ``GET /api/tune`` answers its progress and the front sorted
along the first objective (with the point offered first, the error cap and the
parameter importances); ``GET /api/tune/trials`` every trial; ``DELETE /api/tune`` stops it (what finished is
kept in its folder); ``POST /api/tune/trials/{number}/load`` loads a trial's
settings into the live session as a new run and pins the run it replaces as A.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path

from server.engine.record import json_safe
from server.live.api.bodies import TuneBody
from server.live.api.deps import ConfigDep, SessionDep
from server.live.api.errors import ApiError, error_doc
from server.live.api.guard import WITH_BODY
from server.studies.tune import TuneError, TuneJob

router = APIRouter(tags=["tune"])

_NO_TUNER = error_doc("this server runs no tuner (a classroom)")


def _job(config: ConfigDep) -> TuneJob:
    if config.tune is None:
        raise ApiError(
            404, "this server runs no tuner: petc serve (without --classroom) has one, and petc tune runs one headless"
        )
    return config.tune


@router.get("/tune", responses={404: _NO_TUNER})
def tune_status(config: ConfigDep) -> dict[str, Any]:
    """The study's state (idle, running, stopping, done, stopped, failed), its progress, and the feasible Pareto front."""
    return json_safe(_job(config).status())


@router.post(
    "/tune",
    status_code=202,
    responses={**WITH_BODY, 404: _NO_TUNER, 409: error_doc("a study is running"), 422: error_doc("a bad field, range or value")},
)
def tune_start(body: TuneBody, session: SessionDep, config: ConfigDep) -> dict[str, Any]:
    """Start a study of the configured settings: ``{"fields": ["trigger.alpha", "trigger.h"], "trials": 200}``.

    As ``petc tune`` takes them: ``space`` (the ranges), ``scenario`` (field -> value every trial runs under),
    ``duration`` [s] and ``max_rmse`` (the error cap: degrees, ``"10x"`` the starting point's, the default, or null).
    """
    job = _job(config)
    if job.running:
        raise ApiError(409, "a study is running: stop it first (DELETE /api/tune)")
    try:
        cfg = job.configure(
            session.configured,
            fields=body.fields,
            space=body.space,
            objectives=body.objectives,
            trials=body.trials,
            population=body.population,
            seed=body.seed,
            sampler=body.sampler,
            scenario=body.scenario,
            duration=body.duration,
            max_rmse=body.max_rmse,
        )
        job.start(cfg)
    except TuneError as e:
        raise ApiError(409 if "is running" in str(e) else 422, str(e)) from None
    return json_safe(job.status())


@router.get("/tune/trials", responses={404: _NO_TUNER})
def tune_trials(config: ConfigDep) -> list[dict[str, Any]]:
    """Every trial of the study so far: number, state, feasible, pareto, objectives, settings, the constraints it
    violates and its error (trials.csv's rows, as the last round left them)."""
    return json_safe(_job(config).trials())


@router.delete("/tune", responses={404: _NO_TUNER})
def tune_stop(config: ConfigDep) -> dict[str, Any]:
    """Stop the running study (its finished trials and outputs are kept; ``state`` reads stopping until it has
    written them); nothing happens when none runs."""
    job = _job(config)
    stopped = job.stop()
    return {**json_safe(job.status()), "stopped": stopped}


@router.post(
    "/tune/trials/{number}/load",
    responses={**WITH_BODY, 404: error_doc("no tuner, or no finished trial of that number")},
)
def tune_load(number: Annotated[int, Path(ge=0)], session: SessionDep, config: ConfigDep) -> dict[str, Any]:
    """Load trial ``number``'s settings as a new run; the run it replaces is pinned as A (``GET /api/compare``)."""
    job = _job(config)
    try:
        preset = job.preset_of(number)
    except TuneError as e:
        raise ApiError(404, str(e)) from None
    pinned = session.load_and_pin(preset)
    return {"ok": True, "loaded": preset.name, "pinned": pinned}
