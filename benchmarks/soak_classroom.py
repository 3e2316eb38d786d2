"""The classroom soak (``python benchmarks/soak.py --classroom``): a class's length of students coming and going.

Starts ``petc serve --classroom`` in this process (``ui.app.DashboardServer``:
rerun off, a short ``--idle-timeout``, runs looping with ``--loop``) and, from a child
process, ``--students`` browsers that speak viser's websocket protocol where
the classroom page needs a browser (:class:`_Browser`): each keeps a
localStorage across its connections (it answers the server's reads, keeps
what the server writes, and does what the page's query script does when it
renders), and clicks "Start my session" when its page shows the join panel.
All join at the start; then, at random (seeded), a seated student reloads
(closes and connects again at once), leaves for a few seconds and returns, or
leaves for longer than the idle timeout (the reaper frees its seat) and
returns to the join panel, where it takes a new seat. Every
``--instructor-every`` seconds the instructor resets every seat or
broadcasts a setting, in turn through the Classroom's methods and through
REST (``POST /api/sessions/reset`` and ``/api/sessions/broadcast`` with the
instructor's token).

Checked as it runs:

- every returning browser whose seat is still there (a reload, a short
  absence) lands in that seat: its page writes that seat's ticket into its
  localStorage again. Another seat, the join panel, or no seat within
  ``RETURN_WAIT_S`` is a failed return;
- no seat is lost: a seat whose student is connected, or away for less than
  the idle timeout, stays in ``Classroom.seats()``; one away for longer is
  freed (a seat the reaper leaves is counted too);
- every ``--interval`` seconds: this process's resident memory and thread
  count (``/proc/self/status``), the seats, the browsers, and the connected
  seats whose run did not move since the last sample.

The summary gives the RSS after the first minute and at the end, the thread
counts, the seats lost, the failed returns, then ``ratio=<RSS end / RSS at
60 s>`` (targets: <= 1.2, and at most 5 more threads at the end than at
60 s). Runs shorter than 2 min take their reference at 1/4 of the run.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import queue
import random
import re
import statistics
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from served import proc_status

JOIN_LABEL = "Start my session"
"""The join panel's button a new student clicks."""
RETURN_WAIT_S = 60.0
"""[s] A browser that connects has its seat (or a new one) within this long, or the return failed."""
SHORT_AWAY_S = (2.0, 8.0)
"""[s] A short absence: well inside any idle timeout the soak allows."""
ACTION_EVERY_S = 1.0
"""[s] Mean time between two students' actions (exponential: 30 students, one act each about every 30 s)."""

_QUERY_SCRIPT_MARK = re.compile(r"localStorage\.setItem\('viser-user:([^']+)', '1'\)")
"""What the page's query script writes when a browser renders it (``ui.classroom``: the page waits for it)."""


# -- the browsers (child process) ----------------------------------------------------------------


