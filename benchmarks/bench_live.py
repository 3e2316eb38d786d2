"""The live loop as a user runs it: one browser connected, rerun streaming, REST retunes.

Starts the whole dashboard (``ui.app.DashboardServer``: simulation
thread, viser page, REST API, rerun gRPC + web viewer) on free loopback
ports with the ``iiwa14_paper`` preset (dt = 0.1 ms, h = 0.2 ms), connects
one client to the page (headless Chromium through Playwright when
``/usr/bin/chromium`` exists, else a bare websocket client that receives
viser's stream), then measures in one run:

1. paced at real time for ``--seconds`` (20 s): the share of one core the
   server process uses (process CPU time / wall time, per 1 s window,
   median), while a ``PATCH /api/params`` toggles ``trigger.alpha`` every
   0.25 s; the latency from sending each PATCH to the end of the loop
   segment that began with the first monitoring instant using it (the
   session logs it, same clock), median and 90th percentile;
2. unpaced (``speed = max``) for ``--fast-seconds`` (5 s): the real-time
   factor reached (simulated / wall time, per 1 s window, median).

Targets (issue 3): real time at <= 35 % of one core; latency median <= 50 ms.
The browser's own rendering runs in its own processes and is not counted.
The last line is ``ratio=<35 % / measured core share>`` (>= 1 meets the target).

    python benchmarks/bench_live.py [--seconds 20] [--fast-seconds 5] [--no-browser]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import threading
import time

import httpx

from server.schema import load_preset
from ui.app import DashboardServer, ServeConfig, free_port_block

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


class BrowserClient:
    """Headless Chromium with the dashboard open (Playwright drives Debian's chromium)."""

    def __init__(self, url: str) -> None:
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        self._browser = self._pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        self.page = self._browser.new_page(viewport={"width": 1280, "height": 800})
        self.page.goto(url)
        self.page.wait_for_selector("canvas", timeout=30_000)
        self.kind = "chromium"

    def close(self) -> None:
        self._browser.close()
        self._pw.stop()


class SocketClient:
    """A bare websocket client on viser's port that reads (and drops) every message."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect

        self._ws = connect(url.replace("http://", "ws://"), max_size=None)
        self._stop = threading.Event()
        self.received = 0
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()
        self.kind = "websocket"

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                self._ws.recv(timeout=0.5)
                self.received += 1
            except TimeoutError:
                continue
            except Exception:
                return

    def close(self) -> None:
        self._stop.set()
        self._ws.close()


def browser_cpu_s() -> float:
    """CPU seconds used so far by Chromium processes (psutil, if installed; else nan)."""
    try:
        import psutil
    except ImportError:
        return math.nan
    total = 0.0
    for p in psutil.process_iter(["name", "cpu_times"]):
        if "chrom" in (p.info["name"] or "") and p.info["cpu_times"] is not None:
            total += p.info["cpu_times"].user + p.info["cpu_times"].system
    return total


def windows(samples: list[tuple[float, float, float]]) -> list[tuple[float, float]]:
    """(core share, real-time factor) per window from (wall, cpu, sim time) samples."""
    out = []
    for (w0, c0, t0), (w1, c1, t1) in zip(samples, samples[1:]):
        if w1 > w0 and t1 >= t0:  # a reset (t going back) spoils that window only
            out.append(((c1 - c0) / (w1 - w0), (t1 - t0) / (w1 - w0)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="paced phase [s]")
    ap.add_argument("--fast-seconds", type=float, default=5.0, help="unpaced phase [s]")
    ap.add_argument("--preset", default="iiwa14_paper")
    ap.add_argument("--no-browser", action="store_true", help="use a websocket client even if chromium exists")
    args = ap.parse_args()

    base = free_port_block(4)
    cfg = ServeConfig(port=base, api_port=base + 1, rerun_port=base + 2)
    server = DashboardServer(load_preset(args.preset), cfg)
    urls = server.start()
    session = server.session
    assert session is not None
    client = None
    browser_share = math.nan
    try:
        if not args.no_browser and os.path.exists(CHROMIUM):
            client = BrowserClient(urls["dashboard"])
        else:
            client = SocketClient(urls["dashboard"])
        api = httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)
        time.sleep(1.0)  # let the page settle

        # 1. paced at real time, with retunes
        sent: dict[int, float] = {}
        stop = threading.Event()

        def retune() -> None:
            i = 0
            while not stop.is_set():
                alpha = 0.02 if i % 2 == 0 else 0.01
                t_send = time.perf_counter()
                r = api.patch("/api/params", json={"trigger": {"alpha": alpha}})
                r.raise_for_status()
                sent[r.json()["version"]] = t_send
                i += 1
                stop.wait(0.25)

        samples = []
        b0, bw0 = browser_cpu_s(), time.perf_counter()
        rt = threading.Thread(target=retune, daemon=True)
        rt.start()
        t_end = time.perf_counter() + args.seconds
        while time.perf_counter() < t_end:
            samples.append((time.perf_counter(), time.process_time(), session.snapshot().t))
            time.sleep(1.0)
        samples.append((time.perf_counter(), time.process_time(), session.snapshot().t))
        stop.set()
        rt.join()
        browser_share = (browser_cpu_s() - b0) / (time.perf_counter() - bw0)
        paced = windows(samples)
        core = statistics.median(c for c, _ in paced)
        rtf_paced = statistics.median(r for _, r in paced)
        lat = sorted((ch.applied_wall - sent[ch.version]) * 1e3 for ch in session.changes if ch.version in sent)

        # 2. unpaced
        api.put("/api/speed", json={"speed": None}).raise_for_status()
        time.sleep(0.5)
        samples = []
        t_end = time.perf_counter() + args.fast_seconds
        while time.perf_counter() < t_end:
            samples.append((time.perf_counter(), time.process_time(), session.snapshot().t))
            time.sleep(1.0)
        samples.append((time.perf_counter(), time.process_time(), session.snapshot().t))
        fast = windows(samples)
        rtf_fast = statistics.median(r for _, r in fast) if fast else math.nan
        api.close()
    finally:
        if client is not None:
            client.close()
        server.stop()

    lat_med = statistics.median(lat) if lat else math.nan
    lat_p90 = lat[int(0.9 * (len(lat) - 1))] if lat else math.nan
    print(f"preset {args.preset}, client: {client.kind if client else 'none'}, rerun streaming: yes")
    print(
        f"paced (speed 1, {args.seconds:g} s): real-time factor {rtf_paced:.3f}, core share {100 * core:.1f} % (median of 1 s windows; target <= 35 %)"
    )
    print(
        f"PATCH -> first instant using it: median {lat_med:.1f} ms, p90 {lat_p90:.1f} ms over {len(lat)} retunes (target median <= 50 ms)"
    )
    print(f"unpaced ({args.fast_seconds:g} s): real-time factor {rtf_fast:.2f} (median of 1 s windows)")
    if client is not None and client.kind == "chromium":
        print(f"the browser (software WebGL) used {100 * browser_share:.0f} % of one core meanwhile, beside the server")
    print(
        json.dumps(
            {
                "rtf_unpaced": rtf_fast,
                "core_share_paced": core,
                "rtf_paced": rtf_paced,
                "latency_ms_median": lat_med,
                "latency_ms_p90": lat_p90,
                "retunes": len(lat),
                "browser_core_share": browser_share if client is not None and client.kind == "chromium" else None,
            }
        )
    )
    print(f"ratio={0.35 / core:.2f}")


if __name__ == "__main__":
    main()
