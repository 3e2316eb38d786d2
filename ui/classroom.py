"""``petc serve --classroom``: a private dashboard per student, and an instructor view, on one viser server.

Each browser that connects (:class:`ClassroomPage`) first sees a small join
panel. "Start my session" takes a seat (``server.live.classroom``) and builds
the whole dashboard (:class:`ui.dashboard.Dashboard`) for that browser only,
over the seat's own session: its controls, plots, metrics, runs and presets
panel show and change that session alone. The seat's ticket
``<code>-<key>`` is kept in the browser's localStorage (viser's
``client.local_storage``), so a reload or a reconnect of that browser returns
to the same run; the ticket typed into the join panel's box does the same from
another browser. A page opened as ``/?session=<ticket>`` or
``/?instructor=<token>`` is taken to that seat or to the instructor view.

The instructor view (the instructor's token) shows the table of every seat,
broadcasts a preset or one setting, locks fields, follows one seat read-only,
and pauses, resets or ends them all.

Per browser, the dashboard draws through a :class:`ClientSurface`: the
``gui``, ``scene``, ``atomic`` and ``camera`` of that client in place of the
server's, so the panels are the single-user page's, unchanged.

Threading: viser runs the connect and disconnect callbacks in its thread
pool; each dashboard has its own refresh thread.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import viser

from server.live.classroom import Classroom, ClassroomFull, Seat, SeatNotFound
from server.schema.store import UserPresets

__all__ = ["ClassroomPage", "ClientSurface", "TICKET_KEY", "INSTRUCTOR_KEY"]

log = logging.getLogger(__name__)

TICKET_KEY = "petc.session"
"""The localStorage key of a browser's seat ticket (viser prefixes it)."""
INSTRUCTOR_KEY = "petc.instructor"
"""... of the instructor's token."""

_QUERY_READ_KEY = "petc.query_read"  # set by the script below once it has copied the query

# The page's own address may carry ?session=<ticket> or ?instructor=<token>: copied into localStorage (under
# viser's prefix) by an image that fails to load (viser's markdown and HTML run no <script>).
_QUERY_TO_STORAGE_HTML = (
    '<img alt="" style="display:none" src="data:image/gif;base64," onerror="'
    "const q = new URLSearchParams(location.search);"
    f"for (const [p, k] of [['session', '{TICKET_KEY}'], ['instructor', '{INSTRUCTOR_KEY}']]) {{"
    " const v = q.get(p); if (v) localStorage.setItem('viser-user:' + k, v); }"
    f"localStorage.setItem('viser-user:{_QUERY_READ_KEY}', '1');"
    '">'
)


