"""The Run panel: the error line at the top, then the status, the health verdict, pause / step / reset and the speed."""

from __future__ import annotations

import math

import viser

from server.engine.health import Finding, Health
from server.live.session import Snapshot
from server.schema import Preset
from server.schema.comparisons import label_of

from ._format import fmt
from .arm import ArmControls
from .base import Panel, PanelContext

__all__ = [
    "RunPanel",
    "SPEEDS",
    "finished_note",
    "pending_markdown",
    "slowed_note",
    "speed_label",
    "speed_value",
    "verdict_markdown",
]

SPEEDS: tuple[tuple[str, float], ...] = (
    ("0.1x", 0.1),
    ("0.25x", 0.25),
    ("0.5x", 0.5),
    ("1x", 1.0),
    ("2x", 2.0),
    ("5x", 5.0),
    ("max", math.inf),
)
"""Speed choices: label -> target real-time factor (``LiveSession.set_speed``)."""

_STATUS_HZ = 5.0


def speed_label(speed: float) -> str:
    """The speed dropdown's label of a real-time factor (``"3x"`` for one set over REST that is not a choice)."""
    for label, v in SPEEDS:
        if v == speed:
            return label
    return "max" if math.isinf(speed) else f"{speed:g}x"


def speed_value(label: str) -> float:
    """The real-time factor of a speed label ("0.5x", "max", or "3x" added for a speed set over REST)."""
    return dict(SPEEDS).get(label) or float(label.rstrip("x"))


def pending_markdown(pending: tuple[str, ...], configured: Preset) -> str:
    """The note of the reset-only changes waiting for Reset, one readable item each.

    A comparison controller chosen, changed or dropped is one item ("the controller: <label>"),
    not the dotted path of each of its constants.
    """
    items = [f"`{p}`" for p in pending if p != "baseline" and not p.startswith("baseline.")]
    if len(items) < len(pending):
        items.insert(0, f"the controller: **{label_of(configured)}**")
    return "**Pending:** " + ", ".join(items) + " — press **Reset** to apply."


class RunPanel(Panel):
    """The error line and the Run folder.

    Attributes:
        status_md: The status line (time, state, speed, events, ||xi||).
        verdict_md: The health verdict (``session.health()``): dot, worst finding, likely cause.
        pending_md: The note of reset-only changes waiting for Reset.
        pause_btn, step_btn, reset_btn: The run's buttons.
        speed: The speed dropdown.
        loop_cb: "loop": a finished run starts again (off: it holds at its end, kept in the Runs tab).
    """

    name = "status"
    period_s = 1.0 / _STATUS_HZ

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.period_s = 1.0 / ctx.status_hz

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        ctx, session = self.ctx, self.ctx.session
        ctx.error_md = self._keep(gui.add_markdown("", visible=False))
        self.arm = ArmControls(ctx, gui, snap) if snap.arm is not None else None  # a real arm: its banner, Stop
        for h in self.arm.handles if self.arm is not None else ():
            self._keep(h)
        with self._keep(gui.add_folder("Run")):
            self.status_md = gui.add_markdown("")
            self.verdict_md = gui.add_markdown("")
            self.pending_md = gui.add_markdown("", visible=False)
            self.pause_btn = gui.add_button("Pause", hint="Pause or resume the simulation")
            self.step_btn = gui.add_button("Step", hint="One monitoring period h (pauses first)")
            self.reset_btn = gui.add_button(
                "Reset", hint="Start again from t = 0 with the configured settings (applies the ⟲ ones)"
            )
            self.speed = gui.add_dropdown(
                "speed",
                [s[0] for s in SPEEDS],
                initial_value=speed_label(snap.speed),
                hint="Target real-time factor; max: as fast as possible",
            )
            self.loop_cb = gui.add_checkbox(
                "loop",
                snap.loop_runs,
                hint="On: a run that reaches its duration starts again. Off (the default): it holds at its end "
                "with its metrics, and is kept in the Runs tab",
            )

        @self.pause_btn.on_click
        def _(ev: viser.GuiEvent) -> None:
            snap = session.snapshot()
            if not (snap.paused or snap.done):
                session.pause()
            elif not session.resume():
                snap = session.snapshot()
                stopped = snap.arm is not None and snap.arm.state == "stopped"
                ctx.notify("Stopped" if stopped else "Finished", finished_note(snap), ev.client, color="yellow")

        self.step_btn.on_click(lambda ev: ctx.call(session.step, ev.client))
        self.reset_btn.on_click(lambda ev: session.reset())

        @self.loop_cb.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ctx.is_quiet():
                return
            with ctx.lock:
                on = bool(self.loop_cb.value)
                ctx.call(lambda: session.set_loop_runs(on), ev.client)

        @self.speed.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ctx.is_quiet():
                return
            with ctx.lock:  # as a commit: the refresh's sync must not re-show the old speed meanwhile
                value = speed_value(self.speed.value)
                ctx.call(lambda: session.set_speed(value), ev.client)

    def teardown(self) -> None:
        self.ctx.error_md = None
        super().teardown()

    def sync(self, snap: Snapshot) -> None:
        label = speed_label(snap.speed)
        if label not in self.speed.options:
            self.speed.options = tuple(s[0] for s in SPEEDS) + (label,)
        self.speed.value = label
        if snap.arm is None:
            self.pause_btn.label = "Resume" if snap.paused or snap.done else "Pause"
        else:  # a real arm: Start (the approach, then the law); a pause ends the motion
            self.pause_btn.label = "Start" if snap.paused or snap.done else "Pause (ends the motion)"
            self.step_btn.visible = self.speed.visible = False  # the arm paces itself and cannot wait for a step
        self.loop_cb.value = snap.loop_runs
        if snap.pending_reset:
            self.pending_md.content = pending_markdown(snap.pending_reset, snap.configured)
        self.pending_md.visible = bool(snap.pending_reset)

    def update(self, snap: Snapshot) -> None:
        if self.arm is not None:
            self.arm.update(snap)
        md = status_markdown(snap, (self.ctx.theory or {}).get("a"))
        if md != self.status_md.content:
            self.status_md.content = md
        md = verdict_markdown(self.ctx.health(snap))
        if md != self.verdict_md.content:
            self.verdict_md.content = md


