"""The health verdict (server.engine.health) on real short runs."""

from __future__ import annotations

import numpy as np
import pytest

from server.engine.health import CHATTER_FRACTION, XI_NEAR, HealthMonitor, health
from server.engine.simulation import RunResult, simulate
from server.schema import Preset, load_preset, preset_from_dict


def _with(name: str, **sections: dict) -> Preset:
    d = load_preset(name).model_dump(mode="json")
    for sec, values in sections.items():
        d[sec].update(values)
    return preset_from_dict(d, source="test")


@pytest.fixture(scope="module")
def h1ms() -> RunResult:
    """The issue's unhealthy case: iiwa14_paper at h = 1 ms (5x the paper's), 2 s."""
    return simulate(_with("iiwa14_paper", trigger={"h": 0.001}), duration=2.0)


@pytest.fixture(scope="module")
def iiwa_default() -> RunResult:
    return simulate(load_preset("iiwa14_paper"))


def test_h_1ms_is_red_within_2_s_with_h_as_the_cause(h1ms: RunResult) -> None:
    p = h1ms.preset
    v = health(h1ms.record, p.to_params(), paper_h=load_preset("iiwa14_paper").trigger.h)
    assert v.level == "red"
    w = v.worst
    assert w is not None and w.kind == "breach" and w.level == "red"
    assert w.count == h1ms.metrics["barrier_breaches"] > 0  # the metrics' count, same definition
    assert w.first_s == pytest.approx(h1ms.metrics["barrier_breach_times"]["first_s"])
    assert w.first_s < 0.1
    assert "h = 1 ms is 5x the paper's 0.2 ms" in v.cause and "try h <= 0.5 ms" in v.cause
    assert v.headline().startswith("🔴 red: ")
    # The velocity limits go before T: amber (the start-up transient), counted as the metrics count them.
    dq = next(f for f in v.findings if f.kind == "dq")
    assert dq.level == "amber" and dq.phase == "transient" and dq.count == h1ms.metrics["violations"]["dq"]
    # Judged up to 0.5 s only, it is red already.
    early = health(h1ms.record, p.to_params(), t_now=0.5)
    assert early.level == "red" and early.t_s <= 0.5 + 1e-9
    assert "h = 1 ms:" in early.cause  # no paper h given: the cause names h alone
    d = v.as_dict()
    assert d["level"] == "red" and d["findings"][0]["kind"] == "breach" and d["cause"] == v.cause


def test_the_incremental_monitor_equals_one_reading(h1ms: RunResult) -> None:
    rec, params = h1ms.record, h1ms.preset.to_params()
    a = rec.view()
    mon = HealthMonitor(params)
    for ns in (1, 777, 5000, 12_345, rec.n_samples):
        nm = int(np.searchsorted(a["mon_idx"], ns, side="left"))
        mon.feed(a, ns, nm)
    inc, once = mon.verdict(), health(rec, params)
    assert inc == once


@pytest.fixture(scope="module")
def fr3_default() -> RunResult:
    return simulate(load_preset("fr3_paper_h1"))


@pytest.mark.parametrize("name", ["fr3_paper_h1", "fr3_paper_h2_payload"])
def test_the_papers_fr3_defaults_are_green(name: str, fr3_default: RunResult) -> None:
    run = fr3_default if name == "fr3_paper_h1" else simulate(load_preset(name))
    v = health(run.record, run.preset.to_params())
    assert v.level == "green", v.headline()
    assert v.worst is None and v.cause == ""
    # No thin margin: ||xi|| below 0.8 omega, no two events one period apart after T (the payload case's
    # smallest inter-event time is h, in its transient: by design, not judged).
    assert run.metrics["max_xi_over_omega"] < XI_NEAR and _steady_intervals_at_h(run)[0] == 0
    # Saturation before T is shown (info) but does not colour the verdict.
    assert all(f.level == "info" and f.kind == "saturation" and f.phase == "transient" for f in v.findings)


