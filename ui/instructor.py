"""The instructor's view of a classroom (``petc serve --classroom``), in the instructor's browser only.

- a live table of every seat (code, preset, sim time, transmission, max
  steady-state RMSE, breaches, violations, browsers, last change), refreshed
  every second;
- broadcast: a shipped preset, or one setting ``key.path=value`` (as ``--set``),
  to every seat, past the locks;
- locks: the fields students cannot change (dotted paths, comma separated;
  empty unlocks), shown on their controls as locked;
- follow: one seat drawn on the instructor's own page, read-only
  (:class:`FollowView`), to put it on the projector: its arm in the scene (the
  students' :class:`~ui.panels.scene.ScenePanel`, over ``ui._scene.ArmScene``),
  its key numbers under the follow box, and its charts in a "Plots" tab beside
  the table;
- pause, resume, reset or end every seat.

Threading: the classroom's shared refresh thread (``ui.classroom.SharedRefresh``)
draws the view as it draws the students' pages (:meth:`InstructorView.refresh_frame`):
the table every second, a followed seat at the students' scene rate. The
view has no thread of its own, and following builds no second dashboard. The
buttons run in viser's thread pool; the follow box only asks, and the next
frame switches (only the refresh thread touches the followed seat's scene and
charts).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import viser

from server.live.classroom import Classroom, Seat, SeatNotFound
from server.live.session import LiveSession
from server.schema import PresetError, list_presets, load_preset
from server.schema.overrides import apply_overrides
from ui.panels._format import fmt
from ui.panels.base import PanelContext
from ui.panels.plots import PlotsPanel
from ui.panels.scene import ScenePanel

__all__ = ["FollowView", "InstructorView", "ReadOnlySession", "follow_markdown", "table_markdown"]

log = logging.getLogger(__name__)

_REFRESH_S = 1.0  # [s] between two refreshes of the table (and of a followed seat's numbers)
_FOLLOW_FRAME_S = 0.1  # [s] between two frames of a followed seat's scene (the students' pages: 10 Hz)
_FOLLOW_PLOTS_S = 0.5  # [s] ... of its charts (the students' pages: 2 Hz)
_NONE = "(none)"
_FOLLOW_CAMERA = ((1.8, -1.2, 1.15), (0.4, 0.42, 0.5))
"""[m] The followed arm's camera (position, look-at): a little farther and more to the right than a student's, so the
arm stands between the instructor's wide table and the control panel."""


def table_markdown(rows: list[dict[str, Any]]) -> str:
    """The seats as a Markdown table (the instructor's view)."""
    if not rows:
        return "*No student has joined yet.*"
    head = "| code | preset | t [s] | state | rate | transmission | max RMSE q [deg] | breaches | violations | browsers | last change |"
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        change = r["last_change"]["what"] if r.get("last_change") else "–"
        lines.append(
            f"| {r['code']} | {r['preset']} | {r['t']:.2f} | {r['state']} | {_rate(r)} | {fmt(r['transmission_pct'], '%', 4)} | "
            f"{fmt(r['max_rmse_q_deg'], '', 3)} | {r['breaches']} | {r['violations']} | {r['clients']} | {change} |"
        )
    return "\n".join(lines)


def _rate(row: dict[str, Any]) -> str:
    """The table's rate: the achieved real-time factor of a running seat, marked when the shared budget slows it."""
    if row["state"] != "running" or row.get("rtf") is None:
        return "–"
    return f"{row['rtf']:.2f}x" + (" (slowed)" if row.get("rate", 1.0) < 0.98 else "")


def follow_markdown(row: dict[str, Any]) -> str:
    """The followed seat's key numbers (a row of :meth:`Classroom.table`), one line under the follow box."""
    return (
        f"**Following {row['code']}** (read-only) · {row['preset']} · t = {row['t']:.1f} s · {row['state']}  \n"
        f"transmission {fmt(row['transmission_pct'], '%', 4)} · max RMSE q {fmt(row['max_rmse_q_deg'], ' deg', 3)} · "
        f"breaches {row['breaches']} · violations {row['violations']}"
    )


class ReadOnlySession:
    """A seat's session, readable only: every change is refused (the instructor follows, the student drives)."""

    _CHANGES = frozenset(
        {"patch", "load", "reset", "pause", "resume", "step", "kick", "set_speed", "set_loop_runs", "pin", "unpin"}
    )

    def __init__(self, session: LiveSession, code: str) -> None:
        self._session = session
        self._code = code

    def __getattr__(self, name: str) -> Any:
        if name in self._CHANGES:

            def refused(*args: Any, **kwargs: Any) -> Any:
                raise ValueError(f"following {self._code} read-only: the student drives this session")

            return refused
        return getattr(self._session, name)


