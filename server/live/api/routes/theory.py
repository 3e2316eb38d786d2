"""``GET /api/theory``: the paper's bounds for the settings in force, beside what the run measured."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.engine.record import json_safe
from server.live.api.deps import ConfigDep
from server.live.api.errors import ApiError, error_doc

router = APIRouter(tags=["status"])


@router.get(
    "/theory",
    responses={
        409: error_doc("a comparison controller is running, or the run has no two monitoring instants yet"),
        503: error_doc("the theory is not enabled in this server"),
    },
)
def theory(config: ConfigDep) -> dict[str, Any]:
    """The paper's bounds (eps_bar, a, l_1, nu, h*) for the settings in force, beside what the run measured.

    Model constants are sampled estimates (not guaranteed bounds); r and
    a_0, which the derivation leaves open, are the values the run implies.
    """
    if config.theory is None:
        raise ApiError(503, "the theory is not enabled in this server")
    out = config.theory()  # TheoryNotApplicable (a comparison controller runs): 409, by its handler
    if out is None:
        raise ApiError(409, "the run has no two monitoring instants yet; resume or step it")
    return json_safe(out)
