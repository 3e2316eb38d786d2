"""Live uPlot charts of the run: tracking error, input with its events, the trigger test.

Everything plotted is computed from the run record (``server.engine.record``):
per base sample ``t, q, dq, q_ref, dq_ref, u``; per monitoring instant
``mon_idx, u_c, event``. Norms are computed once per row, incrementally
(only the rows the loop appended since the last frame; rows below the
record's counts are final), then each chart shows the last
:attr:`LivePlots.window_s` seconds in at most :attr:`LivePlots.max_points`
bins. A bin shows the **largest** value in it, so a spike is never lost to
decimation. The charts:

1. ||e|| [deg] and ||de|| [deg/s] (e = q - q_r), optionally on a log scale.
   Angles are drawn in degrees, as the metrics report them: uPlot prints a
   tick label with at most 3 decimals, so a steady-state error of a few 1e-4
   rad had no readable tick in radians.
2. ||u|| [N m], with a point on every bin in which the trigger fired.

While a run is pinned as A (``LiveSession.pinned_record``), charts 1 and 2
also draw A's ||e|| and ||u|| (violet, dashed: A's colour everywhere, its ghost
arm's, :data:`A_COLOR`; no trace of B is violet) at the same sim times as the
running B: each of B's bins shows the largest of A's values in the same time
span (:func:`pinned_bins`), NaN where A has no sample (past its end); A's series
is then left out of the y range (a NaN in an auto-ranged series blanked the chart,
B's traces too, once B ran past A's end).
3. The trigger test of eq:petc_mechanism at the monitoring instants, as the
   ratio ||u_c - u|| / (alpha ||u|| + beta(t)) against 1 (an event at >= 1),
   where u is the input held before the instant (the record's u one sample
   earlier) and beta(t) = beta0 (T - t) before T
   (``controller.trigger.gap_and_threshold``); alpha and beta0 are those in
   force at each instant (``RunRecord.in_force``). When the window holds no
   more instants than ``max_points`` the chart draws the record itself, one
   point an instant, with a mark on every event. Otherwise (:func:`trigger_bins`)
   each bin of instants is drawn as what it is: the band between its smallest
   and largest ratio, a mark where it holds an event, and on a second axis
   the share of its instants at or above the threshold, so the drawn share
   over the window is the record's. (Drawing each bin at its largest ratio,
   as before, put the test above its threshold in almost every bin of an
   FR3 run at h = 1 ms that transmits at 12 % of its instants.) The first
   instant (t = 0) is always an event and no test: not drawn.

The x window is set here, not left to the browser. viser's uPlot component
keeps an auto-ranged x axis in step with the data by remembering the view
*relative* to the previous data's extent and re-applying it at each update.
While the Plots tab is hidden the chart has zero width (``display: none``) and
is rebuilt when shown again; the view it then remembers comes from a stale or
undefined scale, and every later update re-applies that error: empty axes,
negative times, until a reload. So every chart's x scale is a fixed range
``(lo, hi)`` (:func:`x_window`): viser pins a fixed x range on the chart at its
creation and never rescales it, so whatever the browser did while the tab was
hidden, the chart draws the window the server chose. The window is W wide and
moves in steps of W / 10, so a chart's options change (and the browser rebuilds
it) at most once per step, not at every frame.

Threading: not thread-safe; the dashboard's refresh thread calls it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import viser
import viser.uplot as uplot

from controller.trigger import gap_and_threshold
from server.engine.record import RunRecord

__all__ = [
    "point_series",
    "A_COLOR",
    "TICK_INCRS",
    "X_STEP_FRACTION",
    "x_window",
    "JointPlots",
    "LivePlots",
    "PlotSnapshot",
    "RATIO_CAP",
    "TriggerBins",
    "bins",
    "bin_max",
    "pinned_bins",
    "trigger_bins",
    "window_edges",
]

_DEG = 180.0 / np.pi  # the charts draw angles in degrees
_LOG_FLOOR = 1e-9  # values a log axis cannot show (<= 0) are drawn here
_E_COLOR, _DE_COLOR, _U_COLOR, _EV_COLOR = "#d9480f", "#1c7ed6", "#2b8a3e", "#e03131"
_RATIO_COLOR, _RATIO_BAND, _THR_COLOR = "#0c8599", "rgba(12, 133, 153, 0.22)", "#868e96"
_SHARE_COLOR, _SHARE_FILL = "#e67700", "rgba(230, 119, 0, 0.25)"
_Q_COLOR, _QREF_COLOR, _LIM_COLOR = "#1c7ed6", "#868e96", "#e03131"
A_COLOR = "#aa3ce6"
"""The run pinned as A, in every chart: the colour of its ghost arm (``ui._scene``) and of A in ``petc compare``'s
figures (``server.studies.compare.A_COLOUR``). No trace of B is drawn in it."""

# Tick steps of the linear y axes. uPlot prints a tick label with its default number
# format (at most 3 decimals), so a step below 0.001 (its default list goes down to
# 1e-16) printed several ticks alike ("0.1 0.1 0.1" on a narrow range). Every step
# here is a multiple of 0.001, so distinct ticks always print distinct labels.
TICK_INCRS: tuple[float, ...] = tuple(
    sorted(
        {round(m * 10.0**k, 3) for k in range(-3, 10) for m in (1.0, 2.0, 5.0)} | {round(2.5 * 10.0**k, 3) for k in range(-2, 10)}
    )
)


class PlotSnapshot(Protocol):
    """What :meth:`LivePlots.update` reads of a snapshot (``server.live.session.Snapshot`` has it).

    Attributes:
        record: The run record being filled.
        n_samples: Base rows filled (rows below never change).
        n_monitor: Monitoring rows filled.
    """

    record: RunRecord
    n_samples: int
    n_monitor: int


def point_series(label: str, color: str, size: float = 5) -> uplot.Series:
    """Points only (line width 0), left out of auto-ranging: the rows without one are NaN (events, a "now" mark)."""
    return uplot.Series(
        label=label,
        stroke=color,
        width=0,
        scale="y",
        auto=False,
        points=uplot.Series_Points(show=True, size=size, fill=color, stroke=color),
    )


def bins(i0: int, i1: int, max_points: int) -> np.ndarray:
    """Bin edges (k + 1,) over the rows [i0, i1), at most ``max_points`` bins, each non-empty."""
    k = max(1, min(max_points, i1 - i0))
    return np.unique(np.linspace(i0, i1, k + 1).astype(np.int64))


def window_edges(t: np.ndarray, ns: int, window_s: float, max_points: int) -> np.ndarray:
    """Bin edges over the base rows of the last ``window_s`` seconds of the ``ns`` filled rows of ``t``."""
    i0 = int(np.searchsorted(t[:ns], t[ns - 1] - window_s))
    return bins(i0, ns, max_points)


X_STEP_FRACTION = 0.1  # the x window moves by this fraction of its width


def x_window(t0: float, t_now: float, window_s: float) -> tuple[float, float]:
    """The x range (lo, hi) [s] the charts show: ``window_s`` wide, ending at the first step
    boundary after ``t_now`` (steps of ``X_STEP_FRACTION * window_s``), never before the run's
    first sample ``t0``."""
    step = X_STEP_FRACTION * window_s
    hi = max((np.floor(t_now / step + 1e-9) + 1.0) * step, t0 + window_s)
    hi = round(float(hi), 9)
    return round(hi - window_s, 9), hi


def _x_scale(window: tuple[float, float] | None) -> uplot.Scale:
    # time=False, or uPlot reads the x axis as dates.
    if window is None:
        return uplot.Scale(time=False, auto=True)
    return uplot.Scale(time=False, auto=False, range=window)


def _y_axis(scale: str, label: str, **kw) -> uplot.Axis:
    return uplot.Axis(scale=scale, label=label, incrs=TICK_INCRS, **kw)


_TRIGGER_TITLE = "Trigger test ||u_c - u|| / (alpha ||u|| + beta(t))"  # one line in the 1440-px page's side panel
_TRIGGER_EXACT, _TRIGGER_BINNED = ", every instant", " (band: range per bin)"


def bin_max(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Largest value of ``x`` in each bin [edges[j], edges[j + 1]) (``x`` indexed like the edges)."""
    return np.maximum.reduceat(x[edges[0] : edges[-1]], edges[:-1] - edges[0])


