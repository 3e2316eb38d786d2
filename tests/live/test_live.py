"""The live session: retunes at monitoring instants, refusals that lose nothing, run control, pacing."""

from __future__ import annotations

import dataclasses
import io
import math
import threading
import time

import numpy as np
import pytest

from server.engine.record import load_run
from server.engine.record_check import RecordMismatch, check_record
from server.live.session import ApplyLive, Kick, LiveSession, Reset, Step, is_live_path
from server.schema import PresetError, load_preset


@pytest.fixture
def sim_time_passes(wait_for):
    """``sim_time_passes(s, dt_s)`` waits until the session's sim time has moved on by ``dt_s``."""

    def passes(s: LiveSession, dt_s: float = 0.01) -> None:
        t0 = s.snapshot().t
        wait_for(lambda: s.snapshot().t > t0 + dt_s, what="the loop to advance")

    return passes


@pytest.fixture
def paper(live_session, iiwa_preset):
    return live_session(iiwa_preset, start=True, speed=5.0, loop_runs=False)


def test_live_and_reset_only_paths_follow_the_issue():
    for p in (
        "controller.K",
        "controller.rho",
        "controller.omega",
        "trigger.alpha",
        "trigger.h",
        "trigger.mode",
        "disturbance.d",
    ):
        assert is_live_path(p), p
    for p in ("controller.T", "plant.model", "plant.payload_kg", "reference.radius", "initial.offset", "simulation.dt"):
        assert not is_live_path(p), p


def test_retunes_apply_at_the_next_instant_and_the_record_satisfies_the_law_per_parameter_set(paper, wait_for, sim_time_passes):
    s = paper
    wait_for(lambda: s.snapshot().t > 0.1)
    s.patch({"trigger": {"alpha": 0.05}})
    sim_time_passes(s, 0.05)
    s.patch({"trigger": {"h": 0.0006, "beta0": 0.1}, "controller": {"rho": 3.0}})
    sim_time_passes(s, 0.05)
    s.patch({"trigger": {"mode": "cetc"}})
    sim_time_passes(s, 0.05)
    s.patch({"trigger": {"mode": "time", "h": 0.0003}})
    sim_time_passes(s, 0.05)
    s.pause()
    run = load_run(io.BytesIO(s.export_npz()))
    changes = run.param_changes
    assert [c["params"]["trigger"]["alpha"] for c in changes] == [0.05] * 4
    assert [c["params"]["trigger"]["mode"] for c in changes] == ["petc", "petc", "cetc", "time"]
    assert changes[1]["params"]["controller"]["rho"] == 3.0
    j = [c["mon_index"] for c in changes]
    assert j == sorted(j) and len(set(j)) == 4
    assert run.params["trigger"]["alpha"] == load_preset("iiwa14_paper").trigger.alpha  # the start, not the end
    report = check_record(run.arrays, run.params, changes)
    assert report.segments == 5
    mon = run.arrays["mon_idx"]
    # The grid restarts at each change with the new period: 6 samples (h = 0.6 ms), then 1 (cetc), then 3.
    assert np.all(np.diff(mon[j[1] : j[2]]) == 6)
    assert np.all(np.diff(mon[j[2] : j[3]]) == 1)
    assert np.all(np.diff(mon[j[3] :]) == 3)
    assert np.all(run.arrays["event"][j[3] :])  # time-triggered: every instant transmits


def test_check_record_catches_a_record_checked_with_the_wrong_parameters(paper, wait_for, sim_time_passes):
    s = paper
    wait_for(lambda: s.snapshot().t > 0.1)
    s.patch({"trigger": {"alpha": 0.3, "beta0": 0.5}})
    sim_time_passes(s, 0.1)
    s.pause()
    run = load_run(io.BytesIO(s.export_npz()))
    check_record(run.arrays, run.params, run.param_changes)
    with pytest.raises(RecordMismatch, match="event"):
        check_record(run.arrays, run.params, [])  # as if alpha had never changed
    bad = dict(run.arrays)
    bad["u_c"] = run.arrays["u_c"].copy()
    bad["u_c"][5, 0] += 1e-3
    with pytest.raises(RecordMismatch, match="row 5"):
        check_record(bad, run.params, run.param_changes)


def _nested(depth):
    body = 1
    for _ in range(depth):
        body = {"x": body}
    return body


