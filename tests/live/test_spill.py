"""A classroom seat's runs spilled to disk: as long as a single-user run, bounded by a share of the free disk."""

from __future__ import annotations

import io
import math
import os
import shutil
from collections import namedtuple

import numpy as np
import pytest

from server.engine.record import Spill, is_spilled, load_run
from server.live.classroom import KEPT_SHARE, RUN_SHARE, Classroom, seat_memory
from server.live.session import MAX_LIVE_SAMPLES, LiveSession
from server.schema import PresetError, load_preset

_Usage = namedtuple("_Usage", "total used free")
GB = 2**30


def _free_disk(monkeypatch: pytest.MonkeyPatch, free: int) -> None:
    monkeypatch.setattr(shutil, "disk_usage", lambda path: _Usage(4 * free, 3 * free, free))


def _longest():
    p = load_preset("iiwa14_paper")
    return load_preset("iiwa14_paper", [f"simulation.duration={MAX_LIVE_SAMPLES * p.simulation.dt:g}"])  # 100 s


def test_a_seat_that_spills_holds_the_longest_live_run_it_refused_in_memory(tmp_path, monkeypatch, wait_for):
    longest = _longest()
    with pytest.raises(PresetError, match=r"holds \d+ MB \(half the machine's memory over --max-sessions\)"):
        Classroom(longest, max_sessions=40, seat_bytes=seat_memory(40, total=24 * GB))  # the 24-GB machine
    _free_disk(monkeypatch, 100 * GB)
    spill = Spill(tmp_path)
    made: list[LiveSession] = []

    def factory(p):  # makes its first run in memory: the classroom spills the next ones
        made.append(LiveSession(p, paused=True))
        made[-1].start()
        return made[-1]

    c = Classroom(longest, max_sessions=40, spill=spill, session_factory=factory)
    try:
        assert c.seat_bytes == 100 * GB // 80
        seat = c.join()
        assert seat.session.spill is spill and seat.session.runs.max_record_bytes == int(KEPT_SHARE * c.seat_bytes)
        rid = seat.session.snapshot().run_id
        seat.session.reset()
        wait_for(lambda: seat.session.snapshot().run_id != rid, timeout=60, what="the reset's run")
        sim = seat.session.simulation
        assert sim.n_samples == MAX_LIVE_SAMPLES
        assert all(is_spilled(sim.record.arrays[k]) for k in ("t", "q", "dq", "u", "u_c", "chi", "xi"))
        assert os.listdir(tmp_path) == []
        seat.session.patch({"simulation": {"duration": 50.0}})  # 220 MB: a 24-GB machine's memory share refuses it
    finally:
        c.close()


def test_a_disk_share_too_small_for_the_run_is_refused_naming_the_flag(tmp_path, monkeypatch):
    _free_disk(monkeypatch, 10 * GB)  # 128 MB a seat of 40, 77 MB a run; the 100-s run needs 439 MB
    spill = Spill(tmp_path)
    with pytest.raises(PresetError) as e:
        Classroom(_longest(), max_sessions=40, spill=spill)
    msg = str(e.value)
    assert f"holds {int(RUN_SHARE * 10 * GB / 80) / 2**20:.0f} MB (half the free space of --spill-dir {tmp_path}" in msg, msg
    assert "over --max-sessions); allowed: (0, " in msg
    c = Classroom(load_preset("iiwa14_paper"), max_sessions=40, spill=spill)  # 10 s: 44 MB, fits
    assert "half the free disk" in c.capacity_text() and str(tmp_path) in c.capacity_text()


def test_a_spilled_sessions_kept_runs_stay_on_disk_and_export_and_compare(tmp_path, live_session, wait_for):
    spill = Spill(tmp_path, threshold=2048)
    s = live_session(load_preset("iiwa14_hold", ["simulation.duration=0.2"]), speed=math.inf, spill=spill, start=True)
    wait_for(lambda: s.snapshot().done and s.runs.latest() is not None, what="the run to end and be kept")
    live = s.simulation.record
    kept = s.runs.latest()
    assert kept is not None and kept.record is not None
    assert kept.record.arrays["q"] is not live.arrays["q"] and np.shares_memory(kept.record.arrays["q"], live.arrays["q"])
    assert is_spilled(kept.record.arrays["q"])  # filled to its end: the same array, kept as it is
    assert is_spilled(kept.record.arrays["xi"]) and not np.shares_memory(kept.record.arrays["xi"], live.arrays["xi"])
    run = load_run(io.BytesIO(kept.npz_bytes()))
    assert np.array_equal(run.arrays["q"], live.view()["q"]) and np.array_equal(run.arrays["xi"], live.view()["xi"])
    assert np.array_equal(load_run(io.BytesIO(s.export_npz())).arrays["u"], live.view()["u"])
    s.pin(kept.run_id)
    assert s.pinned_record() is kept.record
    s.patch({"trigger": {"alpha": 0.2}})
    s.reset()
    wait_for(lambda: s.snapshot().run_id > kept.run_id and s.snapshot().done, what="the next run to end")
    table = s.compare()
    assert table["rows"] and os.listdir(tmp_path) == []
