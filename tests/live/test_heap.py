"""The classroom's reaper gives the C heap's free memory back (``server.live.heap.trim_heap``: glibc's malloc_trim)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from server.live.heap import _malloc_trim, trim_heap


def _rss_anon_kb() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("RssAnon:"))


@pytest.mark.skipif(not sys.platform.startswith("linux") or _malloc_trim() is None, reason="needs glibc's malloc_trim")
def test_trim_gives_back_a_fragmented_heaps_free_pages():
    # 64-KB blocks come from the heap (under glibc's mmap threshold); keeping one in 32 leaves the heap
    # holed, so free() alone cannot shrink it: the way a day of pages and runs leaves it.
    blocks = [np.ones(8192) for _ in range(3000)]  # 8192 float64 = 64 KB each, 192 MB
    kept = blocks[::32]
    del blocks
    before = _rss_anon_kb()
    assert trim_heap()
    after = _rss_anon_kb()
    assert before - after > 100_000, (before, after)  # most of the 186 MB freed comes back
    assert all(float(b[0]) == 1.0 for b in kept)  # what is alive is untouched


def test_the_classroom_reapers_round_frees_the_idle_seats_then_trims(monkeypatch, wait_for):
    import time

    import ui.app
    from server.live.classroom import Classroom
    from server.live.session import LiveSession
    from server.schema import load_preset
    from ui.app import DashboardServer

    trims: list[int] = []
    monkeypatch.setattr(ui.app, "trim_heap", lambda: trims.append(1) or True)

    def factory(preset):
        s = LiveSession(preset)
        s.start()
        return s

    c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.5"]), session_factory=factory, idle_timeout_s=0.05)
    try:
        a, b = c.join(), c.join()
        c.connected(a)
        c.connected(b)
        c.disconnected(a)
        time.sleep(0.1)
        server = DashboardServer.__new__(DashboardServer)  # the reaper's round alone: no ports, no threads
        server.classroom = c
        assert server.reap_once() == [a.code] and trims == [1]  # a's seat freed, then the heap trimmed
        assert [s.code for s in c.seats()] == [b.code]
        server.classroom = None
        assert server.reap_once() == [] and trims == [1, 1]
    finally:
        c.close()
