"""Closed loop against bare MuJoCo stepping, in one process.

Runs the ``iiwa14_paper`` preset (10 s at dt = 0.1 ms, h = 0.2 ms: 100 000
steps, 50 000 law evaluations) with the compiled loop, then replays the very
same command sequence open loop through ``mujoco.rollout`` (MuJoCo's own C
loop over the same model, dt, duration and initial state: the physics of the
run and nothing else). Prints the median wall time of each over a few
repetitions and, as its last line, ``ratio=<bare wall / closed-loop wall>``.
Target: ratio >= 0.75 (law + trigger + recording add at most a third).

    python benchmarks/bench_sim.py [--repeats 5] [--duration 10]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
from mujoco import rollout

from server.presets import load_preset
from server.simulate import Simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--preset", default="iiwa14_paper")
    args = ap.parse_args()

    preset = load_preset(args.preset)
    Simulation(preset, duration=0.01).run()  # compile (or load the cached kernel)

    loop_s, bare_s, py_s = [], [], []
    for _ in range(args.repeats):
        sim = Simulation(preset, duration=args.duration)
        state0 = np.empty(mujoco.mj_stateSize(sim.plant.model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
        mujoco.mj_getState(sim.plant.model, sim.plant.data, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        res = sim.run(chunk_s=args.duration)
        loop_s.append(res.metrics["wall_s"])
        u = res.record.view()["u"]

        m = sim.plant.model
        d = mujoco.MjData(m)
        d.qfrc_applied[:] = sim.plant.data.qfrc_applied  # the constant disturbance, as in the run
        t0 = time.perf_counter()
        rollout.rollout(m, d, state0[None, :], u[None, :, :])
        bare_s.append(time.perf_counter() - t0)

        # For information: a plain Python loop of mj_step (what a naive loop costs before any law).
        d2 = mujoco.MjData(m)
        mujoco.mj_setState(m, d2, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        t0 = time.perf_counter()
        for k in range(u.shape[0]):
            d2.ctrl[:] = u[k]
            mujoco.mj_step(m, d2)
        py_s.append(time.perf_counter() - t0)

    n = u.shape[0]
    loop, bare, py = statistics.median(loop_s), statistics.median(bare_s), statistics.median(py_s)
    print(f"preset {args.preset}: {n} steps of {sim.dt * 1e3:g} ms, h = {sim.params.h_eff * 1e3:g} ms, {args.repeats} repeats (medians)")
    print(f"closed loop (law + trigger + recording + mj_step, compiled): {loop:.3f} s  ({loop / n * 1e6:.2f} us/step)")
    print(f"bare MuJoCo, rollout of the same commands (C loop):        {bare:.3f} s  ({bare / n * 1e6:.2f} us/step)")
    print(f"for reference, a Python loop of mj_step with ctrl writes:  {py:.3f} s  ({py / n * 1e6:.2f} us/step)")
    print(f"ratio={bare / loop:.3f}")


if __name__ == "__main__":
    main()
