"""No freeze at a reset: how long the page's run stands still while the next run is built.

Starts the dashboard (``ui.app.DashboardServer``: simulation thread, viser
page, REST API; rerun off) on free loopback ports with ``iiwa14_paper``
(dt = 0.1 ms, a 10-s run) paced at 1x, connects one websocket client of
viser's protocol (it sends a camera message, as a browser does, so the page
counts as watched and is drawn), and resets the run ``--resets`` times (20),
``--interval`` seconds apart (1 s), as the page's Reset button does
(``LiveSession.reset``). Each time the page's scene is drawn from a snapshot
of another run or another simulated time than the last it drew, that is a
refresh of the page's run; the benchmark logs the wall time of each.

With ``--new-reference`` each reset first lengthens the run by 10 ms (a
reset-only change), so that every new run has its reference computed afresh
(the tricuspid's inverse kinematics: about 1.4 s of Python), the build a
student meets after changing the run's length or the reference; give it
``--interval 2`` or more.

It prints, over the whole series of resets:

- the median gap between two refreshes of the page's run (the page draws
  its scene at 30 Hz: about 0.033 s);
- the time from each reset to the first frame of the new run (median, worst);
- last, ``worst_gap_s=<value>``: the longest wall-clock gap between two
  refreshes (target <= 0.1 s: the arm never stands still at a reset).

    python benchmarks/bench_reset.py [--resets 20] [--interval 1.0] [--preset iiwa14_paper] [--new-reference] [--verbose]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from typing import Any

from server.schema import load_preset
from ui.app import DashboardServer, ServeConfig, free_port_block
from ui.headless import HeadlessClient


class RefreshLog:
    """Wraps a panel's ``update``: the wall time, run id and simulated time of each frame that drew a new snapshot."""

    def __init__(self, panel: Any) -> None:
        self.frames: list[tuple[float, int, float]] = []
        real = panel.update

        def update(snap: Any) -> None:
            real(snap)
            if not self.frames or self.frames[-1][1:] != (snap.run_id, snap.t):
                self.frames.append((time.perf_counter(), snap.run_id, snap.t))

        panel.update = update


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resets", type=int, default=20)
    ap.add_argument("--interval", type=float, default=1.0, help="[s] between two resets")
    ap.add_argument("--preset", default="iiwa14_paper")
    ap.add_argument("--new-reference", action="store_true", help="lengthen the run by 10 ms at each reset (a new IK)")
    ap.add_argument("--verbose", action="store_true", help="also list the five longest gaps")
    args = ap.parse_args()

    base = free_port_block(4)
    server = DashboardServer(load_preset(args.preset), ServeConfig(port=base, api_port=base + 1, rerun=False, speed=1.0))
    server.start()
    session, dash = server.session, server._ui
    assert session is not None and dash is not None
    log = RefreshLog(dash.panels.scene)
    client = HeadlessClient(f"ws://127.0.0.1:{base}", f"http://127.0.0.1:{base}")
    resets: list[tuple[float, int]] = []  # (wall time, run id it replaced)
    published: list[tuple[float, int, float]] = []  # --verbose: the snapshots the loop published, polled every 2 ms
    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(0.002):
            snap = session.snapshot()
            if not published or published[-1][1:] != (snap.run_id, snap.t):
                published.append((time.perf_counter(), snap.run_id, snap.t))

    poller = threading.Thread(target=poll, daemon=True)
    if args.verbose:
        poller.start()
    try:
        time.sleep(3.0)  # the page connects and settles; the first run gets going
        t_start = time.perf_counter()
        for _ in range(args.resets):
            if args.new_reference:
                session.patch({"simulation": {"duration": session.configured.simulation.duration + 0.01}})
            resets.append((time.perf_counter(), session.snapshot().run_id))
            session.reset()
            time.sleep(args.interval)
        t_end = time.perf_counter()
    finally:
        stop.set()
        client.close()
        server.stop()

    frames = [f for f in log.frames if t_start <= f[0] <= t_end]
    gaps = [b[0] - a[0] for a, b in zip(frames, frames[1:])]
    to_new = []
    for wall, rid in resets:
        first = next((f[0] for f in log.frames if f[0] >= wall and f[1] > rid), None)
        if first is not None:
            to_new.append(first - wall)
    print(
        f"preset {args.preset} at 1x, {len(resets)} resets {args.interval:g} s apart, "
        f"{len(frames)} refreshes of the page's run in {t_end - t_start:.1f} s"
    )
    print(f"new runs drawn: {len(to_new)} of {len(resets)}")
    if to_new:
        print(f"reset to the new run's first frame: median {statistics.median(to_new):.3f} s, worst {max(to_new):.3f} s")
    if args.verbose:
        for i in sorted(range(len(gaps)), key=gaps.__getitem__)[-5:]:
            a, b = frames[i], frames[i + 1]
            since = min((a[0] - w for w, _ in resets if w <= a[0]), default=float("nan"))
            print(f"  gap {gaps[i]:.3f} s, {since:.3f} s after a reset, run {a[1]} t={a[2]:.3f} -> run {b[1]} t={b[2]:.3f}")
        pub = [f[0] for f in published if t_start <= f[0] <= t_end]
        if len(pub) > 1:
            print(f"  the loop's longest gap between two published snapshots: {max(b - a for a, b in zip(pub, pub[1:])):.3f} s")
        print(f"  a page frame: {dash.frame_stats()}")
    print(f"gap between refreshes: median {statistics.median(gaps):.3f} s")
    print(f"worst_gap_s={max(gaps):.3f}")


if __name__ == "__main__":
    main()
