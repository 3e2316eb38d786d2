"""The FR3 through libfranka, against a peer that speaks its protocol (franka-sim, ``conftest.py``).

Each test drives the real client library (pylibfranka) over the network to
the peer, which enforces the FCI's communication and motion limits. On a
loaded machine the peer runs below 1 kHz: these tests check behaviour (what
was sent, what stopped, what was saved), never the rate; the law's
watchdog is widened where a test is not about it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from server.engine.record import load_run
from server.engine.record_check import check_record
from server.robot import FrankaPlant, RobotStop, SafetyConfig
from server.robot.safety import FR3_TORQUE_LIMIT, FR3_TORQUE_RATE
from server.schema import load_preset

# A shortened fr3_paper_h1: 5 s in all (T = 4 s, the paper's), a small offset; the approach at its fastest.
# (A shorter T is no shortcut: with the FCI's one-cycle delay, T = 1.5 s drives the peer's arm near its limits.)
SHORT = ("simulation.duration=5", "initial.offset=0.05")
T = 4.0
LOOSE = SafetyConfig(approach_speed=0.5, overrun_s=1.0, stall_s=2.0)  # behaviour, not rate, on a loaded machine


def _petc(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=kw.pop("cwd", None),
        **kw,
    )


def _robot_cmd(out: Path, *extra: str) -> list[str]:
    sets = [x for s in SHORT for x in ("--set", s)]
    return ["robot", "--preset", "fr3_paper_h1", "--fci", "127.0.0.1", "--no-realtime", *sets, "--approach-speed", "0.5",
            "--out", str(out), *extra]  # fmt: skip


def _wait_for_line(proc: subprocess.Popen, text: str, timeout: float) -> list[str]:
    """Read proc's stderr until a line holds ``text``; the lines read so far."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"no line with {text!r} within {timeout} s; stderr so far: {''.join(lines)}")


def _mode(peer) -> str:
    return peer.robot().read_once().robot_mode.name


def test_connect_and_read_the_state(peer):
    plant = FrankaPlant.connect(peer.host, load_preset("fr3_paper_h1"), realtime=False, safety=LOOSE)
    try:
        q, dq = plant.q, plant.dq
        assert q.shape == dq.shape == (7,) and np.all(np.isfinite(q))
        lo, hi = plant.model.jnt_range[:, 0], plant.model.jnt_range[:, 1]
        assert np.all(q > lo) and np.all(q < hi)  # a posture of the FR3
        assert plant.moving is False and plant.time == 0.0
        # What may be sent: the preset's 6 N m inside the FR3's 87 / 12 N m.
        assert np.array_equal(plant.torque_hi, np.full(7, 6.0))
    finally:
        plant.close()
    assert _mode(peer) == "Idle"


def test_a_short_petc_run_ends_without_a_reflex_passes_check_record_and_tracks_as_the_simulation(peer, tmp_path):
    out = tmp_path / "r.npz"
    proc = _petc(*_robot_cmd(out, "--watchdog-ms", "1000", "--stall-ms", "2000", "--json"))
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    m = json.loads(stdout)
    assert m["robot"]["stop_reason"] is None
    assert m["robot"]["cycles"] == 5000 and m["samples"] == 5000
    run = load_run(out)
    arrays = run.arrays
    report = check_record(arrays, run.params, run.param_changes)
    assert report.instants == 5000 and report.events == m["events"] > 0
    # u is the law's held torque, u_sent what was written: the same once the shaper's ramps are over.
    u, sent = arrays["u"], arrays["u_sent"]
    assert sent.shape == u.shape == (5000, 7)
    assert np.all(np.abs(sent) <= 6.0 + 1e-12)
    assert np.abs(np.diff(sent, axis=0)).max() <= 0.8 * FR3_TORQUE_RATE * 1e-3 + 1e-9
    assert np.mean(np.all(sent == u, axis=1)) > 0.9
    # The tracking error falls as in the simulation: under 1 deg by T, and the steady state near the prediction's.
    e = np.linalg.norm(arrays["q"] - arrays["q_ref"], axis=1)
    t = arrays["t"]
    assert e[0] > 0.05  # the offset, 0.05 rad per joint
    assert np.degrees(e[t >= T]).max() < 1.0
    pred = m["prediction"]
    assert pred["settle_s"] is not None and m["settle_s"] is not None
    assert max(m["rmse_q_deg"]) < 5 * max(pred["rmse_q_deg"]) + 0.05
    assert m["barrier_breach_times"]["count"] == 0 and m["violation_times"]["q"]["count"] == 0
    assert "communication_constraints_violation" not in peer.log_text()[-5000:] or _mode(peer) != "Reflex"
    assert _mode(peer) == "Idle"


