"""The instructor's view of a classroom (``petc serve --classroom``), in the instructor's browser only.

- a live table of every seat (code, preset, sim time, transmission, max
  steady-state RMSE, breaches, violations, browsers, last change), refreshed
  every second;
- broadcast: a shipped preset, or one setting ``key.path=value`` (as ``--set``),
  to every seat, past the locks;
- locks: the fields students cannot change (dotted paths, comma separated;
  empty unlocks), shown on their controls as locked;
- follow: one seat's dashboard, read-only (:class:`ReadOnlySession`), to put it
  on the projector;
- pause, resume, reset or end every seat.

Threading: the table refresh runs in its own daemon thread; the buttons in
viser's thread pool.
"""

from __future__ import annotations

import threading
from typing import Any

import viser

from server.live.classroom import Classroom, SeatNotFound
from server.live.session import LiveSession
from server.schema import PresetError, list_presets, load_preset
from server.schema.overrides import apply_overrides
from ui.panels._format import fmt

__all__ = ["InstructorView", "ReadOnlySession", "table_markdown"]

_REFRESH_S = 1.0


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


class InstructorView:
    """The instructor's panel in one browser.

    Args:
        client: The instructor's browser.
        classroom: The seats.
    """

    def __init__(self, client: viser.ClientHandle, classroom: Classroom) -> None:
        self.client = client
        self.classroom = classroom
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._follow: Any = None  # the followed seat's read-only dashboard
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
            self.follow_dd = gui.add_dropdown("follow", ["(none)"], hint="One session's dashboard, read-only")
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
            self._follow_seat(self.follow_dd.value)

    def _follow_seat(self, code: str) -> None:
        from ui.classroom import ClientSurface
        from ui.dashboard import Dashboard

        if self._follow is not None:
            self._follow.teardown()
            self._follow = None
        if code == "(none)":
            return
        try:
            seat = self.classroom.seat(code)
        except SeatNotFound as e:
            self._say(str(e))
            return
        ro = ReadOnlySession(seat.session, seat.code)
        self._follow = Dashboard(ClientSurface(self.client), ro, scene_hz=10.0, plot_hz=2.0, metrics_hz=1.0)  # type: ignore[arg-type]
        self._follow.start()

    # -- refresh ---------------------------------------------------------------------

    def refresh(self) -> None:
        rows = self.classroom.table()
        md = table_markdown(rows)
        if md != self.table_md.content:
            self.table_md.content = md
        codes = ("(none)", *[r["code"] for r in rows])
        if tuple(self.follow_dd.options) != codes:
            keep = self.follow_dd.value if self.follow_dd.value in codes else "(none)"
            self.follow_dd.options = codes
            self.follow_dd.value = keep

    def start(self) -> None:
        def loop() -> None:
            while not self._stop.wait(_REFRESH_S):
                try:
                    self.refresh()
                except Exception:  # a client that just left; the disconnect stops this thread
                    if self._stop.is_set():
                        return

        self._thread = threading.Thread(target=loop, name="petc-instructor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._follow is not None:
            self._follow.stop()


def _results(what: str, results: dict[str, str | None]) -> str:
    refused = {k: v for k, v in results.items() if v is not None}
    text = f"Sent **{what}** to {len(results) - len(refused)} of {len(results)} sessions."
    if refused:
        text += "  \n" + "  \n".join(f"{k}: {v}" for k, v in refused.items())
    return text
