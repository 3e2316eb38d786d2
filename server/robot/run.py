"""One run of a preset's law on the robot, and the simulation's prediction of it.

:func:`run_on_robot` drives a :class:`~server.robot.franka.FrankaPlant` with
the same :class:`~server.engine.simulation.Simulation` loop as ``petc
simulate`` (the compiled law a sample at a time; a stop keeps every sample
whose command went out), and returns the same run record: ``q`` and
``dq`` are what the robot measured, ``u`` the law's held torque (what
``check_record`` checks), plus the array ``u_sent``, the torque written after
the shaper (``server.robot.safety``). The robot's sensors bring their own
noise, so the preset's simulated sensor noise is left out of the robot run
(:func:`robot_preset`); the prediction keeps the preset as it is.
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.engine.kernel import HAVE_NUMBA
from server.engine.record import RunRecord
from server.engine.simulation import Simulation, simulate
from server.robot.franka import FrankaPlant, RobotStop
from server.schema import Preset, preset_from_dict

__all__ = ["RobotResult", "robot_preset", "run_on_robot", "predict"]

SEGMENT_CYCLES = 250
"""Cycles of the arm per ``Simulation.advance`` call in :func:`run_on_robot` (``petc robot``)."""


@dataclass
class RobotResult:
    """A robot run: its record (``u_sent`` included), metrics, and why it ended early (None: it ran to its end)."""

    record: RunRecord
    metrics: dict[str, Any]
    preset: Preset
    stop: RobotStop | None


def robot_preset(preset: Preset) -> Preset:
    """``preset`` without its simulated sensor noise (``simulation.noise`` zeroed): what runs on the arm."""
    data = preset.model_dump(mode="json")
    noise = data["simulation"]["noise"]
    if noise.get("q_std", 0) == 0 and noise.get("dq_std", 0) == 0:
        return preset
    noise["q_std"] = 0.0
    noise["dq_std"] = 0.0
    return preset_from_dict(data, source=f"{preset.name} on the robot")


def attach_sent(record: RunRecord, plant: FrankaPlant) -> None:
    """Put the plant's ``u_sent`` (one row per recorded sample) in the record's arrays."""
    sent = np.zeros_like(record.arrays["u"])
    m = min(record.n_samples, len(plant.u_sent))
    sent[:m] = plant.u_sent[:m]
    record.arrays["u_sent"] = sent


def robot_metrics(sim: Simulation, plant: FrankaPlant, stop: RobotStop | None) -> dict[str, Any]:
    """The run's metrics (as ``petc simulate``'s), with the robot's own counts under ``robot``."""
    m = sim.metrics()
    c = plant.counters
    m["robot"] = {
        "host": plant.host,
        "cycles": int(c["cycles"]),
        "clipped": int(c["clipped"]),
        "rate_limited": int(c["rate_limited"]),
        "success_rate": c["success_rate"],
        "worst_gap_s": c["worst_gap_s"],
        "stop_reason": None if stop is None else stop.reason,
        "stop_detail": None if stop is None else str(stop),
    }
    return m


def run_on_robot(
    preset: Preset,
    plant: FrankaPlant,
    *,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    on_start: Callable[[], None] | None = None,
    quiet_gc: bool = True,
) -> RobotResult:
    """Move the arm to the initial posture, run the law to the end (or to a stop), finish the motion.

    Args:
        on_start: Called once the arm is at the initial posture, as the law starts.
        quiet_gc: Keep Python's cyclic garbage collector still while the law runs (a full collection can take
            tens of milliseconds, many cycles; what a cycle allocates is freed by reference counting anyway).
            Process-wide: a caller with other threads (the dashboard) may want False.

    Raises:
        RobotStop: before the law started (the approach refused, stopped or failed): nothing recorded.
    """
    # Built with the plant left as it is, so that nothing runs between the approach's last cycle and the law's first.
    # The kernel's law a sample at a time (tens of microseconds of the 1 ms cycle), where numba is.
    engine = "compiled" if HAVE_NUMBA else "python"
    sim = Simulation(robot_preset(preset), duration=duration, engine=engine, plant=plant, reset_plant=False)
    stop: RobotStop | None = None
    gc_was = gc.isenabled()
    if quiet_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
    try:
        sim.begin()  # the approach: RobotStop here means nothing was recorded
    except BaseException:
        _restore_gc(quiet_gc, gc_was)
        raise
    if on_start is not None:
        on_start()
    try:
        # Segments of 250 cycles: a stop within one keeps the samples before it (the compiled path cuts the
        # record there), so their length only sets how often the loop's bookkeeping between two segments runs
        # (about 70 us of one cycle on the test machine; at 50 cycles it was the p99 of the compute time). The
        # python path (no numba) goes a monitoring period at a time and loses at most the one under way.
        step = sim.steps_to_instant(SEGMENT_CYCLES) if sim.engine == "compiled" else sim.steps_per_monitor
        while not sim.done:
            sim.advance(step)
            if progress is not None:
                progress(sim.k / sim.n_samples)
    except RobotStop as e:
        stop = e
    finally:
        _restore_gc(quiet_gc, gc_was)
        try:
            plant.finish()
        except RobotStop as e:  # the robot had stopped it already: its reason wins if none was known
            stop = stop or e
    attach_sent(sim.record, plant)
    return RobotResult(record=sim.record, metrics=robot_metrics(sim, plant, stop), preset=sim.preset, stop=stop)


def _restore_gc(quiet: bool, was_enabled: bool) -> None:
    if quiet:
        if was_enabled:
            gc.enable()
        gc.unfreeze()


def predict(preset: Preset, *, duration: float | None = None) -> dict[str, Any]:
    """The simulation's metrics of the same preset (its MuJoCo FR3): what the robot run is held against."""
    return simulate(preset, duration=duration).metrics
