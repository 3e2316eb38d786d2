"""The Plots tab: the live charts (:class:`ui._plots.LivePlots`, with A's traces while a run is pinned), their
log-scale switch, and one joint's charts (:class:`ui._plots.JointPlots`) with its selector."""

from __future__ import annotations

import viser

from server.live.session import Snapshot

from .._plots import JointPlots, LivePlots
from .base import Panel, PanelContext

__all__ = ["PlotsPanel"]


class PlotsPanel(Panel):
    """The "Plots" tab of the side panel.

    Only the refresh thread touches the charts (LivePlots is not
    thread-safe): the log-scale checkbox's and the joint selector's
    callbacks ask, the next :meth:`update` applies.

    Args:
        ctx: The page's shared context.
        side: The side panel the tab goes in.
        window_s: [s] Time window of the plots.
        max_points: Points per plotted series at most.
        period_s: [s] Between two redraws.

    Attributes:
        live: The charts.
        log_cb: The log-scale checkbox.
        joint_dd: The joint selector (J1 .. Jn, base to flange).
        joints: The charts of the selected joint.
    """

    name = "plot"

    def __init__(
        self, ctx: PanelContext, side: viser.PanelHandle, *, window_s: float = 5.0, max_points: int = 300, period_s: float = 0.0
    ) -> None:
        super().__init__(ctx)
        self._side = side
        self._window_s = float(window_s)
        self._max_points = int(max_points)
        self.period_s = period_s
        self._log_wanted = False  # the checkbox; update() applies it
        self._joint_wanted = 0  # the selector; update() applies it
        self._key: tuple[int, int, bool, int, int] | None = None  # what the charts last showed
        self._run_id = -1

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        with self._keep(self._side.add_tab("Plots")):
            self.log_cb = gui.add_checkbox("log scale", False, hint="Logarithmic y axes")
            self.live = LivePlots(gui, window_s=self._window_s, max_points=self._max_points)
            self.joint_dd = gui.add_dropdown("joint", self._joint_options(snap), hint="The joint of the two charts below")
            self.joints = JointPlots(gui, window_s=self._window_s, max_points=self._max_points)
        self._run_id = snap.run_id

        @self.joint_dd.on_update
        def _(ev: viser.GuiEvent) -> None:
            opts = list(self.joint_dd.options)
            if self.joint_dd.value in opts:
                self._joint_wanted = opts.index(self.joint_dd.value)

        @self.log_cb.on_update
        def _(ev: viser.GuiEvent) -> None:
            self._log_wanted = bool(self.log_cb.value)

    def frame(self, snap: Snapshot) -> None:
        if snap.run_id != self._run_id:  # a new run: its rows start again at 0
            self._run_id = snap.run_id
            self._key = None
            self.live.reset()
            self.joints.reset()
            opts = self._joint_options(snap)
            if tuple(self.joint_dd.options) != opts:  # another robot
                self.joint_dd.options = opts
                self._joint_wanted = min(self._joint_wanted, len(opts) - 1)
                self.joint_dd.value = opts[self._joint_wanted]

    @staticmethod
    def _joint_options(snap: Snapshot) -> tuple[str, ...]:
        return tuple(f"J{i + 1}" for i in range(int(snap.record.arrays["q"].shape[1])))

    def update(self, snap: Snapshot) -> None:
        if self.live.log_scale != self._log_wanted:
            self.live.log_scale = self._log_wanted  # part of the key below: redrawn now
        self.joints.joint = self._joint_wanted
        pinned = self.ctx.session.pinned_record()
        key = (id(snap.record), snap.n_samples, self.live.log_scale, self.joints.joint, id(pinned))
        if key != self._key:
            self.live.update(snap, pinned)
            self.joints.update(snap)
            self._key = key
