"""``SharedRefresh``: the classroom's one refresh thread for every student's dashboard."""

from __future__ import annotations

import threading
import time

from ui.classroom import SharedRefresh


class _Fake:
    """A dashboard as the refresh sees it: a frame period and a frame that counts (and may work or wait)."""

    def __init__(self, period_s: float = 0.02, busy_s: float = 0.0, sleep_s: float = 0.0) -> None:
        self.frame_period_s = period_s
        self.busy_s, self.sleep_s = busy_s, sleep_s
        self.frames = 0
        self.running = 0
        self.overlap = False
        self.in_frame = threading.Event()

    def refresh_frame(self) -> float:
        self.running += 1
        self.overlap |= self.running > 1
        self.in_frame.set()
        t_end = time.thread_time() + self.busy_s
        while time.thread_time() < t_end:  # CPU time, as a frame's drawing costs
            pass
        time.sleep(self.sleep_s)
        self.frames += 1
        self.running -= 1
        self.in_frame.clear()
        return 0.0


def test_each_dashboard_is_drawn_at_its_period_and_removed_ones_no_more() -> None:
    r = SharedRefresh()
    a, b = _Fake(0.02), _Fake(0.05)
    try:
        r.add(a)
        r.add(b)
        time.sleep(1.0)
        fa, fb = a.frames, b.frames
        assert 20 <= fa <= 52 and 8 <= fb <= 21, (fa, fb)  # 50 and 20 asked, on a noisy machine
        assert r.stretch == 1.0  # two cheap pages: nothing stretched
        r.remove(a)
        n = a.frames
        time.sleep(0.2)
        assert a.frames == n and b.frames > fb and len(r) == 1
    finally:
        r.stop()


def test_remove_waits_for_the_frame_in_progress_and_frames_never_overlap() -> None:
    r = SharedRefresh()
    slow = _Fake(0.001, sleep_s=0.15)
    try:
        r.add(slow)
        assert slow.in_frame.wait(2.0)
        r.remove(slow)  # called while its frame sleeps
        assert slow.running == 0  # ... and returned only after it ended
        n = slow.frames
        time.sleep(0.3)
        assert slow.frames == n and not slow.overlap
    finally:
        r.stop()


def test_frames_over_the_budget_stretch_every_period_alike() -> None:
    r = SharedRefresh(budget_cores=0.05)
    pages = [_Fake(0.02, busy_s=0.004) for _ in range(3)]  # asked: 3 x 50 Hz x 4 ms = 0.6 cores
    try:
        for p in pages:
            r.add(p)
        time.sleep(3.0)
        assert r.stretch > 2.0, r.stretch
        n0 = [p.frames for p in pages]
        time.sleep(2.0)
        rates = [(p.frames - n) / 2.0 for p, n in zip(pages, n0)]
        assert max(rates) < 25 and min(rates) > 0.5, rates  # slowed (50 Hz asked), and still drawn
        assert max(rates) - min(rates) <= 0.5 * max(rates), rates  # alike
        assert r.load_cores < 0.25, r.load_cores
    finally:
        r.stop()


def test_a_failing_frame_leaves_the_others_drawn() -> None:
    class _Broken(_Fake):
        def refresh_frame(self) -> float:
            raise RuntimeError("broken page")

    r = SharedRefresh()
    ok = _Fake(0.02)
    try:
        r.add(_Broken(0.02))
        r.add(ok)
        time.sleep(0.5)
        assert ok.frames >= 8
    finally:
        r.stop()
