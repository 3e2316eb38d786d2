"""A browser that leaves while its seat is being opened gets no page (``ClassroomPage._open_seat``).

A real viser server of ``petc serve --classroom`` and a real websocket client of viser's protocol (as
``benchmarks/bench_classroom.py`` connects them); no browser is needed. The soak
(``benchmarks/soak.py --classroom``) found the leak: a page built for a browser already gone was drawn by
the shared refresh for ever and kept its seat counted as looked at (never paused, never freed).
"""

from __future__ import annotations

import threading

from server.schema import load_preset
from ui.app import DashboardServer, ServeConfig, free_port_block


def _hello() -> bytes:
    import msgspec.msgpack
    from viser._messages import ViewerCameraMessage

    # viser counts a client as connected after its first camera message, as a browser sends it
    return msgspec.msgpack.encode(
        ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(1.6, -1.0, 1.05),
            fov=0.9,
            near=0.01,
            far=1000.0,
            image_height=900,
            image_width=1440,
            look_at=(0.6, 0.55, 0.5),
            up_direction=(0.0, 0.0, 1.0),
        ).as_serializable_dict()
    )


def test_a_browser_gone_before_its_seat_opens_gets_no_page_and_leaves_the_seat_unwatched(wait_for) -> None:
    from websockets.sync.client import connect

    base = free_port_block(4)
    cfg = ServeConfig(port=base, api_port=base + 1, classroom=True, rerun=False, max_sessions=4)
    server = DashboardServer(load_preset("iiwa14_hold", ["simulation.duration=30"]), cfg)
    server.start()
    try:
        page, classroom = server._page, server.classroom
        assert page is not None and classroom is not None
        leave = threading.Event()

        def browser() -> None:
            url, origin = f"ws://127.0.0.1:{base}", f"http://127.0.0.1:{base}"
            with connect(url, subprotocols=["viser-v1.1.1"], origin=origin, max_size=None, open_timeout=60) as ws:
                ws.send(_hello())
                while not leave.is_set():
                    try:
                        ws.recv(timeout=0.2)
                    except TimeoutError:
                        pass

        t = threading.Thread(target=browser, daemon=True)
        t.start()
        b = wait_for(lambda: next(iter(page.browsers.values()), None), timeout=60.0, what="the browser connected")
        leave.set()
        t.join(10.0)
        wait_for(lambda: not page.browsers, timeout=30.0, what="the browser gone")
        seat = classroom.join()
        page._open_seat(b, seat)  # its "Start my session" arrives after it left
        assert len(page.refresh) == 0 and b.dashboard is None and b.seat is None
        assert seat.clients == 0
        wait_for(lambda: seat.session.snapshot().paused, what="the unwatched seat paused")
    finally:
        server.stop()
