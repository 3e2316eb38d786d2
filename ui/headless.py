"""A headless client of the dashboard's viser page: what benchmarks and tests connect in place of a browser.

It speaks viser's websocket protocol as a browser does at first (viser
counts a client as connected only after its first camera message), then
reads and drops every message, counting them, and never answers: what is
measured is the server's cost, not a browser's. A browser's localStorage
answers are not sent either, so a classroom page waits its time for them
and shows the join panel (``ui.classroom``).

    client = HeadlessClient("ws://127.0.0.1:8080", "http://127.0.0.1:8080")
    ...
    client.close()
"""

from __future__ import annotations

import threading

import viser

__all__ = ["HeadlessClient", "hello", "SUBPROTOCOL"]

SUBPROTOCOL = f"viser-v{viser.__version__}"
"""The websocket subprotocol of the installed viser (its client refuses another version's)."""


def hello() -> bytes:
    """The camera message a browser sends first, encoded as viser's client sends it."""
    import msgspec.msgpack
    from viser._messages import ViewerCameraMessage

    return msgspec.msgpack.encode(
        ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),  # plain tuples, as a browser sends them (arrays would travel as bytes)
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


class HeadlessClient:
    """One connection to the page: says hello, then a thread reads every message (``received``, ``bytes``).

    Args:
        url: The page's websocket address (``ws://host:port``).
        origin: The page's own address (``http://host:port``): viser refuses another origin.
        open_timeout: [s] For the connection (a loaded server accepts slowly).
    """

    def __init__(self, url: str, origin: str, *, open_timeout: float = 60.0) -> None:
        from websockets.sync.client import connect

        self._ws = connect(url, subprotocols=[SUBPROTOCOL], origin=origin, max_size=None, open_timeout=open_timeout)
        self._ws.send(hello())
        self.received = 0
        self.bytes = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._read, name="petc-headless-client", daemon=True)
        self._t.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # closed (by us or by the server)
                return
            self.received += 1
            self.bytes += len(msg)

    def close(self) -> None:
        """Close the connection (the server sees the browser leave) and end the reading thread."""
        self._stop.set()
        self._ws.close()
        self._t.join(5.0)
