"""Fixtures of the live backend's tests: ``read_rrd``, which reads an ``.rrd`` back as plain arrays."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from server.live.telemetry import TIMELINE


@dataclass(frozen=True)
class RrdContents:
    """What an .rrd holds, as plain arrays (see :func:`read_rrd_bytes`).

    Attributes:
        application_id: Of the (first) recording in the file.
        recording_id: Of the (first) recording in the file.
        n_blueprints: How many blueprint stores the file holds.
        series: Entity path (no leading slash) -> (t [s], values), the
            non-static scalar rows on the telemetry's timeline, in time order.
        static_paths: Entity paths with static data only or as well (styles).
    """

    application_id: str
    recording_id: str
    n_blueprints: int
    series: dict[str, tuple[np.ndarray, np.ndarray]]
    static_paths: frozenset[str]


def read_rrd_bytes(data: bytes) -> RrdContents:
    """Read back an .rrd built by ``telemetry.rrd_bytes`` or ``RerunStream.drain_rrd`` (its first recording)."""
    from rerun.chunk import RrdReader

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"
        path.write_bytes(data)
        reader = RrdReader(path)
        recs = reader.recordings()
        if not recs:
            raise ValueError("the .rrd holds no recording")
        times: dict[str, list[np.ndarray]] = {}
        values: dict[str, list[np.ndarray]] = {}
        static: set[str] = set()
        for chunk in reader.stream(store=recs[0]).to_chunks():
            entity = chunk.entity_path.lstrip("/")
            if chunk.is_static:
                static.add(entity)
                continue
            rb = chunk.to_record_batch()
            if TIMELINE not in rb.schema.names or "Scalars:scalars" not in rb.schema.names:
                continue
            t_ns = rb.column(TIMELINE).cast("int64").to_numpy()
            v = np.array([x[0] for x in rb.column("Scalars:scalars").to_pylist()], dtype=float)
            times.setdefault(entity, []).append(t_ns)
            values.setdefault(entity, []).append(v)
        series = {}
        for entity, ts in times.items():
            t_ns = np.concatenate(ts)
            order = np.argsort(t_ns, kind="stable")
            series[entity] = (t_ns[order] * 1e-9, np.concatenate(values[entity])[order])
        return RrdContents(
            application_id=recs[0].application_id,
            recording_id=recs[0].recording_id,
            n_blueprints=len(reader.blueprints()),
            series=series,
            static_paths=frozenset(static),
        )


@pytest.fixture
def read_rrd() -> Callable[[bytes], RrdContents]:
    """``read_rrd(data)``: the .rrd bytes as :class:`RrdContents`."""
    return read_rrd_bytes
