"""The classroom's seats (server/live/classroom.py): one private session each, codes and tokens, the limit,
idle expiry, locks, the instructor's broadcast, and a crash that stays in its own seat."""

from __future__ import annotations

import math

import pytest

from server.engine.record_check import check_record
from server.engine.simulation import SimulationError
from server.live.classroom import CODE_ALPHABET, ENDED_BY_CLOSE, ENDED_BY_INSTRUCTOR, Classroom, ClassroomFull, SeatNotFound
from server.live.session import FieldLocked, LiveSession
from server.schema import PresetError, load_preset


@pytest.fixture
def classroom():
    made: list[Classroom] = []

    def make(speed: float = math.inf, **kw) -> Classroom:
        def factory(preset):
            s = LiveSession(preset, speed=speed)
            s.start()
            return s

        c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.5"]), session_factory=factory, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def test_each_student_gets_a_private_session_with_its_own_code_and_token(classroom, wait_for):
    c = classroom()
    a, b = c.join(), c.join()
    assert a.code != b.code and a.token != b.token and a.session is not b.session
    assert len(a.code) == 6 and set(a.code) <= set(CODE_ALPHABET)
    a.session.patch({"trigger": {"alpha": 0.02}})
    assert b.session.snapshot().configured.trigger.alpha == c.preset.trigger.alpha != 0.02
    assert c.seat_for(a.code.lower(), a.token) is a  # a reconnect finds the same seat
    with pytest.raises(SeatNotFound) as e1:
        c.seat_for(a.code, b.token)  # another student's token
    with pytest.raises(SeatNotFound) as e2:
        c.seat_for("ZZZZZZ", a.token)
    assert str(e1.value) == str(e2.value)  # a guess does not learn which part was wrong
    assert not c.is_instructor(a.token) and c.is_instructor(c.instructor_token)
    # The page's ticket: code and short key, case and spaces ignored; another seat's key is refused.
    assert a.ticket.startswith(a.code + "-") and len(a.key) == 8
    assert c.seat_by_ticket(f" {a.ticket.lower()} ") is a
    with pytest.raises(SeatNotFound):
        c.seat_by_ticket(f"{a.code}-{b.key}")
    with pytest.raises(SeatNotFound):
        c.seat_by_ticket(a.code)


def test_the_seat_past_max_sessions_is_refused_and_the_others_run_on(classroom, wait_for):
    c = classroom(max_sessions=2)
    a, b = c.join(), c.join()
    wait_for(lambda: a.session.snapshot().t > 0.05, what="seat a running")
    with pytest.raises(ClassroomFull, match=r"full \(2 sessions, petc serve --max-sessions\)"):
        c.join()
    assert len(c.seats()) == 2
    t = b.session.snapshot().t
    wait_for(lambda: b.session.snapshot().t > t or b.session.snapshot().done, what="seat b goes on")


def test_a_seat_without_a_browser_pauses_at_once_and_is_freed_after_the_idle_timeout(classroom, wait_for):
    c = classroom(idle_timeout_s=60.0, speed=1.0)
    a, b = c.join(), c.join()
    c.connected(a)
    c.connected(b)
    c.disconnected(a)
    assert a.session.snapshot().paused and not b.session.snapshot().paused
    assert c.reap(now=a.last_seen + 59.0) == []  # not yet
    # 60 s later, to the microsecond: (t + 60.0) - t rounds below 60.0 for some clock readings t.
    assert c.reap(now=a.last_seen + 60.000001) == [a.code]  # b still has its browser
    assert [s.code for s in c.seats()] == [b.code]
    with pytest.raises(SeatNotFound):
        c.seat_for(a.code, a.token)
    assert not a.session.thread_alive  # stopped: its memory goes
    assert c.join() is not None  # the freed seat can be taken again


def test_locks_hold_for_students_and_the_instructors_broadcast_goes_past_them(classroom):
    c = classroom()
    a = c.join()
    with pytest.raises(PresetError, match="not a field of the schema"):
        c.set_locks(["trigger.alpha", "trigger.nope"])
    assert c.locks == frozenset()  # a bad list changes nothing
    c.set_locks(["controller", "trigger.h"])
    b = c.join()  # a seat that joins later gets the locks too
    for s in (a, b):
        with pytest.raises(FieldLocked, match="trigger.h: locked by the instructor"):
            s.session.patch({"trigger": {"h": 0.0004}})
        with pytest.raises(FieldLocked, match="controller"):
            s.session.patch({"controller": {"rho": 20.0}})
        s.session.patch({"trigger": {"alpha": 0.01}})  # an unlocked field
    out = c.broadcast(body={"controller": {"rho": 20.0}})
    assert out == {a.code: None, b.code: None}
    assert a.session.snapshot().configured.controller.rho == b.session.snapshot().configured.controller.rho == 20.0
    out = c.broadcast(preset=load_preset("iiwa14_paper"))
    assert all(v is None for v in out.values()) and a.session.snapshot().configured.name == "iiwa14_paper"
    c.set_locks([])
    a.session.patch({"trigger": {"h": 0.0004}})


