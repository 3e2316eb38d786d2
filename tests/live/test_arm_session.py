"""The live session on a real arm (``server.live.session.arm``), on a stand-in that needs no peer.

:class:`PacedArm` is a MuJoCo FR3 that behaves as ``server.robot.FrankaPlant``
does where the runner can tell: ``reset`` blocks for the approach (and a stop
request ends it), ``apply`` takes wall time and raises a named stop after a
request, ``finish`` ends the motion, a motion not under way cannot be applied.
The peer's own tests (``tests/robot/``) run the real plant.
"""

from __future__ import annotations

import threading
import time

import pytest

from server.engine.plant import MujocoPlant, SimulationError
from server.engine.record_check import check_record
from server.engine.simulation import plant_config
from server.live.session import ArmMode, LiveSession
from server.schema import load_preset


class Stop(SimulationError):
    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: stopped on request")


class PacedArm(MujocoPlant):
    """A MuJoCo FR3 with a real arm's timing and stops (see the module's docstring)."""

    host = "stand-in"

    def __init__(self, preset, approach_s: float = 0.3) -> None:
        self.moving = False
        self.approach_s = 0.0
        self._stop = threading.Event()
        self._why = ""
        self.resets = self.finishes = 0
        self.applied: list[int] = []
        self.lock: threading.RLock | None = None  # the session's state lock: never held over a cycle
        self.locked_applies = 0
        super().__init__(plant_config(preset))
        self.approach_s = approach_s

    @property
    def counters(self) -> dict[str, float]:
        return {"cycles": sum(self.applied), "success_rate": 1.0, "worst_gap_s": 0.001, "clipped": 0, "rate_limited": 0}

    def request_stop(self, why: str = "stop button") -> None:
        self._why = why
        self._stop.set()

    def finish(self) -> None:
        if self.moving:
            self.finishes += 1
        self.moving = False

    def reset(self, q0, dq0) -> None:
        self.finish()
        self._stop.clear()
        if self.approach_s:
            self.resets += 1
            self.moving = True
            end = time.perf_counter() + self.approach_s
            while time.perf_counter() < end:
                if self._stop.is_set():
                    self.moving = False
                    raise Stop(self._why)
                time.sleep(0.005)
        super().reset(q0, dq0)
        self.applied = []

    def apply(self, u, n_samples):
        if self.lock is not None and self.lock._is_owned():
            self.locked_applies += 1
        if not self.moving:
            raise Stop("not moving")
        if self._stop.is_set():
            self.moving = False
            raise Stop(self._why)
        time.sleep(0.2 * n_samples * self.dt)  # a fast arm: 5 kHz
        self.applied.append(n_samples)
        return super().apply(u, n_samples)


PRESET = ["simulation.duration=0.6", "initial.offset=0.05"]


@pytest.fixture
def arm_session():
    made: list[LiveSession] = []

    def make(overrides=PRESET, **mode):
        preset = load_preset("fr3_paper_h1", overrides)
        arm = PacedArm(preset)
        s = LiveSession(preset, arm=ArmMode(arm, name="stand-in FR3", **mode), paused=True)
        arm.lock = s._lock
        made.append(s)
        s.start()
        return s, arm

    yield make
    for s in made:
        s.stop()


def _state(s: LiveSession) -> str:
    return s.snapshot().arm.state


def test_nothing_moves_until_start_and_a_run_ends_kept_beside_its_twin_pinned_as_a(arm_session, wait_for):
    s, arm = arm_session()
    time.sleep(0.3)
    snap = s.snapshot()
    assert snap.paused and snap.arm.state == "connected" and arm.resets == 0 and not arm.moving
    assert snap.run_id == 1  # the twin is run 0
    assert s.resume()
    wait_for(lambda: _state(s) == "moving to the start posture", timeout=60.0, what="the approach")
    t0 = time.perf_counter()
    s.patch({"trigger": {"alpha": 0.05}})  # the page stays live while the arm moves to the start
    assert time.perf_counter() - t0 < 0.2
    wait_for(lambda: s.snapshot().done, timeout=60.0, what="the run's end")
    wait_for(lambda: _state(s) == "ended" and not arm.moving, what="the motion finished")
    assert arm.resets == 1 and arm.finishes == 1 and arm.locked_applies == 0
    assert sum(arm.applied) == 600  # every cycle of the run, one held command per monitoring period
    from server.engine.kernel import HAVE_NUMBA

    # The law of a run on the arm is the kernel's, a sample at a time (ArmMode.engine_for): tens of microseconds of
    # the arm's 1 ms cycle, against a few hundred in the reference loop; the arm still sees every command.
    assert s.simulation.engine == ("compiled" if HAVE_NUMBA else "python")
    wait_for(lambda: s.pinned() is not None, timeout=120.0, what="the twin pinned as A")
    runs = {r.run_id: r for r in s.runs.list()}
    twin, robot = runs[0], wait_for(lambda: {r.run_id: r for r in s.runs.list()}.get(1))
    assert s.pinned().run_id == 0 and twin.settings["label"].startswith("simulated twin of run 1")
    assert twin.sim_s == pytest.approx(0.6) and not twin.notes  # petc simulate reproduces the twin
    assert robot.ended == "end" and robot.settings["label"].startswith("on the stand-in FR3")
    assert "ran on the stand-in FR3, and petc simulate runs the preset's MuJoCo model" in robot.notes
    # The twin runs the preset as it is; the arm without the simulated noise (server.robot.robot_preset's job).
    assert twin.record.params["trigger"]["alpha"] == robot.record.params["trigger"]["alpha"]


