"""Closed-loop runs: the compiled loop against the reference, the record against the paper's law."""

from __future__ import annotations

import json

import numpy as np
import pytest

import controller as c
from server.engine.record import MONITOR_ARRAYS, SAMPLE_ARRAYS, load_npz
from server.engine.record_check import check_record
from server.engine.simulation import Simulation, SimulationError, simulate
from server.schema import list_presets, load_preset


def _run(name, duration, engine="compiled", overrides=()):
    return simulate(load_preset(name, overrides), duration=duration, engine=engine)


@pytest.mark.parametrize(
    "name, duration, overrides",
    [
        ("iiwa14_paper", 0.05, ()),
        ("fr3_paper_h2_payload", 0.4, ("simulation.noise.dq_std=0.02", "simulation.noise.q_std=0.001")),
        ("iiwa14_hold", 0.05, ("trigger.mode=cetc",)),
        ("iiwa14_sine", 0.05, ("trigger.mode=time",)),
    ],
)
def test_compiled_loop_matches_the_reference_loop(name, duration, overrides):
    fast = _run(name, duration, "compiled", overrides)
    ref = _run(name, duration, "python", overrides)
    a, b = fast.record.view(), ref.record.view()
    assert a.keys() == b.keys()
    np.testing.assert_array_equal(a["mon_idx"], b["mon_idx"])
    np.testing.assert_array_equal(a["event"], b["event"])
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-9, err_msg=k)
    assert fast.metrics["actuator_clips"] == ref.metrics["actuator_clips"]


@pytest.mark.parametrize("engine", ["compiled", "python"])
@pytest.mark.parametrize(
    "name, overrides",
    [
        # a disturbance beyond joint 6's (iiwa: 40 N m) or joint 5's (FR3: 12 N m) real torque
        # limit, with a saturation above it, so that the plant must clip
        ("iiwa14_hold", ("disturbance.d=[0, 0, 0, 0, 0, 60, 0]",)),
        (
            "fr3_paper_h1_payload",
            (
                "limits.u_lo=[-30, -30, -30, -30, -30, -30, -30]",
                "limits.u_hi=[30, 30, 30, 30, 30, 30, 30]",
                "disturbance.d=[0, 0, 0, 0, 20, 0, 0]",
            ),
        ),
    ],
)
def test_actuator_clips_follow_the_documented_rule(name, overrides, engine):
    """A step is clipped iff some u_i + g_i leaves the real torque range, g = G(q) of the
    bare arm when the plant compensates gravity (server.engine.plant), else 0."""
    sim = Simulation(load_preset(name, overrides), duration=0.1, engine=engine)
    res = sim.run()
    rec = res.record.view()
    plant = sim.plant
    tot = rec["u"].copy()
    if plant.gravity_compensation:
        tot += np.array([plant.gravity(q) for q in rec["q"]])
    expected = int(np.count_nonzero(np.any((tot < plant.torque_lo - 1e-9) | (tot > plant.torque_hi + 1e-9), axis=1)))
    assert expected > 0
    assert res.metrics["actuator_clips"] == expected


@pytest.mark.parametrize("name, duration", [("iiwa14_paper", 0.6), ("fr3_paper_h2", 1.0), ("fr3_paper_h1_payload", 0.5)])
def test_record_satisfies_the_law_and_the_trigger_at_every_instant(name, duration):
    res = _run(name, duration)
    rec = res.record.view()
    params = res.preset.to_params()
    report = check_record(rec, res.record.params, res.record.param_changes)
    assert report.events == res.metrics["events"] > 1 and report.instants == rec["mon_idx"].size
    assert report.segments == 1
    h = params.h_eff
    assert np.all(np.diff(rec["mon_idx"]) == params.steps_per_monitor)
    t_ev = rec["t"][rec["mon_idx"][rec["event"]]]
    assert np.min(np.diff(t_ev)) >= h - 1e-12  # MIET >= h by construction
    assert res.metrics["iet_min_s"] >= h - 1e-12


@pytest.mark.parametrize("name", [n for n, _ in list_presets()])
def test_every_preset_runs_a_short_simulation_without_nan(name):
    res = simulate(load_preset(name), duration=0.1)  # engine auto: the baselines run in the plain loop
    for k, v in res.record.view().items():
        assert np.all(np.isfinite(v)), k
    m = res.metrics
    assert m["samples"] == round(0.1 / res.preset.simulation.dt)
    assert m["events"] >= 1 and 0 < m["transmission_pct"] <= 100


def test_measurement_noise_is_seeded_and_recorded():
    ov = ("simulation.noise.dq_std=0.02", "simulation.noise.q_std=0.0005", "simulation.seed=7")
    a = _run("fr3_paper_h1", 0.3, overrides=ov).record.view()
    b = _run("fr3_paper_h1", 0.3, overrides=ov).record.view()
    np.testing.assert_array_equal(a["dq"], b["dq"])
    noise = a["dq"] - a["dq_true"]
    assert abs(noise.std() - 0.02) < 0.002
    assert abs((a["q"] - a["q_true"]).std() - 0.0005) < 0.0001
    other = _run("fr3_paper_h1", 0.3, overrides=ov[:2] + ("simulation.seed=8",)).record.view()
    assert not np.array_equal(a["dq"], other["dq"])
    clean = _run("fr3_paper_h1", 0.3).record.view()
    assert "q_true" not in clean


