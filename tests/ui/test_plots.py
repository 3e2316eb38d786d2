"""The plotted data (ui._plots): one joint's series, the y axes' tick steps, A's traces, the trigger test."""

from __future__ import annotations

import numpy as np
import pytest

from controller.trigger import gap_and_threshold, held_input
from server.engine.simulation import Simulation
from server.schema import load_preset
from ui._plots import (
    A_COLOR,
    RATIO_CAP,
    TICK_INCRS,
    X_STEP_FRACTION,
    JointPlots,
    LivePlots,
    pinned_bins,
    trigger_bins,
    window_edges,
    x_window,
)


class _Snap:
    """What the charts read of a Snapshot, from an offline Simulation."""

    def __init__(self, sim: Simulation) -> None:
        self.record = sim.record
        self.n_samples = sim.record.n_samples
        self.n_monitor = sim.record.n_monitor


@pytest.fixture
def gui(server):
    return server.gui


def test_joint_series_are_the_records_samples_and_limits_of_the_selected_joint(gui):
    preset = load_preset("iiwa14_hold")
    sim = Simulation(preset, duration=0.4)
    sim.advance(800)
    plots = JointPlots(gui, window_s=0.3, max_points=50)
    a, lim = sim.record.arrays, preset.limits
    for j in (0, 3, 6):
        plots.joint = j
        s = plots.series(_Snap(sim))
        ns = sim.record.n_samples
        edges = window_edges(a["t"], ns, 0.3, 50)
        last = edges[1:] - 1
        assert len(s["t"]) <= 50 and s["t"][-1] == a["t"][ns - 1] and s["t"][0] >= a["t"][ns - 1] - 0.3
        np.testing.assert_array_equal(s["t"], a["t"][last])
        np.testing.assert_allclose(s["q"], np.degrees(a["q"][last, j]), rtol=1e-12)  # angles drawn in degrees
        np.testing.assert_allclose(s["q_ref"], np.degrees(a["q_ref"][last, j]), rtol=1e-12)
        np.testing.assert_array_equal(s["u"], a["u"][last, j])
        for k in ("q_lo", "q_hi", "u_lo", "u_hi"):
            want = np.degrees(getattr(lim, k)[j]) if k.startswith("q") else getattr(lim, k)[j]
            np.testing.assert_allclose(s[k], np.full(len(last), want), rtol=1e-12)
        plots.update(_Snap(sim))
        x, q, q_ref, q_lo, q_hi = plots.position.data
        np.testing.assert_array_equal(q, s["q"])
        assert f"J{j + 1}" in plots.position.title and f"J{j + 1}" in plots.torque.title
        np.testing.assert_array_equal(plots.torque.data[1], s["u"])


def test_joint_limits_follow_a_retune(gui):
    preset = load_preset("iiwa14_hold")
    sim = Simulation(preset, duration=0.4)
    sim.advance(400)
    hi = list(preset.limits.u_hi)
    hi[2] = 0.5 * hi[2]
    sim.retune(load_preset("iiwa14_hold", [f"limits.u_hi={hi}"]))
    sim.advance(400)
    plots = JointPlots(gui, window_s=10.0, max_points=100)
    plots.joint = 2
    s = plots.series(_Snap(sim))
    assert s["u_hi"][0] == preset.limits.u_hi[2] and s["u_hi"][-1] == hi[2]


def _labels(lo: float, hi: float, space_px: float = 30.0, dim_px: float = 250.0) -> list[str]:
    """The tick labels uPlot would print on [lo, hi]: the first step with room, each tick with 3 decimals at most."""
    incr = next(i for i in TICK_INCRS if i * dim_px / (hi - lo) >= space_px)
    k = np.arange(np.ceil(lo / incr - 1e-9), np.floor(hi / incr + 1e-9) + 1)
    return [f"{v:.3f}".rstrip("0").rstrip(".") for v in np.round(k * incr, 3)]


@pytest.mark.parametrize("lo,hi", [(0.1, 0.1003), (0.0999, 0.1001), (12.3451, 12.3456), (0.0, 2e-4), (0.0, 3.0), (-150.0, 150.0)])
def test_tick_labels_are_distinct(lo, hi):
    labels = _labels(lo, hi)
    assert len(set(labels)) == len(labels), labels
    assert len(labels) >= 1 or hi - lo < 1e-3  # narrower than the finest step: no tick rather than repeated ones


