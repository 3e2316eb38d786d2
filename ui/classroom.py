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
and pauses, resets or ends them all. A seat that ends (the instructor ended
it, or all) is taken off every browser that shows it: the page says so and
shows the join panel again (:meth:`Classroom.on_seat_end`).

Per browser, the dashboard draws through a :class:`ClientSurface`: the
``gui``, ``scene``, ``atomic`` and ``camera`` of that client in place of the
server's, so the panels are the single-user page's, unchanged.

Threading: viser runs the connect and disconnect callbacks in its thread
pool. One refresh thread (:class:`SharedRefresh`) draws every student's
dashboard and the instructor's view in turn, rather than a thread per page:
thirty refresh threads contend for the GIL with the seats' loops, and one
thread bounds the pages' share of the machine to one core, whatever the class
size. A browser's seat and dashboard are swapped under the page's lock: a seat
that ends, the browser leaving and the dashboard being built may overlap.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from server.live.classroom import Classroom, ClassroomFull, Seat, SeatNotFound
from server.live.session import LiveSession
from server.schema.store import UserPresets

__all__ = ["ClassroomPage", "ClientSurface", "SharedRefresh", "PAGE_CORES", "TICKET_KEY", "INSTRUCTOR_KEY"]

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


PAGE_CORES = 0.6
"""The share of a core the students' pages may take together (:class:`SharedRefresh`)."""


