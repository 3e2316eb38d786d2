"""The current run as files: ``run.npz`` (the record) and ``run.rrd`` (a rerun recording)."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter
from fastapi.responses import Response

from server.live.api.deps import ConfigDep, SessionDep
from server.live.api.errors import ApiError, error_doc
from server.live.session import LiveSession

router = APIRouter(tags=["records"])

_OCTETS = {
    200: {
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
        "description": "the file",
    }
}


def _attachment(session: LiveSession, data: Callable[[], bytes], suffix: str) -> Response:
    """``data()`` as a download named after the run (the snapshot taken first, as the file's run)."""
    s = session.snapshot()
    return Response(
        data(),
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{s.preset.name}_run{s.run_id}.{suffix}"'},
    )


@router.get("/run.npz", response_class=Response, responses=_OCTETS)
def run_npz(session: SessionDep) -> Response:
    """The current run's record (format of ``petc simulate --out``, plus ``param_changes``)."""
    return _attachment(session, session.export_npz, "npz")


@router.get("/run.rrd", response_class=Response, responses={**_OCTETS, 503: error_doc("rerun is not enabled in this server")})
def run_rrd(session: SessionDep, config: ConfigDep) -> Response:
    """The current run as a rerun recording (open it with ``rerun run.rrd``)."""
    if config.rrd is None:
        raise ApiError(503, "rerun is not enabled in this server")
    rrd = config.rrd
    return _attachment(session, lambda: rrd(session), "rrd")