@pytest.mark.parametrize(
    "body, fragment",
    [
        ({"trigger": {"alpha": 1.5}}, "trigger.alpha"),
        ({"trigger": {"beta0": 0}}, "trigger.beta0"),
        ({"trigger": {"h": 0.00025}}, "multiple"),
        ({"controller": {"omega": 0.5}}, "||xi||"),
        ({"controller": {"K": [1, 2]}}, "controller.K"),
        ({"controller": {"rho": "fast"}}, "controller.rho"),
        ({"trigger": {"alfa": 0.1}}, "alfa"),
        ({"trigger": {"mode": "sometimes"}}, "trigger.mode"),
        ([1, 2, 3], "mapping"),
        (_nested(30), "nested deeper"),
        ({"trigger": {"alpha": [0.1] * 20_000}}, "values"),
    ],
)
def test_a_refused_change_loses_nothing_and_the_loop_runs_on(paper, body, fragment, wait_for, sim_time_passes):
    s = paper
    wait_for(lambda: s.snapshot().t > 0.05)
    s.patch({"trigger": {"alpha": 0.03}})  # the user's other settings
    before = s.snapshot()
    with pytest.raises(PresetError) as e:
        s.patch(body)
    assert fragment in str(e.value)
    after = s.snapshot()
    assert after.configured == before.configured
    assert after.configured.trigger.alpha == 0.03
    sim_time_passes(s)


def test_omega_below_the_current_barrier_level_is_refused_with_the_margin(paper, wait_for):
    s = paper
    wait_for(lambda: s.snapshot().n_monitor > 10 and s.snapshot().xi_norm > 0)
    # Paused, ||xi|| holds still: running, it could fall below half the value read before the patch is checked.
    s.pause()
    wait_for(lambda: s.snapshot().paused, what="paused")
    xi = s.snapshot().xi_norm
    with pytest.raises(PresetError, match="must exceed the current"):
        s.patch({"controller": {"omega": xi * 0.5}})
    s.patch({"controller": {"omega": max(30.0, 4 * xi)}})  # above it: accepted


def test_a_breached_barrier_does_not_block_other_changes(wait_for):
    s = LiveSession(load_preset("iiwa14_paper"), paused=True)
    with s:
        s.step(50)
        wait_for(lambda: s.snapshot().n_monitor == 50)
        omega = s.snapshot().xi_norm * 0.9  # as if the run had breached the barrier
        s._settings.running = s._settings.configured = load_preset("iiwa14_paper", [f"controller.omega={omega}"])
        s.patch({"trigger": {"alpha": 0.02}})  # not refused: omega does not change
        with pytest.raises(PresetError, match="must exceed"):
            s.patch({"controller": {"omega": omega * 1.01}})  # still below ||xi||


def test_reset_only_fields_wait_for_a_reset(paper, wait_for):
    s = paper
    wait_for(lambda: s.snapshot().t > 0.05)
    T0 = s.snapshot().preset.controller.T
    s.patch({"controller": {"T": 2.5}, "trigger": {"alpha": 0.04}})
    snap = s.snapshot()
    assert snap.pending_reset == ("controller.T",)
    assert snap.configured.controller.T == 2.5
    wait_for(lambda: s.snapshot().preset.trigger.alpha == 0.04, what="alpha in force")
    assert s.snapshot().preset.controller.T == T0
    run_id = snap.run_id
    s.reset()
    wait_for(lambda: s.snapshot().run_id == run_id + 1, what="the reset")
    snap = s.snapshot()
    assert snap.preset.controller.T == 2.5 and snap.pending_reset == ()
    assert snap.t < 0.5 and snap.record.param_changes == []


def test_pause_step_resume(wait_for):
    s = LiveSession(load_preset("iiwa14_paper"), speed=1.0, paused=True)
    with s:
        time.sleep(0.15)
        assert s.snapshot().t == 0.0
        s.step()
        wait_for(lambda: s.snapshot().n_monitor == 1)
        h = s.snapshot().preset.trigger.h
        assert s.snapshot().t == pytest.approx(h)
        s.step(3)
        wait_for(lambda: s.snapshot().n_monitor == 4)
        time.sleep(0.1)
        assert s.snapshot().n_monitor == 4 and s.snapshot().paused
        s.resume()
        wait_for(lambda: s.snapshot().t > 0.05)
        assert not s.snapshot().paused