def finished_note(snap: Snapshot) -> str:
    """What Resume says of a run at its end: it is finished, and Reset starts a new one (with the configured settings)."""
    if snap.arm is not None and snap.arm.state == "stopped":
        return (
            f"Run {snap.run_id} was stopped at t = {snap.t:.2f} s ({snap.arm.reason}): a stopped run does not resume. "
            "Reset starts a new run (the arm first moves to the start posture); the stopped one is in the Runs tab."
        )
    return (
        f"Run {snap.run_id} is finished (t = {snap.t:.2f} s of {snap.preset.simulation.duration:g} s): "
        "Reset starts a new run with the configured settings; the finished one is in the Runs tab."
    )


def status_markdown(snap: Snapshot, a: float | None) -> str:
    """The status line; ``a``: the theory's bound on ||xi|| / omega, or None.

    While a reset's new run is being built (``snap.starting``) it says "starting" under the old run's figures.
    """
    duration = snap.preset.simulation.duration
    state = "done" if snap.done else ("paused" if snap.paused else "running")
    speed = "max" if math.isinf(snap.speed) else f"{snap.speed:g}x"
    rtf = f" (achieved {snap.rtf:.2f}x)" if state == "running" else ""
    omega = snap.preset.controller.omega
    md = (
        f"**t = {snap.t:.2f} s** of {duration:g} s · run {snap.run_id} · **{state}** at {speed}{rtf}  \n"
        f"**events: {snap.events}** · last at {fmt(snap.last_event_t, 's', 5)} · "
        f"‖xi‖ = {snap.xi_norm:.3g} ({snap.xi_norm / omega:.2f} omega"
        + (f"; theory: < a = {a:.4g} omega" if a is not None else "")
        + ")"
    )
    if snap.starting:
        md += "  \n⏳ **starting** the new run (this one goes on until it is ready)"
    if state == "running" and snap.rate < SLOWED_BELOW:
        md += f"  \n{slowed_note(snap)}"
    if snap.message:
        md += f"  \n⚠ {snap.message}"
    return md


SLOWED_BELOW = 0.98
"""A classroom's budget rate under this is said on the page (``server.live.session.pace``)."""


def slowed_note(snap: Snapshot) -> str:
    """What the page says when the classroom's shared budget slows this run (``snap.rate`` < 1)."""
    speed = snap.rate * (100.0 if math.isinf(snap.speed) else snap.speed)
    return f"⏱ running at {speed:.2g}x: more seats than this machine holds at real time"


_DOT_COLOURS = {"green": "#2f9e44", "amber": "#f08c00", "red": "#e03131"}


def verdict_dot(level: str) -> str:
    """A coloured disc of the verdict's level (a plain glyph in a coloured span: emoji fonts are not everywhere)."""
    return f'<span style="color: {_DOT_COLOURS[level]}; font-size: 1.2em">●</span>'


def _when(f: Finding, form: str) -> str:
    """``form`` with the finding's first time; "" for ``before_T``, whose text says when the run ends."""
    return "" if f.kind == "before_T" else form.format(f.first_s)


def verdict_markdown(v: Health) -> str:
    """The verdict line: the dot, the worst finding with its count and first time, and for red the likely cause.

    Green names what was checked; info findings (saturation before T, by design) are not shown. A run that
    ends before T is amber and says so (the ``before_T`` finding: a time of its own, no "first at").
    """
    w = v.worst
    dot = verdict_dot(v.level)
    if w is None:
        return f"{dot} **healthy**: no barrier breach, no limit violation, no saturation after T, no chattering, no thin margin"
    md = f"{dot} **{v.level}**: {w.text}" + _when(w, ", first at t = {:.3g} s")
    others = [f for f in v.findings[1:] if f.level != "info"]
    if others:
        md += "  \nalso: " + "; ".join(f.text + _when(f, " (from {:.3g} s)") for f in others[:2])
        if len(others) > 2:
            md += f"; +{len(others) - 2} more"
    if v.cause:
        md += f"  \n**likely cause:** {v.cause}"
    return md