class _Browser:
    """One student's browser: a localStorage kept across connections, and one viser websocket at a time.

    The reader thread of a connection decodes viser's frames (8-byte sizes,
    zstd'd msgpack, binary buffers after) only when they carry what a browser
    must act on: localStorage requests, the query script, the join button.
    """

    def __init__(self, i: int, url: str, origin: str, ticket_key: str, events: Any) -> None:
        self.i, self.url, self.origin, self.ticket_key, self.events = i, url, origin, ticket_key, events
        self.storage: dict[str, str] = {}
        self.ws: Any = None
        self.thread: threading.Thread | None = None

    def connect(self, hello: bytes) -> None:
        from websockets.sync.client import connect

        from ui.headless import SUBPROTOCOL

        if self.ws is not None:
            return
        try:
            ws = connect(self.url, subprotocols=[SUBPROTOCOL], origin=self.origin, max_size=None, open_timeout=60)
            ws.send(hello)  # viser counts a client as connected after its first camera message
        except Exception as e:  # noqa: BLE001 - reported to the soak, which counts it
            self.events.put(("error", self.i, f"connect: {type(e).__name__}: {e}"))
            return
        self.ws = ws
        self.events.put(("trace", self.i, "connected"))
        self.thread = threading.Thread(target=self._read, args=(ws,), daemon=True)
        self.thread.start()

    def close(self) -> None:
        ws, self.ws = self.ws, None
        if ws is not None:
            ws.close()
            if self.thread is not None:
                self.thread.join(10.0)

    def _read(self, ws: Any) -> None:
        import zstandard
        from websockets.exceptions import ConnectionClosed

        dctx = zstandard.ZstdDecompressor()
        try:
            for frame in ws:
                n, m = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
                data = dctx.decompress(frame[16 : 16 + m], max_output_size=n)
                if b"LocalStorage" in data or b"viser-user:" in data or JOIN_LABEL.encode() in data:
                    self._act(ws, data)
        except ConnectionClosed:
            pass
        except Exception as e:  # noqa: BLE001
            self.events.put(("error", self.i, f"read: {type(e).__name__}: {e}"))
        if self.ws is ws:  # closed by the server, not by us
            self.ws = None
            self.events.put(("gone", self.i))

    def _act(self, ws: Any, data: bytes) -> None:
        import msgspec.msgpack
        from viser._messages import LocalStorageGetItemResponseMessage

        def send(msg: Any) -> None:
            ws.send(msgspec.msgpack.encode(msg.as_serializable_dict()))

        for m in msgspec.msgpack.decode(data)["messages"]:
            kind = m.get("type")
            if kind == "GuiHtmlMessage":  # the query script, as a browser runs it when it renders
                for key in _QUERY_SCRIPT_MARK.findall(m["props"]["content"]):
                    self.storage[key] = "1"
            elif kind == "LocalStorageGetItemRequestMessage":
                send(LocalStorageGetItemResponseMessage(self.storage.get(m["key"]), None, m["request_uuid"]))
                self.events.put(("trace", self.i, f"read {m['key']}: {self.storage.get(m['key'])}"))
            elif kind == "LocalStorageSetItemMessage":
                self.storage[m["key"]] = m["value"]
                if m["key"] == self.ticket_key:
                    self.events.put(("seat", self.i, m["value"]))
            elif kind == "LocalStorageRemoveItemMessage":
                self.storage.pop(m["key"], None)
                self.events.put(("trace", self.i, f"removed {m['key']}"))
            elif kind == "LocalStorageClearMessage":
                self.storage.clear()
            elif kind == "GuiButtonMessage" and m["props"]["label"] == JOIN_LABEL:
                self.events.put(("join", self.i))
                threading.Thread(target=self._click, args=(ws, m["uuid"]), daemon=True).start()

    def _click(self, ws: Any, uuid: str) -> None:
        """Click the join button as a person would: after a moment (its callback is registered after the button is
        sent), and again if no seat came (a click before the callback is lost)."""
        import msgspec.msgpack
        from viser._messages import GuiUpdateMessage

        for k in range(3):
            time.sleep(2.0 if k == 0 else 20.0)
            if self.ws is not ws or self.ticket_key in self.storage:
                return
            if k:
                self.events.put(("trace", self.i, "clicked again"))
            try:
                ws.send(msgspec.msgpack.encode(GuiUpdateMessage(uuid, {"value": True}).as_serializable_dict()))
            except Exception:  # noqa: BLE001 - closed meanwhile
                return


