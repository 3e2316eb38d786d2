"""A classroom: one private live session per student, and an instructor who sees and steers them all.

:class:`Classroom` holds the seats (:class:`Seat`: a short code, a secret
token and a :class:`~server.live.session.LiveSession` of its own) of one
``petc serve --classroom``. It does not know browsers or HTTP: the page and
the REST API call it.

- :meth:`Classroom.join` gives a new student a seat, or refuses with
  :class:`ClassroomFull` at ``max_sessions`` (the running seats lose nothing);
  :meth:`Classroom.seat_for` finds a seat again by code and token (a reload,
  a reconnect), so a student returns to their own run.
- :meth:`Classroom.connected` / :meth:`Classroom.disconnected` count the
  browsers on a seat: the last one gone pauses a running run at once, and the
  first one back resumes it (as the first browser starts a seat made paused);
  a run its student paused (or that holds at its end) is not touched, so it is
  still paused when the student returns.
  :meth:`Classroom.reap` frees a seat nobody looked at for
  ``idle_timeout_s``.
- :meth:`Classroom.on_seat_end` registers who hears that a seat was freed (the
  page, which tells that seat's browsers and shows them the join panel again).
- The instructor (:attr:`Classroom.instructor_token`): :meth:`broadcast` a
  preset or a partial setting to every seat, :meth:`set_locks` (fields the
  students cannot change, ``LiveSession.set_locks``), pause, resume, reset or
  end all, and :meth:`table`, one row per seat.

Tokens are compared in constant time (``secrets.compare_digest``). They
protect a seat from the other students and the instructor's controls from
the students on one trusted network; they travel in clear (no TLS).

Memory: a seat's runs are bounded by a share of the machine. Without a
spill directory (``spill``) their records are in memory and a seat holds
:func:`seat_memory`; with one (``petc serve --classroom`` spills to
``--spill-dir``) each run's record is on disk (``server.engine.record.Spill``),
the seat's memory holds no record, a seat runs as long as a single-user
session (``MAX_LIVE_SAMPLES``), and its records are bounded by
:func:`seat_disk` instead.

Threading: every method may be called from any thread; the seats' dict is
guarded by one lock, each session guards itself.
"""

from __future__ import annotations

import functools
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from server.engine.record import Spill
from server.engine.simulation import run_nbytes
from server.live.session import LiveSession, check_live_run, check_lock_paths
from server.live.session.pace import SharedBudget
from server.live.session.settings import longest_live_s
from server.schema import Preset

__all__ = [
    "Classroom",
    "ClassroomFull",
    "ENDED_BY_CLOSE",
    "ENDED_BY_INSTRUCTOR",
    "Seat",
    "SeatNotFound",
    "CODE_ALPHABET",
    "new_code",
    "machine_memory",
    "seat_memory",
    "seat_disk",
    "RUN_SHARE",
    "KEPT_SHARE",
]

log = logging.getLogger(__name__)

CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
"""Letters and digits a student reads off a screen without mistaking one for another (no 0/O, 1/I/L)."""
_CODE_LEN = 6


RUN_SHARE = 0.6
"""Of a seat's memory (:func:`seat_memory`): the running run's record at most (``LiveSession.limit_memory``)."""
KEPT_SHARE = 0.3
"""... the finished runs' records together at most (the rest: the model, the snapshot, the page)."""


def machine_memory() -> int:
    """[bytes] The machine's physical memory."""
    return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def seat_memory(max_sessions: int, total: int | None = None) -> int:
    """[bytes] One seat's share of memory: ``max_sessions`` seats fit in half the machine's (``total``)."""
    return int((machine_memory() if total is None else total) / 2 / max_sessions)


def seat_disk(max_sessions: int, spill: Spill) -> int:
    """[bytes] One seat's share of the disk its records spill to: ``max_sessions`` seats fit in half its free space."""
    return int(spill.free_bytes() / 2 / max_sessions)


def new_code(taken: Callable[[str], bool]) -> str:
    """A fresh seat code of :data:`CODE_ALPHABET` (``"K7MQ2X"``) that ``taken`` says is free."""
    while True:
        code = "".join(secrets.choice(CODE_ALPHABET) for _ in range(_CODE_LEN))
        if not taken(code):
            return code


class ClassroomFull(RuntimeError):
    """No seat is free: ``max_sessions`` students are in (the message says so and what to do)."""