def test_pacing_follows_the_wall_clock_and_the_speed_setting(wait_for):
    s = LiveSession(load_preset("iiwa14_paper"), speed=1.0)
    with s:
        wait_for(lambda: s.snapshot().t > 0)
        t0, w0 = s.snapshot().t, time.perf_counter()
        time.sleep(0.8)
        ratio = (s.snapshot().t - t0) / (time.perf_counter() - w0)
        assert 0.6 < ratio < 1.4  # paced, not free-running (free running is >20x)
        s.set_speed(0.25)
        t1, w1 = s.snapshot().t, time.perf_counter()
        time.sleep(0.8)
        slow = (s.snapshot().t - t1) / (time.perf_counter() - w1)
        assert 0.1 < slow < 0.4
        assert s.snapshot().rtf == pytest.approx(0.25, rel=0.4)


def test_the_real_time_factor_counts_runs_shorter_than_its_window(wait_for):
    """Issue 9, finding 7: with runs shorter than the 0.5 s window the factor froze (0.996 while the loop ran ~29x)."""
    from server.schema import apply_overrides, preset_from_dict

    short = preset_from_dict(apply_overrides(load_preset("iiwa14_hold").model_dump(mode="json"), ["simulation.duration=0.1"]))
    s = LiveSession(short, speed=math.inf, loop_runs=True)
    with s:
        wait_for(lambda: s.snapshot().run_id >= 3, what="a few short runs")
        fast = wait_for(lambda: s.snapshot().rtf > 2.0 and s.snapshot().rtf, timeout=10, what="a factor above 2 at max")
        r0, w0 = s.snapshot().run_id, time.perf_counter()
        time.sleep(1.0)
        runs_per_s = (s.snapshot().run_id - r0) / (time.perf_counter() - w0)
        assert runs_per_s > 2, "runs of 0.1 s at max speed"
        # the factor is measured, not stuck: about the runs' simulated time per wall second
        assert s.snapshot().rtf == pytest.approx(runs_per_s * 0.1, rel=0.6), (fast, runs_per_s)
        s.set_speed(1.0)
        wait_for(lambda: 0.6 < s.snapshot().rtf < 1.4, timeout=10, what="the factor to follow the speed down to 1x")


@pytest.mark.parametrize("speed", [0.0, 0.05, 101, -1, math.nan, "fast", True])
def test_bad_speed_is_refused_with_the_range(speed):
    s = LiveSession(load_preset("iiwa14_hold"), paused=True)
    with pytest.raises(ValueError, match=r"0\.1"):
        s.set_speed(speed)
    assert s.snapshot().speed == 1.0


def test_two_clients_patching_at_once_lose_no_change(paper, wait_for):
    s = paper
    wait_for(lambda: s.snapshot().t > 0.05)
    errors = []

    def client(field, values):
        for v in values:
            try:
                s.patch({"trigger": {field: v}})
            except Exception as e:  # pragma: no cover - the test fails below
                errors.append(e)

    a = threading.Thread(target=client, args=("alpha", [0.01 * i for i in range(1, 31)]))
    b = threading.Thread(target=client, args=("beta0", [0.02 * i for i in range(1, 31)]))
    a.start(), b.start()
    a.join(), b.join()
    assert not errors
    c = s.snapshot().configured.trigger
    assert c.alpha == pytest.approx(0.30) and c.beta0 == pytest.approx(0.60)
    wait_for(lambda: s.snapshot().preset.trigger.beta0 == pytest.approx(0.60), what="both in force")
    s.pause()
    run = load_run(io.BytesIO(s.export_npz()))
    check_record(run.arrays, run.params, run.param_changes)


def test_a_kick_is_a_transient_torque_that_moves_the_arm(wait_for):
    runs = []
    for kick in (False, True):
        s = LiveSession(load_preset("iiwa14_hold"), paused=True)
        with s:
            if kick:
                s.kick(duration_s=0.02)
            s.step(100)
            wait_for(lambda: s.snapshot().n_monitor == 100)
            d = s.simulation.plant.data.qfrc_applied.copy()
            runs.append((s.snapshot().q, d))
    (q0, d0), (q1, d1) = runs
    assert np.max(np.abs(q1 - q0)) > 1e-4  # the kick moved the arm
    np.testing.assert_array_equal(d1, d0)  # and is over: back to the preset's d


def test_kick_refuses_bad_input():
    s = LiveSession(load_preset("iiwa14_hold"), paused=True)
    with pytest.raises(ValueError, match="duration_s"):
        s.kick(duration_s=5)
    with pytest.raises(ValueError, match="7 finite"):
        s.kick(torque=[1, 2])
    with pytest.raises(ValueError, match="torque limits"):
        s.kick(torque=[1e6] * 7)


