"""The real arm on the page (``petc serve --robot``): a banner that says plainly what the arm does, and a large Stop.

The Run panel (:mod:`ui.panels.run`) builds these above its folder when the
session drives a real arm (``Snapshot.arm``, :mod:`server.live.session.arm`).
The banner is red while the arm moves (the approach to the start posture or
the law), amber while it is connected and still, and says why a motion
stopped (a guard, a reflex, a lost connection, the Stop button); under it,
the arm's counts of the run (cycles, the command success rate, the worst gap
between two states, torques clipped or rate limited). Stop ends the motion
at the arm's next cycle (``LiveSession.stop_motion``, as ``POST /api/stop``).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping

import viser

from server.live.session import ArmStatus, Snapshot
from server.live.session.arm import APPROACH, CONNECTED, ENDED, MOVING, PREPARING, STOPPED

from .base import PanelContext

__all__ = ["ArmControls", "banner_html", "counts_text", "STOP_LABEL"]

STOP_LABEL = "STOP THE ARM"
"""The Stop button's label."""

_RED, _AMBER, _GREY = "#c92a2a", "#e67700", "#495057"


def counts_text(c: Mapping[str, float]) -> str:
    """The arm's counts of the run, one line ("" before any cycle)."""
    cycles = int(c.get("cycles") or 0)
    if not cycles:
        return ""
    parts = [f"{cycles} cycles"]
    rate = c.get("success_rate")
    if isinstance(rate, (int, float)) and math.isfinite(rate):
        parts.append(f"command success rate {100 * rate:.1f} %")
    gap = c.get("worst_gap_s")
    if isinstance(gap, (int, float)) and gap > 0:
        parts.append(f"worst gap between states {1e3 * gap:.1f} ms")
    limited = int(c.get("clipped") or 0) + int(c.get("rate_limited") or 0)
    parts.append(f"{limited} torques clipped or rate limited")
    return " · ".join(parts)


def banner_html(arm: ArmStatus, t: float = 0.0) -> str:
    """The banner of the arm's state (``t``: the run's time [s] on the arm)."""
    name = html.escape(arm.name)
    if arm.state == APPROACH:
        colour, head, line = _RED, f"⚠ A REAL ARM IS MOVING ({name})", "moving to the start posture, slowly; the law starts there"
    elif arm.state == MOVING:
        colour, head, line = _RED, f"⚠ A REAL ARM IS MOVING ({name})", f"the law drives it: t = {t:.2f} s"
    elif arm.state == STOPPED:
        why = html.escape(arm.reason or "stopped")
        colour, head = _AMBER, f"A real arm is connected ({name}): stopped"
        line = f"<b>reason: {why}</b>. Nothing moves until you press Reset (the arm then moves to the start posture)."
        if arm.robot_mode == "Reflex":
            line += " The robot is in its reflex: clear it at the robot (on an FR3, in Desk) first."
    elif arm.state == PREPARING:
        colour, head = _AMBER, f"A real arm is connected ({name}): about to move"
        line = "simulating its twin (the same settings on the model) first; then the arm moves to the start posture"
    elif arm.state == ENDED:
        colour, head, line = _GREY, f"A real arm is connected ({name})", "the run reached its end; Reset starts a new run"
    else:
        assert arm.state == CONNECTED, arm.state
        colour, head = _AMBER, f"A real arm is connected ({name}): not moving"
        line = "Start moves it to the start posture, then runs the law; Stop ends any motion"
    counts = counts_text(arm.counters) if arm.state in (MOVING, STOPPED, ENDED) else ""
    tail = f'<div style="font-size: 0.85em; opacity: 0.9">{html.escape(counts)}</div>' if counts else ""
    return (
        f'<div class="petc-arm-banner" data-arm-state="{html.escape(arm.state)}" style="background: {colour}; '
        'color: white; padding: 0.6em 0.8em; border-radius: 6px; margin: 0.2em 0 0.4em 0">'
        f'<div style="font-weight: 700; font-size: 1.05em">{head}</div><div>{line}</div>{tail}</div>'
    )


class ArmControls:
    """The banner and the Stop button (built by the Run panel; refreshed with its status)."""

    def __init__(self, ctx: PanelContext, gui: viser.GuiApi, snap: Snapshot) -> None:
        assert snap.arm is not None
        self.ctx = ctx
        self.banner = gui.add_html(banner_html(snap.arm, snap.t))
        self.stop_btn = gui.add_button(
            STOP_LABEL,
            color="red",
            icon=viser.Icon.HAND_STOP,
            hint="End the motion at the arm's next cycle (the run is kept; Reset starts a new one)",
        )

        @self.stop_btn.on_click
        def _(ev: viser.GuiEvent) -> None:
            moving = ctx.session.stop_motion("stop button")
            body = "The motion ends at the arm's next cycle; the run is kept." if moving else "The arm was not moving."
            ctx.notify("Stopped", body, ev.client, color="red")

    @property
    def handles(self) -> tuple[object, ...]:
        return (self.banner, self.stop_btn)

    def update(self, snap: Snapshot) -> None:
        if snap.arm is None:
            return
        content = banner_html(snap.arm, snap.t)
        if content != self.banner.content:
            self.banner.content = content
