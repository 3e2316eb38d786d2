"""A classroom under load: N seats of ``fr3_paper_h1`` (1 kHz loop), each with one connected viser client.

Starts ``petc serve --classroom`` in this process (``ui.app.DashboardServer``,
rerun off) with the preset's duration raised past the measurement, connects
N websocket clients of the viser protocol from a child process (each counts
the bytes it receives; they never answer, as a browser would not be needed to
measure the server's cost), gives every client a seat and its dashboard
(``ClassroomPage._open_seat``, what "Start my session" does), lets the
sessions run paced at 1x, and measures over ``--seconds``:

- the worst seat's real-time factor (simulated over wall time; target >= 0.95);
- the server process's CPU share in cores (process CPU time over wall time;
  target <= 1.5 on a 2-core machine);
- how often each student's page was drawn (the classroom asks 10 Hz; one shared
  refresh thread draws them all, so with many students each page is drawn less
  often; the slowest page's rate is the line ``min_scene_hz=``, target >= 8), what a
  frame costs and how many viser messages it queues (those of the 3D scene apart);
- the bytes per second each client received (median and worst; target <= 100 KB/s);
- the resident memory per seat (RSS growth over N), and its anonymous part (RssAnon: the seats' records
  spill to files, ``--spill-dir``, whose pages the kernel writes back and drops, so RSS overstates them).

Then, without clients, how many ``iiwa14_paper`` sessions (0.1 ms loop) hold
real time (worst RTF >= 0.95) side by side.

    python benchmarks/bench_classroom.py [--sessions 30] [--seconds 60] [--iiwa-max 16] [--preset NAME]

``--preset NAME`` seats every student on that preset instead (its run as
long as a seat allows, at most the measurement and two minutes): a preset
the machine cannot hold at real time shows the shared budget slowing every
seat alike (the worst seat's RTF over the median's), and each seat's record
against its bound (half the free disk of the spill directory over 40 seats).

The last line is ``ratio=<worst RTF>``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import threading
import time
from typing import Any

from server.schema import load_preset
from ui.app import DashboardServer, ServeConfig, free_port_block


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _rss_anon_mb() -> float:
    """[MB] The process's anonymous resident memory (RssAnon: not the file-backed pages of spilled records)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("RssAnon:")) / 2**10


def _clients(url: str, origin: str, n: int, out: Any, cmd: Any) -> None:
    """Child process: n viser websocket clients; on "mark" puts the bytes each received so far, on "stop" ends."""
    from ui.headless import HeadlessClient

    clients = []
    for _ in range(n):
        clients.append(HeadlessClient(url, origin))
        time.sleep(0.05)
    out.put("connected")
    while cmd.get() == "mark":
        out.put([c.bytes for c in clients])
    for c in clients:
        c.close()


def _count_frame_messages() -> dict[str, int]:
    """Count the viser messages the pages' refresh thread queues (all, and the 3D scene's), from now on."""
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    counts = {"all": 0, "scene": 0}
    push = AsyncMessageBuffer.push

    def counting(self: AsyncMessageBuffer, message: Any) -> None:
        if threading.current_thread().name == "petc-classroom-refresh":
            counts["all"] += 1
            counts["scene"] += type(message).__name__.startswith(("SceneNode", "SetPosition", "SetOrientation"))
        push(self, message)

    AsyncMessageBuffer.push = counting  # type: ignore[method-assign]
    return counts


def _loops_hold(preset_name: str, n: int, seconds: float) -> float:
    """Worst RTF of n paced sessions (no clients) of a preset, over ``seconds``."""
    from server.live.classroom import SEAT_TICK_S
    from server.live.session import LiveSession

    p = load_preset(preset_name, [f"simulation.duration={seconds + 10:g}"])
    ss = [LiveSession(p, speed=1.0, tick_s=SEAT_TICK_S) for _ in range(n)]  # as a seat's
    for s in ss:
        s.start()
    time.sleep(2.0)
    t0, w0 = [s.snapshot().t for s in ss], time.perf_counter()
    time.sleep(seconds)
    t1, w1 = [s.snapshot().t for s in ss], time.perf_counter()
    for s in ss:
        s.stop()
    return min((b - a) / (w1 - w0) for a, b in zip(t0, t1))


