"""The classroom's shared budget of simulated time (``server.live.session.pace``) and a seat's memory bound.

The allocator is tested on a fake clock (no wall-clock assertion); one short
integration test runs real sessions with generous bounds.
"""

from __future__ import annotations

import pytest

from server.engine.record import RunRecord, monitor_rows
from server.engine.simulation import Simulation, run_nbytes
from server.live import classroom as classroom_mod
from server.live.classroom import KEPT_SHARE, RUN_SHARE, Classroom, machine_memory, seat_memory
from server.live.runs import RunHistory, RunSummary
from server.live.session import LiveSession, check_live_run
from server.live.session import runner as runner_mod
from server.live.session.pace import SPEED_CAP, Share, SharedBudget, calibrate, speed_levels
from server.live.session.settings import longest_live_s
from server.schema import PresetError, load_preset


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _running(budget: SharedBudget, clock: FakeClock, costs: list[float], speeds: list[float] | None = None) -> list[Share]:
    """Shares of the given costs, each asking its speed (1x by default) now; the allocation computed afresh."""
    shares = [budget.share() for _ in costs]
    for s, c in zip(shares, costs):
        s.cost = c
    for s, v in zip(shares, speeds or [1.0] * len(costs)):
        s.speed(v)
    clock.now += 1.0  # past the allocation's refresh
    budget.changed()
    for s, v in zip(shares, speeds or [1.0] * len(costs)):
        s.speed(v)
    return shares


def test_speed_levels_give_each_its_asked_speed_or_one_common_level():
    assert speed_levels([1.0, 1.0], [0.1, 0.1], 1.0) == [1.0, 1.0]
    assert speed_levels([1.0, 1.0, 1.0], [0.6, 0.3, 0.3], 0.6) == pytest.approx([0.5, 0.5, 0.5])  # costs differ: speeds not
    assert speed_levels([0.1, 1.0, 1.0], [0.5, 0.5, 0.5], 0.55) == pytest.approx([0.1, 0.5, 0.5])
    got = speed_levels([0.2, 0.5, 1.0, 3.0], [0.1, 0.2, 0.3, 0.4], 0.5)
    assert sum(c * v for c, v in zip([0.1, 0.2, 0.3, 0.4], got)) == pytest.approx(0.5)  # all the cores, no more
    assert got[:2] == [0.2, 0.5] and got[2] == got[3] == pytest.approx(0.38 / 0.7)


def test_seats_the_machine_cannot_all_hold_at_real_time_all_get_the_same_rate():
    clock = FakeClock()
    budget = SharedBudget(0.6, clock=clock)
    shares = _running(budget, clock, [0.05] * 30)  # need 1.5 cores
    rates = [s.rate for s in shares]
    assert max(rates) - min(rates) < 1e-9
    assert rates[0] == pytest.approx(0.6 / 1.5)
    assert shares[0].speed(1.0) == pytest.approx(0.4)  # the speed the loop paces at
    assert shares[0].speed(2.0) == pytest.approx(0.8)  # its rate of what it asks (until the next allocation)


def test_seats_it_can_hold_run_at_real_time_and_seats_of_unlike_costs_slow_alike():
    clock = FakeClock()
    budget = SharedBudget(0.6, clock=clock)
    shares = _running(budget, clock, [0.05] * 10)  # need 0.5 cores
    assert all(s.rate == 1.0 for s in shares)
    assert all(s.speed(1.0) == 1.0 for s in shares)
    clock2 = FakeClock()
    mixed = SharedBudget(0.6, clock=clock2)
    shares = _running(mixed, clock2, [0.04 + 0.002 * i for i in range(30)])  # measured costs scatter
    assert {round(s.rate, 9) for s in shares} == {round(0.6 / sum(0.04 + 0.002 * i for i in range(30)), 9)}


def test_a_paused_seat_needs_nothing_and_a_seat_that_leaves_frees_its_part():
    clock = FakeClock()
    budget = SharedBudget(0.6, clock=clock)
    shares = _running(budget, clock, [0.05] * 24)  # need 1.2: rate 0.5
    assert shares[0].rate == pytest.approx(0.5)
    clock.now += 4.0  # half of them stop asking (paused: the loop waits without asking its speed)
    for s in shares[:12]:
        s.speed(1.0)
    clock.now += 1.0
    assert shares[0].speed(1.0) == 1.0  # 12 x 0.05 = 0.6: all of them hold real time
    for s in shares[:6]:
        s.leave()
    assert budget.shares == 18


def test_an_unpaced_seat_counts_as_asking_the_top_speed_and_gets_what_the_others_leave():
    clock = FakeClock()
    budget = SharedBudget(0.6, clock=clock)
    fast, *slow = _running(budget, clock, [0.01] * 5, [float("inf")] + [1.0] * 4)
    assert all(s.rate == 1.0 for s in slow)  # 0.04 cores
    assert fast.speed(float("inf")) == pytest.approx((0.6 - 0.04) / 0.01)
    assert fast.speed(float("inf")) < SPEED_CAP


