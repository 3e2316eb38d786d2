"""The law on the FR3's wire: its compute time per 1 ms cycle, and what the robot side saw.

Runs a shortened ``fr3_paper_h1`` (``--seconds``, 4 by default, a 0.05 rad
offset) through ``petc robot``'s code path (``server.robot.run_on_robot`` on
a :class:`~server.robot.FrankaPlant`) against a libfranka peer: the one at
``--fci`` if something answers there, else a franka-sim it starts itself
from ``PETC_FRANKA_SIM`` or ``.franka-venv/bin/run-franka-sim-server`` (with
the project's FR3 model, so nothing is downloaded). The watchdog is widened
(1 s) so that a loaded machine ends no run: this measures, it does not judge.

It prints:

- the law and trigger's compute time per cycle, from the state's arrival to
  the command's write (the simulation loop's step, the law, the trigger and the
  record), as p50, p99 and max in microseconds, against the 1 ms budget;
- against the peer: cycles sent, the robot's command success rate (the share
  of the last 100 commands that arrived in time), the worst gap between two
  states, and the cycles per second the peer kept (below 1000 on a loaded
  machine: the peer paces itself with Python threads);
- last, ``ratio=`` budget / p99 (target >= 10).

    python benchmarks/bench_robot.py [--seconds 4] [--fci 127.0.0.1]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np

from server.robot import FrankaPlant, SafetyConfig, run_on_robot
from server.schema import load_preset

ROOT = Path(__file__).resolve().parents[1]
BUDGET_S = 1e-3


def _answers(host: str) -> bool:
    try:
        socket.create_connection((host, 1337), timeout=0.5).close()
        return True
    except OSError:
        return False


def _start_peer() -> subprocess.Popen:
    exe = Path(os.environ.get("PETC_FRANKA_SIM") or ROOT / ".franka-venv" / "bin" / "run-franka-sim-server")
    if not exe.exists():
        raise SystemExit(
            f"bench_robot: no peer answers and {exe} is missing (python3 -m venv .franka-venv && .franka-venv/bin/pip install franka-sim)"
        )
    env = dict(os.environ, FR3_MJCF=str(ROOT / "server" / "engine" / "models" / "fr3.xml"))
    proc = subprocess.Popen(
        [str(exe), "--no-gripper", "--enforce-comm-constraints", "--enforce-motion-limits"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        start_new_session=True,
    )
    subprocess.run([str(exe.parent / "franka-sim-check"), "--host", "127.0.0.1", "--port", "1337", "--timeout", "60"], check=True)
    return proc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="law time of the run [s] (default 4)")
    ap.add_argument("--fci", default="127.0.0.1", help="the peer's address (default 127.0.0.1)")
    args = ap.parse_args()
    peer = None if _answers(args.fci) else _start_peer()
    try:
        preset = load_preset("fr3_paper_h1", [f"simulation.duration={args.seconds}", "initial.offset=0.05"])
        plant = FrankaPlant.connect(
            args.fci, preset, realtime=False, safety=SafetyConfig(approach_speed=0.5, overrun_s=1.0, stall_s=2.0)
        )
        try:
            t0 = time.perf_counter()
            result = run_on_robot(preset, plant, on_start=lambda: None)
            wall = time.perf_counter() - t0
            compute = plant.compute_s.copy()
            counters = plant.counters
        finally:
            plant.close()
    finally:
        if peer is not None:
            peer.send_signal(signal.SIGTERM)
            peer.wait(timeout=10)
    us = 1e6 * compute
    p50, p99, mx = np.percentile(us, 50), np.percentile(us, 99), us.max()
    r = result.metrics["robot"]
    print(
        f"fr3_paper_h1, {args.seconds:g} s of law on the peer at {args.fci} ({'stopped: ' + r['stop_detail'] if result.stop else 'to its end'})"
    )
    print(
        f"compute per cycle (state in -> command out), {len(us)} cycles: p50 {p50:.0f} us, p99 {p99:.0f} us, max {mx:.0f} us; budget 1000 us"
    )
    rate = counters["cycles"] / max(result.metrics["wall_s"], 1e-9)
    print(
        f"peer: {counters['cycles']} cycles sent, command success rate {100 * counters['success_rate']:.1f} %, "
        f"worst gap between states {1e3 * counters['worst_gap_s']:.1f} ms, {rate:.0f} cycles/s kept "
        f"({wall:.1f} s in all, the approach included)"
    )
    print(f"ratio={BUDGET_S * 1e6 / p99:.2f}")


if __name__ == "__main__":
    main()
