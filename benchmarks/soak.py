"""Memory and thread soak of a real ``petc serve`` process, rerun on, runs restarting nonstop.

Starts ``python -m server.cli serve --speed max`` as a subprocess on free
loopback ports (with the ``iiwa14_paper`` preset, 10 s runs, a new run
starts every ~0.5 s of wall time), polls ``GET /api/state`` every 0.5 s like
an open dashboard, and every ``--interval`` seconds (5 s) samples from
/proc (Linux) the resident memory and the thread count of the server and of
its rerun viewer process (``rerun --serve-web``, started by the server's
watchdog child), with the number of runs so far. At the end it stops the
server with SIGTERM (as Docker does) and checks the rerun processes went with
it. The summary gives, for the server and the viewer,
the least-squares slope of RSS against runs [MB/run] and against time
[MB/h] after the first minute (warm-up: numba compile, first allocations),
and the thread counts after the first minute / at the end / at most.

Targets (issue: no growth over a long session): over 15 min with rerun on,
server RSS at the end / at the first sample at or after 60 s <= 1.2, and a
flat server thread count (at most 5 more threads at the end than at 60 s).
The last line is ``ratio=<RSS end / RSS at 60 s>`` (<= 1.2 meets the target).
Runs shorter than 2 min take their reference sample at 1/4 of the run.

    python benchmarks/soak.py [--minutes 15] [--interval 5] [--preset NAME] [--no-rerun]

``--classroom`` soaks ``petc serve --classroom`` instead: 30 students' browsers
joining, reloading, leaving and returning, seats freed by the idle timeout and
taken again, the instructor's resets and broadcasts (benchmarks/soak_classroom.py;
its last line is ``ratio=`` too):

    python benchmarks/soak.py --classroom [--minutes 15] [--students 30] [--idle-timeout 45] [--instructor-every 30] [--loop]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from served import ServeProcess, proc_status

from ui.app import free_port_block

ROOT = Path(__file__).resolve().parent.parent


def rerun_procs(root: int) -> list[int]:
    """Pids of the descendants of ``root`` whose command line has ``rerun`` and ``--serve-web``, outermost first.

    Today the dashboard starts a small watchdog (``python _rerun_watchdog.py rerun --serve-web ...``)
    that runs the rerun viewer as its own child: both match, the viewer is the last.
    """
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    found, level = [], [root]
    while level:
        level = [p for p, pp in parent.items() if pp in level]
        for p in level:
            try:
                cmd = Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if any(b"rerun" in a for a in cmd) and b"--serve-web" in cmd:
                found.append(p)
    return found


class Poller(threading.Thread):
    """A dashboard user: ``GET /api/state`` every ``period`` [s]; keeps the last run_id and t [s]."""

    def __init__(self, api: str, period: float = 0.5) -> None:
        super().__init__(daemon=True)
        self.api, self.period = api, period
        self.stop = threading.Event()
        self.run_id, self.t, self.polls, self.errors = 0, 0.0, 0, 0
        self.latency_ms: list[float] = []
        self.last_error = ""

    def run(self) -> None:
        with httpx.Client(base_url=self.api, timeout=10.0) as c:
            while not self.stop.wait(self.period):
                t0 = time.perf_counter()
                try:
                    r = c.get("/api/state")
                    if r.status_code != 200:
                        raise RuntimeError(f"HTTP {r.status_code}: {r.text[:200]}")
                    js = r.json()
                    self.run_id, self.t = int(js["run_id"]), float(js["t"])
                    self.latency_ms.append((time.perf_counter() - t0) * 1e3)
                except Exception as e:  # noqa: BLE001 - every failure counts as a poll error
                    self.errors += 1
                    self.last_error = f"{type(e).__name__}: {e}"
                self.polls += 1


def slope(x: list[float], y: list[float]) -> float:
    """Least-squares slope dy/dx (nan with fewer than two distinct x)."""
    return float(np.polyfit(x, y, 1)[0]) if len(set(x)) >= 2 else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=15.0, help="soak duration [min]")
    ap.add_argument("--interval", type=float, default=5.0, help="time between samples [s]")
    ap.add_argument("--preset", default=None, help="default iiwa14_paper (--classroom: fr3_paper_h1)")
    ap.add_argument("--no-rerun", action="store_true", help="serve without rerun (no child viewer)")
    room = ap.add_argument_group("--classroom: students coming and going (benchmarks/soak_classroom.py)")
    room.add_argument("--classroom", action="store_true", help="soak petc serve --classroom instead")
    room.add_argument("--students", type=int, default=30, help="browsers, one seat each (default 30)")
    room.add_argument("--idle-timeout", type=float, default=45.0, help="[s] a seat without a browser is freed (default 45)")
    room.add_argument("--instructor-every", type=float, default=30.0, help="[s] a reset or a broadcast (default 30)")
    room.add_argument("--seed", type=int, default=0, help="the students' moves (default 0)")
    room.add_argument("--loop", action="store_true", help="a seat's finished run starts again (petc serve --loop)")
    args = ap.parse_args()
    if args.classroom:
        if not 1 <= args.students <= 200:
            ap.error(f"--students {args.students} is outside the allowed range 1-200")
        if not 16.0 <= args.idle_timeout <= 600.0:
            ap.error(f"--idle-timeout {args.idle_timeout:g} is outside the allowed range 16-600 s (absences are up to 8 s)")
        if not args.instructor_every > 0:
            ap.error(f"--instructor-every {args.instructor_every:g} must be > 0 s")
        import soak_classroom

        args.preset = args.preset or "fr3_paper_h1"
        return soak_classroom.run(args)
    args.preset = args.preset or "iiwa14_paper"

    tmp = Path(tempfile.mkdtemp(prefix="petc_soak_"))
    extra = ["--preset", args.preset, "--speed", "max"] + (["--no-rerun"] if args.no_rerun else [])
    server = ServeProcess(free_port_block(4), tmp, *extra)
    api, port = server.api_url, server.port
    duration = args.minutes * 60

    samples: list[tuple[float, int, float, int, float, int]] = []  # elapsed, runs, RSS, threads, child RSS, threads
    poller, child, rr_pids, ending, child_end, interrupted = None, None, [], "", "", False
    try:
        server.start()
        proc = server.proc
        rr_pids = [] if args.no_rerun else rerun_procs(proc.pid)
        child = rr_pids[-1] if rr_pids else None
        print(
            f"petc serve pid {proc.pid} ({args.preset}, speed max, rerun "
            f"{'off' if args.no_rerun else f'on, viewer pid {child} (of {rr_pids})'}), ports {port}-{port + 3}"
        )
        print(f"{'elapsed_s':>9} {'runs':>6} {'srv_MB':>8} {'srv_thr':>7} {'rr_MB':>8} {'rr_thr':>6}", flush=True)
        poller = Poller(api)
        poller.start()
        t0 = time.monotonic()
        while True:
            elapsed = time.monotonic() - t0
            srv = proc_status(proc.pid)
            if srv is None or proc.poll() is not None:
                raise RuntimeError(f"petc serve died after {elapsed:.0f} s (status {proc.poll()})")
            if not args.no_rerun and proc_status(child) is None:  # gone (or never found): look again
                new = rerun_procs(proc.pid)
                rr_pids, child = rr_pids + [p for p in new if p not in rr_pids], new[-1] if new else None
            ch = proc_status(child) or (float("nan"), 0)
            samples.append((elapsed, poller.run_id, *srv, *ch))
            cs = f"{ch[0]:8.1f} {ch[1]:6d}" if ch[1] else f"{'-':>8} {'-':>6}"
            print(f"{elapsed:9.1f} {poller.run_id:6d} {srv[0]:8.1f} {srv[1]:7d} {cs}", flush=True)
            if elapsed >= duration:
                break
            time.sleep(min(args.interval, max(0.0, duration - elapsed)))
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: stopping the server", flush=True)
    except RuntimeError as e:  # the server failed: say why, with its own last words
        print(f"error: {e}\n{server.tail()}", file=sys.stderr)
        return 1
    finally:
        if poller is not None:
            poller.stop.set()
            poller.join(15)
        ending = server.stop()
        if any(proc_status(p) for p in rr_pids):
            time.sleep(2.0)  # give the server's own shutdown a moment to end them
        left = [p for p in rr_pids if proc_status(p)]
        for p in left:
            os.kill(p, signal.SIGKILL)
        if left:
            child_end = f"rerun process(es) {left} STILL RUNNING after the server stopped: killed"
        elif rr_pids:
            child_end = f"rerun process(es) {rr_pids} gone"

    print(f"\nserver {ending}; {child_end or 'no rerun process'}")
    if len(samples) < 2:
        print("too few samples for a summary")
        return 1
    el, runs = [s[0] for s in samples], [s[1] for s in samples]
    warm = 60.0 if el[-1] >= 120 else el[-1] / 4  # samples before this are warm-up
    ref = next(i for i, e in enumerate(el) if e >= warm)
    if el[-1] < 120:
        print(f"note: run shorter than 2 min: the reference sample is the first at or after 1/4 of it ({warm:.0f} s)")
    print(
        f"{el[-1]:.0f} s, {runs[-1]} runs ({runs[-1] / (el[-1] / 60):.1f} per minute), {len(samples)} samples, "
        f"fits over the {len(samples) - ref} samples from {el[ref]:.0f} s"
    )
    for name, k in (("server", 2), ("rerun viewer", 4)):
        rss, thr = [s[k] for s in samples[ref:]], [s[k + 1] for s in samples[ref:]]
        if not all(np.isfinite(rss)):
            print(f"{name}: {'none (--no-rerun)' if args.no_rerun else 'not found at every sample'}")
            continue
        print(
            f"{name}: RSS {rss[0]:.1f} -> {rss[-1]:.1f} MB (max {max(rss):.1f}); "
            f"slope {slope(runs[ref:], rss):+.3f} MB/run, {slope([e / 3600 for e in el[ref:]], rss):+.1f} MB/h; "
            f"threads {thr[0]} / {thr[-1]} / max {max(thr)} (from {el[ref]:.0f} s / end / max)"
        )
    lat = sorted(poller.latency_ms) if poller else []
    lat_s = f", latency median {statistics.median(lat):.1f} ms, p90 {lat[int(0.9 * (len(lat) - 1))]:.1f} ms" if lat else ""
    print(
        f"GET /api/state: {poller.polls if poller else 0} polls, {poller.errors if poller else 0} errors{lat_s}"
        + (f" (last: {poller.last_error})" if poller and poller.errors else "")
    )
    ratio = samples[-1][2] / samples[ref][2]
    flat = samples[-1][3] <= samples[ref][3] + 5
    ok = flat and ratio <= 1.2 and not interrupted
    print(
        f"verdict: {'PASS' if ok else 'FAIL'}: server threads {'flat' if flat else 'GROWING'} "
        f"({samples[ref][3]} -> {samples[-1][3]}, allowed +5), RSS ratio {ratio:.3f} (target <= 1.2)"
        + (", interrupted early" if interrupted else "")
    )
    print(f"ratio={ratio:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