def test_a_shares_cost_is_measured_from_what_its_segments_spent():
    clock = FakeClock()
    budget = SharedBudget(0.6, cost=0.02, clock=clock)
    s = budget.share()
    assert s.cost == 0.02  # the calibration until measured
    for _ in range(100):  # 0.04 s simulated for 0.002 s of CPU, every 0.04 s
        s.spent(0.04, 0.002)
        clock.now += 0.04
    assert s.cost == pytest.approx(0.05, rel=0.05)
    with pytest.raises(ValueError, match="cores"):
        SharedBudget(0.0)


def test_sessions_in_a_budget_slow_alike_and_never_stall(monkeypatch):
    """Integration (generous bounds): a budget too small for both halves their rate; neither stalls."""
    preset = load_preset("iiwa14_hold", ["simulation.duration=30"])
    cost = calibrate(preset)
    assert cost > 0
    budget = SharedBudget(cores=cost * 1.0, cost=cost)  # two seats need twice that: about 0.5x each
    sessions = [LiveSession(preset, speed=1.0, tick_s=0.04) for _ in range(2)]
    try:
        for s in sessions:
            s.set_pace(budget.share())
            s.start()
        import time

        time.sleep(1.0)
        t0, w0 = [s.snapshot().t for s in sessions], time.perf_counter()
        time.sleep(2.0)
        t1, w1 = [s.snapshot().t for s in sessions], time.perf_counter()
        rtf = [(b - a) / (w1 - w0) for a, b in zip(t0, t1)]
        assert all(0.05 < r < 0.85 for r in rtf), rtf  # slowed, not stalled
        assert min(rtf) > 0.5 * max(rtf), rtf
        assert all(s.snapshot().rate < 0.9 for s in sessions)
        from server.live.api.routes.status import state_of

        assert state_of(sessions[0])["budget_rate"] < 0.9  # GET /api/state says so too
    finally:
        for s in sessions:
            s.stop()
    assert budget.shares == 0  # a stopped session leaves its share


def test_a_loop_that_comes_back_later_than_its_catch_up_limit_still_advances(monkeypatch, wait_for):
    """The stall of 30 iiwa14_paper seats: every iteration found the loop behind, dropped the lag and waited again."""
    monkeypatch.setattr(runner_mod, "_BEHIND_S", 1e-9)  # every iteration is "behind"
    with LiveSession(load_preset("iiwa14_hold", ["simulation.duration=5"]), speed=1.0) as s:
        wait_for(lambda: s.snapshot().t > 0.05, timeout=20, what="the run advances")


def test_the_classroom_gives_each_seat_a_share_and_the_table_its_rate():
    c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.5"]))
    try:
        c.join()
        c.join()
        assert c.budget.shares == 2
        row = c.table()[0]
        assert row["rate"] == 1.0 and "rtf" in row
    finally:
        c.close()
    assert c.budget.shares == 0


# -- a seat's memory ---------------------------------------------------------------


def _run_arrays_nbytes(sim: Simulation) -> int:
    return sim.record.nbytes() + int(sim.noise_q.nbytes + sim.noise_dq.nbytes)


@pytest.mark.parametrize("overrides", [[], ["trigger.mode=cetc"], ["simulation.noise.q_std=1e-5"]])
def test_run_nbytes_is_what_a_run_allocates(overrides):
    p = load_preset("iiwa14_paper", ["simulation.duration=0.2", *overrides])
    sim = Simulation(p)
    assert _run_arrays_nbytes(sim) == run_nbytes(p)


def test_the_longest_live_run_of_iiwa14_paper_fits_a_seat_and_40_seats_fit_in_half_the_memory():
    p = load_preset("iiwa14_paper")
    c = Classroom(p, session_factory=lambda p: None)  # noqa: ARG005 (no seat joins)
    assert c.max_sessions == 40 and c.seat_bytes == seat_memory(40)
    longest = longest_live_s(p, c.run_bytes)
    assert longest > p.simulation.duration  # the shipped run fits
    at_longest = load_preset("iiwa14_paper", [f"simulation.duration={longest:.6g}"])
    check_live_run(at_longest, c.run_bytes)  # allowed
    n = int(round(at_longest.simulation.duration / at_longest.simulation.dt))
    # The record as a run allocates it (np.zeros: no page is touched), its arrays' nbytes.
    rec = RunRecord.allocate(n, monitor_rows(n, at_longest.to_params().steps_per_monitor), 7, noise=False, params={})
    assert rec.nbytes() == run_nbytes(at_longest)
    kept = KEPT_SHARE * c.seat_bytes  # the finished runs' records at most (RunHistory's budget)
    assert rec.nbytes() + kept <= (RUN_SHARE + KEPT_SHARE) * c.seat_bytes
    assert 40 * c.seat_bytes <= machine_memory() / 2
    longer = load_preset("iiwa14_paper", [f"simulation.duration={longest * 1.05:.6g}"])
    with pytest.raises(PresetError, match=r"simulation\.duration.*allowed: \(0, "):
        check_live_run(longer, c.run_bytes)