def _budget_summary(preset: Any, classroom: Any, rtf: list[float], rates: list[float], records: list[int]) -> None:
    """The shared budget's figures: every seat slowed alike, and a seat's record against its memory bound."""
    from server.engine.simulation import run_nbytes
    from server.live.classroom import RUN_SHARE, seat_disk
    from server.live.session.settings import longest_live_s

    med = statistics.median(rtf)
    b = classroom.budget
    print("RTF by seat, sorted: " + " ".join(f"{r:.2f}" for r in sorted(rtf)))
    print(
        f"{preset.name}: the budget gives {statistics.median(rates):.2f} of 1x (median; calibrated "
        f"{b.cost or 0:.3f} cores a seat, {b.holds(1.0)} seats at real time in {b.cores:g} cores); "
        f"worst RTF / median {min(rtf) / med if med > 0 else 0:.2f} (target >= 0.5)"
    )
    bound = seat_disk(40, classroom.spill)
    longest = load_preset(preset.name, [f"simulation.duration={longest_live_s(preset, int(RUN_SHARE * bound)):.6g}"])
    print(
        f"record {statistics.median(records) / 2**20:.0f} MB a seat ({preset.simulation.duration:g}-s run, on disk); "
        f"the longest allowed with 40 seats {run_nbytes(longest) / 2**20:.0f} MB "
        f"({longest.simulation.duration:.4g} s), bound {bound / 2**20:.0f} MB a seat (half the free disk over 40); "
        f"with this bench's {classroom.max_sessions} seats {classroom.seat_bytes / 2**20:.0f} MB a seat"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--iiwa-max", type=int, default=16)
    ap.add_argument("--preset", default="fr3_paper_h1", help="every seat's preset (default fr3_paper_h1)")
    args = ap.parse_args()
    n = args.sessions
    base = free_port_block(4)
    cfg = ServeConfig(port=base, api_port=base + 1, classroom=True, rerun=False, max_sessions=max(n, 1))
    # Long enough for the whole measurement: a run that ends holds (its RTF would read 0).
    from server.engine.record import Spill, default_spill_dir
    from server.live.classroom import RUN_SHARE, seat_disk
    from server.live.session.settings import longest_live_s

    longest = longest_live_s(load_preset(args.preset), int(RUN_SHARE * seat_disk(cfg.max_sessions, Spill(default_spill_dir()))))
    preset = load_preset(args.preset, [f"simulation.duration={min(args.seconds + 120, longest):.6g}"])
    server = DashboardServer(preset, cfg)
    server.start()
    page, classroom = server._page, server.classroom
    assert page is not None and classroom is not None
    rss0, anon0 = _rss_mb(), _rss_anon_mb()
    spawn = mp.get_context("spawn")
    q, cmd = spawn.Queue(), spawn.Queue()
    child = spawn.Process(target=_clients, args=(f"ws://127.0.0.1:{base}", f"http://127.0.0.1:{base}", n, q, cmd))
    child.start()
    assert q.get(timeout=120) == "connected"
    deadline = time.monotonic() + 60
    while len(page.browsers) < n and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(11.0)  # each page asks its browser's localStorage for a ticket first (10 s without an answer)
    for b in list(page.browsers.values()):
        if b.seat is None:
            page._open_seat(b, classroom.join())
    seats = classroom.seats()
    print(f"{len(seats)} seats, {len(page.browsers)} clients; measuring {args.seconds:g} s")
    runs = [s.session.snapshot().run_id for s in seats]
    classroom.reset_all()  # every run from t = 0 (the first seats ran while the others joined)
    deadline = time.monotonic() + 120
    while any(s.session.snapshot().run_id == r for s, r in zip(seats, runs)) and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(5.0)  # past the start
    cmd.put("mark")
    b0 = q.get(timeout=60)
    frames0 = {id(b.dashboard): b.dashboard.frames for b in page.browsers.values() if b.dashboard is not None}
    sent = _count_frame_messages()
    t0 = [s.session.snapshot().t for s in seats]
    w0, c0 = time.perf_counter(), time.process_time()
    time.sleep(args.seconds)
    t1 = [s.session.snapshot().t for s in seats]
    w1, c1 = time.perf_counter(), time.process_time()
    rates = [s.session.snapshot().rate for s in seats]
    for s, a, b in zip(seats, t0, t1):
        snap = s.session.snapshot()
        if b - a < 0.01 * (w1 - w0):  # a seat that barely moved: say in what state it was
            print(f"seat {s.code} barely moved: t {a:.2f} -> {b:.2f} s, paused {snap.paused}, done {snap.done}, {snap.message!r}")
    records = [s.session.simulation.record.nbytes() for s in seats]
    rss1, anon1 = _rss_mb(), _rss_anon_mb()
    frames1 = {id(b.dashboard): b.dashboard.frames for b in page.browsers.values() if b.dashboard is not None}
    sent1 = dict(sent)
    stats = [b.dashboard.frame_stats() for b in page.browsers.values() if b.dashboard is not None]
    cmd.put("mark")
    b1 = q.get(timeout=60)
    clients_now = len(page.browsers)
    cmd.put("stop")
    child.join(30)
    server.stop()
    wall = w1 - w0
    rtf = [(b - a) / wall for a, b in zip(t0, t1)]
    kbps = [(y - x) / wall / 1e3 for x, y in zip(b0, b1)]
    print(f"{clients_now} clients still connected at the end of the measurement")
    print(f"worst RTF {min(rtf):.3f} (median {statistics.median(rtf):.3f}; target >= 0.95)")
    print(f"server CPU {(c1 - c0) / wall:.2f} cores (target <= 1.5)")
    hz = [(frames1[k] - frames0[k]) / wall for k in frames1 if k in frames0]
    print(
        f"page refresh {statistics.median(hz):.1f} Hz median, {min(hz):.1f} Hz slowest (asked: 10 Hz); "
        f"a frame {statistics.median(s['mean_ms'] for s in stats):.1f} ms wall, "
        f"{statistics.median(s['cpu_mean_ms'] for s in stats):.1f} ms CPU (median over seats); "
        f"pages' load {page.refresh.load_cores:.2f} cores, periods stretched x{page.refresh.stretch:.2f}"
    )
    n_frames = max(1, sum(frames1[k] - frames0[k] for k in frames1 if k in frames0))
    print(f"messages per frame {sent1['all'] / n_frames:.1f} ({sent1['scene'] / n_frames:.1f} of the 3D scene)")
    print(f"min_scene_hz={min(hz):.2f}")
    print(f"per client {statistics.median(kbps):.1f} KB/s median, {max(kbps):.1f} KB/s worst (target <= 100 KB/s)")
    per = max(1, len(seats))
    print(
        f"memory {(rss1 - rss0) / per:.1f} MB per seat (RSS {rss0:.0f} -> {rss1:.0f} MB), "
        f"{(anon1 - anon0) / per:.1f} MB anonymous (RssAnon {anon0:.0f} -> {anon1:.0f} MB)"
    )
    _budget_summary(preset, classroom, rtf, rates, records)
    held = 0
    for k in range(1, args.iiwa_max + 1):
        worst = _loops_hold("iiwa14_paper", k, 8.0)
        print(f"iiwa14_paper x{k} (no clients): worst RTF {worst:.3f}")
        if worst < 0.95:
            break
        held = k
    print(f"iiwa14_paper sessions that hold real time: {held}")
    print(f"ratio={min(rtf):.3f}")


if __name__ == "__main__":
    main()
