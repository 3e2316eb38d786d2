"""Closed loop against bare MuJoCo stepping of the same run, in one process.

Runs the ``iiwa14_paper`` preset (10 s at dt = 0.1 ms, h = 0.2 ms: 100 000
steps, 50 000 law evaluations) with the compiled loop, then steps the same
model from the same initial state over the same duration with the recorded
commands and nothing else: ``ctrl = u[k]; mj_step`` in a compiled loop
(``server.engine.kernel.replay``), so that no Python overhead flatters either side.
Both follow the same trajectory (same joint-limit and constraint activity).
Prints the median wall time of each over a few repetitions, two other
baselines for information, and as its last line
``ratio=<bare wall / closed-loop wall>``. Target: ratio >= 0.75, i.e. law +
trigger + recording add at most a third to the physics.

    python benchmarks/bench_sim.py [--repeats 5] [--duration 10] [--preset NAME]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
from mujoco import rollout

from server.engine import kernel as _kernel
from server.engine.simulation import Simulation
from server.schema import load_preset

FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--preset", default="iiwa14_paper")
    args = ap.parse_args()

    preset = load_preset(args.preset)
    Simulation(preset, duration=0.01).run()  # compile (or load the cached kernels)

    loop_s, bare_s, roll_s, py_s = [], [], [], []
    for _ in range(args.repeats):
        sim = Simulation(preset, duration=args.duration)
        m = sim.plant.model
        state0 = np.empty(mujoco.mj_stateSize(m, FULL))
        mujoco.mj_getState(m, sim.plant.data, state0, FULL)
        res = sim.run(chunk_s=args.duration)
        loop_s.append(res.metrics["wall_s"])
        u = np.ascontiguousarray(res.record.view()["u"])

        def fresh() -> mujoco.MjData:
            d = mujoco.MjData(m)
            mujoco.mj_setState(m, d, state0, FULL)
            d.qfrc_applied[:] = sim.plant.data.qfrc_applied  # the constant disturbance, as in the run
            return d

        d = fresh()
        _kernel.replay(_kernel.mj_step_function(), m._address, d._address, d.ctrl, u[:10])
        d = fresh()
        t0 = time.perf_counter()
        _kernel.replay(_kernel.mj_step_function(), m._address, d._address, d.ctrl, u)
        bare_s.append(time.perf_counter() - t0)
        drift = float(np.max(np.abs(d.qpos[: sim.n] - sim.plant.data.qpos[: sim.n])))

        d = fresh()
        t0 = time.perf_counter()
        rollout.rollout(m, d, state0[None, :], u[None, :, :])
        roll_s.append(time.perf_counter() - t0)

        d = fresh()
        t0 = time.perf_counter()
        for k in range(u.shape[0]):
            d.ctrl[:] = u[k]
            mujoco.mj_step(m, d)
        py_s.append(time.perf_counter() - t0)

    n = u.shape[0]
    loop, bare = statistics.median(loop_s), statistics.median(bare_s)
    us = lambda s: f"{s:.3f} s ({s / n * 1e6:.2f} us/step)"
    print(
        f"preset {args.preset}: {n} steps of {sim.dt * 1e3:g} ms, h = {sim.params.h_eff * 1e3:g} ms, "
        f"{args.repeats} repeats, medians"
    )
    print(f"closed loop, compiled (law + trigger + recording + mj_step): {us(loop)}")
    print(f"bare stepping of the same commands, compiled:               {us(bare)}  (final |q - q_run| {drift:.1e} rad)")
    print(f"  for information: mujoco.rollout of the same commands:     {us(statistics.median(roll_s))}")
    print(f"  for information: Python loop of ctrl writes + mj_step:    {us(statistics.median(py_s))}")
    print(f"ratio={bare / loop:.3f}")


if __name__ == "__main__":
    main()