def _steady_intervals_at_h(run: RunResult) -> tuple[int, float]:
    """(how many inter-event intervals lying after T are one period h, the later event's time of the first), from the events."""
    a, p = run.record.view(), run.preset
    t_ev = a["t"][a["mon_idx"][a["event"].astype(bool)]]
    t_ev = t_ev[t_ev >= p.controller.T - 0.5 * p.simulation.dt]
    at_h = np.flatnonzero(np.diff(t_ev) < 1.5 * p.trigger.h)
    return int(at_h.size), float(t_ev[at_h[0] + 1]) if at_h.size else np.inf


def test_the_papers_iiwa_case_is_amber_with_its_trigger_at_its_floor(iiwa_default: RunResult) -> None:
    """h = 2 dt: events one period apart after T, the smallest inter-event time h; trigger.h named."""
    v = health(iiwa_default.record, iiwa_default.preset.to_params())
    assert v.level == "amber" and v.cause == "", v.headline()
    w = v.worst
    assert w is not None and w.kind == "floor" and w.phase == "steady" and w.setting == "trigger.h"
    n, first = _steady_intervals_at_h(iiwa_default)
    assert w.count == n > 1000 and w.first_s == pytest.approx(first)
    assert iiwa_default.metrics["iet_min_s"] == pytest.approx(iiwa_default.preset.trigger.h)
    assert v.headline().startswith(f"🟠 amber: trigger at its floor (min inter-event time after T = h = 0.2 ms: {n:,} events")
    assert "trigger.h sets the floor" in w.text and v.short() == "trigger at its floor"  # the label over the arm
    assert v.as_dict()["findings"][0]["setting"] == "trigger.h"
    # Its ||xi|| stays below 0.8 omega: the floor is its one thin margin.
    assert [f.kind for f in v.findings if f.level != "info"] == ["floor"]


def test_the_floor_is_judged_after_T_only_and_not_for_a_comparison_controller(fr3_default: RunResult) -> None:
    """Two events one period apart on a copy of the (green) FR3 record: amber after T, nothing before T."""
    params = fr3_default.preset.to_params()
    a0 = fr3_default.record.view()
    t_mon = a0["t"][a0["mon_idx"]]

    def pair_at(t_s: float) -> tuple[dict, int]:
        a = {k: v.copy() for k, v in a0.items()}
        j = int(np.searchsorted(t_mon, t_s))
        a["event"][j - 5 : j + 6] = False
        a["event"][j : j + 2] = True
        return a, j

    after, j = pair_at(7.0)
    v = health(after, params)
    assert v.level == "amber" and v.worst is not None and v.worst.kind == "floor"
    assert v.worst.count == 1 and v.worst.first_s == pytest.approx(t_mon[j + 1])
    assert "h = 1 ms" in v.worst.text
    assert health(pair_at(2.0)[0], params).level == "green"  # the transient: the trigger at every instant by design
    # A comparison controller's trigger is its own: not judged on the paper's h.
    assert all(f.kind != "floor" for f in health(after, params, baseline="wang2022").findings)
    # Read incrementally, split between the two events: the same verdict.
    mon = HealthMonitor(params)
    for nm in (j - 3, j + 1):
        mon.feed(after, int(after["mon_idx"][nm - 1]) + 1, nm)
    assert mon.feed(after).verdict() == v