def _rss_anon_mb() -> float:
    """[MB] This process's anonymous resident memory (RssAnon: RSS less the mapped files of spilled records)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("RssAnon:")) / 2**10


def _browsers(url: str, origin: str, n: int, ticket_key: str, cmd: Any, events: Any) -> None:
    """Child process: n browsers, driven by ``("connect", i)``, ``("close", i)`` and ``("stop",)`` on ``cmd``."""
    from ui.headless import hello as camera_hello

    hello = camera_hello()
    browsers = [_Browser(i, url, origin, ticket_key, events) for i in range(n)]
    inboxes: list[queue.Queue[str]] = [queue.Queue() for _ in range(n)]

    def drive(b: _Browser, inbox: queue.Queue[str]) -> None:  # one browser's moves, in order, apart from the others'
        while (what := inbox.get()) != "stop":
            if what == "connect":
                b.connect(hello)
            else:
                b.close()
                events.put(("closed", b.i))

    drivers = [threading.Thread(target=drive, args=(b, q), daemon=True) for b, q in zip(browsers, inboxes)]
    for t in drivers:
        t.start()
    while (c := cmd.get())[0] != "stop":
        inboxes[c[1]].put(c[0])
    for q in inboxes:
        q.put("close")
        q.put("stop")
    for t in drivers:
        t.join(30.0)


# -- the soak (this process) ---------------------------------------------------------------------


@dataclass
class _Student:
    """What the soak knows of one student: where its browser is, and the seat its localStorage holds."""

    i: int
    state: str = "new"  # new, connecting, seated, leaving (its browser closing), away
    ticket: str = ""  # as the page last wrote it into the browser's localStorage
    since: float = 0.0  # when this state began (time.monotonic())
    back_at: float = 0.0  # away: when it returns
    wait: float = 0.0  # leaving: how long it stays away once its browser has closed (0: a reload)
    long: bool = False  # away: for longer than the idle timeout
    expect: str | None = None  # connecting: the seat it must land in (None: the join panel, then a new seat)
    reaped: bool = False  # away long: its seat was seen freed
    connect_at: float = 0.0  # connecting: when its browser was told to connect
    log: list[str] = field(default_factory=list)  # its last moves and events, shown when a return fails

    def note(self, now: float, what: str) -> None:
        self.log = [*self.log[-11:], f"{now:.1f} {what}"]

    @property
    def code(self) -> str:
        return self.ticket.partition("-")[0]


@dataclass
class _Tally:
    joins: int = 0
    retakes: int = 0
    reloads: int = 0
    short_leaves: int = 0
    long_leaves: int = 0
    returns_ok: int = 0
    return_s: list[float] = field(default_factory=list)  # [s] from a returning browser's connect to its seat
    returns_failed: list[str] = field(default_factory=list)
    lost: set[str] = field(default_factory=set)
    reaped: int = 0
    not_reaped: list[str] = field(default_factory=list)
    instructor: int = 0
    instructor_failed: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    stalled: int = 0


class _Soak:
    """The students' schedule and what it checks, in this process, beside the classroom server."""

    def __init__(self, args: argparse.Namespace, server: Any, cmd: Any, events: Any) -> None:
        self.args, self.server, self.cmd, self.events = args, server, cmd, events
        self.classroom = server.classroom
        self.rng = random.Random(args.seed)
        self.students = [_Student(i) for i in range(args.students)]
        self.tally = _Tally()
        self.reap_every = min(30.0, args.idle_timeout / 4)  # as ui.app's reaper
        self.api = httpx.Client(
            base_url=server.urls["api"].removesuffix("/api"),
            headers={"Authorization": f"Bearer {self.classroom.instructor_token}"},
            timeout=30.0,
        )
        self.moves: dict[str, tuple[int, float]] = {}
        self.t0 = time.monotonic()
        self.k_instructor = 0

    def codes(self) -> set[str]:
        return {s.code for s in self.classroom.seats()}

    # events from the browsers

    def drain(self, now: float) -> None:
        while True:
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                return
            if ev[0] in ("seat", "join", "gone", "closed", "trace"):
                st = self.students[ev[1]]
                st.note(now - self.t0, " ".join(map(str, ev[:1] + ev[2:])))
                if ev[0] != "trace":
                    getattr(self, f"_on_{ev[0]}")(st, *ev[2:], now=now)
            elif ev[0] == "error":
                self.tally.errors.append(f"student {ev[1]}: {ev[2]}")

    def fail(self, st: _Student, what: str) -> None:
        self.tally.returns_failed.append(f"student {st.i}: {what}; its last moves: " + " | ".join(st.log))

    def _on_seat(self, st: _Student, ticket: str, *, now: float) -> None:
        code = ticket.partition("-")[0]
        if st.state != "connecting":
            if ticket != st.ticket:
                self.fail(st, f"moved from {st.code} to {code} while seated")
            st.ticket = ticket
            return
        if st.expect is not None:
            if code == st.expect and ticket == st.ticket:
                self.tally.returns_ok += 1
                self.tally.return_s.append(now - st.connect_at)
            else:
                self.fail(st, f"came back to {code}, not to its seat {st.expect}")
        else:
            self.tally.joins += 1
            self.tally.retakes += bool(st.ticket)
        st.ticket, st.state, st.since, st.expect = ticket, "seated", now, None

    def _on_join(self, st: _Student, *, now: float) -> None:
        if st.state == "connecting" and st.expect is not None:
            if st.expect in self.codes():
                self.fail(st, f"found the join panel though its seat {st.expect} is there")
            else:  # the server took so long to see the browser back that the idle timeout struck first
                self.fail(
                    st,
                    f"found the join panel: its seat {st.expect} was freed by the idle timeout before the page "
                    f"read its ticket ({now - st.connect_at:.0f} s after the browser connected)",
                )
            st.expect = None  # it takes a new seat (the browser clicks "Start my session")

    def _on_closed(self, st: _Student, *, now: float) -> None:
        if st.state != "leaving":
            return
        st.state, st.since, st.back_at = "away", now, now + st.wait
        if st.wait == 0.0:  # a reload
            self.connect(st, now)

    def _on_gone(self, st: _Student, *, now: float) -> None:
        self.tally.errors.append(f"student {st.i}: the server closed its connection")
        st.state, st.since, st.back_at, st.long = "away", now, now + 1.0, False

    # the students' moves

    def connect(self, st: _Student, now: float) -> None:
        codes = self.codes()
        away = now - st.since
        st.expect = None
        if st.ticket:
            if st.code in codes:
                st.expect = st.code
                if st.state == "away" and st.long:
                    self.tally.not_reaped.append(f"{st.code} (away {away:.0f} s)")
            elif st.state != "away" or not st.long:
                self.tally.lost.add(st.code)
        self.cmd.put(("connect", st.i))
        st.note(now - self.t0, f"connect (expects {st.expect or 'a new seat'})")
        st.state, st.since, st.reaped, st.connect_at = "connecting", now, False, now

    def act(self, now: float) -> None:
        seated = [s for s in self.students if s.state == "seated"]
        if not seated:
            return
        st = self.rng.choice(seated)
        r = self.rng.random()
        self.cmd.put(("close", st.i))
        st.note(now - self.t0, "close")
        st.state, st.since, st.long = "leaving", now, r >= 0.8
        if r < 0.4:  # a reload: the same browser again once it has closed
            self.tally.reloads += 1
            st.wait = 0.0
        else:  # away from the time its browser has closed (a close takes a while on a loaded machine)
            far = self.args.idle_timeout + 2 * self.reap_every + 3.0
            st.wait = self.rng.uniform(far, far + 10.0) if st.long else self.rng.uniform(*SHORT_AWAY_S)
            self.tally.long_leaves += st.long
            self.tally.short_leaves += not st.long

    def check(self, now: float) -> None:
        """Returns due, pages that never came, seats that went too early or stayed too long."""
        codes = self.codes()
        for st in self.students:
            if st.state == "away" and now >= st.back_at:
                self.connect(st, now)
            elif st.state == "leaving" and now - st.since > RETURN_WAIT_S:
                self.tally.errors.append(f"student {st.i}: its browser took over {RETURN_WAIT_S:g} s to close")
                st.state, st.since, st.back_at = "away", now, now + st.wait
            elif st.state == "connecting" and now - st.since > RETURN_WAIT_S:
                self.fail(st, f"no seat {RETURN_WAIT_S:g} s after it connected")
                self.cmd.put(("close", st.i))
                st.state, st.since, st.back_at, st.long = "away", now, now + 1.0, False
            if not st.ticket or st.code in self.tally.lost:
                continue
            # A seat must stay while its browser shows it or is away for less than the idle timeout (a return
            # under way is judged by where it lands).
            held = st.state in ("seated", "leaving") or (st.state == "away" and now - st.since < self.args.idle_timeout - 1.0)
            if held and st.code not in codes:
                self.tally.lost.add(st.code)
            if st.state == "away" and st.long and not st.reaped and st.code not in codes:
                self.tally.reaped += 1
                st.reaped = True

    def instructor(self) -> None:
        """Reset or broadcast, in turn through the Classroom and through REST."""
        k, self.k_instructor = self.k_instructor, self.k_instructor + 1
        alpha = (0.03, 0.04)[(k // 2) % 2]
        try:
            if k % 4 == 0:
                self.classroom.reset_all()
            elif k % 4 == 1:
                r = self.api.post("/api/sessions/broadcast", json={"params": {"trigger": {"alpha": alpha}}})
                refused = [c for c, v in r.json().get("sessions", {}).items() if not v["ok"]] if r.status_code == 200 else []
                if r.status_code != 200 or refused:
                    self.tally.instructor_failed.append(f"REST broadcast: HTTP {r.status_code}, refused by {refused}")
            elif k % 4 == 2:
                r = self.api.post("/api/sessions/reset")
                if r.status_code != 200:
                    self.tally.instructor_failed.append(f"REST reset: HTTP {r.status_code} {r.text[:200]}")
            else:
                refused = [c for c, why in self.classroom.broadcast(body={"trigger": {"alpha": alpha}}).items() if why]
                if refused:
                    self.tally.instructor_failed.append(f"broadcast refused by {refused}")
        except Exception as e:  # noqa: BLE001 - counted and shown
            self.tally.instructor_failed.append(f"instructor action {k % 4}: {type(e).__name__}: {e}")
        self.tally.instructor += 1

    def kept_mb(self) -> float:
        """[MB] The records of the finished runs every seat keeps (its run list, bounded per seat)."""
        return sum(r.record_bytes for s in self.classroom.seats() for r in s.session.runs.list()) / 2**20

    def stalled(self) -> int:
        """Seats with a browser, not paused, whose run has not moved since the last call."""
        n, moves = 0, {}
        for s in self.classroom.seats():
            snap = s.session.snapshot()
            moves[s.code] = (snap.run_id, snap.t)
            if s.clients > 0 and not snap.paused and not snap.done and self.moves.get(s.code) == moves[s.code]:
                n += 1
        self.moves = moves
        return n


def _count_closed_connection_warnings() -> list[int]:
    """Count viser's "Queued a ... on a closed connection" warnings (a page drawing for a browser just gone)
    rather than print each; the others are shown as usual."""
    seen = [0]
    show = warnings.showwarning

    def showwarning(message: Any, category: Any, *args: Any, **kw: Any) -> None:
        if "on a closed connection" in str(message):
            seen[0] += 1
        else:
            show(message, category, *args, **kw)

    warnings.showwarning = showwarning
    warnings.filterwarnings("always", message=r"Queued a .* on a closed connection")
    return seen


def run(args: argparse.Namespace) -> int:
    """``soak.py --classroom``: the classroom soak; prints its samples, the summary and ``ratio=`` last."""
    from server.schema import load_preset
    from ui.app import DashboardServer, ServeConfig, free_port_block
    from ui.classroom import TICKET_KEY

    base = free_port_block(4)
    cfg = ServeConfig(
        port=base,
        api_port=base + 1,
        classroom=True,
        rerun=False,
        loop_runs=args.loop,  # off: as the README's classroom command; a run holds at its end until a reset
        idle_timeout_s=args.idle_timeout,
        max_sessions=max(40, args.students + 10),
    )
    closed_warnings = _count_closed_connection_warnings()
    server = DashboardServer(load_preset(args.preset), cfg)
    server.start()
    spawn = mp.get_context("spawn")
    cmd, events = spawn.Queue(), spawn.Queue()
    child = spawn.Process(
        target=_browsers,
        args=(f"ws://127.0.0.1:{base}", f"http://127.0.0.1:{base}", args.students, TICKET_KEY, cmd, events),
        daemon=True,
    )
    child.start()
    soak = _Soak(args, server, cmd, events)
    duration = args.minutes * 60
    print(
        f"petc serve --classroom ({args.preset}, loop {'on' if args.loop else 'off'}, idle timeout {args.idle_timeout:g} s, reaped every "
        f"{soak.reap_every:g} s), {args.students} browsers, {args.minutes:g} min, seed {args.seed}",
        flush=True,
    )
    print(
        f"{'elapsed_s':>9} {'MB':>7} {'anon_MB':>7} {'kept_MB':>7} {'threads':>7} {'seats':>5} {'browsers':>8} "
        f"{'returns':>7} {'failed':>6} {'lost':>4}"
    )
    samples: list[tuple[float, float, int, float]] = []
    t0 = time.monotonic()
    next_join, next_act, next_teach, next_sample = t0, t0 + 5.0, t0 + args.instructor_every, t0
    joining = list(soak.students)
    interrupted = False
    try:
        while True:
            now = time.monotonic()
            soak.drain(now)
            if joining and now >= next_join:  # the class arrives, one browser every 0.3 s
                soak.connect(joining.pop(0), now)
                next_join = now + 0.3
            if now >= next_act and now - t0 < duration:
                soak.act(now)
                next_act = now + soak.rng.expovariate(1.0 / ACTION_EVERY_S)
            if now >= next_teach:
                soak.instructor()
                next_teach = now + args.instructor_every
            soak.check(now)
            if now >= next_sample:
                rss, threads = proc_status(os.getpid()) or (float("nan"), 0)
                elapsed = now - t0
                kept = soak.kept_mb()
                anon = _rss_anon_mb()
                samples.append((elapsed, rss, threads, kept, anon))
                soak.tally.stalled += soak.stalled()
                t = soak.tally
                print(
                    f"{elapsed:9.1f} {rss:7.1f} {anon:7.1f} {kept:7.1f} {threads:7d} {len(soak.classroom.seats()):5d} "
                    f"{len(server._page.browsers):8d} {t.returns_ok:7d} {len(t.returns_failed):6d} {len(t.lost):4d}",
                    flush=True,
                )
                if elapsed >= duration:
                    break
                next_sample = now + args.interval
            time.sleep(0.1)
        # the last returns come in before the end's counts
        deadline = time.monotonic() + RETURN_WAIT_S
        while any(s.state == "connecting" for s in soak.students) and time.monotonic() < deadline:
            soak.drain(time.monotonic())
            time.sleep(0.1)
        alive = _alive(("Dashboard", "ClientSurface", "LiveSession", "Simulation"))
        page = server._page
        showing = sum(1 for b in list(page.browsers.values()) if b.dashboard is not None)
        print(
            f"alive at the end: {', '.join(f'{v} {k}' for k, v in alive.items())}; {len(soak.classroom.seats())} seats, "
            f"{len(page.browsers)} browsers ({showing} showing a seat), {len(page.refresh)} pages drawn by the refresh",
            flush=True,
        )
        n_building, where = _building()
        if n_building:
            print(f"pages being built at the end: {n_building}; the first at {where}", flush=True)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: stopping the server", flush=True)
    finally:
        cmd.put(("stop",))
        child.join(60)
        if child.is_alive():
            child.terminate()
        soak.api.close()
        server.stop()
    print(f"viser: {closed_warnings[0]} messages queued for a browser already gone (its page still drawing)")
    return _summary(soak, samples, interrupted)


def _building() -> tuple[int, str]:
    """Threads of this process inside the page's ``_open_seat`` (a page being built), and where the first waits."""
    import sys
    import traceback

    stacks = [traceback.extract_stack(f) for f in sys._current_frames().values()]
    building = [st for st in stacks if any(fr.name == "_open_seat" for fr in st)]
    where = (
        " <- ".join(f"{Path(fr.filename).name}:{fr.lineno} {fr.name}" for fr in reversed(building[0][-6:])) if building else ""
    )
    return len(building), where


def _alive(names: tuple[str, ...]) -> dict[str, int]:
    """How many objects of the classes named are alive (what a leak of pages or seats would pile up)."""
    import gc

    gc.collect()
    out = dict.fromkeys(names, 0)
    for o in gc.get_objects():
        name = type(o).__name__
        if name in out:
            out[name] += 1
    return out


def _max_runs() -> int:
    from server.live.runs import MAX_RUNS

    return MAX_RUNS


def _summary(soak: _Soak, samples: list[tuple[float, float, int, float]], interrupted: bool) -> int:
    t = soak.tally
    if len(samples) < 2:
        print("too few samples for a summary")
        return 1
    el = [s[0] for s in samples]
    warm = 60.0 if el[-1] >= 120 else el[-1] / 4
    ref = next(i for i, e in enumerate(el) if e >= warm)
    if el[-1] < 120:
        print(f"note: run shorter than 2 min: the reference sample is the first at or after 1/4 of it ({warm:.0f} s)")
    (_, rss0, thr0, kept0, anon0), (_, rss1, thr1, kept1, anon1) = samples[ref], samples[-1]
    print(f"\nRSS {rss0:.1f} MB at {el[ref]:.0f} s -> {rss1:.1f} MB at the end (max {max(s[1] for s in samples):.1f})")
    print(f"anonymous (RssAnon: RSS less the mapped files of spilled records) {anon0:.1f} -> {anon1:.1f} MB")
    print(
        f"of which the seats' kept runs' records {kept0:.1f} -> {kept1:.1f} MB "
        f"(each seat keeps its last {_max_runs()} runs): RSS besides them {rss0 - kept0:.1f} -> {rss1 - kept1:.1f} MB"
    )
    print(f"threads {thr0} at {el[ref]:.0f} s / {thr1} at the end / max {max(s[2] for s in samples)}")
    print(
        f"students: {t.joins} joins ({t.retakes} seats taken again after their old one was freed), {t.reloads} reloads, "
        f"{t.short_leaves} short and {t.long_leaves} long absences; {t.reaped} seats freed by the idle timeout"
    )
    took = sorted(t.return_s)
    took_s = f" (back in {statistics.median(took):.1f} s median, {took[-1]:.1f} s worst)" if took else ""
    print(f"returns to their seat: {t.returns_ok} ok{took_s}, {len(t.returns_failed)} failed")
    for line in t.returns_failed[:5]:
        print(f"  failed: {line}")
    print(f"seats lost: {len(t.lost)}" + (f" ({', '.join(sorted(t.lost))})" if t.lost else ""))
    if t.not_reaped:
        print(f"seats not freed after the idle timeout: {len(t.not_reaped)} ({', '.join(t.not_reaped[:10])})")
    print(f"instructor: {t.instructor} resets and broadcasts, {len(t.instructor_failed)} failed")
    for line in t.instructor_failed[:5]:
        print(f"  failed: {line}")
    print(f"connected seats found not moving between two samples: {t.stalled}")
    if t.errors:
        print(f"browser errors: {len(t.errors)} (first: {t.errors[0]})")
    ratio = rss1 / rss0
    flat = thr1 <= thr0 + 5
    ok = flat and ratio <= 1.2 and not t.lost and not t.returns_failed and not interrupted
    print(
        f"verdict: {'PASS' if ok else 'FAIL'}: threads {'flat' if flat else 'GROWING'} ({thr0} -> {thr1}, allowed +5), "
        f"RSS ratio {ratio:.3f} (target <= 1.2), {len(t.lost)} seats lost, {len(t.returns_failed)} failed returns"
        + (", interrupted early" if interrupted else "")
    )
    print(f"ratio={ratio:.3f}")
    return 0