def pinned_bins(t_a: np.ndarray, y_a: np.ndarray, t_edges: np.ndarray) -> np.ndarray:
    """Largest value of A's series ``y_a`` (at A's sample times ``t_a``, sorted) in each time bin
    [t_edges[j], t_edges[j + 1]); NaN in a bin with no sample of A."""
    ia = np.searchsorted(t_a, t_edges)
    out = np.full(len(t_edges) - 1, np.nan)
    full = np.flatnonzero(ia[1:] > ia[:-1])
    if full.size:
        # The empty bins between two full ones have no length: each full bin's segment ends where the next starts.
        out[full] = np.maximum.reduceat(y_a[: ia[-1]], ia[:-1][full])
    return out


RATIO_CAP = 1e3
"""The trigger chart draws a ratio above this at this (a threshold of 0, after T with alpha = 0, makes it inf)."""


@dataclass(frozen=True)
class TriggerBins:
    """What the trigger chart is given over a window of monitoring rows (:func:`trigger_bins`).

    Attributes:
        x: [s] Each bin's first instant.
        hi, lo: The largest and smallest ratio ||u_c - u|| / (alpha ||u|| + beta(t)) in the bin
            (equal when a bin is one instant); NaN in a bin with no test (only t = 0).
        event: ``hi`` in a bin holding an event, NaN elsewhere (the marks).
        share: [%] The bin's tested instants at or above the threshold (ratio >= 1); NaN when
            every bin is one instant (the marks say it) or the bin has no test.
        tests: Tested instants in each bin (t = 0 is no test).
        exact: One instant a bin: the record itself.
    """

    x: np.ndarray
    hi: np.ndarray
    lo: np.ndarray
    event: np.ndarray
    share: np.ndarray
    tests: np.ndarray
    exact: bool


