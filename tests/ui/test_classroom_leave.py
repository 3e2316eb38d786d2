"""A browser that leaves while its seat is being opened gets no page (``ClassroomPage._open_seat``).

A real viser server of ``petc serve --classroom`` and a real websocket client of viser's protocol
(``ui.headless.HeadlessClient``, as the benchmarks connect); no browser is needed. The soak
(``benchmarks/soak.py --classroom``) found the leak: a page built for a browser already gone was drawn by
the shared refresh for ever and kept its seat counted as looked at (never paused, never freed).
"""

from __future__ import annotations

from server.schema import load_preset
from ui.app import DashboardServer, ServeConfig, free_port_block
from ui.headless import HeadlessClient


def test_a_browser_gone_before_its_seat_opens_gets_no_page_and_leaves_the_seat_unwatched(wait_for) -> None:
    base = free_port_block(4)
    cfg = ServeConfig(port=base, api_port=base + 1, classroom=True, rerun=False, max_sessions=4)
    server = DashboardServer(load_preset("iiwa14_hold", ["simulation.duration=30"]), cfg)
    server.start()
    try:
        page, classroom = server._page, server.classroom
        assert page is not None and classroom is not None
        client = HeadlessClient(f"ws://127.0.0.1:{base}", f"http://127.0.0.1:{base}")
        b = wait_for(lambda: next(iter(page.browsers.values()), None), timeout=60.0, what="the browser connected")
        client.close()
        wait_for(lambda: not page.browsers, timeout=30.0, what="the browser gone")
        seat = classroom.join()
        page._open_seat(b, seat)  # its "Start my session" arrives after it left
        assert len(page.refresh) == 0 and b.dashboard is None and b.seat is None
        assert seat.clients == 0
        wait_for(lambda: seat.session.snapshot().paused, what="the unwatched seat paused")
    finally:
        server.stop()