class SeatNotFound(LookupError):
    """No seat has that code, or the token is not that seat's (the message does not say which)."""


@dataclass
class Seat:
    """One student's place: their own live session.

    Attributes:
        code: Short code shown to the student and in the instructor's table.
        token: The seat's secret for REST (``Authorization: Bearer <token>``).
        key: The short secret of the page's ticket ``<code>-<key>`` (:attr:`ticket`), which brings a reloaded or
            reconnected page back to this seat.
        session: The student's own live run.
        created: ``time.time()`` it was made.
        last_seen: ``time.monotonic()`` a browser last showed it (connect, disconnect, or while one is connected).
        clients: Browsers showing it now.
        paused_while_away: Its run is paused because no browser shows it (its last browser left, or it started
            paused and none came yet) and no one paused it since: the first browser resumes it. A pause of the
            student's or the instructor's is not undone.
        ended: Why the seat was freed ("" while it is taken).
    """

    code: str
    token: str
    session: LiveSession
    key: str = ""
    created: float = field(default_factory=time.time)
    last_seen: float = field(default_factory=time.monotonic)
    clients: int = 0
    paused_while_away: bool = False
    ended: str = ""

    @property
    def ticket(self) -> str:
        """``<code>-<key>``: what the student's page address holds to come back to this seat."""
        return f"{self.code}-{self.key}"