def test_run_record_npz_round_trip(tmp_path):
    res = _run("fr3_paper_h2", 0.2)
    path = res.record.save_npz(tmp_path / "run.npz")
    arrays, params = load_npz(path)
    n, N = 7, 200
    for k in SAMPLE_ARRAYS:
        assert arrays[k].shape == ((N,) if k == "t" else (N, n)), k
    M = arrays["mon_idx"].shape[0]
    assert M == 100 and arrays["mon_idx"].dtype.kind == "i" and arrays["event"].dtype == bool
    assert arrays["chi"].shape == (M, 2 * n)
    for k in set(MONITOR_ARRAYS) - {"mon_idx", "event", "chi"}:
        assert arrays[k].shape == (M, n), k
    assert params["controller"]["K"] == [340, 324, 128, 224, 196, 64, 64]
    assert params["trigger"]["h"] == 0.002
    with np.load(path) as z:
        assert z["params"].shape == () and json.loads(str(z["params"]))["name"] == "fr3_paper_h2"


def test_retuning_between_segments_applies_at_the_next_instant():
    preset = load_preset("iiwa14_hold")
    sim = Simulation(preset, duration=0.02)
    sim.advance(100)
    p = sim.params
    new = c.PetcParams(
        law=p.law,
        trigger=c.TriggerParams(mode="time", h=p.trigger.h, alpha=p.trigger.alpha, beta0=p.trigger.beta0),
        limits=p.limits,
        dt=p.dt,
    )
    sim.set_params(new)
    sim.advance(100)
    rec = sim.record.view()
    after = rec["mon_idx"] >= 100
    assert np.all(rec["event"][after])
    assert not np.all(rec["event"][~after])


@pytest.mark.parametrize("kind", ["wang2022", "chen2023"])
def test_a_baseline_preset_runs_its_own_controller_on_the_same_harness(kind):
    preset = load_preset(f"iiwa14_{kind}")
    proposed = load_preset("iiwa14_paper")
    for section in ("plant", "limits", "disturbance", "reference", "initial", "simulation"):
        assert getattr(preset, section) == getattr(proposed, section), section  # only the controller differs
    with pytest.raises(SimulationError, match="python"):
        Simulation(preset, duration=0.01, engine="compiled")
    res = simulate(preset, duration=0.05)
    assert res.metrics["engine"] == "python"
    a = res.record.view()
    lim = preset.to_params().limits
    assert np.all(a["u"] >= lim.u_lo - 1e-12) and np.all(a["u"] <= lim.u_hi + 1e-12)  # the same saturation
    h = preset.baseline.h if kind == "chen2023" else preset.simulation.dt  # its own check clock
    assert np.all(np.diff(a["mon_idx"]) == round(h / preset.simulation.dt))
    # The record's u is the controller's, held between events.
    ev = a["mon_idx"][a["event"]]
    changes = np.flatnonzero(np.any(np.diff(a["u"], axis=0) != 0, axis=1)) + 1
    assert set(changes) <= set(ev)
    with pytest.raises(ValueError, match="comparison controller"):
        check_record(a, res.record.params, res.record.param_changes)


def test_a_run_built_with_reset_plant_false_leaves_its_plant_until_begin():
    """A run built ahead, off the loop thread, must not move the arm another run still drives."""
    from server.engine.plant import MujocoPlant
    from server.engine.simulation import plant_config

    preset = load_preset("iiwa14_hold", ["simulation.duration=0.05"])
    plant = MujocoPlant(plant_config(preset))
    driving = Simulation(preset, plant=plant)
    driving.advance(100)
    q, t, clips = plant.q.copy(), plant.time, plant.clips
    ahead = Simulation(preset, plant=plant, reset_plant=False)
    np.testing.assert_array_equal(plant.q, q)
    assert plant.time == t and plant.clips == clips
    ahead.begin()
    np.testing.assert_array_equal(plant.q, ahead.q0)
    assert plant.time == 0.0
    ahead.advance(100)
    np.testing.assert_array_equal(ahead.record.arrays["q"][:100], driving.record.arrays["q"][:100])


def test_the_reference_is_reused_when_only_the_arms_dynamics_change():
    """The tricuspid's IK reads the kinematic chain only: a reset after a change of damping, payload or
    inertial set finds it computed already, and it is the very one a fresh IK gives."""
    from server.engine import simulation as sim_module
    from server.engine.plant import MujocoPlant
    from server.engine.simulation import plant_config
    from server.engine.trajectories import sample_reference

    base = ["simulation.duration=0.2"]
    first = Simulation(load_preset("iiwa14_paper", base))
    for change in ("plant.damping=3.0", "plant.payload_kg=2.0", "plant.model=iiwa14"):
        other = Simulation(load_preset("iiwa14_paper", [*base, change]))
        assert other.q_ref is first.q_ref, change
        fresh, _ = sample_reference(other.preset.reference.model_dump(mode="json"), other.t, xml=other.plant.xml)
        np.testing.assert_array_equal(fresh, other.q_ref)
    # Another chain is another key.
    fr3 = MujocoPlant(plant_config(load_preset("fr3_paper_h1")))
    assert sim_module._kinematics_digest(fr3) != sim_module._kinematics_digest(first.plant)
