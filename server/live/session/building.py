"""The next run, built off the loop thread: :class:`RunBuilder`.

Building a run (:class:`server.engine.simulation.Simulation`: the plant, the
reference sampled on the base grid, the record) takes from tens of
milliseconds to seconds (the tricuspid's inverse kinematics, a long run's
arrays). Built in the loop thread it would stand the arm still; so the
runner asks a :class:`RunBuilder` for it and goes on advancing the old run
until the new one is ready, then swaps the two at once.

The latest request wins: a request made while a build is under way does
not queue another build; the one under way is finished, found stale and
dropped, and the latest settings are built next. One build at a time, in
one short-lived thread.

A thread of this process still shares the interpreter lock with the loops
and pages of every session (the classroom's seats): the one long, Python-
bound part of a build, the tricuspid's inverse kinematics (about 1.4 s for
a 10-s run, more for longer ones), runs in a worker process instead
(:func:`reference_elsewhere`), and the run is built on the reference it sends back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.engine.plant import Plant
from server.engine.simulation import Simulation, reference_inputs, store_reference
from server.engine.trajectories import sample_reference
from server.schema import Preset
from server.studies._pool import mp_context

__all__ = ["Built", "RunBuilder", "reference_elsewhere", "EXPENSIVE_REFERENCES"]

EXPENSIVE_REFERENCES = frozenset({"tricuspid"})
"""The reference kinds computed in a worker process (the others are a few vectorised lines)."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Built:
    """A finished build.

    Attributes:
        preset: The settings it was built from.
        sim: The new run (its plant not reset yet: :meth:`Simulation.begin`), or None if the build failed.
        error: Why it failed, or None.
        wall_s: [s] Wall time of the build.
    """

    preset: Preset
    sim: Simulation | None
    error: Exception | None
    wall_s: float


class RunBuilder:
    """Builds runs in a background thread, the latest requested settings winning.

    Args:
        build: Builds a run from settings (called in the builder's thread).
        done: Called after each build that was not superseded (the runner wakes its loop).
    """

    def __init__(self, build: Callable[[Preset], Simulation], done: Callable[[], None]) -> None:
        self._build = build
        self._done = done
        self._lock = threading.Lock()
        self._wanted: Preset | None = None
        self._result: Built | None = None
        self._thread: threading.Thread | None = None
        self.last_wall_s = 0.0
        """[s] Wall time of the last build that finished (how early the next can be built ahead)."""

    @property
    def wanted(self) -> Preset | None:
        """The settings requested and not taken yet (under way or built), or None."""
        return self._wanted

    def request(self, preset: Preset) -> None:
        """Build ``preset`` (a request of the same settings object as the last is a no-op).

        A build of other settings under way is finished and dropped; one
        finished and not taken is dropped at once.
        """
        with self._lock:
            if self._wanted is preset:
                return
            self._wanted = preset
            if self._result is not None and self._result.preset is not preset:
                self._result = None
            if self._thread is None:
                self._thread = threading.Thread(target=self._work, name="petc-build", daemon=True)
                self._thread.start()

    def take(self) -> Built | None:
        """The build of the requested settings if it is finished (then nothing is wanted any more), else None."""
        with self._lock:
            r = self._result
            if r is None or r.preset is not self._wanted:
                return None
            self._result = self._wanted = None
            return r

    def discard(self) -> None:
        """Want nothing: a finished build is dropped, one under way is dropped when it finishes."""
        with self._lock:
            self._wanted = self._result = None

    def _work(self) -> None:
        while True:
            with self._lock:
                preset = self._wanted
                if preset is None or (self._result is not None and self._result.preset is preset):
                    self._thread = None
                    return
            t0 = time.perf_counter()
            sim: Simulation | None = None
            error: Exception | None = None
            try:
                sim = self._build(preset)
            except Exception as e:  # reported by the runner when it takes the build
                error = e
            wall = time.perf_counter() - t0
            with self._lock:
                self.last_wall_s = wall
                if self._wanted is not preset:
                    continue  # superseded meanwhile: build the latest
                self._result = Built(preset, sim, error, wall)
            self._done()


def _reference_child(conn: Any, spec: dict[str, Any], dt: float, n: int, xml: str) -> None:
    """In the worker process: the reference, or the error, sent back through ``conn``."""
    try:
        q, dq = sample_reference(spec, np.arange(n) * dt, xml=xml)
        conn.send(("ok", q, dq))
    except Exception as e:
        conn.send(("error", e))
    finally:
        conn.close()


def reference_elsewhere(preset: Preset, plant: Plant) -> None:
    """Compute the reference of a run of ``preset`` on ``plant`` in a worker process and keep it for the run's build.

    Does nothing when it is kept already or cheap (not in :data:`EXPENSIVE_REFERENCES`).
    The worker is a daemon process (it dies with the server) forked from the
    studies' forkserver; the caller's thread waits for it without holding the
    interpreter lock.

    A worker that cannot start or dies without an answer leaves the reference
    to the build itself (in the builder's thread, as before), with a warning.

    Raises:
        ReferenceSpecError: the reference cannot be computed (as :class:`Simulation` would raise it).
    """
    spec, dt, n, cached = reference_inputs(preset, plant)
    if cached or spec.get("kind") not in EXPENSIVE_REFERENCES:
        return
    try:
        ctx = mp_context()
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_reference_child, args=(send, spec, dt, n, plant.xml), name="petc-reference", daemon=True)
        proc.start()
    except OSError as e:  # no process to be had: the build computes it in its own thread
        log.warning("no worker process for the reference (%s): computed in the builder's thread", e)
        return
    send.close()
    try:
        answer = recv.recv()
    except EOFError:
        log.warning("the process computing the reference ended without an answer: computed in the builder's thread")
        return
    finally:
        recv.close()
        proc.join(5.0)
    if answer[0] == "error":
        raise answer[1]
    store_reference(preset, plant, answer[1], answer[2])
