"""What every panel of the dashboard is and shares.

A :class:`Panel` is one part of the page (the Run folder, the setting
controls, the presets, a tab of the side panel, the 3D scene). The
:class:`~ui.dashboard.Dashboard` builds each with :meth:`Panel.setup`, then
calls, once per refresh frame:

1. :meth:`Panel.sync` when the session's settings version changed (under the
   commit lock, with GUI writes quiet: they do not patch back);
2. :meth:`Panel.frame`, cheap bookkeeping that runs even while no browser
   looks (typed numbers due for commit, the event pulse, a new run);
3. :meth:`Panel.update` every :attr:`Panel.period_s` while a browser looks:
   the drawing.

:meth:`Panel.teardown` removes every GUI element the panel added; a panel
can be built, updated and torn down without the others.

:class:`PanelContext` is what the panels share: the viser server, the
session, the commit lock and the quiet guard, the error line and the
notifications, and the theory figures (published by the Theory tab, read
by the status line and the note under h).
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Protocol, TypeVar

import viser

from server.engine.health import Health
from server.live.session import LiveSession, Snapshot

__all__ = ["Panel", "PanelContext", "Removable", "same"]

_REL_TOL = 1e-12
_LOG_FIRST, _LOG_EVERY = 5, 300
"""A failure that repeats every frame is logged its first 5 times, then every 300th time."""


def same(a: Any, b: Any) -> bool:
    """Equal, or two floats within a relative 1e-12 (a value that went through JSON and back)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or abs(a - b) <= _REL_TOL * max(abs(a), abs(b))
    return a == b


class Removable(Protocol):
    """A GUI handle (a folder, a tab, a markdown, ...): removing it removes what it contains."""

    def remove(self) -> None: ...


_H = TypeVar("_H", bound=Removable)


class PanelContext:
    """What the panels of one page share.

    Args:
        server: The viser server the page is in.
        session: The live run the page shows and drives.
        log: Where failures are logged (rate-limited, :meth:`failed`).

    Attributes:
        lock: Serialises commits (control callbacks run in viser's thread
            pool) and the GUI sync of the refresh thread.
        error_md: The error line (the Run panel places it at the top), or None.
        theory: The latest theory figures of this run (``LiveTheory``'s
            dict), or None (no source, or not applicable).
        status_hz: [Hz] How often the status line and the verdict (the Run folder's, the label above the
            arm) are redrawn (the classroom's pages: less often than a single user's).
    """

    def __init__(self, server: viser.ViserServer, session: LiveSession, *, log: logging.Logger) -> None:
        self.server = server
        self.session = session
        self.lock = threading.RLock()
        self.error_md: viser.GuiMarkdownHandle | None = None
        self.theory: dict[str, Any] | None = None
        self.status_hz = 5.0
        self._health: tuple[Snapshot, Health] | None = None  # the verdict read for the frame of that snapshot
        self._log = log
        self._guard = threading.local()  # set while the dashboard itself writes GUI values
        self._failures: collections.Counter[str] = collections.Counter()  # per part of the frame

    # -- the quiet guard --------------------------------------------------------

    @contextmanager
    def quiet(self) -> Iterator[None]:
        """GUI writes inside do not patch back (their on_update runs in this thread, synchronously)."""
        prev = getattr(self._guard, "on", False)
        self._guard.on = True
        try:
            yield
        finally:
            self._guard.on = prev

    def is_quiet(self) -> bool:
        return getattr(self._guard, "on", False)

    def health(self, snap: Snapshot) -> Health:
        """The session's health verdict, read once for the panels of the frame that drew ``snap``.

        The Run folder's verdict and the label above the arm show the same one: a read is an incremental
        scan of the record's new rows, the larger part of a status update.
        """
        c = self._health
        if c is None or c[0] is not snap:
            c = self._health = (snap, self.session.health())
        return c[1]

    def health_read_for(self, snap: Snapshot) -> bool:
        """Whether :meth:`health` was read for ``snap`` (this frame's: the Run folder's status update)."""
        c = self._health
        return c is not None and c[0] is snap

    # -- feedback ---------------------------------------------------------------

    def refuse(self, e: Exception, client: viser.ClientHandle | None) -> None:
        """Show why a change was refused: the error line (until the next accepted change) and a notification."""
        lines = str(e).splitlines()
        # A multi-line PresetError is a header ("<source>: invalid preset (k problems):") and one line per problem.
        shown = lines[1:] if len(lines) > 1 else lines
        bullets = "\n".join(f"- `{p}`" for p in shown)
        if self.error_md is not None:
            self.error_md.content = f"**Refused** (nothing changed; the loop runs on):\n\n{bullets}"
            self.error_md.visible = True
        self.notify("Refused", "\n".join(shown), client, color="red")

    def clear_error(self) -> None:
        if self.error_md is not None and self.error_md.visible:
            self.error_md.visible = False

    @property
    def error_text(self) -> str:
        """The error line's text ("" when hidden)."""
        md = self.error_md
        return md.content if md is not None and md.visible else ""

    def notify(self, title: str, body: str, client: viser.ClientHandle | None, *, color: str = "blue") -> None:
        """A notification to ``client``, or to every connected browser."""
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=8.0, color=color)
            except Exception:  # a client that just left
                self._log.warning("notification to a client failed", exc_info=True)

    def call(self, fn: Callable[[], Any], client: viser.ClientHandle | None) -> None:
        """``fn()``; a ``ValueError`` (a refused command) is shown, not raised."""
        try:
            fn()
        except ValueError as e:
            self.refuse(e, client)

    def send(self, filename: str, data: bytes, client: viser.ClientHandle | None) -> None:
        """A file download to ``client``, or to every connected browser."""
        if client is not None:
            client.send_file_download(filename, data, save_immediately=True)
        else:
            self.server.send_file_download(filename, data, save_immediately=True)

    def failed(self, what: str) -> None:
        """Log the exception being handled, rate-limited per ``what`` (it may repeat every frame)."""
        self._failures[what] += 1
        k = self._failures[what]
        if k <= _LOG_FIRST or k % _LOG_EVERY == 0:
            self._log.exception("%s failed (%d so far)", what, k)


class Panel:
    """One part of the page, with setup / sync / frame / update / teardown.

    Subclasses add their GUI elements in :meth:`setup` and register the
    outermost ones with :meth:`_keep`, so that :meth:`teardown` removes them.

    Attributes:
        name: Names the panel in failure logs (``"<name> update failed"``).
        period_s: [s] Between two :meth:`update` calls (0: every frame).
    """

    name = "panel"
    period_s = 0.0

    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        self._handles: list[Removable] = []

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        """Add the panel's GUI elements (in ``gui``'s current container) for the run in ``snap``."""

    def sync(self, snap: Snapshot) -> None:
        """Show the configured settings of ``snap`` (the version changed; lock held, quiet)."""

    def frame(self, snap: Snapshot) -> None:
        """Every refresh frame, even while no browser looks: keep it cheap."""

    def update(self, snap: Snapshot) -> None:
        """Draw ``snap`` (every :attr:`period_s`, while a browser looks)."""

    def teardown(self) -> None:
        """Remove every GUI element the panel added (idempotent)."""
        handles, self._handles = self._handles, []
        for h in reversed(handles):
            h.remove()

    def _keep(self, handle: _H) -> _H:
        """Register ``handle`` for :meth:`teardown`; returns it."""
        self._handles.append(handle)
        return handle
