"""The Plots tab: the live charts (:class:`ui._plots.LivePlots`) and their log-scale switch."""

from __future__ import annotations

import viser

from server.live.session import Snapshot

from .._plots import LivePlots
from .base import Panel, PanelContext

__all__ = ["PlotsPanel"]


class PlotsPanel(Panel):
    """The "Plots" tab of the side panel.

    Only the refresh thread touches the charts (LivePlots is not
    thread-safe): the log-scale checkbox's callback asks, the next
    :meth:`update` applies.

    Args:
        ctx: The page's shared context.
        side: The side panel the tab goes in.
        window_s: [s] Time window of the plots.
        max_points: Points per plotted series at most.
        period_s: [s] Between two redraws.

    Attributes:
        live: The charts.
        log_cb: The log-scale checkbox.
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
        self._key: tuple[int, int, bool] | None = None  # what the charts last showed
        self._run_id = -1

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        with self._keep(self._side.add_tab("Plots")):
            self.log_cb = gui.add_checkbox("log scale", False, hint="Logarithmic y axes")
            self.live = LivePlots(gui, window_s=self._window_s, max_points=self._max_points)
        self._run_id = snap.run_id

        @self.log_cb.on_update
        def _(ev: viser.GuiEvent) -> None:
            self._log_wanted = bool(self.log_cb.value)

    def frame(self, snap: Snapshot) -> None:
        if snap.run_id != self._run_id:  # a new run: its rows start again at 0
            self._run_id = snap.run_id
            self._key = None
            self.live.reset()

    def update(self, snap: Snapshot) -> None:
        if self.live.log_scale != self._log_wanted:
            self.live.log_scale = self._log_wanted  # part of the key below: redrawn now
        key = (id(snap.record), snap.n_samples, self.live.log_scale)
        if key != self._key:
            self.live.update(snap)
            self._key = key