def test_thin_margin_to_the_barrier_is_amber_above_0_8(fr3_default: RunResult) -> None:
    """||xi|| / omega at one instant of a copy of the green FR3 record: 0.8 is not above, 0.81 is."""
    params = fr3_default.preset.to_params()
    assert XI_NEAR == 0.8
    t_mon = fr3_default.record.view()["t"][fr3_default.record.view()["mon_idx"]]
    j = int(np.searchsorted(t_mon, 5.0))

    def at(ratio: float):
        b = {k: v.copy() for k, v in fr3_default.record.view().items()}
        b["xi"][j] = ratio * params.law.omega * b["xi"][j] / np.linalg.norm(b["xi"][j])
        return health(b, params)

    assert at(0.8).level == "green"
    v = at(0.81)
    assert v.level == "amber" and v.worst is not None and v.worst.kind == "xi_near" and v.worst.count == 1
    assert v.worst.first_s == pytest.approx(t_mon[j])
    assert v.worst.text.startswith("max ‖xi‖ / omega = 0.81 (> 0.8 at 1 instant; omega = 5 rad/s): the barrier is close")
    assert at(1.0).worst.kind == "breach"  # at omega: a breach, red, not a thin margin


@pytest.fixture(scope="module")
def thin_barrier() -> RunResult:
    """The shipped FR3 case with the barrier's gain rho 30x smaller: ||xi|| reaches 0.86 omega, no breach."""
    return simulate(load_preset("fr3_paper_h1", ["controller.rho=0.15"]))


def test_a_run_that_reaches_0_8_of_the_barrier_reads_amber_with_the_margin_named(thin_barrier: RunResult) -> None:
    m = thin_barrier.metrics
    assert XI_NEAR < m["max_xi_over_omega"] < 1.0 and m["barrier_breaches"] == 0
    v = health(thin_barrier.record, thin_barrier.preset.to_params(), duration=thin_barrier.preset.simulation.duration)
    assert v.level == "amber" and v.cause == "", v.headline()
    w = v.worst
    assert w is not None and w.kind == "xi_near" and w.setting == "controller.omega, controller.rho"
    assert f"max ‖xi‖ / omega = {m['max_xi_over_omega']:.2f} (> 0.8 at " in w.text
    assert "raise controller.omega (its radius) or controller.rho (its gain)" in w.text
    assert v.headline().startswith(f"🟠 amber: max ‖xi‖ / omega = {m['max_xi_over_omega']:.2f} (> 0.8")
    assert v.short() == f"max ‖xi‖ / omega = {m['max_xi_over_omega']:.2f}"
    # Its one thin margin: its events are never one period apart.
    assert [f.kind for f in v.findings if f.level != "info"] == ["xi_near"]
    assert v.as_dict()["findings"][0]["setting"] == "controller.omega, controller.rho"


def test_chattering_is_amber(iiwa_default: RunResult) -> None:
    """Events at every instant after 6 s on a copy of the paper's iiwa record."""
    params = iiwa_default.preset.to_params()
    a = {k: v.copy() for k, v in iiwa_default.record.view().items()}
    t_mon = a["t"][a["mon_idx"]]
    a["event"][t_mon >= 6.0] = True
    v = health(a, params)
    assert v.level == "amber"
    c = next(f for f in v.findings if f.kind == "chattering")
    # The first 1 s window with > 90 %: mostly after 6 s (about half the instants had an event before).
    assert c.level == "amber" and 6.5 < c.first_s <= 7.0
    assert CHATTER_FRACTION < 1.0 and "100 %" in c.text


def test_saturation_and_limits_after_T_are_red_with_their_causes(iiwa_default: RunResult) -> None:
    params = iiwa_default.preset.to_params()
    a = {k: v.copy() for k, v in iiwa_default.record.view().items()}
    t_mon = a["t"][a["mon_idx"]]
    a["u_c"][t_mon >= 6.0, 1] = params.limits.u_hi[1]
    v = health(a, params)
    assert v.level == "red" and v.worst is not None and v.worst.kind == "saturation"
    assert v.worst.first_s == pytest.approx(6.0, abs=1e-3)
    assert "torque limits hit" in v.cause and "lower K or rho" in v.cause
    # With a comparison controller running, the cause names it, not the law's settings.
    assert "comparison controller wang2022" in health(a, params, baseline="wang2022").cause
    b = {k: v.copy() for k, v in iiwa_default.record.view().items()}
    b["q"][b["t"] >= 8.0, 3] = params.limits.q_hi[3] + 0.01
    v = health(b, params)
    assert v.level == "red" and v.worst is not None and v.worst.kind == "q" and v.worst.phase == "steady"
    assert "q limits left after T" in v.cause