class FollowView:
    """One seat drawn read-only on the instructor's page: its arm, its charts (and, written by the view, its numbers).

    The students' panels, over a :class:`ReadOnlySession`: the scene's
    :class:`~ui.panels.scene.ScenePanel` (the arm, its ghost, rings, event
    marker and verdict label, through ``ui._scene.ArmScene``) and the
    :class:`~ui.panels.plots.PlotsPanel` as a "Plots" tab of ``side``. No
    dashboard: no controls, presets or runs, and no thread; :meth:`draw` is
    called by the instructor view's frame.

    Args:
        client: The instructor's browser.
        seat: The seat followed.
        side: The instructor's side panel (the Plots tab goes in it).
    """

    def __init__(self, client: viser.ClientHandle, seat: Seat, side: viser.PanelHandle) -> None:
        from ui.classroom import ClientSurface  # (ui.classroom imports this module)

        self.seat = seat
        self._surface = ClientSurface(client)
        self.ctx = PanelContext(self._surface, ReadOnlySession(seat.session, seat.code), log=log)  # type: ignore[arg-type]
        snap = seat.session.snapshot()
        self.scene = ScenePanel(self.ctx)
        self.plots = PlotsPanel(self.ctx, side, max_points=150, period_s=_FOLLOW_PLOTS_S)
        self.scene.setup(client.gui, snap)
        self._surface.initial_camera.position, self._surface.initial_camera.look_at = _FOLLOW_CAMERA
        self.plots.setup(client.gui, snap)
        self._plots_due = 0.0
        self.frames = 0

    def draw(self) -> None:
        """One frame: a new run picked up, the scene drawn, the charts when due (never raises)."""
        try:
            snap = self.seat.session.snapshot()
            self.scene.frame(snap)
            self.plots.frame(snap)
            now = time.perf_counter()
            with self._surface.atomic():
                self.scene.update(snap)
                if now >= self._plots_due:
                    self._plots_due = now + self.plots.period_s
                    self.plots.update(snap)
            self.frames += 1
        except Exception:
            self.ctx.failed(f"following {self.seat.code}")

    def teardown(self) -> None:
        """Remove the arm and the Plots tab from the instructor's page."""
        self.plots.teardown()
        self.scene.teardown()