def test_a_finished_run_starts_again_when_looping(wait_for):
    s = LiveSession(load_preset("iiwa14_hold", ["simulation.duration=0.05"]), speed=math.inf, loop_runs=True)
    with s:
        wait_for(lambda: s.snapshot().run_id >= 2, what="two restarts")
    s = LiveSession(load_preset("iiwa14_hold", ["simulation.duration=0.05"]), speed=math.inf, loop_runs=False)
    with s:
        wait_for(lambda: s.snapshot().done)
        time.sleep(0.1)
        assert s.snapshot().run_id == 0 and s.snapshot().paused


def test_load_replaces_everything_and_resets(paper, wait_for):
    s = paper
    wait_for(lambda: s.snapshot().t > 0.05)
    s.load(load_preset("fr3_paper_h2"))
    wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
    snap = s.snapshot()
    assert snap.preset.name == "fr3_paper_h2" and snap.preset.plant.model == "fr3"
    assert s.plant_model.nu == 7 and "fr3" in s.simulation.plant.config.model


def test_metrics_judge_each_instant_with_the_omega_and_limits_in_force_then(wait_for):
    s = LiveSession(load_preset("iiwa14_paper"), paused=True)
    with s:
        s.step(400)
        wait_for(lambda: s.snapshot().n_monitor == 400)
        omega0 = s.snapshot().preset.controller.omega
        s.patch({"controller": {"omega": 4 * omega0}, "limits": {"u_hi": [1.0] * 7}})
        s.step(400)
        wait_for(lambda: s.snapshot().n_monitor == 800)
        snap = s.snapshot()
        a = snap.view()
        j = snap.record.param_changes[0]["mon_index"]
        xi = np.linalg.norm(a["xi"], axis=1)
        m = s.metrics(max_age_s=0)
        want = max(xi[:j].max() / omega0, xi[j:].max() / (4 * omega0))
        assert m["max_xi_over_omega"] == pytest.approx(want)
        # u_hi = 1 N m only from the retune on: the earlier instants are judged with the old limits.
        lim0 = load_preset("iiwa14_paper").limits
        u_c = a["u_c"]
        sat_old = np.any((u_c[:j] <= np.array(lim0.u_lo) + 1e-12) | (u_c[:j] >= np.array(lim0.u_hi) - 1e-12), axis=1)
        sat_new = np.any((u_c[j:] <= np.array(lim0.u_lo) + 1e-12) | (u_c[j:] >= 1.0 - 1e-12), axis=1)
        all_new = np.any((u_c[:j] <= np.array(lim0.u_lo) + 1e-12) | (u_c[:j] >= 1.0 - 1e-12), axis=1)
        assert m["saturated_instants"]["count"] == sat_old.sum() + sat_new.sum()
        assert all_new.sum() != sat_old.sum()  # judging the past with the new limits would differ
        assert "in force" in m["evaluated_with"]


def test_metrics_of_a_run_that_has_not_started_yet():
    s = LiveSession(load_preset("iiwa14_paper"), paused=True)
    m = s.metrics()
    assert m["events"] == 0 and m["samples"] == 0 and m["max_abs_u"] == []


def test_switching_the_controller_is_a_reset_only_change(wait_for):
    s = LiveSession(load_preset("iiwa14_paper"), paused=True)
    with s:
        s.patch({"baseline": {"kind": "wang2022"}})
        assert s.snapshot().preset.baseline is None and "baseline.kind" in s.snapshot().pending_reset
        s.patch({"baseline": {"kind": "chen2023", "h": 0.0003}})
        assert s.snapshot().configured.baseline.h == 0.0003
        s.reset()
        wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
        s.step(3)
        wait_for(lambda: s.snapshot().n_samples == 9)
        snap = s.snapshot()
        assert snap.preset.baseline.kind == "chen2023" and s.simulation.baseline is not None
        assert np.all(np.diff(snap.view()["mon_idx"]) == 3)  # its own check clock, h = 3 dt


def test_a_null_disturbance_resets_and_runs(wait_for, sim_time_passes):
    """Found by the fuzz run: {"disturbance": {"d": null}} (null: zeros) was accepted, and the next reset ended the loop thread."""
    s = LiveSession(load_preset("iiwa14_hold"), speed=5.0)
    with s:
        s.patch({"disturbance": {"d": None}})
        s.reset()
        wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
        sim_time_passes(s)
        assert s.snapshot().message == "" and s.thread_alive