def test_compare_reads_a_simulated_and_a_robot_record(peer, tmp_path):
    rob, sim = tmp_path / "r.npz", tmp_path / "s.npz"
    proc = _petc(*_robot_cmd(rob, "--watchdog-ms", "1000", "--stall-ms", "2000", "--no-prediction"))
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    sets = [x for s in SHORT for x in ("--set", s)]
    done = subprocess.run(
        [sys.executable, "-m", "server.cli", "simulate", "--preset", "fr3_paper_h1", *sets, "--out", str(sim)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    cmp = subprocess.run(
        [sys.executable, "-m", "server.cli", "compare", str(sim), str(rob)], capture_output=True, text=True, timeout=120
    )
    assert cmp.returncode == 0, cmp.stderr
    assert "transmission" in cmp.stdout


def test_a_torque_above_the_limits_is_never_sent_and_no_jump_trips_the_robot(peer):
    preset = load_preset("fr3_paper_h1", [f"limits.u_lo=[{', '.join(['-40'] * 7)}]", f"limits.u_hi=[{', '.join(['40'] * 7)}]"])
    plant = FrankaPlant.connect(peer.host, preset, realtime=False, safety=LOOSE)
    try:
        assert np.array_equal(plant.torque_hi, np.minimum(40.0, FR3_TORQUE_LIMIT))
        plant.reset(plant.q, np.zeros(7))  # at rest where it is
        held = plant.held  # what the approach's hold left on the robot
        u = np.array([100.0, -100.0, 100.0, -100.0, 100.0, -100.0, 100.0])
        with pytest.raises(RobotStop) as stop:
            for _ in range(400):
                plant.apply(u, 1)
        sent = plant.u_sent
        assert stop.value.reason == "guard"  # the arm sped up until the guard ended it, not a reflex of the robot
        assert np.all(np.abs(sent) <= np.asarray(FR3_TORQUE_LIMIT) + 1e-12)
        assert np.abs(np.diff(np.vstack([held, sent]), axis=0)).max() <= 0.8 + 1e-9
        assert plant.counters["rate_limited"] > 0 and plant.counters["clipped"] == len(sent)
    finally:
        plant.close()
    assert _mode(peer) == "Idle"


def test_the_arm_too_far_from_the_initial_posture_is_refused_and_nothing_moves(peer):
    plant = FrankaPlant.connect(peer.host, load_preset("fr3_paper_h1"), realtime=False, safety=LOOSE)
    try:
        q = plant.q
        goal = q.copy()
        goal[0] += 1.2
        with pytest.raises(RobotStop, match=r"too far: joint 1 is at .* 1\.200 rad from the initial posture"):
            plant.reset(goal, np.zeros(7))
        assert plant.moving is False and len(plant.u_sent) == 0
        assert np.allclose(plant.read()[0], q, atol=1e-3)
    finally:
        plant.close()


def test_the_watchdog_ends_the_motion_when_the_law_overruns(peer):
    plant = FrankaPlant.connect(
        peer.host, load_preset("fr3_paper_h1"), realtime=False, safety=SafetyConfig(overrun_s=0.005, stall_s=2.0)
    )
    try:
        plant.reset(plant.q, np.zeros(7))
        for _ in range(20):
            plant.apply(np.zeros(7), 1)
        time.sleep(0.012)  # a law that took 12 ms: past the watchdog, before the FCI's 20 lost cycles
        with pytest.raises(RobotStop, match=r"watchdog: the law took 1\d\.\d ms \(at most 5 ms\)"):
            plant.apply(np.zeros(7), 1)
        assert plant.moving is False
    finally:
        plant.close()
    assert _mode(peer) == "Idle"


def test_a_host_nothing_answers_is_a_clear_error_within_seconds(tmp_path):
    t0 = time.monotonic()
    proc = _petc("robot", "--preset", "fr3_paper_h1", "--fci", "192.0.2.1", "--no-realtime", "--out", str(tmp_path / "r.npz"))
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 15
    assert proc.returncode == 1
    assert "unreachable: nothing answers at 192.0.2.1:1337 within 3 s" in err
    assert not (tmp_path / "r.npz").exists()


def test_a_stalled_client_gets_the_named_error_the_arm_stops_and_the_record_is_kept(peer, tmp_path):
    out = tmp_path / "r.npz"
    sets = ("--set", "simulation.duration=20")  # long enough to stall in its middle
    proc = _petc(*_robot_cmd(out, "--watchdog-ms", "1000", "--stall-ms", "5000", *sets))
    _wait_for_line(proc, "the law runs", timeout=120)
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGSTOP)  # the client stalls: no answer for 0.5 s, 500 cycles
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "communication_constraints_violation" in err
    assert "the record holds the run up to there" in err
    run = load_run(out)
    assert 100 < len(run.arrays["t"]) < 20000
    check_record(run.arrays, run.params, run.param_changes)


def test_after_a_stall_the_robot_is_left_in_its_reflex_and_the_arm_stands_still(peer):
    plant = FrankaPlant.connect(peer.host, load_preset("fr3_paper_h1"), realtime=False, safety=LOOSE)
    try:
        plant.reset(plant.q, np.zeros(7))
        for _ in range(50):
            plant.apply(np.zeros(7), 1)
        time.sleep(0.2)  # 200 lost cycles: the FCI stops after 20
        with pytest.raises(RobotStop) as stop:
            for _ in range(50):
                plant.apply(np.zeros(7), 1)
        assert stop.value.reason == "communication_constraints_violation"
        assert plant.moving is False and plant.stop_reason == "communication_constraints_violation"
        time.sleep(0.3)
        q1, dq1 = plant.read()
        assert plant.robot_mode == "Reflex"  # left to the user: no automatic recovery
        assert np.abs(dq1).max() < 0.05  # the arm stands
        with pytest.raises(RobotStop, match="no motion is under way"):
            plant.apply(np.zeros(7), 1)
    finally:
        plant.close()


def test_only_the_thread_that_drives_a_motion_runs_at_a_realtime_priority_and_only_during_it(peer):
    # libfranka's Robot(...) raises the connecting thread to SCHED_FIFO 99 (as root), and every thread started from it
    # would inherit it: a dashboard's page threads and its twin's worker then starved the loop and the peer.
    import threading

    before = os.SCHED_OTHER
    os.sched_setscheduler(0, before, os.sched_param(0))
    plant = FrankaPlant.connect(peer.host, load_preset("fr3_paper_h1"), realtime=False, safety=LOOSE)
    try:
        assert os.sched_getscheduler(0) == before
        started: list[int] = []
        t = threading.Thread(target=lambda: started.append(os.sched_getscheduler(0)))
        t.start()
        t.join()
        assert started == [before]
        plant.reset(plant.q, np.zeros(7))
        during = os.sched_getscheduler(0)
        for _ in range(20):
            plant.apply(np.zeros(7), 1)
        plant.finish()
        assert os.sched_getscheduler(0) == before
        if os.geteuid() == 0:  # allowed here: the motion ran at libfranka's realtime priority
            assert plant.realtime_loop and during == os.SCHED_FIFO
    finally:
        plant.close()


def test_ctrl_c_finishes_the_motion_saves_the_record_and_exits_130(peer, tmp_path):
    out = tmp_path / "r.npz"
    proc = _petc(*_robot_cmd(out, "--watchdog-ms", "1000", "--stall-ms", "2000", "--set", "simulation.duration=20"))
    _wait_for_line(proc, "the law runs", timeout=120)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    run = load_run(out)
    assert 100 < len(run.arrays["t"]) < 20000
    check_record(run.arrays, run.params, run.param_changes)
    assert _mode(peer) == "Idle"  # a clean motion_finished: no error on the robot


def test_a_retune_of_the_limits_moves_the_clip_and_the_guard_with_it(peer):
    from server.engine.simulation import Simulation
    from server.robot import robot_preset

    preset = robot_preset(load_preset("fr3_paper_h1", list(SHORT)))
    one = "[" + ", ".join(["1"] * 7) + "]"
    tight = robot_preset(load_preset("fr3_paper_h1", [*SHORT, f"limits.u_lo=[{', '.join(['-1'] * 7)}]", f"limits.u_hi={one}"]))
    plant = FrankaPlant.connect(peer.host, preset, realtime=False, safety=LOOSE)
    try:
        sim = Simulation(preset, engine="compiled", plant=plant)  # the approach
        sim.advance(200)
        assert np.array_equal(plant.torque_hi, np.full(7, 6.0))
        sim.retune(tight)  # between two cycles, as the dashboard's live change (the preset built before the motion)
        assert np.array_equal(plant.torque_hi, np.ones(7)) and np.array_equal(plant.torque_lo, -np.ones(7))
        sim.advance(300)
        sent = plant.u_sent
        assert np.abs(sent[260:]).max() <= 1.0 + 1e-12  # the clip follows at once; the ramp down takes a few cycles
        assert plant.guard.dq_hi[0] == pytest.approx(0.6 - LOOSE.dq_margin)
    finally:
        plant.close()
