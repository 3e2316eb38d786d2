"""No freeze at a reset: the new run is built off the loop thread while the old one goes on.

The builds here are made slow on purpose: the plant factory of the session
waits for a gate the test opens (what the tricuspid's inverse kinematics or
a long run's arrays cost, without the wait).
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from server.engine.plant import MujocoPlant, Plant
from server.engine.simulation import SimulationError, plant_config
from server.live.api.routes.status import state_of
from server.live.session import LiveSession
from server.schema import Preset, load_preset
from ui.panels.run import status_markdown


class GatedPlants:
    """A plant factory whose calls after the first (the first run is built at once) wait for :attr:`gate`.

    Attributes:
        gate: Opened by the test: the builds waiting go on.
        presets: The settings of each call, in order.
        running: The session's snapshot at each call (None for the first, before the session exists).
        fail: Builds raise this instead of returning a plant.
        same: Hand back one plant every time (the factory may).
    """

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.presets: list[Preset] = []
        self.running: list[object] = []
        self.session: LiveSession | None = None
        self.fail: Exception | None = None
        self.same = False
        self._plant: MujocoPlant | None = None

    def __call__(self, preset: Preset) -> Plant:
        self.presets.append(preset)
        self.running.append(None if self.session is None else self.session.snapshot())
        if len(self.presets) > 1:
            assert self.gate.wait(30), "the test never opened the gate"
        if self.fail is not None:
            raise self.fail
        if self.same and self._plant is not None:
            return self._plant
        self._plant = MujocoPlant(plant_config(preset))
        return self._plant


@pytest.fixture
def gated(live_session):
    """(a session on gated plants, the factory): ``iiwa14_hold`` for ``duration`` s at ``speed``."""

    def make(duration: float = 30.0, **kwargs) -> tuple[LiveSession, GatedPlants]:
        plants = GatedPlants()
        s = live_session(load_preset("iiwa14_hold", [f"simulation.duration={duration:g}"]), plant=plants, **kwargs)
        plants.session = s
        return s, plants

    return make


def test_a_slow_build_leaves_the_old_run_going_and_the_page_says_starting(gated, wait_for):
    s, plants = gated(speed=1.0)
    s.start()
    wait_for(lambda: s.snapshot().t > 0.1, what="the first run under way")
    s.reset()
    wait_for(lambda: s.snapshot().starting, what="the reset waiting for its build")
    first = s.snapshot()
    assert first.run_id == 0 and state_of(s)["starting"] is True
    assert "**starting**" in status_markdown(first, None)
    # The old run goes on meanwhile, published as it goes.
    wait_for(lambda: s.snapshot().t > first.t + 0.2, what="the old run to advance during the build")
    during = s.snapshot()
    assert during.run_id == 0 and during.starting and not during.paused
    plants.gate.set()
    wait_for(lambda: s.snapshot().run_id == 1, what="the new run")
    new = s.snapshot()
    assert not new.starting and new.t < during.t and state_of(s)["starting"] is False
    assert "starting" not in status_markdown(new, None)
    wait_for(lambda: [r.run_id for r in s.runs.list()] == [0], what="the replaced run kept")
    assert s.runs.list()[0].ended == "reset" and s.runs.list()[0].sim_s >= during.t


def test_two_resets_during_one_build_give_one_new_run_with_the_latest_settings(gated, wait_for):
    s, plants = gated(speed=1.0)
    s.start()
    s.reset()
    wait_for(lambda: len(plants.presets) == 2, what="the first build under way")
    s.patch({"simulation": {"duration": 20.0}})  # reset-only
    s.reset()
    s.patch({"simulation": {"duration": 10.0}})
    s.reset()
    wait_for(lambda: not s.queued_commands(), what="the resets taken by the loop")
    assert s.snapshot().starting and s.snapshot().run_id == 0
    plants.gate.set()
    wait_for(lambda: s.snapshot().run_id == 1, what="the new run")
    # The build under way was dropped (stale); the latest settings were built once, and no run after.
    wait_for(lambda: len(plants.presets) == 3, what="the latest settings built")
    assert plants.presets[1].simulation.duration == 30.0 and plants.presets[2].simulation.duration == 10.0
    snap = s.snapshot()
    assert snap.preset.simulation.duration == 10.0 and s.simulation.duration == 10.0 and not snap.starting
    assert snap.pending_reset == ()
    assert s.snapshot().run_id == 1 and len(plants.presets) == 3 and not s.queued_commands()


def test_a_failed_build_leaves_the_old_run_with_the_message(gated, wait_for):
    s, plants = gated(speed=1.0)
    s.start()
    wait_for(lambda: s.snapshot().t > 0.05, what="the first run under way")
    sim = s.simulation
    plants.fail = SimulationError("the arm does not answer")
    s.reset()
    wait_for(lambda: s.snapshot().starting, what="the build under way")
    t0 = s.snapshot().t
    wait_for(lambda: s.snapshot().t > t0 + 0.1, what="the old run to go on during the build")
    plants.gate.set()
    wait_for(lambda: "reset failed" in s.snapshot().message, what="the failed build reported")
    snap = s.snapshot()
    assert "the previous run goes on" in snap.message and "the arm does not answer" in snap.message
    assert snap.run_id == 0 and not snap.starting and s.simulation is sim and snap.t >= t0 + 0.1
    plants.fail = None  # the next reset builds again
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 1, what="a reset that builds")
    assert s.snapshot().message == ""


def test_commands_after_a_reset_wait_for_the_new_run(gated, wait_for):
    s, plants = gated(speed=1.0, paused=True)
    s.start()
    s.step(4)
    wait_for(lambda: s.snapshot().n_monitor == 4, what="four periods of the first run")
    s.reset()
    s.step(3)  # meant for the new run
    wait_for(lambda: s.snapshot().starting, what="the build under way")
    assert s.snapshot().n_monitor == 4  # the old run does not take them
    plants.gate.set()
    wait_for(lambda: s.snapshot().run_id == 1 and s.snapshot().n_monitor == 3, what="the new run's three periods")
    assert s.snapshot().paused


def test_a_plant_handed_back_again_starts_the_new_run_only_when_the_old_one_stops(gated, wait_for):
    """The factory may return the plant the old run drives: the build leaves it alone; the swap puts it at the start."""
    s, plants = gated(speed=1.0)
    plants.same = True
    s.start()
    wait_for(lambda: s.snapshot().t > 0.1, what="the first run under way")
    old = s.simulation
    s.reset()
    wait_for(lambda: len(plants.presets) == 2, what="the build under way")
    t0 = s.snapshot().t
    wait_for(lambda: s.snapshot().t > t0 + 0.1, what="the old run going on")
    plants.gate.set()
    wait_for(lambda: s.snapshot().run_id == 1 and s.snapshot().n_samples > 0, what="the new run under way")
    new = s.simulation
    assert new.plant is old.plant
    q = old.record.arrays["q"][: old.record.n_samples]
    assert np.abs(np.diff(q, axis=0)).max() < 1e-3  # the old run was never put back at its start
    assert np.allclose(new.record.arrays["q"][0], new.q0)  # the new one began there


def test_looping_builds_the_next_run_ahead_and_keeps_each(gated, wait_for):
    s, plants = gated(duration=1.5, speed=1.0, loop_runs=True)
    plants.gate.set()
    s.start()
    wait_for(lambda: s.snapshot().run_id >= 2, timeout=30.0, what="two restarts")
    # Each next run was built while the one before was still running (ahead), not after its end; the first
    # in its last second (later ones earlier if a build took long: twice the last build's time before the end).
    for i, snap in enumerate(plants.running[1:3]):
        assert snap is not None and snap.run_id == i and not snap.done and snap.t < 1.5
    assert plants.running[1].t > 0.3
    wait_for(lambda: len(s.runs.list()) >= 2, what="the ended runs kept")
    assert [r.run_id for r in s.runs.list()][:2] == [0, 1] and {r.ended for r in s.runs.list()} == {"end"}


def test_a_looping_run_whose_next_is_slow_to_build_holds_its_end_then_goes_on(gated, wait_for):
    s, plants = gated(duration=0.3, speed=math.inf, loop_runs=True)
    s.start()
    wait_for(lambda: s.snapshot().done and s.snapshot().starting, what="the end, waiting for the next run")
    assert s.snapshot().run_id == 0 and not s.snapshot().paused
    plants.gate.set()
    wait_for(lambda: s.snapshot().run_id >= 2, what="the loop going on")
    wait_for(lambda: [r.run_id for r in s.runs.list()][:2] == [0, 1], what="the runs kept in order")


def test_the_tricuspids_reference_is_computed_in_a_worker_process(monkeypatch):
    """The IK, the long Python part of a build, runs clear of this process's interpreter lock; the run is built on
    the very reference it sends back."""
    from server.engine import simulation as sim_module
    from server.engine.simulation import Simulation, reference_inputs
    from server.engine.trajectories import sample_reference
    from server.live.session import building

    preset = load_preset("iiwa14_paper", ["simulation.duration=0.137"])  # a length no other test builds
    plant = MujocoPlant(plant_config(preset))
    spec, dt, n, cached = reference_inputs(preset, plant)
    assert not cached and spec["kind"] in building.EXPENSIVE_REFERENCES

    def not_here(*args, **kwargs):
        raise AssertionError("the reference was computed in this process")

    monkeypatch.setattr(sim_module, "sample_reference", not_here)
    monkeypatch.setattr(building, "sample_reference", not_here)
    building.reference_elsewhere(preset, plant)
    assert reference_inputs(preset, plant)[3]
    sim = Simulation(preset, plant=plant)
    monkeypatch.undo()
    q, dq = sample_reference(spec, np.arange(n) * dt, xml=plant.xml)
    np.testing.assert_array_equal(sim.q_ref, q)
    np.testing.assert_array_equal(sim.dq_ref, dq)