def test_the_instructors_table_has_a_row_per_seat_with_its_figures(classroom, wait_for):
    c = classroom()
    a, b = c.join(), c.join()
    wait_for(lambda: a.session.snapshot().done and b.session.snapshot().done, what="both runs to end")
    a.session.patch({"trigger": {"alpha": 0.01}})
    rows = {r["code"]: r for r in c.table()}
    assert set(rows) == {a.code, b.code}
    r = rows[a.code]
    assert r["preset"] == "iiwa14_hold" and r["t"] == pytest.approx(0.5, abs=1e-3) and r["state"] == "done"
    assert r["transmission_pct"] == pytest.approx(a.session.metrics()["transmission_pct"]) and r["transmission_pct"] > 0
    assert r["breaches"] == 0 and r["violations"] >= 0 and r["last_change"]["what"] == "trigger.alpha = 0.01"
    assert rows[b.code]["last_change"] is None
    # Each seat's record is its own run, and holds to the law instant by instant.
    for s in (a, b):
        snap = s.session.snapshot()
        report = check_record(snap.view(), snap.record.params, snap.record.param_changes)
        assert report.instants == snap.n_monitor and report.events == snap.events > 0
    c.pause_all()
    c.reset_all()
    c.end_all()
    assert c.seats() == [] and c.table() == []


def test_a_crash_of_one_seats_simulation_stays_in_that_seat(classroom, wait_for, monkeypatch):
    c = classroom(speed=1.0)
    a, b = c.join(), c.join()
    wait_for(lambda: a.session.snapshot().t > 0.02 and b.session.snapshot().t > 0.02, what="both running")

    def diverge(n):
        raise SimulationError("state is not finite (nan) at t = 0.03 s: the plant diverged")

    monkeypatch.setattr(a.session.simulation, "advance", diverge)
    wait_for(lambda: "diverged" in a.session.snapshot().message, what="seat a's message")
    assert a.session.snapshot().paused
    t = b.session.snapshot().t
    wait_for(lambda: b.session.snapshot().t > t + 0.05, what="seat b runs on")
    assert b.session.snapshot().message == ""
    assert {r["code"]: r["message"] for r in c.table()}[a.code].startswith("state is not finite")


def test_the_last_change_names_the_fields_and_survives_a_controller_switch(live_session):
    s = live_session("iiwa14_hold")
    assert s.last_change is None
    s.patch({"trigger": {"alpha": 0.02}})
    assert s.last_change[1] == "trigger.alpha = 0.02"
    s.patch({"baseline": {"kind": "wang2022"}})
    s.patch({"baseline": {"kind": "chen2023"}})  # the other controller's constants leave the settings
    assert "baseline." in s.last_change[1] and "(+" in s.last_change[1]


def test_a_pause_made_because_the_browser_left_is_undone_at_its_return_and_only_that(classroom, wait_for):
    c = classroom(speed=1.0)
    away, paused, held = c.join(), c.join(), c.join()
    for s in (away, paused, held):
        c.connected(s)
    paused.session.pause()  # the student's own pause, then the browser closed
    c.disconnected(paused)
    c.disconnected(away)  # left while running: paused for it
    assert away.session.snapshot().paused and away.paused_while_away and not paused.paused_while_away
    c.connected(away)
    c.connected(paused)
    assert not away.session.snapshot().paused  # back: runs on
    assert paused.session.snapshot().paused  # back: still paused, as its student left it
    t = paused.session.snapshot().t
    # A run that holds at its end is not restarted by a return either (a finished run does not resume).
    held.session.set_loop_runs(False)
    wait_for(lambda: held.session.snapshot().done, what="the third run to end and hold")
    c.disconnected(held)
    c.connected(held)
    assert held.session.snapshot().run_id == 0 and held.session.snapshot().done and paused.session.snapshot().t == t


def test_the_instructors_pause_stays_at_a_return_and_resume_all_waits_for_the_absent(classroom):
    c = classroom(speed=1.0)
    a, b = c.join(), c.join()
    c.connected(a)
    c.connected(b)
    c.disconnected(a)  # paused by leaving ...
    c.pause_all()  # ... then by the instructor: the return does not undo it
    c.connected(a)
    assert a.session.snapshot().paused and b.session.snapshot().paused
    c.disconnected(b)
    c.resume_all()  # a (watched) runs; b (away) runs when its student returns
    assert not a.session.snapshot().paused and b.session.snapshot().paused
    c.connected(b)
    assert not b.session.snapshot().paused


def test_ending_a_seat_tells_the_listeners_why_after_its_session_stopped(classroom):
    c = classroom()
    heard: list[tuple[str, str, bool]] = []
    c.on_seat_end(lambda s: heard.append((s.code, s.ended, s.session.thread_alive)))
    c.on_seat_end(lambda s: 1 / 0)  # a listener that fails does not keep the others from hearing
    a, b, d = c.join(), c.join(), c.join()
    c.end(a.code)
    assert heard == [(a.code, ENDED_BY_INSTRUCTOR, False)]
    c.end_all()
    assert sorted(heard[1:]) == sorted([(b.code, ENDED_BY_INSTRUCTOR, False), (d.code, ENDED_BY_INSTRUCTOR, False)])
    assert c.seats() == []
    e = c.join()
    c.close()
    assert heard[-1] == (e.code, ENDED_BY_CLOSE, False)
    assert a.ended == ENDED_BY_INSTRUCTOR and e.ended == ENDED_BY_CLOSE


def test_a_seat_made_paused_runs_when_its_first_browser_shows_it(wait_for):
    def factory(preset):  # as petc serve --classroom makes them: paused until a page shows the seat
        s = LiveSession(preset, speed=1.0, paused=True)
        s.start()
        return s

    c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.5"]), session_factory=factory)
    try:
        a = c.join()
        assert a.session.snapshot().paused and a.paused_while_away
        c.connected(a)
        assert not a.session.snapshot().paused
        wait_for(lambda: a.session.snapshot().t > 0.0, what="the seat's run going")
    finally:
        c.close()