def test_an_unexpected_error_pauses_the_run_and_the_loop_goes_on(monkeypatch, wait_for, sim_time_passes):
    """A bug in a segment or a reset must not end the simulation thread (the API would show a frozen run)."""
    import server.live.session.runner as live_module

    s = LiveSession(load_preset("iiwa14_hold"), speed=5.0)
    with s:
        sim_time_passes(s)
        real_advance, calls = s.simulation.advance, []

        def broken(n):
            calls.append(n)
            if len(calls) == 1:
                raise TypeError("a bug")
            return real_advance(n)

        monkeypatch.setattr(s.simulation, "advance", broken)
        wait_for(lambda: s.snapshot().paused, what="the pause after the error")
        assert "internal error" in s.snapshot().message and "a bug" in s.snapshot().message
        assert s.thread_alive
        s.resume()
        sim_time_passes(s)

        monkeypatch.setattr(live_module, "Simulation", lambda *a, **k: (_ for _ in ()).throw(TypeError("another bug")))
        run = s.snapshot().run_id
        s.reset()
        wait_for(lambda: "reset failed" in s.snapshot().message, what="the refused reset")
        assert s.snapshot().run_id == run and "another bug" in s.snapshot().message and s.thread_alive


# -- commands to the loop: a queue of typed requests ------------------------------------------


def test_commands_travel_as_typed_requests_in_the_order_they_came():
    s = LiveSession(load_preset("iiwa14_hold"), paused=True)  # the loop is not started: everything waits
    s.step(2)
    s.step(3)
    s.kick(duration_s=0.02)
    s.patch({"trigger": {"alpha": 0.01}})
    s.patch({"trigger": {"beta0": 0.2}})
    s.reset()
    s.reset()  # right after another: the same run, queued once
    q = s.queued_commands()
    assert [type(c) for c in q] == [Step, Step, Kick, ApplyLive, Reset]
    assert q[:2] == (Step(2), Step(3))
    assert q[2].duration_s == 0.02 and len(q[2].tau) == 7
    # One live change waits, holding both patches (the second was built on the first).
    live = q[3]
    assert live.preset.trigger.alpha == 0.01 and live.preset.trigger.beta0 == 0.2 and live.version == s.snapshot().version
    with pytest.raises(dataclasses.FrozenInstanceError):
        live.version = 0  # type: ignore[misc]
    # Not yet in force: the loop applies them.
    assert s.snapshot().preset.trigger.alpha != 0.01


def test_a_burst_of_steps_then_a_reset_leaves_no_steps(wait_for):
    s = LiveSession(load_preset("iiwa14_hold"), paused=True)
    for _ in range(10):
        s.step(50)
    s.reset()
    with s:
        wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
        time.sleep(0.2)
        assert s.snapshot().n_monitor == 0 and s.queued_commands() == ()
        s.step(2)  # a step after the reset counts
        wait_for(lambda: s.snapshot().n_monitor == 2, what="two periods")
        time.sleep(0.1)
        assert s.snapshot().n_monitor == 2


def test_commands_apply_in_order_at_one_instant(wait_for):
    """Queued together, a reset supersedes the kick before it and not the one after it."""

    def run(*commands: str) -> np.ndarray:
        s = LiveSession(load_preset("iiwa14_hold"), paused=True)
        for c in commands:
            {"kick": lambda: s.kick(duration_s=0.02), "reset": s.reset, "step": lambda: s.step(100)}[c]()
        with s:
            wait_for(lambda: s.snapshot().n_monitor == 100, what="100 periods")
            return s.snapshot().q

    plain = run("step")
    np.testing.assert_array_equal(run("kick", "reset", "step"), plain)  # the kick belonged to the run the reset ended
    kicked = run("reset", "kick", "step")
    assert np.max(np.abs(kicked - plain)) > 1e-4
    np.testing.assert_array_equal(run("kick", "step"), kicked)