class _Camera:
    """``initial_camera`` of a :class:`ClientSurface`: the client's own camera."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self._client = client

    @property
    def position(self) -> Any:
        return self._client.camera.position

    @position.setter
    def position(self, v: Any) -> None:
        self._client.camera.position = v

    @property
    def look_at(self) -> Any:
        return self._client.camera.look_at

    @look_at.setter
    def look_at(self, v: Any) -> None:
        self._client.camera.look_at = v


class ClientSurface:
    """What the dashboard draws on, for one browser: that client's GUI, scene and camera.

    It offers the part of ``viser.ViserServer`` the panels use (``gui``, ``scene``,
    ``atomic``, ``get_clients``, ``initial_camera``, ``send_file_download``).
    """

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self.gui = client.gui
        self.scene = client.scene
        self.initial_camera = _Camera(client)

    def atomic(self) -> Any:
        return self.client.atomic()

    def flush(self) -> None:
        self.client.flush()

    def get_clients(self) -> dict[int, viser.ClientHandle]:
        return {self.client.client_id: self.client}

    def send_file_download(self, filename: str, content: bytes, **kw: Any) -> None:
        self.client.send_file_download(filename, content, **kw)


@dataclass
class _Browser:
    """One connected browser: its join panel, or its seat and dashboard."""

    client: viser.ClientHandle
    join: list[Any]
    seat: Seat | None = None
    dashboard: Any = None
    header: Any = None


class ClassroomPage:
    """The classroom's viser page: join panel, a dashboard per student, the instructor view.

    Args:
        server: The viser server (the caller starts and stops it).
        classroom: The seats.
        api_url: The REST API's base URL (the page's link to its docs), or None.
        store: The user presets folder (shared by the class).
        dashboard_kw: Passed to each :class:`ui.dashboard.Dashboard` (refresh rates).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        classroom: Classroom,
        *,
        api_url: str | None = None,
        store: UserPresets | None = None,
        dashboard_kw: dict[str, Any] | None = None,
    ) -> None:
        self.server = server
        self.classroom = classroom
        self._api_url = api_url
        self._store = store
        self._kw = {"scene_hz": 10.0, "plot_hz": 2.0, "metrics_hz": 1.0, **(dashboard_kw or {})}
        self._lock = threading.Lock()
        self.browsers: dict[int, _Browser] = {}
        self.instructors: dict[int, Any] = {}
        server.gui.configure_theme(control_width="large")
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    # -- connect / disconnect --------------------------------------------------------

    def _connect(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        items = [gui.add_html(_QUERY_TO_STORAGE_HTML)]
        b = _Browser(client, items)
        with self._lock:
            self.browsers[client.client_id] = b
        ticket, token = self._stored(client)
        if token and self.classroom.is_instructor(token):
            self._open_instructor(b)
            return
        if ticket:
            try:
                self._open_seat(b, self.classroom.seat_by_ticket(ticket))
                return
            except SeatNotFound:
                client.local_storage.remove_item(TICKET_KEY)
        self._show_join(b)

    def _stored(self, client: viser.ClientHandle) -> tuple[str | None, str | None]:
        """The ticket and instructor token kept in this browser (the page's query copied first, if any)."""
        deadline = time.monotonic() + 10.0  # a loaded machine renders slowly; a page without it waits this long
        while time.monotonic() < deadline:  # the script runs when the browser renders it: wait for its mark
            try:
                if client.local_storage.get_item(_QUERY_READ_KEY, timeout=2.0) == "1":
                    client.local_storage.remove_item(_QUERY_READ_KEY)
                    break
            except TimeoutError:  # a loaded browser: ask again until the deadline
                continue
            except RuntimeError:  # gone, or no localStorage
                return None, None
            time.sleep(0.05)
        out: list[str | None] = []
        for key in (TICKET_KEY, INSTRUCTOR_KEY):
            try:
                out.append(client.local_storage.get_item(key, timeout=5.0))
            except (RuntimeError, TimeoutError):
                out.append(None)
        return out[0], out[1]

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            b = self.browsers.pop(client.client_id, None)
            view = self.instructors.pop(client.client_id, None)
        if view is not None:
            view.stop()
        if b is None:
            return
        if b.dashboard is not None:
            b.dashboard.stop()
        if b.seat is not None:
            self.classroom.disconnected(b.seat)

    # -- the join panel --------------------------------------------------------------

    def _show_join(self, b: _Browser) -> None:
        gui = b.client.gui
        folder = gui.add_folder("PETC classroom")
        with folder:
            intro = gui.add_markdown(
                "Each student gets a **private** simulated arm: your settings and runs are yours alone. "
                "Start a session, or return to yours with its ticket."
            )
            start = gui.add_button("Start my session")
            ticket = gui.add_text("ticket", "", hint="Your session's ticket, e.g. K7MQ2X-ABCD2345 (shown on its page)")
            back = gui.add_button("Return to my session")
            token = gui.add_text("instructor token", "", hint="The token petc serve --classroom printed")
            teach = gui.add_button("Open the instructor view")
        b.join += [folder]

        @start.on_click
        def _(ev: viser.GuiEvent) -> None:
            try:
                seat = self.classroom.join()
            except ClassroomFull as e:
                b.client.add_notification("The classroom is full", str(e), color="red", auto_close_seconds=15.0)
                intro.content = f"**The classroom is full.** {e}"
                return
            self._open_seat(b, seat)

        @back.on_click
        def _(ev: viser.GuiEvent) -> None:
            try:
                seat = self.classroom.seat_by_ticket(ticket.value)
            except SeatNotFound as e:
                b.client.add_notification("No such session", str(e), color="red", auto_close_seconds=10.0)
                return
            self._open_seat(b, seat)

        @teach.on_click
        def _(ev: viser.GuiEvent) -> None:
            if not self.classroom.is_instructor(token.value.strip()):
                b.client.add_notification("Refused", "that is not the instructor's token", color="red")
                return
            b.client.local_storage.set_item(INSTRUCTOR_KEY, token.value.strip())
            self._open_instructor(b)

    def _clear_join(self, b: _Browser) -> None:
        for h in b.join[1:]:  # the query script stays: it does nothing more
            h.remove()
        b.join = b.join[:1]

    # -- a student's dashboard ---------------------------------------------------------

    def _open_seat(self, b: _Browser, seat: Seat) -> None:
        from ui.dashboard import Dashboard

        self._clear_join(b)
        b.seat = seat
        self.classroom.connected(seat)
        b.client.local_storage.set_item(TICKET_KEY, seat.ticket)
        b.header = b.client.gui.add_markdown(
            f"**Session {seat.code}** · ticket `{seat.ticket}` (this browser keeps it; elsewhere, type it to return)  \n"
            f'<span style="font-size: 0.8em; opacity: 0.75">REST: /api/sessions/{seat.code}/... with '
            f"Authorization: Bearer {seat.token}</span>",
            order=-1e9,
        )
        b.dashboard = Dashboard(
            ClientSurface(b.client),  # type: ignore[arg-type] (the part of ViserServer the panels use)
            seat.session,
            api_url=self._api_url,
            store=self._store,
            **self._kw,
        )
        b.dashboard.start()
        seat.session.resume()  # paused while nobody looked

    # -- the instructor ------------------------------------------------------------------

    def _open_instructor(self, b: _Browser) -> None:
        from ui.instructor import InstructorView

        self._clear_join(b)
        view = InstructorView(b.client, self.classroom)
        with self._lock:
            self.instructors[b.client.client_id] = view
        view.start()

    # -- lifecycle -----------------------------------------------------------------------

    def stop(self) -> None:
        """Stop every dashboard's refresh (the seats are the classroom's to free)."""
        with self._lock:
            browsers, views = list(self.browsers.values()), list(self.instructors.values())
        for b in browsers:
            if b.dashboard is not None:
                b.dashboard.stop()
        for v in views:
            v.stop()