def test_tick_steps_print_exactly_with_three_decimals():
    for incr in TICK_INCRS:
        assert abs(round(incr, 3) - incr) < 1e-12 and incr >= 1e-3


@pytest.mark.parametrize("t_now", [0.0, 0.3, 4.49, 5.0, 12.34, 99.99])
def test_the_x_window_is_w_wide_holds_now_and_never_precedes_the_run(t_now):
    lo, hi = x_window(0.0, t_now, 5.0)
    assert hi - lo == pytest.approx(5.0) and lo >= 0.0 and lo <= t_now <= hi
    assert hi - t_now <= X_STEP_FRACTION * 5.0 + 1e-9 or hi == 5.0
    assert x_window(0.0, t_now + 1e-4, 5.0) in ((lo, hi), x_window(0.0, hi + 1e-6, 5.0))  # moves in steps only


def test_every_chart_pins_the_servers_x_window(gui):
    """The browser never ranges x itself (the tab-switch fault): each chart's x scale is a fixed range, the current window."""
    sim = Simulation(load_preset("iiwa14_hold"), duration=8.0)
    sim.advance(int(6.3 / sim.record.arrays["t"][1]))
    live, joints = LivePlots(gui, window_s=5.0, max_points=100), JointPlots(gui, window_s=5.0, max_points=100)
    snap = _Snap(sim)
    live.update(snap)
    joints.update(snap)
    t_now = sim.record.arrays["t"][snap.n_samples - 1]
    want = x_window(0.0, float(t_now), 5.0)
    assert want[0] <= t_now <= want[1]
    for chart in (live.errors, live.input, live.trigger, joints.position, joints.torque):
        x = chart.scales["x"]
        assert x["auto"] is False and tuple(x["range"]) == want, chart.title
        assert chart.data[0][-1] <= want[1] and chart.data[0][-1] >= want[0]
    live.log_scale = True  # the log switch keeps the window
    assert tuple(live.errors.scales["x"]["range"]) == want


def test_pinned_bins_take_the_largest_of_a_in_each_time_bin_and_nan_past_its_end():
    t_a = np.arange(10) * 0.1  # A: samples at 0.0 .. 0.9 s
    y_a = np.array([1.0, 5.0, 2.0, 0.0, 3.0, 4.0, 1.0, 0.0, 9.0, 2.0])
    edges = np.array([0.0, 0.15, 0.45, 0.5, 0.95, 1.5])
    got = pinned_bins(t_a, y_a, edges)
    # [0, .15): 1, 5 -> 5; [.15, .45): 2, 0, 3 -> 3; [.45, .5): none; [.5, .95): 4, 1, 0, 9, 2 -> 9; past A: none
    np.testing.assert_array_equal(got, [5.0, 3.0, np.nan, 9.0, np.nan])


def test_a_pinned_run_adds_its_norm_traces_at_the_same_sim_times_and_goes_again(gui):
    preset = load_preset("iiwa14_hold")
    a_sim = Simulation(preset, duration=0.3)
    a_sim.advance(600)
    b_sim = Simulation(load_preset("iiwa14_hold", ["trigger.alpha=0.05"]), duration=0.4)
    b_sim.advance(800)
    plots = LivePlots(gui, window_s=0.2, max_points=40)
    plots.update(_Snap(b_sim))
    assert len(plots.errors.series) == 3 and len(plots.errors.data) == 3
    plots.update(_Snap(b_sim), pinned=a_sim.record)
    assert [s["label"] for s in plots.errors.series][-1] == "A ||e|| [deg]"
    assert [s["label"] for s in plots.input.series][-1] == "A ||u|| [N m]"
    x, e_b, _, e_a = plots.errors.data
    # B is at 0.2 .. 0.4 s; A ended at 0.3 s: A's trace is there up to its end and NaN past it.
    ra = a_sim.record
    na = ra.n_samples
    t_end_a = ra.arrays["t"][na - 1]
    assert np.all(np.isfinite(e_a[x <= t_end_a - 0.01])) and np.all(np.isnan(e_a[x > t_end_a]))
    # Each of A's values is A's own ||e|| at the same sim times, not B's.
    ea_rows = np.degrees(np.linalg.norm(ra.arrays["q"][:na] - ra.arrays["q_ref"][:na], axis=1))
    j = int(np.flatnonzero(np.isfinite(e_a))[0])
    t0, t1 = x[j], x[j + 1]
    in_bin = (ra.arrays["t"][:na] >= t0) & (ra.arrays["t"][:na] < t1)
    assert e_a[j] == ea_rows[in_bin].max()
    assert not np.allclose(e_a[np.isfinite(e_a)], e_b[np.isfinite(e_a)])
    u_a = plots.input.data[3]
    assert np.all(np.isfinite(u_a[x <= t_end_a - 0.01]))
    # A ends inside the window: its series leaves the y range (its NaN bins made uPlot's range NaN: a blank chart).
    assert plots.errors.series[-1]["auto"] is False and plots.input.series[-1]["auto"] is False
    assert all(s.get("auto", True) for s in plots.errors.series[1:3])  # B's own traces range the axis
    longer = Simulation(preset, duration=0.5)
    longer.advance(1000)
    plots.update(_Snap(b_sim), pinned=longer.record)  # A over the whole window: in the range again
    assert plots.errors.series[-1]["auto"] is True and np.all(np.isfinite(plots.errors.data[3]))
    plots.update(_Snap(b_sim), pinned=None)  # unpinned: A's series go
    assert len(plots.errors.series) == 3 and len(plots.errors.data) == 3 and len(plots.input.series) == 3


