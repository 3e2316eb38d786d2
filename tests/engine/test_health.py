"""The health verdict (server.engine.health) on real short runs."""

from __future__ import annotations

import numpy as np
import pytest

from server.engine.health import CHATTER_FRACTION, HealthMonitor, health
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


@pytest.mark.parametrize("name", ["iiwa14_paper", "fr3_paper_h1", "fr3_paper_h2_payload"])
def test_the_papers_defaults_are_green(name: str, iiwa_default: RunResult) -> None:
    run = iiwa_default if name == "iiwa14_paper" else simulate(load_preset(name))
    v = health(run.record, run.preset.to_params())
    assert v.level == "green", v.headline()
    assert v.worst is None and v.cause == ""
    # Saturation before T is shown (info) but does not colour the verdict.
    assert all(f.level == "info" and f.kind == "saturation" and f.phase == "transient" for f in v.findings)


def test_chattering_and_near_barrier_are_amber(iiwa_default: RunResult) -> None:
    """The rules on a copy of a healthy record: events at every instant after T; ||xi|| at 0.95 omega."""
    params = iiwa_default.preset.to_params()
    a = {k: v.copy() for k, v in iiwa_default.record.view().items()}
    t_mon = a["t"][a["mon_idx"]]
    a["event"][t_mon >= 6.0] = True
    v = health(a, params)
    assert v.level == "amber" and v.worst is not None and v.worst.kind == "chattering"
    # The first 1 s window with > 90 %: mostly after 6 s (about half the instants had an event before).
    assert 6.5 < v.worst.first_s <= 7.0
    assert CHATTER_FRACTION < 1.0 and "100 %" in v.worst.text
    b = {k: v.copy() for k, v in iiwa_default.record.view().items()}
    j = int(np.searchsorted(t_mon, 5.0))
    b["xi"][j] = 0.95 * params.law.omega * b["xi"][j] / np.linalg.norm(b["xi"][j])
    v = health(b, params)
    assert v.level == "amber" and v.worst is not None and v.worst.kind == "xi_near" and v.worst.count == 1
    assert v.worst.first_s == pytest.approx(t_mon[j])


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