class Classroom:
    """The seats of one classroom server.

    Args:
        preset: The settings every new seat starts with.
        max_sessions: Seats at most; the next student is refused (:class:`ClassroomFull`).
        idle_timeout_s: [s] A seat without a browser for this long is freed by :meth:`reap`.
        instructor_token: The instructor's secret; None: one is generated.
        session_factory: Makes a seat's session from a preset (tests pass a cheaper one);
            default ``LiveSession(preset, speed=1.0, tick_s=SEAT_TICK_S)``, started.
        budget: The loops' shared budget of simulated time (every seat gets a share of it, so that
            seats the machine cannot all hold at real time slow alike); None: ``SharedBudget()``.
        seat_bytes: [bytes] What a seat may hold (its runs' records); None: :func:`seat_memory`, so that
            ``max_sessions`` seats of the longest run allowed fit in half the machine's memory
            (with ``spill``: :func:`seat_disk`, in half the free disk).
        spill: Where the seats' records go (each seat's runs on disk, not in memory); None: in memory.

    Raises:
        PresetError: ``preset``'s run would not fit in a seat (naming the longest duration that would).
    """

    def __init__(
        self,
        preset: Preset,
        *,
        max_sessions: int = 40,
        idle_timeout_s: float = 1800.0,
        instructor_token: str | None = None,
        session_factory: Callable[[Preset], LiveSession] | None = None,
        budget: SharedBudget | None = None,
        seat_bytes: int | None = None,
        spill: Spill | None = None,
    ) -> None:
        if not (isinstance(max_sessions, int) and max_sessions >= 1):
            raise ValueError(f"max_sessions = {max_sessions!r} must be a whole number >= 1")
        if not idle_timeout_s > 0:
            raise ValueError(f"idle_timeout_s = {idle_timeout_s!r} must be > 0")
        self.spill = spill
        """Where the seats' records are (None: in memory)."""
        if seat_bytes is None:
            seat_bytes = seat_memory(max_sessions) if spill is None else seat_disk(max_sessions, spill)
        self.seat_bytes = int(seat_bytes)
        """[bytes] A seat's memory at most (its running record and its kept ones); with :attr:`spill`, its disk."""
        check_live_run(preset, self.run_bytes, held_on=self.held_on)
        self.preset = preset
        self.max_sessions = max_sessions
        self.idle_timeout_s = float(idle_timeout_s)
        self.instructor_token = instructor_token or secrets.token_urlsafe(16)
        self._factory = session_factory or functools.partial(_default_session, spill=spill)
        self.budget = budget or SharedBudget()
        """The seats' shared budget (``server.live.session.pace``)."""
        self._lock = threading.Lock()
        self._seats: dict[str, Seat] = {}
        self._locks: frozenset[str] = frozenset()
        self._closed = False
        self._end_listeners: list[Callable[[Seat], None]] = []

    @property
    def run_bytes(self) -> int:
        """[bytes] A seat's running record at most (:data:`RUN_SHARE` of :attr:`seat_bytes`)."""
        return int(RUN_SHARE * self.seat_bytes)

    @property
    def held_on(self) -> str | None:
        """What :attr:`seat_bytes` is a share of, as a refusal says it (None: the machine's memory)."""
        return None if self.spill is None else f"half the free space of --spill-dir {self.spill.directory} over --max-sessions"

    def capacity_text(self) -> str:
        """One line for ``petc serve --classroom``'s start: what a seat of :attr:`preset` costs and how many
        this machine holds at real time (the budget's calibration), and a seat's memory."""
        p, b = self.preset, self.budget
        mb = 2**20
        held = b.holds(1.0)
        cost = (
            f"{b.cost:.3f} cores at 1x; this machine holds about {held} seats at real time (more run slower, all alike)"
            if held is not None
            else "cost not measured"
        )
        where = "half the memory" if self.spill is None else "half the free disk"
        line = (
            f"{p.name}: {cost}; a {p.simulation.duration:g}-s run holds {run_nbytes(p) / mb:.0f} MB "
            f"(a seat at most {self.seat_bytes / mb:.0f} MB, {self.max_sessions} seats in {where}: "
            f"runs up to {longest_live_s(p, self.run_bytes):.4g} s)"
        )
        if self.spill is not None:
            line += f"; records spill to {self.spill.directory} ({self.spill.free_bytes() / 2**30:.0f} GB free), not memory"
        return line

    # -- students -------------------------------------------------------------------

    def join(self) -> Seat:
        """A new seat with its own session, started from :attr:`preset` with the classroom's locks.

        Raises:
            ClassroomFull: ``max_sessions`` seats are taken (nothing else changes).
        """
        with self._lock:
            if self._closed:
                raise ClassroomFull("the class has ended: ask the instructor to start it again")
            if len(self._seats) >= self.max_sessions:
                raise ClassroomFull(
                    f"the classroom is full ({self.max_sessions} sessions, petc serve --max-sessions): "
                    "ask the instructor to free a seat, or try again when a student has left"
                )
            code = new_code(lambda c: c in self._seats)
            # Reserved under the lock, built outside it: making a session takes a while.
            key = new_code(lambda c: False) + new_code(lambda c: False)[:2]  # 8 characters, ~40 bits
            self._seats[code] = placeholder = Seat(code, secrets.token_urlsafe(16), None, key)  # type: ignore[arg-type]
        try:
            session = self._factory(self.preset)
            if self.spill is not None:
                session.set_spill(self.spill)
            session.limit_memory(self.run_bytes, int(KEPT_SHARE * self.seat_bytes), held_on=self.held_on)
            session.set_pace(self.budget.share())
            session.set_locks(sorted(self._locks))
        except BaseException:
            with self._lock:
                self._seats.pop(code, None)
            raise
        placeholder.session = session
        placeholder.paused_while_away = session.snapshot().paused  # the server's seats wait for their first browser
        log.info("seat %s joined (%d of %d)", code, len(self._seats), self.max_sessions)
        return placeholder

    def seat_for(self, code: str, token: str) -> Seat:
        """The seat of ``code`` if ``token`` is its own.

        Raises:
            SeatNotFound: no such seat, or another token (one message for both: a guess learns nothing).
        """
        with self._lock:
            seat = self._seats.get(str(code).strip().upper())
        if seat is None or seat.session is None or not secrets.compare_digest(str(token), seat.token):
            raise SeatNotFound("no session with that code and token: it may have been freed after a long absence")
        return seat

    def seat_by_ticket(self, ticket: str) -> Seat:
        """The seat of a page's ticket ``<code>-<key>`` (case and spaces ignored).

        Raises:
            SeatNotFound: no seat has that ticket.
        """
        code, _, key = str(ticket).strip().upper().replace(" ", "").partition("-")
        with self._lock:
            seat = self._seats.get(code)
        if seat is None or seat.session is None or not key or not secrets.compare_digest(key, seat.key):
            raise SeatNotFound("no session with that ticket: it may have ended, or been freed after a long absence")
        return seat

    def seat(self, code: str) -> Seat:
        """The seat of ``code`` (the instructor's view; no token).

        Raises:
            SeatNotFound: no such seat.
        """
        with self._lock:
            seat = self._seats.get(str(code).strip().upper())
        if seat is None or seat.session is None:
            raise SeatNotFound(f"no session with code {code!r}")
        return seat

    def is_instructor(self, token: str | None) -> bool:
        """Whether ``token`` is the instructor's (constant time)."""
        return token is not None and secrets.compare_digest(str(token), self.instructor_token)

    def is_student(self, token: str | None) -> bool:
        """Whether ``token`` is some seat's REST token (constant time per seat)."""
        return token is not None and any(secrets.compare_digest(str(token), s.token) for s in self.seats())

    def seats(self) -> list[Seat]:
        """The seats, oldest first."""
        with self._lock:
            return [s for s in self._seats.values() if s.session is not None]

    def connected(self, seat: Seat) -> None:
        """A browser shows ``seat``; the first one back resumes a run its leaving paused (only that)."""
        with self._lock:  # the pause or resume under the lock too: a reload's leave and return may overlap
            seat.clients += 1
            seat.last_seen = time.monotonic()
            if seat.paused_while_away:
                seat.paused_while_away = False
                seat.session.resume()

    def disconnected(self, seat: Seat) -> None:
        """A browser of ``seat`` has gone; the last one gone pauses its run at once, if it runs.

        A run already paused (by its student, the instructor, or its end) stays as it is, and is not resumed
        when a browser returns.
        """
        with self._lock:
            seat.clients = max(0, seat.clients - 1)
            seat.last_seen = time.monotonic()
            if seat.clients == 0 and not seat.session.snapshot().paused:
                seat.paused_while_away = True
                seat.session.pause()

    def touch(self, seat: Seat) -> None:
        """The seat was used (a REST call with its token): its idle time starts again."""
        seat.last_seen = time.monotonic()

    def reap(self, now: float | None = None) -> list[str]:
        """Free the seats without a browser for :attr:`idle_timeout_s`; returns their codes."""
        now = time.monotonic() if now is None else now
        with self._lock:
            gone = [
                c
                for c, s in self._seats.items()
                if s.session is not None and s.clients == 0 and now - s.last_seen >= self.idle_timeout_s
            ]
            seats = [self._seats.pop(c) for c in gone]
        for s in seats:
            self._ended(s, f"freed after {self.idle_timeout_s:.0f} s without a browser")
            log.info("seat %s freed after %.0f s without a browser", s.code, self.idle_timeout_s)
        return gone

    def end(self, code: str) -> None:
        """Free one seat now (the instructor's "end").

        Raises:
            SeatNotFound: no such seat.
        """
        with self._lock:
            seat = self._seats.pop(str(code).strip().upper(), None)
        if seat is None or seat.session is None:
            raise SeatNotFound(f"no session with code {code!r}")
        self._ended(seat, ENDED_BY_INSTRUCTOR)

    def on_seat_end(self, listener: Callable[[Seat], None]) -> None:
        """Call ``listener(seat)`` each time a seat is freed (ended, ended all, reaped, the class closed), after its
        session stopped; :attr:`Seat.ended` says why. It runs in the thread that freed the seat; what it raises
        is logged."""
        self._end_listeners.append(listener)

    def _ended(self, seat: Seat, why: str) -> None:
        """Stop a seat taken out of the dict, and tell the listeners."""
        seat.ended = why
        seat.session.stop()
        for fn in list(self._end_listeners):
            try:
                fn(seat)
            except Exception:  # a page that failed to say so: the seat is freed all the same
                log.exception("a listener of seat %s's end failed", seat.code)

    # -- the instructor -------------------------------------------------------------

    @property
    def locks(self) -> frozenset[str]:
        """The settings locked for every student."""
        return self._locks

    def set_locks(self, paths: Sequence[str]) -> None:
        """Lock ``paths`` in every seat (and in the seats that join later); ``[]`` unlocks.

        Raises:
            PresetError: a path that is not a field of the schema (nothing changes).
        """
        seats = self.seats()
        if seats:
            seats[0].session.set_locks(paths)  # checks the paths first: a bad list changes nothing
        else:
            check_lock_paths(paths)
        self._locks = frozenset(paths)
        for s in seats[1:]:
            s.session.set_locks(paths)

    def broadcast(self, *, body: Mapping[str, Any] | None = None, preset: Preset | None = None) -> dict[str, str | None]:
        """Send a partial setting (``body``) or a whole ``preset`` (loaded and reset) to every seat.

        The instructor's change goes past the locks. A seat that refuses (its
        student's settings would not be valid with the change) keeps its own;
        returns code -> None (applied) or the refusal's first line.
        """
        if (body is None) == (preset is None):
            raise ValueError("broadcast either a body or a preset")
        if preset is not None:
            check_live_run(preset, self.run_bytes, held_on=self.held_on)  # too long for a seat: refused for all (PresetError)
            self.preset = preset  # the seats that join later start with it too
        out: dict[str, str | None] = {}
        for s in self.seats():
            try:
                if body is not None:
                    s.session.patch(body, override_locks=True)
                else:
                    s.session.load(preset, override_locks=True)  # type: ignore[arg-type]
                out[s.code] = None
            except ValueError as e:
                out[s.code] = str(e).splitlines()[-1]
        return out

    def pause_all(self) -> None:
        """Pause every seat; a seat's return does not undo it."""
        for s in self.seats():
            with self._lock:
                s.paused_while_away = False
                s.session.pause()

    def resume_all(self) -> None:
        """Resume every seat a browser shows; one without a browser resumes when its student returns."""
        for s in self.seats():
            with self._lock:
                s.paused_while_away = s.clients == 0
                if s.clients:
                    s.session.resume()

    def reset_all(self) -> None:
        for s in self.seats():
            s.session.reset()

    def end_all(self, why: str | None = None) -> None:
        """Free every seat; its listeners hear it (the students' pages say the instructor ended their session).

        Args:
            why: What :attr:`Seat.ended` says; default :data:`ENDED_BY_INSTRUCTOR`.
        """
        with self._lock:
            seats, self._seats = list(self._seats.values()), {}
        for s in seats:
            if s.session is not None:
                self._ended(s, why or ENDED_BY_INSTRUCTOR)

    def table(self) -> list[dict[str, Any]]:
        """One row per seat: code, preset, sim time, transmission %, max steady-state RMSE, breaches, violations,
        state, browsers, last change, achieved real-time factor and the budget's rate (``GET /api/sessions``)."""
        rows = []
        for s in self.seats():
            snap = s.session.snapshot()
            m = s.session.metrics()
            rmse = [x for x in (m.get("rmse_q_deg") or []) if x == x]
            viol = m.get("violations") or {}
            rows.append(
                {
                    "code": s.code,
                    "preset": snap.configured.name,
                    "run_id": snap.run_id,
                    "t": snap.t,
                    "state": "done" if snap.done else ("paused" if snap.paused else "running"),
                    "transmission_pct": m.get("transmission_pct"),
                    "max_rmse_q_deg": max(rmse) if rmse else None,
                    "breaches": m.get("barrier_breaches"),
                    "violations": int(sum(int(v) for v in viol.values())) if viol else 0,
                    "clients": s.clients,
                    "last_change": _change(s.session.last_change),
                    "message": snap.message,
                    "rtf": snap.rtf,
                    "rate": snap.rate,
                }
            )
        return rows

    def close(self) -> None:
        """End the class: free every seat and refuse new ones."""
        with self._lock:
            self._closed = True
        self.end_all(ENDED_BY_CLOSE)


ENDED_BY_INSTRUCTOR = "the instructor ended it"
""":attr:`Seat.ended` of a seat the instructor freed (:meth:`Classroom.end`, :meth:`Classroom.end_all`)."""
ENDED_BY_CLOSE = "the class has ended (the server stops)"
""":attr:`Seat.ended` of the seats :meth:`Classroom.close` freed."""

SEAT_TICK_S = 0.04
"""[s] A seat's loop segments this far apart in wall time (single-user: 0.01 s). Each segment
costs a snapshot: 30 seats of ``fr3_paper_h1`` took 1.33 cores at 0.01 s and 0.63 at 0.04
(``docs/classroom.md``), and the page draws at 10 Hz; a change still starts a segment at once."""


def _default_session(preset: Preset, spill: Spill | None = None) -> LiveSession:
    s = LiveSession(preset, speed=1.0, tick_s=SEAT_TICK_S, spill=spill)
    s.start()
    return s


def _change(c: tuple[float, str] | None) -> dict[str, Any] | None:
    return None if c is None else {"time": c[0], "what": c[1]}
