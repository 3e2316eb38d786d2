"""The 3D scene: the arm, its ghost, A's ghost while a run is pinned, joint rings, the end-effector marker that
flashes with events (:class:`ui._scene.ArmScene`)."""

from __future__ import annotations

import time

import numpy as np
import viser

from server.engine.health import Health
from server.engine.record import RunRecord
from server.live.session import Snapshot

from .._scene import ArmScene, model_fingerprint
from ._format import fmt
from .base import Panel, PanelContext

__all__ = ["ScenePanel", "pinned_posture", "scene_label", "transmission_text"]

_PULSE_LEVELS = 20


def transmission_text(snap: Snapshot) -> str:
    """Events over base samples in % of the run so far: the Metrics tab's transmission (``controller.metrics``).

    The same definition and digits as the Metrics tab's "events" row; from the snapshot, so a
    paused run keeps its value.
    """
    pct = 100.0 * snap.events / snap.n_samples if snap.n_samples else None
    return f"{fmt(pct, '%', 4)} of samples"


def pinned_posture(record: RunRecord | None, t: float) -> np.ndarray | None:
    """A's joint positions [rad] at sim time ``t``: its last sample at or before ``t``, its last one past its end.

    None without a pinned record or before it has a sample. A finished record's rows never change.
    """
    if record is None or record.n_samples < 1:
        return None
    a = record.arrays
    ts = a["t"][: record.n_samples]
    i = int(np.searchsorted(ts, t + 1e-12, side="right")) - 1
    return a["q"][min(max(i, 0), record.n_samples - 1)]


def scene_label(snap: Snapshot, verdict: Health | None) -> str:
    """The label above the arm: the health verdict (level and worst finding in a few words), the events and
    the transmission.

    The level is spelled out (``AMBER: 4,107 velocity-limit violations``): the scene draws the label in one
    colour, and without an emoji font a coloured dot would be a box.
    """
    head = ""
    if verdict is not None:
        head = "HEALTHY · " if verdict.worst is None else f"{verdict.level.upper()}: {verdict.short()} · "
    return f"{head}events {snap.events:,} · {transmission_text(snap)}"


class ScenePanel(Panel):
    """The arm scene, rebuilt for a new robot; the event flash and rate drive the end-effector marker.

    Attributes:
        arm: The scene, or None while none could be built (a failed rebuild; the next run tries again).
    """

    name = "scene"

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.arm: ArmScene | None = None
        self._run_id = -1
        self._mon_seen = self._events_seen = 0
        self._flash = 0.0
        self._rate = 0.0
        self._next_label = 0.0

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        server = self.ctx.server
        # A three-quarter view of a 1.3 m arm standing at the origin, aimed a little to its
        # side so that the arm sits in the part of the canvas the control panel leaves free.
        server.initial_camera.position = (1.6, -1.0, 1.05)
        server.initial_camera.look_at = (0.6, 0.55, 0.5)
        self.arm = ArmScene(server, self.ctx.session.plant_model)
        self._run_id = snap.run_id
        self._mon_seen, self._events_seen = snap.n_monitor, snap.events

    def teardown(self) -> None:
        arm, self.arm = self.arm, None
        if arm is not None:
            arm.remove()
        super().teardown()

    def frame(self, snap: Snapshot) -> None:
        if snap.run_id != self._run_id:
            # Marked seen first: a scene that fails to build must not make every later frame retry and fail.
            self._run_id = snap.run_id
            self._mon_seen = self._events_seen = 0
            try:
                self._renew()
            except Exception:
                self.ctx.failed("scene rebuild")
        self._pulse(snap)

    def update(self, snap: Snapshot) -> None:
        arm = self.arm
        if arm is None:
            return
        lim = snap.preset.limits
        arm.update(snap.q, snap.qpos_ref, np.asarray(lim.q_lo), np.asarray(lim.q_hi), flash=self._flash, rate=self._rate)
        # A at the sim time of the sample drawn (snap.q), not of the next one (snap.t).
        t_drawn = float(snap.record.arrays["t"][snap.n_samples - 1]) if snap.n_samples else 0.0
        arm.set_pinned(pinned_posture(self.ctx.session.pinned_record(), t_drawn))
        # The verdict and event counter with the status line: in the frame where the Run folder (updated
        # before this panel) read the verdict, so that one read a period serves both; on a timer of its own
        # only if no such frame comes.
        now = time.perf_counter()
        if self.ctx.health_read_for(snap) or now >= self._next_label:
            self._next_label = now + 1.5 / self.ctx.status_hz
            arm.set_event_text(scene_label(snap, self.ctx.health(snap)))

    def _renew(self) -> None:
        model = self.ctx.session.plant_model
        if self.arm is not None and model_fingerprint(model) == self.arm.fingerprint:
            self.arm.clear_trails()
            return
        # Another robot (or the payload body on/off), or the last build failed: draw the new model.
        old, self.arm = self.arm, None  # no scene drawn until one is built
        if old is not None:
            old.remove()
        self.arm = ArmScene(self.ctx.server, model)

    def _pulse(self, snap: Snapshot) -> None:
        """Event flash (1 on a frame with a new event, halving after) and rate (events per instant).

        Both are rounded to 1/20 so that a steady event rate sends no new colour every frame.
        """
        m0, m1 = self._mon_seen, snap.n_monitor
        ev = snap.events - self._events_seen
        if m1 < m0 or ev < 0:  # cannot happen within one run; start counting again
            m0, ev = m1, 0
        if m1 > m0:
            rate = ev / (m1 - m0)
            flash = 1.0 if ev else self._flash * 0.5
        else:  # paused, or no instant in this frame: fade out
            rate, flash = self._rate * 0.5, self._flash * 0.5
        self._rate = round(rate * _PULSE_LEVELS) / _PULSE_LEVELS
        self._flash = round(flash * _PULSE_LEVELS) / _PULSE_LEVELS
        self._mon_seen, self._events_seen = m1, snap.events