class SharedRefresh:
    """One thread that runs the refresh frames of many dashboards (:meth:`Dashboard.refresh_frame`; anything with a
    ``frame_period_s`` and a ``refresh_frame()``, as the instructor's view).

    Each dashboard is drawn once per its :attr:`~ui.dashboard.Dashboard.frame_period_s`
    times :attr:`stretch`. One thread, from measurement: with 30 seats, two threads
    drew each page 3x less often (their frames wait for each other's GIL
    hand-overs). The frames' CPU time is measured; when they would take more than
    ``budget_cores`` (many students on a small machine), every page's frame
    period is stretched alike, so the simulation loops keep real time and
    every page still moves (``docs/classroom.md``).

    Args:
        budget_cores: The share of a core the frames may take.
        max_stretch: The most the periods are stretched.
    """

    _WINDOW_S = 2.0  # [s] of frames the load is measured over

    def __init__(self, *, budget_cores: float = PAGE_CORES, max_stretch: float = 20.0) -> None:
        self.budget_cores = float(budget_cores)
        self.max_stretch = float(max_stretch)
        self.stretch = 1.0
        self._cond = threading.Condition()
        self._due: dict[Any, float] = {}  # dashboard -> perf_counter() of its next frame
        self._busy: Any = None  # the dashboard whose frame runs now
        self._cpu: collections.deque[tuple[float, float]] = collections.deque()  # (end of a frame, its CPU time)
        self._cpu_sum = 0.0
        self._adjusted = 0.0
        self._stop = False
        self._thread: threading.Thread | None = None

    def add(self, dashboard: Any) -> None:
        """Draw ``dashboard`` from now on (starts the thread at the first)."""
        with self._cond:
            self._due[dashboard] = time.perf_counter()
            if self._thread is None:
                self._stop = False
                self._thread = threading.Thread(target=self._loop, name="petc-classroom-refresh", daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def remove(self, dashboard: Any) -> None:
        """Stop drawing ``dashboard`` (a frame of it in progress ends first)."""
        with self._cond:
            self._due.pop(dashboard, None)
            self._cond.wait_for(lambda: self._busy is not dashboard, timeout=5.0)

    def __len__(self) -> int:
        with self._cond:
            return len(self._due)

    @property
    def load_cores(self) -> float:
        """The frames' CPU time over the last seconds, in cores."""
        with self._cond:
            return self._cpu_sum / self._WINDOW_S

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread (the dashboards stay as they are)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
            t, self._thread = self._thread, None
        if t is not None:
            t.join(timeout)

    def _account(self, now: float, cpu_s: float) -> None:
        """Add one frame's CPU time; every half second, move :attr:`stretch` towards the budget (lock held)."""
        self._cpu.append((now, cpu_s))
        self._cpu_sum += cpu_s
        while self._cpu and self._cpu[0][0] < now - self._WINDOW_S:
            self._cpu_sum -= self._cpu.popleft()[1]
        if now - self._adjusted < 0.5:
            return
        self._adjusted = now
        want = self.stretch * (self._cpu_sum / self._WINDOW_S) / self.budget_cores  # meets the budget
        self.stretch = min(self.max_stretch, max(1.0, 0.7 * self.stretch + 0.3 * want))

    def _next(self) -> tuple[Any, float] | None:
        """The dashboard due first, marked busy; None when stopping (lock held; waits)."""
        while not self._stop:
            now = time.perf_counter()
            if self._due:
                d, t_due = min(self._due.items(), key=lambda kv: kv[1])
                if t_due <= now:
                    self._busy = d
                    return d, t_due
                self._cond.wait(min(t_due - now, 1.0))
            else:
                self._cond.wait(1.0)
        return None

    def _loop(self) -> None:
        while True:
            with self._cond:
                job = self._next()
            if job is None:
                return
            d, t_due = job
            c0 = time.thread_time()
            try:
                d.refresh_frame()
            except Exception:  # a dashboard's frame does not raise; if one did, the others go on
                log.exception("classroom refresh: a frame failed")
            finally:
                cpu = time.thread_time() - c0
                with self._cond:
                    now = time.perf_counter()
                    self._busy = None
                    self._account(now, cpu)
                    if d in self._due:
                        self._due[d] = max(t_due + d.frame_period_s * self.stretch, now)
                    self._cond.notify_all()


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
        rrd: Builds a session's run as ``.rrd`` bytes (each student's "Download .rrd"), or None.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        classroom: Classroom,
        *,
        api_url: str | None = None,
        store: UserPresets | None = None,
        dashboard_kw: dict[str, Any] | None = None,
        rrd: Callable[[LiveSession], bytes] | None = None,
    ) -> None:
        self.server = server
        self.classroom = classroom
        self._api_url = api_url
        self._store = store
        self._rrd = rrd
        # The status line and the verdict at 2 Hz (5 for a single user): 30 pages' frames share a core's part.
        self._kw = {
            "scene_hz": 10.0,
            "plot_hz": 2.0,
            "metrics_hz": 1.0,
            "status_hz": 2.0,
            "max_points": 150,
            **(dashboard_kw or {}),
        }
        self._lock = threading.Lock()
        self.refresh = SharedRefresh()
        self.browsers: dict[int, _Browser] = {}
        self.instructors: dict[int, Any] = {}
        self._stopped = False
        server.gui.configure_theme(control_width="large")
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        classroom.on_seat_end(self._seat_ended)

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
            seat, dashboard = (b.seat, b.dashboard) if b is not None else (None, None)
            if b is not None:
                b.seat = b.dashboard = None
        if view is not None:
            self.refresh.remove(view)
            view.stop()
        if dashboard is not None:
            self.refresh.remove(dashboard)
            dashboard.stop()
        if seat is not None:
            self.classroom.disconnected(seat)

    # -- the join panel --------------------------------------------------------------

    def _show_join(self, b: _Browser, ended: Seat | None = None) -> None:
        """The join panel; after ``ended`` (the seat this browser showed), saying that and why it ended."""
        gui = b.client.gui
        folder = gui.add_folder("PETC classroom")
        with folder:
            intro = gui.add_markdown(
                (f"**Session {ended.code} has ended**: {ended.ended}. Start a new session to go on.  \n" if ended else "")
                + "Each student gets a **private** simulated arm: your settings and runs are yours alone. "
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
        """Show ``seat`` in ``b``; its run resumes if only the browser's leaving paused it (``Classroom.connected``)."""
        from ui.dashboard import Dashboard

        self._clear_join(b)
        # A browser that left before its seat was opened (its join or its ticket arrived as it went) gets no
        # page: one built for it would be drawn by the shared refresh for ever, and keep its seat counted
        # as looked at. Counted before it is marked: a leave after the mark undoes the count itself.
        with self._lock:
            if self.browsers.get(b.client.client_id) is not b:
                return
        self.classroom.connected(seat)
        with self._lock:
            gone = self.browsers.get(b.client.client_id) is not b
            if not gone:
                b.seat = seat
        if gone:
            self.classroom.disconnected(seat)
            return
        b.client.local_storage.set_item(TICKET_KEY, seat.ticket)
        header = b.client.gui.add_markdown(
            f"**Session {seat.code}** · ticket `{seat.ticket}` (this browser keeps it; elsewhere, type it to return)  \n"
            f'<span style="font-size: 0.8em; opacity: 0.75">REST: /api/sessions/{seat.code}/... with '
            f"Authorization: Bearer {seat.token}</span>",
            order=-1e9,
        )
        dashboard = Dashboard(
            ClientSurface(b.client),  # type: ignore[arg-type] (the part of ViserServer the panels use)
            seat.session,
            api_url=self._api_url,
            store=self._store,
            rrd_bytes=self._seat_rrd(seat),
            **self._kw,
        )
        with self._lock:
            mine = b.seat is seat  # not: the browser left, or the seat ended and the join panel is back
            if mine:
                b.dashboard, b.header = dashboard, header
        if not mine:
            dashboard.teardown()
            header.remove()
            return
        self.refresh.add(dashboard)
        if seat.ended:  # ended while the dashboard was built, before its end could find this browser
            self._close_seat(b, seat)

    def _seat_ended(self, seat: Seat) -> None:
        """``Classroom.on_seat_end``: every browser showing ``seat`` says it ended and shows the join panel."""
        with self._lock:
            showing = [] if self._stopped else [b for b in self.browsers.values() if b.seat is seat]
        for b in showing:
            self._close_seat(b, seat)

    def _close_seat(self, b: _Browser, seat: Seat) -> None:
        """Take ``seat``'s dashboard off ``b``, forget its ticket, and show the join panel saying why it ended."""
        with self._lock:
            if b.seat is not seat:  # done already, or the browser has gone
                return
            dashboard, header = b.dashboard, b.header
            b.seat = b.dashboard = b.header = None
        if dashboard is not None:
            self.refresh.remove(dashboard)  # its frame in progress ends first
            dashboard.teardown()
        if header is not None:
            header.remove()
        try:
            b.client.local_storage.remove_item(TICKET_KEY)
        except RuntimeError:  # the browser has just gone
            return
        self._show_join(b, ended=seat)
        b.client.add_notification(f"Session {seat.code} has ended", seat.ended, color="yellow", auto_close_seconds=20.0)

    def _seat_rrd(self, seat: Seat) -> Callable[[], bytes] | None:
        rrd = self._rrd
        return None if rrd is None else lambda: rrd(seat.session)

    # -- the instructor ------------------------------------------------------------------

    def _open_instructor(self, b: _Browser) -> None:
        from ui.instructor import InstructorView

        self._clear_join(b)
        view = InstructorView(b.client, self.classroom)
        with self._lock:
            self.instructors[b.client.client_id] = view
        self.refresh.add(view)  # drawn by the students' refresh thread: the table, a followed seat

    # -- lifecycle -----------------------------------------------------------------------

    def stop(self) -> None:
        """Stop every dashboard's refresh (the seats are the classroom's to free)."""
        with self._lock:
            self._stopped = True  # the seats the classroom then frees stay drawn as they are: the server stops
            browsers, views = list(self.browsers.values()), list(self.instructors.values())
        self.refresh.stop()
        for b in browsers:
            if b.dashboard is not None:
                b.dashboard.stop()
        for v in views:
            v.stop()