def test_a_seat_refuses_a_change_whose_record_would_not_fit(monkeypatch):
    c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.5"]), seat_bytes=40 * 2**20)
    try:
        seat = c.join()
        with pytest.raises(PresetError, match=r"simulation\.duration = 60.*seat of this classroom holds 24 MB"):
            seat.session.patch({"simulation": {"duration": 60.0}})
        with pytest.raises(PresetError, match="simulation.duration"):
            Classroom(load_preset("iiwa14_paper"), seat_bytes=40 * 2**20)
        assert c.broadcast(body={"simulation": {"duration": 2.0}}) == {seat.code: None}
    finally:
        c.close()


def test_a_kept_record_alone_over_the_budget_is_not_kept_its_summary_is():
    def run(rid: int, nbytes: int) -> RunSummary:
        rec = RunRecord(arrays={"t": bytearray_array(nbytes)}, params={}, n_samples=nbytes // 8)
        return RunSummary(rid, "x", {}, "end", 0.0, 1.0, {}, rec)

    h = RunHistory(max_record_bytes=10_000)
    h.add(run(1, 4_000))
    h.add(run(2, 20_000))
    assert [r.record is not None for r in h.list()] == [True, False]


def bytearray_array(nbytes: int):
    import numpy as np

    return np.zeros(nbytes // 8)


def test_the_seat_memory_is_half_the_machine_over_the_seats():
    assert seat_memory(40, total=24 * 2**30) == 24 * 2**30 // 80
    assert classroom_mod.seat_memory(10, total=1000) == 50


def test_when_the_machine_gives_the_loops_less_the_budget_gives_less_and_grows_back():
    clock = FakeClock()
    budget = SharedBudget(0.6, cost=0.05, clock=clock)
    shares = _running(budget, clock, [0.05] * 10)  # need 0.5 of 0.6: real time
    assert all(s.rate == 1.0 for s in shares)

    def window(achieved: float, cpu_per_sim: float) -> None:  # 0.6 s of the clock, every share
        for _ in range(4):
            clock.now += 0.2
            for s in shares:
                s.speed(1.0)
                s.spent(0.2 * achieved, 0.2 * achieved * cpu_per_sim)

    for _ in range(10):  # the machine gives the loops 0.25 cores: each runs at half speed at most
        window(min(0.5, shares[0].paced), 0.05)
    # What they get, and a little more to find out whether the machine gives more again
    # (from 0.2625 up to one growth step above it, where the loops fall short again).
    assert 0.25 <= budget.capacity <= 0.2625 * 1.25 + 1e-9
    assert len({round(s.speed(1.0), 9) for s in shares}) == 1  # all alike
    for _ in range(40):  # they keep up with what they are given: the capacity grows back to cores
        window(shares[0].paced, 0.05)
    assert budget.capacity == pytest.approx(0.6)
    assert shares[0].speed(1.0) == 1.0


def test_a_pause_or_a_new_run_is_not_falling_short_and_one_short_window_costs_little():
    clock = FakeClock()
    budget = SharedBudget(0.6, cost=0.05, clock=clock)
    (s,) = _running(budget, clock, [0.05])
    s.spent(0.04, 0.002)
    clock.now += 2.0  # paused (or a new run built) for 2 s, then it runs on at its speed
    s.hold()
    for _ in range(15):
        s.speed(1.0)
        s.spent(0.04, 0.002)
        clock.now += 0.04
    assert s.short is False
    s.spent(0.0, 0.0)  # a window with nothing simulated (a slow machine, by chance): it falls short
    clock.now += 0.6
    s.spent(0.01, 0.0005)
    assert s.short is True
    clock.now += 0.6
    s.speed(1.0)
    s.speed(1.0)
    assert s.short is None  # counted once
    assert budget.capacity == pytest.approx(0.75 * 0.6)  # at most a quarter less per allocation


def test_a_long_starvation_slows_the_seats_but_never_stops_them_and_they_are_back_within_seconds():
    # Every seat's run built at once (the IK of 30 references) starves the loops for many seconds: the budget
    # falls to its floor, not to nothing (the seats read 0.00x and stood still for the whole bench), and once
    # the loops keep up again it is back at its cores within about 7 s of the clock.
    clock = FakeClock()
    budget = SharedBudget(0.6, cost=0.05, clock=clock)
    shares = _running(budget, clock, [0.05] * 10)

    def window(achieved: float) -> None:
        for _ in range(3):
            clock.now += 0.2
            for s in shares:
                s.speed(1.0)
                s.spent(0.2 * achieved, 0.2 * achieved * 0.05)

    for _ in range(60):  # 36 s in which the loops get almost nothing
        window(0.001)
    assert budget.capacity == pytest.approx(0.1 * 0.6)
    assert min(s.speed(1.0) for s in shares) >= 0.1 * 0.6 / (10 * 0.05) * 0.99  # slowed alike, not stopped
    t0 = clock.now
    while budget.capacity < 0.6 - 1e-9 and clock.now - t0 < 30.0:
        window(shares[0].paced)
    assert clock.now - t0 <= 8.0, f"back at its cores only after {clock.now - t0:.1f} s"
    assert shares[0].speed(1.0) == 1.0