def trigger_bins(
    ratio: np.ndarray, event: np.ndarray, mon_idx: np.ndarray, t: np.ndarray, j0: int, j1: int, max_points: int
) -> TriggerBins:
    """The trigger test over the monitoring rows [j0, j1) in at most ``max_points`` bins of whole instants.

    Args:
        ratio: Per monitoring row, ||u_c - u|| / (alpha ||u|| + beta(t)) (indexed from row 0).
        event: Per monitoring row, whether u_c was transmitted.
        mon_idx: Per monitoring row, its base sample.
        t: [s] Per base sample, its time.
        j0, j1: The window's rows (j1 > j0: the window holds an instant).
        max_points: Bins at most; a window of no more rows draws each row.
    """
    edges = bins(j0, j1, max_points)
    r = np.array(ratio[j0:j1], dtype=float)
    if j0 == 0:
        r[0] = np.nan  # t = 0: always an event, not a test
    starts = edges[:-1] - j0
    tested = np.add.reduceat(~np.isnan(r), starts)
    above = np.add.reduceat(r >= 1.0, starts)
    r = np.minimum(r, RATIO_CAP)  # drawn no higher (a threshold of 0 gives inf)
    hi, lo = np.fmax.reduceat(r, starts), np.fmin.reduceat(r, starts)
    has_event = np.add.reduceat(np.asarray(event[j0:j1], dtype=bool), starts) > 0
    exact = bool(np.all(np.diff(edges) == 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(tested > 0, 100.0 * above / np.maximum(tested, 1), np.nan)
    if exact:
        share = np.full_like(share, np.nan)
    return TriggerBins(
        x=np.asarray(t[mon_idx[edges[:-1]]], dtype=float),
        hi=hi,
        lo=lo,
        event=np.where(has_event, hi, np.nan),
        share=share,
        tests=tested.astype(np.int64),
        exact=exact,
    )


class _Cache:
    """Per-row norms of one run, grown as the loop appends rows."""

    def __init__(self, n_samples: int, n_monitor: int) -> None:
        self.e = np.zeros(n_samples)
        self.de = np.zeros(n_samples)
        self.u = np.zeros(n_samples)
        self.lhs = np.zeros(n_monitor)
        self.rhs = np.zeros(n_monitor)
        self.ratio = np.zeros(n_monitor)  # lhs / rhs (inf for rhs = 0): >= 1 at an event (petc, cetc)
        self.ev_cum = np.zeros(n_monitor + 1, dtype=np.int64)  # events in rows [0, j)
        self.ns = 0
        self.nm = 0


class LivePlots:
    """Three uPlot charts in the current GUI folder, refreshed from snapshots.

    Args:
        gui: Where to add the charts.
        window_s: [s] Time window shown.
        max_points: Bins (points) per series at most.
    """

    def __init__(self, gui: viser.GuiApi, *, window_s: float = 5.0, max_points: int = 300) -> None:
        self.window_s = float(window_s)
        self.max_points = int(max_points)
        self._log = False
        self._cache: _Cache | None = None
        self._run: RunRecord | None = None
        self._sets: tuple[int, np.ndarray, np.ndarray] | None = None  # (retunes, alpha, beta0 per parameter set)
        self.x_range: tuple[float, float] = (0.0, self.window_s)  # what the charts' x scales show
        z = np.zeros(2)
        x_axis = uplot.Axis(label="t [s]")
        self._pinned: RunRecord | None = None  # A, whose traces the charts draw
        self._pin_norms: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # A's t, ||e||, ||u||
        self._series_have_a: tuple[bool, bool] = (False, True)  # the charts were sent A's series (with, auto-ranged)
        self.errors = gui.add_uplot(
            (z, z, z),
            self._error_series(None),
            title="Tracking error",
            scales=self._scales(("y", "y2")),
            axes=(
                x_axis,
                _y_axis("y", "||e|| [deg]"),
                _y_axis("y2", "||de|| [deg/s]", side=1, grid={"show": False}),
            ),
            legend=uplot.Legend(show=True),
            aspect=1.6,
        )
        self.input = gui.add_uplot(
            (z, z, z),
            self._input_series(None),
            title="Input ||u|| and trigger events",
            scales=self._scales(("y",)),
            axes=(x_axis, _y_axis("y", "[N m]")),
            legend=uplot.Legend(show=True),
            aspect=1.6,
        )
        self.trigger_view: TriggerBins | None = None  # what the trigger chart was given last
        self.trigger = gui.add_uplot(
            (z,) * 6,
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="ratio", stroke=_RATIO_COLOR, width=1.5, scale="y"),
                uplot.Series(label="smallest in bin", stroke=_RATIO_COLOR, width=0.75, scale="y"),
                uplot.Series(label="event at >= 1", stroke=_THR_COLOR, width=1.5, dash=(6.0, 3.0), scale="y"),
                point_series("event", _EV_COLOR),
                # The bins' share of instants that fired, as an area from the bottom (the right axis).
                uplot.Series(label="at >= 1 [% of bin]", stroke=_SHARE_COLOR, width=1.0, fill=_SHARE_FILL, scale="pct"),
            ),
            bands=({"series": (1, 2), "fill": _RATIO_BAND},),
            title=_TRIGGER_TITLE,
            scales=self._trigger_scales(),
            axes=(
                x_axis,
                _y_axis("y", "ratio"),
                _y_axis("pct", "[% of instants]", side=1, grid={"show": False}),
            ),
            legend=uplot.Legend(show=True),
            aspect=1.6,
        )

    @staticmethod
    def _a_series(label: str, auto: bool) -> uplot.Series:
        # auto=False: left out of the y range. uPlot ranges a scale with Math.min / Math.max over its series,
        # and a NaN (a bin past A's end) makes the range NaN: the whole chart, B's traces too, went blank.
        return uplot.Series(label=label, stroke=A_COLOR, width=1.5, dash=(6.0, 3.0), scale="y", auto=auto)

    @classmethod
    def _error_series(cls, a_auto: bool | None) -> tuple[uplot.Series, ...]:
        """The tracking error's series; A's last, auto-ranged or not, unless ``a_auto`` is None (no A)."""
        out = (
            uplot.Series(label="t [s]"),
            uplot.Series(label="||e|| [deg]", stroke=_E_COLOR, width=1.5, scale="y"),
            uplot.Series(label="||de|| [deg/s]", stroke=_DE_COLOR, width=1.5, scale="y2"),
        )
        return out + ((cls._a_series("A ||e|| [deg]", a_auto),) if a_auto is not None else ())

    @classmethod
    def _input_series(cls, a_auto: bool | None) -> tuple[uplot.Series, ...]:
        """The input's series; A's last as in :meth:`_error_series`."""
        out = (
            uplot.Series(label="t [s]"),
            uplot.Series(label="||u|| [N m]", stroke=_U_COLOR, width=1.5, scale="y"),
            # Points only (line width 0), left out of auto-ranging: the bins without an event are NaN.
            point_series("event", _EV_COLOR),
        )
        return out + ((cls._a_series("A ||u|| [N m]", a_auto),) if a_auto is not None else ())

    # -- options ----------------------------------------------------------------

    @property
    def log_scale(self) -> bool:
        return self._log

    @log_scale.setter
    def log_scale(self, on: bool) -> None:
        """Log y axes on every chart (re-creates the charts in the browser)."""
        on = bool(on)
        if on == self._log:
            return
        self._log = on
        self._send_scales()

    def _send_scales(self) -> None:
        self.errors.scales = self._scales(("y", "y2"))
        self.input.scales = self._scales(("y",))
        self.trigger.scales = self._trigger_scales()

    def _trigger_scales(self) -> dict[str, uplot.Scale]:
        # The share is a percentage: a fixed linear axis, on a log scale too.
        return {**self._scales(("y",)), "pct": uplot.Scale(auto=False, range=(0.0, 100.0))}

    def _scales(self, ys: tuple[str, ...]) -> dict[str, uplot.Scale]:
        out: dict[str, uplot.Scale] = {"x": _x_scale(self.x_range)}
        for y in ys:
            out[y] = uplot.Scale(auto=True, distr=3, log=10) if self._log else uplot.Scale(auto=True)
        return out

    # -- per frame --------------------------------------------------------------

    def reset(self) -> None:
        """Forget the cached norms (a new run)."""
        self._cache = None
        self._run = None
        self._sets = None

    @property
    def pinned(self) -> RunRecord | None:
        """The record of the run pinned as A whose traces the charts draw (None: no A)."""
        return self._pinned

    def _set_pinned(self, rec: RunRecord | None) -> None:
        """Take A's record and its norms (computed once: a kept run's rows never change)."""
        if rec is self._pinned:
            return
        self._pinned, self._pin_norms = rec, None
        if rec is not None and rec.n_samples > 0:
            a, n = rec.arrays, rec.n_samples  # a kept run: its rows never change
            e = _DEG * np.linalg.norm(a["q"][:n] - a["q_ref"][:n], axis=1)
            self._pin_norms = (a["t"][:n], e, np.linalg.norm(a["u"][:n], axis=1))

    def update(self, snap: PlotSnapshot, pinned: RunRecord | None = None) -> None:
        """Recompute the norms of the new rows of ``snap.record`` and send the windowed bins.

        Args:
            snap: The running run (B).
            pinned: The record of the run pinned as A, drawn beside B at the same sim times (None: none).
        """
        rec = snap.record
        a = rec.arrays
        ns, nm = int(snap.n_samples), int(snap.n_monitor)
        if self._cache is None or self._run is not rec:
            self._cache = _Cache(len(a["t"]), len(a["mon_idx"]))
            self._run = rec
            self._sets = None
        c = self._cache
        if ns < c.ns or nm < c.nm:  # cannot happen for one record; start over rather than show garbage
            self.reset()
            return self.update(snap, pinned)
        self._extend_samples(a, c, ns)
        self._extend_monitor(rec, a, c, nm)
        if ns < 2:
            return
        t = a["t"]
        win = x_window(float(t[0]), float(t[ns - 1]), self.window_s)
        if win != self.x_range:
            self.x_range = win
            self._send_scales()
        edges = window_edges(t, ns, self.window_s, self.max_points)
        x = t[edges[:-1]]
        e, de, u = bin_max(c.e, edges), bin_max(c.de, edges), bin_max(c.u, edges)
        # Monitoring rows of each bin: one contiguous segment per bin (mon_idx is sorted).
        seg = np.searchsorted(a["mon_idx"][:nm], edges)
        has_event = (c.ev_cum[seg[1:]] - c.ev_cum[seg[:-1]]) > 0
        ev = np.where(has_event, u, np.nan)
        f = self._floor
        err = (x, f(e), f(de))
        inp = (x, f(u), ev if not self._log else np.where(has_event, f(u), np.nan))
        self._set_pinned(pinned)
        with_a = self._pin_norms is not None
        a_auto = True
        if with_a:
            t_a, e_a, u_a = self._pin_norms
            t_edges = np.append(x, t[ns - 1] + 1e-9)  # B's bins as times; the last ends past B's last sample
            e_pin, u_pin = pinned_bins(t_a, e_a, t_edges), pinned_bins(t_a, u_a, t_edges)
            a_auto = bool(np.all(np.isfinite(e_pin)))  # A over the whole window: in the y range, else not (NaN)
            err += (f(e_pin),)
            inp += (f(u_pin),)
        if (with_a, a_auto) != self._series_have_a:  # A's series come, go, or leave the y range
            if with_a:  # data first: more data arrays than series is harmless, the other way round is not
                self.errors.data, self.input.data = err, inp
            self.errors.series = self._error_series(a_auto if with_a else None)
            self.input.series = self._input_series(a_auto if with_a else None)
            self._series_have_a = (with_a, a_auto)
        self.errors.data = err
        self.input.data = inp
        self._draw_trigger(rec, c, seg)

    def _draw_trigger(self, rec: RunRecord, c: _Cache, seg: np.ndarray) -> None:
        """The trigger chart over the window's monitoring rows (``seg[0]``, ``seg[-1]``): :func:`trigger_bins`."""
        a = rec.arrays
        baseline = (rec.params or {}).get("baseline")
        j0, j1 = max(int(seg[0]), 1), int(seg[-1])  # row 0 (t = 0): always an event, no test
        if j1 > j0:
            tb = trigger_bins(c.ratio, a["event"], a["mon_idx"], a["t"], j0, j1, self.max_points)
        else:  # no instant in the window yet
            nan = np.array([np.nan])
            tb = TriggerBins(np.array([self.x_range[0]]), nan, nan, nan, nan, np.zeros(1, np.int64), True)
        if baseline:
            title = f"Trigger test of the paper's law (not shown: this run uses {baseline.get('kind')})"
        else:
            title = _TRIGGER_TITLE + (_TRIGGER_EXACT if tb.exact else _TRIGGER_BINNED)
        if self.trigger.title != title:
            self.trigger.title = title
        self.trigger_view = tb
        nan = np.full_like(tb.x, np.nan)
        if baseline:  # its own trigger is another rule (controller/baselines): draw nothing misleading
            self.trigger.data = (tb.x, nan, nan, nan, nan, nan)
            return
        f = self._floor
        one = np.ones_like(tb.x)
        self.trigger.data = (tb.x, f(tb.hi), f(tb.lo), one, f(tb.event), tb.share)

    def _floor(self, y: np.ndarray) -> np.ndarray:
        return np.maximum(y, _LOG_FLOOR) if self._log else y

    @staticmethod
    def _extend_samples(a: dict[str, np.ndarray], c: _Cache, ns: int) -> None:
        k0 = c.ns
        if ns <= k0:
            return
        sl = slice(k0, ns)
        c.e[sl] = _DEG * np.linalg.norm(a["q"][sl] - a["q_ref"][sl], axis=1)
        c.de[sl] = _DEG * np.linalg.norm(a["dq"][sl] - a["dq_ref"][sl], axis=1)
        c.u[sl] = np.linalg.norm(a["u"][sl], axis=1)
        c.ns = ns

    def _trigger_params(self, rec: RunRecord, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """alpha and beta0 in force at each monitoring row (``RunRecord.in_force``).

        The values per parameter set are kept until the next retune: a long
        tuning session logs thousands of retunes, and this runs every frame.
        """
        n = len(rec.param_changes)
        if self._sets is None or self._sets[0] != n:
            starts, _ = rec.parameter_sets()
            self._sets = (n, rec.in_force(starts, "trigger", "alpha"), rec.in_force(starts, "trigger", "beta0"))
        _, alpha, beta0 = self._sets
        # A retune the loop appends meanwhile starts at or after the snapshot's n_monitor: never in force at these rows.
        i = rec.set_index(rows)
        return alpha[i], beta0[i]

    def _extend_monitor(self, rec: RunRecord, a: dict[str, np.ndarray], c: _Cache, nm: int) -> None:
        j0 = c.nm
        if nm <= j0:
            return
        rows = np.arange(j0, nm)
        k = a["mon_idx"][j0:nm]
        # The input held before the instant: u one sample earlier (0 before the first event).
        u_prev = np.where((k > 0)[:, None], a["u"][np.maximum(k - 1, 0)], 0.0)
        alpha, beta0 = self._trigger_params(rec, rows)
        T = float(rec.params["controller"]["T"])  # reset-only: the run's own
        c.lhs[j0:nm], c.rhs[j0:nm] = gap_and_threshold(a["u_c"][j0:nm], u_prev, a["t"][k], alpha=alpha, beta0=beta0, T=T)
        with np.errstate(divide="ignore", invalid="ignore"):  # a threshold of 0: the test holds, the ratio is inf
            c.ratio[j0:nm] = np.where(c.rhs[j0:nm] > 0, c.lhs[j0:nm] / c.rhs[j0:nm], np.inf)
        c.ev_cum[j0 + 1 : nm + 1] = c.ev_cum[j0] + np.cumsum(a["event"][j0:nm])
        c.nm = nm


class JointPlots:
    """Two charts of one joint: q and q_ref with the position limits, u with its saturation.

    The joint is chosen by :attr:`joint` (0-based). Per bin the charts show the
    bin's last sample (a signed signal: no peak-keeping), and the limits in force
    at that sample (``limits.q_lo`` ... ``u_hi`` are live: a retune moves the lines).
    Sends only the window, like :class:`LivePlots`.

    Args:
        gui: Where to add the charts.
        window_s: [s] Time window shown.
        max_points: Bins (points) per series at most.
    """

    def __init__(self, gui: viser.GuiApi, *, window_s: float = 5.0, max_points: int = 300) -> None:
        self.window_s = float(window_s)
        self.max_points = int(max_points)
        self.joint = 0
        self._lims: tuple[int, dict[str, np.ndarray]] | None = None  # (retunes, limits per parameter set)
        self.x_range: tuple[float, float] = (0.0, self.window_s)  # as LivePlots.x_range
        z = np.zeros(2)
        x_axis = uplot.Axis(label="t [s]")
        x_scale = {"x": _x_scale(self.x_range)}
        lim = {"stroke": _LIM_COLOR, "width": 1.0, "dash": (4.0, 4.0), "scale": "y"}
        self.position = gui.add_uplot(
            (z, z, z, z, z),
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="q [deg]", stroke=_Q_COLOR, width=1.5, scale="y"),
                uplot.Series(label="q_ref [deg]", stroke=_QREF_COLOR, width=1.5, dash=(6.0, 3.0), scale="y"),
                uplot.Series(label="q_lo", **lim),
                uplot.Series(label="q_hi", **lim),
            ),
            title=self._title("Position", 0),
            scales={**x_scale, "y": uplot.Scale(auto=True)},
            axes=(x_axis, _y_axis("y", "[deg]")),
            legend=uplot.Legend(show=True),
            aspect=1.6,
        )
        self.torque = gui.add_uplot(
            (z, z, z, z),
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="u [N m]", stroke=_U_COLOR, width=1.5, scale="y"),
                uplot.Series(label="u_lo", **lim),
                uplot.Series(label="u_hi", **lim),
            ),
            title=self._title("Input", 0),
            scales={**x_scale, "y": uplot.Scale(auto=True)},
            axes=(x_axis, _y_axis("y", "[N m]")),
            legend=uplot.Legend(show=True),
            aspect=1.6,
        )

    @staticmethod
    def _title(what: str, j: int) -> str:
        return f"{what} of joint J{j + 1}" + (" and its limits" if what == "Position" else " and its saturation")

    def reset(self) -> None:
        """Forget the cached limits (a new run)."""
        self._lims = None

    def _limits(self, rec: RunRecord) -> dict[str, np.ndarray]:
        """q_lo, q_hi, u_lo, u_hi per parameter set, shape (sets, n); kept until the next retune."""
        n = len(rec.param_changes)
        if self._lims is None or self._lims[0] != n:
            starts, _ = rec.parameter_sets()
            self._lims = (n, {k: np.atleast_2d(rec.in_force(starts, "limits", k)) for k in ("q_lo", "q_hi", "u_lo", "u_hi")})
        return self._lims[1]

    def series(self, snap: PlotSnapshot) -> dict[str, np.ndarray] | None:
        """The plotted series of the selected joint (t [s]; q, q_ref, q_lo, q_hi [deg]; u, u_lo, u_hi [N m]), or None
        before 2 rows."""
        rec = snap.record
        a = rec.arrays
        ns, nm = int(snap.n_samples), int(snap.n_monitor)
        if ns < 2:
            return None
        j = int(np.clip(self.joint, 0, a["q"].shape[1] - 1))
        edges = window_edges(a["t"], ns, self.window_s, self.max_points)
        last = edges[1:] - 1  # the last sample of each bin
        # The monitoring row in force at each sample, then its parameter set.
        rows = np.maximum(np.searchsorted(a["mon_idx"][:nm], last, side="right") - 1, 0)
        sets = rec.set_index(rows)
        lims = self._limits(rec)
        out = {"t": a["t"][last], "q": _DEG * a["q"][last, j], "q_ref": _DEG * a["q_ref"][last, j], "u": a["u"][last, j]}
        for k, v in lims.items():
            out[k] = v[np.minimum(sets, len(v) - 1), j] * (_DEG if k.startswith("q") else 1.0)
        return out

    def update(self, snap: PlotSnapshot) -> None:
        """Send the window of the selected joint."""
        s = self.series(snap)
        if s is None:
            return
        win = x_window(float(snap.record.arrays["t"][0]), float(s["t"][-1]), self.window_s)
        if win != self.x_range:
            self.x_range = win
            y = {"y": uplot.Scale(auto=True)}
            self.position.scales = {"x": _x_scale(win), **y}
            self.torque.scales = {"x": _x_scale(win), **y}
        title = self._title("Position", self.joint)
        if self.position.title != title:
            self.position.title = title
            self.torque.title = self._title("Input", self.joint)
        self.position.data = (s["t"], s["q"], s["q_ref"], s["q_lo"], s["q_hi"])
        self.torque.data = (s["t"], s["u"], s["u_lo"], s["u_hi"])