# --------------------------------------------------------------------------
# The trigger-test chart: what it is given agrees with the record over the same window


@pytest.fixture(scope="module")
def trigger_run():
    """5 s of fr3_paper_h1 (h = 1 ms), alpha raised at 2.5 s: events at about one instant in ten (the issue's case)."""
    sim = Simulation(load_preset("fr3_paper_h1"), duration=5.0)
    sim.advance(2500)
    sim.retune(load_preset("fr3_paper_h1", ["trigger.alpha=0.04"]))
    sim.advance(2500)
    return sim


def _record_test(sim: Simulation, window_s: float) -> dict[str, np.ndarray]:
    """The trigger test at every instant of the last ``window_s`` s, rebuilt from the record by controller.trigger alone."""
    rec = sim.record
    a, rows = rec.view(), np.arange(rec.n_monitor)
    u = held_input(a["u_c"], a["event"], np.zeros(a["u_c"].shape[1]))
    t = a["t"][a["mon_idx"]]
    alpha, beta0 = rec.in_force(rows, "trigger", "alpha"), rec.in_force(rows, "trigger", "beta0")
    gap, thr = gap_and_threshold(a["u_c"], u, t, alpha=alpha, beta0=beta0, T=float(rec.params["controller"]["T"]))
    w = (t >= a["t"][-1] - window_s) & (rows > 0)  # t = 0 is always an event and no test
    return dict(rows=rows[w], t=t[w], ratio=gap[w] / thr[w], event=a["event"][w])