def test_live_changes_queued_while_paused_apply_once_at_the_next_step(wait_for):
    s = LiveSession(load_preset("iiwa14_hold"), paused=True)
    with s:
        s.step(10)
        wait_for(lambda: s.snapshot().n_monitor == 10)
        s.patch({"trigger": {"alpha": 0.01}})
        s.patch({"controller": {"rho": 3.0}})
        time.sleep(0.15)
        assert s.snapshot().preset.trigger.alpha != 0.01  # paused: the change waits for the instant the loop goes on from
        version = s.snapshot().version
        s.step()
        wait_for(lambda: s.snapshot().n_monitor == 11)
        changes = s.snapshot().record.param_changes
        assert len(changes) == 1 and changes[0]["mon_index"] == 10
        assert changes[0]["params"]["trigger"]["alpha"] == 0.01 and changes[0]["params"]["controller"]["rho"] == 3.0
        assert [(c.version, c.mon_index) for c in s.changes] == [(version, 10)]
        assert s.snapshot().preset.controller.rho == 3.0 and s.queued_commands() == ()


def test_a_live_change_queued_after_a_load_is_in_the_new_run_not_a_retune(wait_for):
    s = LiveSession(load_preset("iiwa14_hold"), paused=True)
    s.load(load_preset("iiwa14_paper"))
    s.patch({"trigger": {"alpha": 0.01}})  # built on the run still in force
    assert [type(c) for c in s.queued_commands()] == [Reset, ApplyLive]
    with s:
        wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
        s.step(5)
        wait_for(lambda: s.snapshot().n_monitor == 5, what="five periods")
        snap = s.snapshot()
        assert snap.preset.name == "iiwa14_paper" and snap.preset.trigger.alpha == 0.01
        assert snap.preset == snap.configured and snap.record.param_changes == [] and snap.pending_reset == ()
        assert snap.message == ""


def test_a_session_on_another_plant_runs_retunes_resets_and_keeps_its_runs(logged_plants, wait_for):
    """``LiveSession(plant=...)``: a plant that is not MuJoCo's takes its place; the settings, the archive,
    the metrics and the verdict work as they do on MuJoCo, and the plant is driven as its contract says."""
    preset = load_preset("iiwa14_hold", ["simulation.duration=0.4"])
    s = LiveSession(preset, plant=logged_plants, speed=math.inf, paused=True)
    with s:
        s.step(100)
        wait_for(lambda: s.snapshot().n_monitor == 100, what="the run on the other plant")
        s.patch({"trigger": {"alpha": 0.03}})
        s.step(1)
        wait_for(lambda: s.snapshot().preset.trigger.alpha == 0.03, what="the live change in force")
        s.resume()
        wait_for(lambda: s.snapshot().done, what="the end of the run")
        assert s.simulation.engine == "python" and s.metrics()["events"] == s.snapshot().events > 0
        assert s.health().level in ("green", "amber", "red")
        s.patch({"simulation": {"duration": 0.3}})  # reset-only: the next plant is built for it
        s.reset()
        wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
        wait_for(lambda: s.runs.list(), what="the replaced run kept")  # by the keeper's thread, just after
    first, second = logged_plants.built
    assert s.runs.list()[0].run_id == 0 and s.runs.list()[0].metrics["retunes"] == 1
    assert s.simulation.plant is second and s.simulation.duration == 0.3
    # The first plant was reset in the caller's thread, then driven by the loop thread alone.
    assert first.calls[0][0] == "reset" and first.calls[0][3] == threading.current_thread().name
    assert {c[3] for c in first.calls[1:]} == {"petc-sim"}
    assert sum(c[2] for c in first.calls if c[0] == "apply") == round(0.4 / preset.simulation.dt)


def test_the_metrics_and_the_verdict_read_each_new_row_once(live_session, wait_for, monkeypatch):
    from controller.scan import RunScan

    fed: list[tuple[int, int]] = []
    real_feed = RunScan.feed

    def counted(self, rec, changes=(), n_samples=None, n_monitor=None):
        new = real_feed(self, rec, changes, n_samples, n_monitor)
        fed.append((sum(sp.k1 - sp.k0 for sp in new.spans), new.n_samples))
        return new

    monkeypatch.setattr(RunScan, "feed", counted)
    s = live_session("iiwa14_hold", start=True, paused=True)
    s.step(50)
    wait_for(lambda: s.snapshot().n_monitor == 50, what="50 periods")
    n = s.snapshot().n_samples
    m, v = s.metrics(), s.health()
    assert fed == [(n, n)] and m["samples"] == n and v.t_s > 0  # one pass, read by both
    s.step(10)
    wait_for(lambda: s.snapshot().n_monitor == 60, what="10 more")
    n2 = s.snapshot().n_samples
    s.health()
    s.metrics(max_age_s=0.0)
    assert fed == [(n, n), (n2 - n, n2)]  # only the new rows, once