@pytest.fixture(scope="module")
def short_default() -> RunResult:
    """The teacher's case: the paper's iiwa case (T = 4 s, healthy) run for 2 s only."""
    return simulate(load_preset("iiwa14_paper"), duration=2.0)


def test_a_run_that_ends_before_T_is_amber_and_says_nothing_after_T_was_checked(short_default: RunResult) -> None:
    rec, params = short_default.record, short_default.preset.to_params()
    assert params.law.T == 4.0
    assert health(rec, params).level == "green"  # its end unknown: nothing wrong in what was read
    v = health(rec, params, duration=2.0)
    assert v.level == "amber" and v.worst is not None and v.worst.kind == "before_T" and v.cause == ""
    assert v.headline() == (
        "🟠 amber: the run ended before T (at t = 2 s, T = 4 s): nothing after T was checked "
        "(limits and saturation in the steady state, chattering)"
    )
    assert "healthy" not in v.headline() and v.short() == "the run ended before T"
    assert v.as_dict()["findings"][0]["kind"] == "before_T"
    # While it runs, the verdict says so from the start: the run will end before T.
    a = rec.view()
    mon = HealthMonitor(params, duration=2.0).feed(a, 5000, int(np.searchsorted(a["mon_idx"], 5000, side="left")))
    going = mon.verdict()
    assert going.level == "amber" and going.worst is not None and "the run ends before T" in going.worst.text
    assert "nothing after T will be checked" in going.worst.text
    # A run that goes past T is not marked, even while it is still before T.
    assert HealthMonitor(params, duration=4.0).feed(a).verdict().level == "green"
    # A real finding still comes first: the short run's note follows it.
    b = {k: v.copy() for k, v in a.items()}
    b["q"][b["t"] >= 1.0, 3] = params.limits.q_hi[3] + 0.01
    both = health(b, params, duration=2.0)
    assert [f.kind for f in both.findings if f.level != "info"] == ["q", "before_T"]


def test_the_live_session_of_a_run_shorter_than_T_ends_amber(live_session, wait_for) -> None:
    """``LiveSession.health()`` knows when its run ends: a 2 s run of the iiwa case (T = 4 s) is amber, not green."""
    s = live_session(_with("iiwa14_paper", simulation={"duration": 2.0}), speed=float("inf"), loop_runs=False, start=True)
    wait_for(lambda: s.snapshot().done, 120.0, what="the 2 s run to end")
    v = s.health()
    assert v.level == "amber" and v.worst is not None and v.worst.kind == "before_T", v.headline()
    assert "the run ended before T (at t = 2 s, T = 4 s): nothing after T was checked" in v.headline()


def test_the_live_sessions_verdict_is_the_records(live_session, wait_for) -> None:
    """``LiveSession.health()``: read incrementally as the run goes, equal to one reading of its record; a reset starts over."""
    s = live_session(_with("iiwa14_paper", trigger={"h": 0.001}), paused=True, loop_runs=False)
    assert s.health().level == "green"  # nothing simulated yet
    s.start()
    for periods in (5, 40, 300):
        s.step(periods)
        n = s.snapshot().n_monitor
        wait_for(lambda n=n: s.snapshot().n_monitor >= n + periods, what="the steps")
        v = s.health()
        snap = s.snapshot()
        assert v is s.health()  # cached per snapshot
        once = health(snap.view(), s.simulation.params0, paper_h=0.0002)
        assert v == once
    assert v.level == "red" and v.worst is not None and v.worst.kind == "breach"
    assert "5x the paper's 0.2 ms" in v.cause  # the shipped preset's h
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 1 and s.snapshot().n_samples == 0, what="the reset")
    assert s.health().level == "green"