def test_the_binned_trigger_chart_keeps_the_records_share_of_instants_above_the_threshold(gui, trigger_run):
    window_s, max_points = 4.0, 100
    plots = LivePlots(gui, window_s=window_s, max_points=max_points)
    plots.update(_Snap(trigger_run))
    tb, want = plots.trigger_view, _record_test(trigger_run, window_s)
    assert not tb.exact and len(tb.x) == max_points and tb.tests.sum() == want["rows"].size >= 4000
    above = float(np.mean(want["ratio"] >= 1.0))
    assert 0.02 < above < 0.6  # events happen, and not at most instants
    assert np.all(want["event"] == (want["ratio"] >= 1.0))  # the test is the loop's decision
    # The share drawn, weighted by the instants of each bin, is the record's share over the window.
    assert np.sum(tb.share * tb.tests) / tb.tests.sum() == pytest.approx(100.0 * above, rel=1e-12)
    # Each bin's band is the range of the record's ratios in it; a mark on a bin iff it holds an event.
    owner = np.searchsorted(tb.x, want["t"], side="right") - 1
    for b in (0, 17, max_points // 2, max_points - 1):
        r = want["ratio"][owner == b]
        assert tb.hi[b] == pytest.approx(r.max(), rel=1e-9) and tb.lo[b] == pytest.approx(r.min(), rel=1e-9)
    has_event = np.bincount(owner, weights=want["event"], minlength=max_points) > 0
    np.testing.assert_array_equal(np.isfinite(tb.event), has_event)
    # The old chart drew each bin at its largest ratio: above the threshold in far more bins than instants.
    assert np.mean(tb.hi >= 1.0) > above + 0.2
    # What the browser is sent: t, the band's two edges, the threshold 1, the marks, the share.
    x, hi, lo, one, ev, share = plots.trigger.data
    np.testing.assert_array_equal(hi, tb.hi)
    np.testing.assert_array_equal(share, tb.share)
    assert np.all(one == 1.0) and plots.trigger.bands[0]["series"] == (1, 2)
    assert "range per bin" in plots.trigger.title


def test_a_short_window_draws_the_record_itself_with_every_event_marked(gui, trigger_run):
    window_s = 0.08  # 80 instants, fewer than the points
    plots = LivePlots(gui, window_s=window_s, max_points=100)
    plots.update(_Snap(trigger_run))
    tb, want = plots.trigger_view, _record_test(trigger_run, window_s)
    assert tb.exact and "every instant" in plots.trigger.title
    np.testing.assert_array_equal(tb.x, want["t"])
    np.testing.assert_allclose(tb.hi, want["ratio"], rtol=1e-9)
    np.testing.assert_array_equal(tb.hi, tb.lo)
    np.testing.assert_array_equal(np.isfinite(tb.event), want["event"])
    assert want["event"].any() and not want["event"].all()
    assert np.mean(tb.hi >= 1.0) == np.mean(want["ratio"] >= 1.0)  # the drawn share is the record's
    assert np.all(np.isnan(tb.share))  # one instant a bin: the marks say it


def test_the_trigger_chart_draws_a_threshold_of_zero_capped_and_counts_it_above():
    ratio = np.array([np.inf, 0.5, np.inf, 2.0, 0.1, 0.2])  # row 0: t = 0, no test
    event = np.array([True, False, True, True, False, False])
    tb = trigger_bins(ratio, event, np.arange(6), np.arange(6) * 0.1, 0, 6, 3)
    np.testing.assert_array_equal(tb.tests, [1, 2, 2])
    np.testing.assert_array_equal(tb.share, [0.0, 100.0, 0.0])
    np.testing.assert_array_equal(tb.hi, [0.5, RATIO_CAP, 0.2])
    np.testing.assert_array_equal(np.isfinite(tb.event), [True, True, False])  # row 0's event: its bin, at its test


def _hue(colour: str) -> tuple[float, float]:
    """(hue [deg], saturation) of ``#rrggbb``."""
    import colorsys

    r, g, b = (int(colour[i : i + 2], 16) / 255 for i in (1, 3, 5))
    h, _, s = colorsys.rgb_to_hls(r, g, b)
    return 360.0 * h, s


def test_one_colour_per_run_violet_is_a_alone(server, trigger_run):
    """A is violet in every chart and in the scene; no trace of the running run B is drawn in a violet."""
    from ui import _scene
    from ui.panels.base import PanelContext
    from ui.panels.concepts import ConceptsPanel

    assert A_COLOR == "#{:02x}{:02x}{:02x}".format(*_scene._PINNED_RGB)
    a_hue, _ = _hue(A_COLOR)
    live, joints = LivePlots(server.gui), JointPlots(server.gui)
    live.update(_Snap(trigger_run), pinned=trigger_run.record)  # with A's traces
    charts = [live.errors, live.input, live.trigger, joints.position, joints.torque]

    class _S:  # what ConceptsPanel.setup reads
        preset = load_preset("fr3_paper_h1")
        now = None

    concepts = ConceptsPanel(PanelContext.__new__(PanelContext), server.gui.add_panel())
    concepts.setup(server.gui, _S())
    charts += [concepts.tbg_plot, concepts.beta_plot]
    seen_a = 0
    for chart in charts:
        for s in chart.series[1:]:
            stroke = s.get("stroke")
            if not stroke or not stroke.startswith("#"):
                continue
            hue, sat = _hue(stroke)
            if s["label"].startswith("A "):
                seen_a += 1
                assert stroke == A_COLOR, (chart.title, s["label"])
            elif sat > 0.2:
                assert abs((hue - a_hue + 180) % 360 - 180) > 35, (chart.title, s["label"], stroke)
    assert seen_a == 2  # A's ||e|| and ||u||