def test_stop_ends_the_motion_keeps_the_run_and_it_does_not_resume(arm_session, wait_for):
    s, arm = arm_session(["simulation.duration=5", "initial.offset=0.05"], twin=False)
    s.resume()
    wait_for(lambda: _state(s) == "moving" and s.snapshot().t > 0.1, timeout=60.0, what="the law")
    assert s.stop_motion("stop button") is True
    wait_for(lambda: _state(s) == "stopped", what="the stop")
    snap = s.snapshot()
    assert snap.arm.reason == "stop button" and snap.paused and not snap.done and not arm.moving
    # Whichever sees it first says it: the arm's next cycle ("stop button: stopped on request") or the loop between two.
    assert snap.message in ("the motion stopped: stop button: stopped on request", "the motion stopped: stop button")
    (run,) = wait_for(lambda: s.runs.list())
    assert run.ended == "stopped: stop button" and 0.1 < run.sim_s < 5.0
    assert any("cut short by a stopped: stop button" in n for n in run.notes)
    rec = run.record
    check_record(rec.view(), rec.params, rec.param_changes)
    assert s.resume() is False and _state(s) == "stopped"  # never resumed
    time.sleep(0.2)
    assert not arm.moving and arm.resets == 1
    # Reset: a new run, the approach first.
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 3 and _state(s) == "moving", timeout=60.0, what="the new run")
    assert arm.resets == 2


def test_a_pause_ends_the_motion_and_a_stop_during_the_approach_moves_nothing_more(arm_session, wait_for):
    s, arm = arm_session(["simulation.duration=5", "initial.offset=0.05"], twin=False)
    arm.approach_s = 5.0
    s.resume()
    wait_for(lambda: _state(s) == "moving to the start posture", timeout=60.0)
    s.stop_motion("stop (REST API)")
    wait_for(lambda: _state(s) == "stopped", what="the stopped approach")
    assert s.snapshot().arm.reason == "stop (REST API)" and not arm.moving and arm.applied == []
    assert s.runs.list() == []  # no sample: nothing to keep
    arm.approach_s = 0.05
    s.reset()
    wait_for(lambda: _state(s) == "moving", timeout=60.0)
    s.pause()  # a run cannot hold a real arm still: a pause ends the motion
    wait_for(lambda: _state(s) == "stopped" and not arm.moving)
    assert s.snapshot().arm.reason == "paused"


def test_a_real_arm_refuses_step_kick_and_a_preset_of_another_robot(arm_session, wait_for):
    s, arm = arm_session(twin=False)
    with pytest.raises(ValueError, match="step is for a simulated arm"):
        s.step(1)
    with pytest.raises(ValueError, match="kick pushes a simulated arm only"):
        s.kick()
    s.load(load_preset("iiwa14_hold"))
    wait_for(lambda: "reset failed" in s.snapshot().message, what="the refusal")
    assert "the stand-in FR3 runs FR3 presets" in s.snapshot().message and arm.resets == 0


def test_arm_mode_checks_its_segment():
    preset = load_preset("fr3_paper_h1", PRESET)
    with pytest.raises(ValueError, match=r"segment_s = 0.5 must be in \[0.001, 0.05\] s"):
        ArmMode(PacedArm(preset), name="x", segment_s=0.5)
    with pytest.raises(ValueError, match="either a real arm"):
        LiveSession(preset, arm=ArmMode(PacedArm(preset), name="x"), plant=lambda p: None)


def test_banner_says_what_the_arm_does():
    from server.live.session import ArmStatus
    from ui.panels.arm import banner_html, counts_text

    moving = banner_html(ArmStatus("FR3 at 10.0.0.2", "moving", counters={"cycles": 1200, "success_rate": 0.995}), 1.2)
    assert "A REAL ARM IS MOVING (FR3 at 10.0.0.2)" in moving and "t = 1.20 s" in moving and "#c92a2a" in moving
    assert "1200 cycles · command success rate 99.5 %" in moving
    stopped = banner_html(ArmStatus("FR3 <x>", "stopped", reason="guard: q[3] <lo>"))
    assert "reason: guard: q[3] &lt;lo&gt;" in stopped and "FR3 &lt;x&gt;" in stopped and "Reset" in stopped
    assert "reflex" not in stopped
    reflex = ArmStatus("FR3", "stopped", reason="communication_constraints_violation", robot_mode="Reflex")
    assert "The robot is in its reflex: clear it at the robot" in banner_html(reflex)
    assert reflex.to_json()["robot_mode"] == "Reflex"
    assert "not moving" in banner_html(ArmStatus("FR3", "connected"))
    assert "moving to the start posture" in banner_html(ArmStatus("FR3", "moving to the start posture"))
    nan_rate = counts_text({"cycles": 5, "worst_gap_s": 0.003, "success_rate": float("nan")})
    assert counts_text({"cycles": 0}) == "" and "worst gap between states 3.0 ms" in nan_rate
    assert "success rate" not in nan_rate  # not read yet: left out, never "nan %"


def test_the_pages_work_for_a_run_is_prepared_before_the_arm_moves(arm_session, wait_for):
    # ArmMode.prepare (the app's: the Concepts tab's model constants) runs when a run starts, the arm still: in the
    # page's thread during the motion it held the interpreter lock past the FCI's 20 lost cycles.
    seen: list[tuple[str, bool, int]] = []
    holder: list = []
    s, arm = arm_session(twin=False, prepare=lambda p: seen.append((p.name, holder[0].moving, holder[0].resets)))
    holder.append(arm)
    assert s.resume()
    wait_for(lambda: s.snapshot().done, timeout=60.0, what="the run's end")
    assert seen == [("fr3_paper_h1", False, 0)]  # once, before the approach (reset) moved anything