class InstructorView:
    """The instructor's panel in one browser, drawn by the classroom's shared refresh (:meth:`refresh_frame`).

    Args:
        client: The instructor's browser.
        classroom: The seats.

    Attributes:
        follow: The seat followed now, or None.
    """

    def __init__(self, client: viser.ClientHandle, classroom: Classroom) -> None:
        self.client = client
        self.classroom = classroom
        self.follow: FollowView | None = None
        self._follow_lock = threading.Lock()  # the box's wish, and the frame that grants it
        self._follow_wanted = _NONE
        self._stopped = False
        self._table_due = 0.0
        gui = client.gui
        self.side = gui.add_panel()  # the table, wide, docked left beside the scene
        with self.side.add_tab("Sessions"):
            self.table_md = gui.add_markdown("")
        self.side.dock_left()
        self.side.set_width(760)
        self.folder = gui.add_folder("Instructor")
        with self.folder:
            self.preset_dd = gui.add_dropdown("preset", [n for n, _ in list_presets()], initial_value=classroom.preset.name)
            self.send_preset = gui.add_button("Broadcast the preset", hint="Load it in every session (and reset)")
            self.setting = gui.add_text("setting", "trigger.alpha=0.01", hint="key.path=value, as petc simulate --set")
            self.send_setting = gui.add_button("Broadcast the setting", hint="Every session, past the locks")
            self.locks = gui.add_text("locked fields", ", ".join(sorted(classroom.locks)), hint="e.g. controller, trigger.h")
            self.apply_locks = gui.add_button("Apply the locks", hint="Students cannot change these; empty unlocks")
            self.follow_dd = gui.add_dropdown(
                "follow", [_NONE], hint="Draw one session here, read-only: its arm, numbers and plots (tab Plots)"
            )
            self.follow_md = gui.add_markdown("")
            self.pause_all = gui.add_button("Pause all")
            self.resume_all = gui.add_button("Resume all")
            self.reset_all = gui.add_button("Reset all")
            self.end_all = gui.add_button("End all sessions", color="red")
            self.result_md = gui.add_markdown("")
        self._wire()
        self.refresh()

    # -- actions ---------------------------------------------------------------------

    def _say(self, text: str) -> None:
        self.result_md.content = text

    def _wire(self) -> None:
        c = self.classroom

        @self.send_preset.on_click
        def _(ev: viser.GuiEvent) -> None:
            res = c.broadcast(preset=load_preset(self.preset_dd.value))
            self._say(_results("preset " + self.preset_dd.value, res))

        @self.send_setting.on_click
        def _(ev: viser.GuiEvent) -> None:
            try:
                body = apply_overrides({}, [self.setting.value])
            except PresetError as e:
                self._say(f"**Refused:** {e}")
                return
            self._say(_results(self.setting.value, c.broadcast(body=body)))

        @self.apply_locks.on_click
        def _(ev: viser.GuiEvent) -> None:
            paths = [p.strip() for p in self.locks.value.split(",") if p.strip()]
            try:
                c.set_locks(paths)
            except PresetError as e:
                self._say(f"**Refused:** {e}")
                return
            self._say("Locked: " + (", ".join(sorted(c.locks)) or "nothing"))

        self.pause_all.on_click(lambda ev: c.pause_all())
        self.resume_all.on_click(lambda ev: c.resume_all())
        self.reset_all.on_click(lambda ev: c.reset_all())
        self.end_all.on_click(lambda ev: (c.end_all(), self._say("Every session has ended.")))

        @self.follow_dd.on_update
        def _(ev: viser.GuiEvent) -> None:
            with self._follow_lock:  # the next frame follows it (the scene is the refresh thread's to touch)
                self._follow_wanted = self.follow_dd.value

    # -- refresh ---------------------------------------------------------------------

    @property
    def frame_period_s(self) -> float:
        """[s] Between two frames: a followed seat's scene rate, else the table's."""
        return _FOLLOW_FRAME_S if self.follow is not None or self._follow_wanted != _NONE else _REFRESH_S

    def refresh_frame(self) -> float:
        """One frame of the shared refresh: the follow box's wish granted, the table when due, the followed seat
        drawn; returns its wall time [s]."""
        t0 = time.perf_counter()
        if self._stopped:
            return 0.0
        self._switch_follow()
        if t0 >= self._table_due:
            self._table_due = t0 + _REFRESH_S
            try:
                self.refresh()
            except Exception:  # a client that just left: its disconnect takes the view off the refresh
                log.debug("instructor table refresh failed", exc_info=True)
        if self.follow is not None:
            self.follow.draw()
        return time.perf_counter() - t0

    def refresh(self) -> None:
        """The table, the follow box's choices (a seat that ended leaves them: the box goes back to none, and the next
        frame lets it go), and the followed seat's numbers."""
        rows = self.classroom.table()
        md = table_markdown(rows)
        if md != self.table_md.content:
            self.table_md.content = md
        codes = (_NONE, *[r["code"] for r in rows])
        if tuple(self.follow_dd.options) != codes:
            keep = self.follow_dd.value if self.follow_dd.value in codes else _NONE
            self.follow_dd.options = codes
            self.follow_dd.value = keep
        row = next((r for r in rows if self.follow is not None and r["code"] == self.follow.seat.code), None)
        text = follow_markdown(row) if row is not None else ""
        if text != self.follow_md.content:
            self.follow_md.content = text

    def _switch_follow(self) -> None:
        """Follow the seat the box asks for, if it is not the one followed (the refresh thread only)."""
        with self._follow_lock:
            wanted = self._follow_wanted
        current = self.follow.seat.code if self.follow is not None else _NONE
        if wanted == current:
            return
        old, self.follow = self.follow, None
        if old is not None:
            old.teardown()
            self.follow_md.content = ""
        if wanted == _NONE:
            return
        try:
            seat = self.classroom.seat(wanted)
        except SeatNotFound as e:
            with self._follow_lock:
                self._follow_wanted = _NONE
            self._say(str(e))
            return
        try:
            self.follow = FollowView(self.client, seat, self.side)
        except Exception as e:  # said once, not retried every frame
            log.exception("following %s failed", seat.code)
            with self._follow_lock:
                self._follow_wanted = _NONE
            self._say(f"**Could not follow {seat.code}:** {type(e).__name__}: {e}")
            return
        self._table_due = 0.0  # its numbers at once

    def stop(self) -> None:
        """Draw nothing more (the browser has gone, or the server stops)."""
        self._stopped = True


def _results(what: str, results: dict[str, str | None]) -> str:
    refused = {k: v for k, v in results.items() if v is not None}
    text = f"Sent **{what}** to {len(results) - len(refused)} of {len(results)} sessions."
    if refused:
        text += "  \n" + "  \n".join(f"{k}: {v}" for k, v in refused.items())
    return text
