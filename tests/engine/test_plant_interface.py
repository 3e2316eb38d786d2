"""The plant interface (``server.engine.plant.Plant``): MuJoCo implements it, and another plant takes its place.

The other plant is ``LoggedPlant`` (``tests/conftest.py``): a ``MujocoPlant``
held behind an object that is *not* one, logging every call a run makes. A
run on it goes through the interface alone, so it must give the very record
of the reference loop on MuJoCo, and its calls must keep the contract
written in ``Plant``'s docstring.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.engine.plant import MujocoPlant, Plant
from server.engine.simulation import Simulation, plant_config
from server.schema import Preset, load_preset


def _short(name: str, seconds: float, *more: str) -> Preset:
    return load_preset(name, [f"simulation.duration={seconds}", *more])


def test_mujoco_and_the_logged_plant_are_plants(logged_plants):
    preset = _short("fr3_paper_h1", 0.1)
    assert isinstance(MujocoPlant(plant_config(preset)), Plant)
    other = logged_plants(preset)
    assert isinstance(other, Plant) and not isinstance(other, MujocoPlant)


def test_apply_holds_the_command_for_n_periods_and_returns_each_state():
    cfg = plant_config(_short("iiwa14_paper", 0.1))
    a, b = MujocoPlant(cfg), MujocoPlant(cfg)
    u = np.linspace(-20.0, 20.0, a.n)
    q, dq = a.apply(u, 5)
    assert q.shape == dq.shape == (5, a.n)
    for i in range(5):
        b.step(u)
        np.testing.assert_array_equal(q[i], b.q)
        np.testing.assert_array_equal(dq[i], b.dq)
    np.testing.assert_array_equal(a.q, q[-1])
    assert a.time == pytest.approx(5 * cfg.dt, rel=1e-12)
    with pytest.raises(ValueError, match="n_samples = 0 must be >= 1"):
        a.apply(u, 0)


@pytest.mark.parametrize(
    "name, seconds, more",
    [
        ("fr3_paper_h1", 2.0, ("simulation.noise.q_std=0.0001",)),  # h = 1 ms = dt, noise
        ("iiwa14_paper", 0.3, ()),  # h = 2 dt
        ("iiwa14_chen2023", 0.2, ()),  # a comparison controller: every sample
    ],
)
def test_a_run_on_another_plant_is_the_reference_run_on_mujoco(name, seconds, more, logged_plants):
    preset = _short(name, seconds, *more)
    plant = logged_plants(preset)
    other = Simulation(preset, plant=plant)
    assert other.engine == "python"  # the compiled kernel steps MuJoCo itself
    other.run()
    ref = Simulation(preset, engine="python").run()
    a, b = other.record.view(), ref.record.view()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert other.metrics()["actuator_clips"] == ref.metrics["actuator_clips"]
    # The contract: one thread; a reset, then the periods applied in order, each call from an instant
    # of the controller running to the next one (or the end of a segment), never past the run.
    verbs = [c[0] for c in plant.calls]
    assert verbs[0] == "reset" and set(verbs[1:]) <= {"apply", "set_disturbance"}
    assert len({c[3] for c in plant.calls}) == 1
    applies = [c for c in plant.calls if c[0] == "apply"]
    assert sum(c[2] for c in applies) == other.n_samples
    spm = other.steps_per_monitor
    assert all(1 <= c[2] <= spm for c in applies)
    starts = [c[1] for c in applies]
    assert starts == sorted(starts) and starts[0] == 0


@pytest.mark.parametrize(
    "name, seconds, more",
    [
        ("fr3_paper_h1", 1.0, ("simulation.noise.q_std=0.0001",)),  # h = dt, noise
        ("iiwa14_paper", 0.2, ()),  # h = 2 dt: samples between the instants
    ],
)
def test_the_compiled_law_on_another_plant_gives_the_reference_record(name, seconds, more, logged_plants):
    # The robot's fast path: the kernel computes the law a sample at a time, the plant applies it (apply(u, 1)).
    preset = _short(name, seconds, *more)
    plant = logged_plants(preset)
    fast = Simulation(preset, engine="compiled", plant=plant)
    assert fast.engine == "compiled"
    fast.run()
    ref = Simulation(preset, engine="python").run()
    a, b = fast.record.view(), ref.record.view()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-9, err_msg=k)
    assert fast.metrics()["actuator_clips"] == ref.metrics["actuator_clips"]
    applies = [c for c in plant.calls if c[0] == "apply"]
    assert len(applies) == fast.n_samples and all(c[2] == 1 for c in applies)


def test_a_compiled_run_on_another_plant_retunes_at_an_instant(logged_plants):
    preset = _short("fr3_paper_h1", 0.6)
    fast = Simulation(preset, engine="compiled", plant=logged_plants(preset))
    ref = Simulation(preset, engine="python")
    changed = load_preset("fr3_paper_h1", ["simulation.duration=0.6", "trigger.alpha=0.2", "controller.omega=4.0"])
    for sim in (fast, ref):
        sim.advance(300)
        sim.retune(changed)
        sim.run()
    a, b = fast.record.view(), ref.record.view()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-9, err_msg=k)
    assert fast.record.param_changes == ref.record.param_changes


def test_the_one_sample_calls_skip_numbas_type_dispatch(logged_plants):
    # kernel.bound: the compiled entry point for the arguments' types (the records above are made through it).
    from server.engine import kernel

    if not kernel.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    preset = _short("fr3_paper_h1", 0.05)
    plant = logged_plants(preset)
    sim = Simulation(preset, engine="compiled", plant=plant)  # its warm-up compiles the kernel for these types
    ctrl, zero = np.zeros(7), np.zeros(7)
    args = sim._kernel_args(kernel.no_step_function(), 0, 0, plant.q, plant.dq, ctrl, zero, gcomp=False)
    entry = kernel.bound(kernel.run_segment, args)
    assert entry is not kernel.run_segment and callable(entry)
    assert kernel.bound(kernel.run_segment, [*args[:-1], "not a kernel argument"]) is kernel.run_segment
    # Found once, at the constructor's warm-up (a quarter of a millisecond: never at a segment's first sample),
    # and again after a retune only.
    first = sim._io_entry
    assert first is not None and first[0] is sim.params and first[1] is not kernel.run_segment
    sim.advance(10)
    sim.advance(10)
    assert sim._io_entry is first
    sim.retune(load_preset("fr3_paper_h1", ["simulation.duration=0.05", "trigger.alpha=0.2"]))
    sim.advance(10)
    assert sim._io_entry is not first and sim._io_entry[0] is sim.params
