"""The tuner's speed: trials per second on one worker and on all cores, and the live arm while a study runs.

Measured in one run:

1. ``fr3_paper_h1`` (1 kHz, 12 s runs): the same study (``--trials`` trials of
   the default space, NSGA-II, seed 0, population ``--population``) run by
   ``server.studies.tune.run_study`` on a pool of 1 worker process, then on a
   pool of all cores; both pools are warmed first (numba's cached kernel and
   the reference loaded in every worker), and the study's own ask / tell /
   journal writes are counted. For a seed the trials are the same on both, so
   the work is the same. Repeated ``--repeats`` times, the two one after the
   other each time; parallel efficiency = (rate on N cores / rate on 1) / N
   of each pair, median over the repeats (target >= 0.8).
2. ``petc serve`` as a user starts it (default preset ``iiwa14_paper`` at 1x, looped,
   rerun streaming), with a study started over ``POST /api/tune`` (the Tune
   tab's, on all cores but one, niced): the live real-time factor per 1 s
   window over ``--seconds``, median and worst (target >= 0.95), beside the
   same without a study for half as long, and the study's trials per second.
   A window in which a run ends and restarts is left out (the reset's wall
   time is not the loop's pacing).

The last line is ``ratio=<parallel efficiency>``.

    python benchmarks/bench_tune.py [--trials 96] [--population 24] [--repeats 3] [--seconds 30]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from server.schema import load_preset
from server.studies import tune
from server.studies.tune.study import _task
from ui.app import DashboardServer, ServeConfig, free_port_block


def study_rate(jobs: int, trials: int, population: int, tmp: Path, k: int) -> float:
    """Trials per second of a whole study on ``jobs`` warmed worker processes."""
    p = load_preset("fr3_paper_h1")
    cfg = tune.TuneConfig(
        preset=p, space=tune.build_space(p), trials=trials, population=population, seed=0, jobs=jobs, out=tmp / f"j{jobs}-{k}"
    )
    pool = tune.LocalPool(jobs, in_process=False)
    try:
        warm = [_task(cfg, p.model_dump(mode="json"), {}) for _ in range(jobs)]
        pool.map(warm)  # every worker has loaded the kernel and the reference
        t0 = time.perf_counter()
        res = tune.run_study(cfg, pool=pool)
        wall = time.perf_counter() - t0
    finally:
        pool.close()
    assert len(res.rows) == trials, len(res.rows)
    return trials / wall


def _rtf_windows(session: Any, seconds: float) -> list[float]:
    """Sim time / wall time per 1 s window; a window in which a run ends or restarts is left out (its reset
    costs wall time that is not the loop's), so each window is the loop pacing itself."""
    out: list[float] = []
    prev, w_prev = session.snapshot(), time.perf_counter()
    end = w_prev + seconds
    while time.perf_counter() < end:
        time.sleep(1.0)
        snap, w = session.snapshot(), time.perf_counter()
        if snap.run_id == prev.run_id and not snap.done and snap.t > prev.t:
            out.append((snap.t - prev.t) / (w - w_prev))
        prev, w_prev = snap, w
    return out


def live_rtf(seconds: float, tmp: Path) -> tuple[list[float], list[float], float]:
    """(RTF windows without a study, RTF windows while a Tune-tab study runs, the study's trials/s) of petc serve's
    default session, looped."""
    base = free_port_block(4)
    cfg = ServeConfig(
        port=base, api_port=base + 1, rerun_port=base + 2, presets_dir=tmp / "user", tune_dir=tmp / "tune", loop_runs=True
    )  # looped: the 10 s run starts again instead of holding at its end
    server = DashboardServer(load_preset("iiwa14_paper"), cfg)
    server.start()
    try:
        api = httpx.Client(base_url=f"http://127.0.0.1:{base + 1}", timeout=30.0)
        time.sleep(3.0)  # the first segments: the page and rerun settle
        alone = _rtf_windows(server.session, seconds / 2)
        r = api.post("/api/tune", json={"trials": 2000, "population": 20})
        assert r.status_code == 202, r.text
        time.sleep(5.0)  # the study's process and its workers start and warm up
        done0, w0 = api.get("/api/tune").json()["done"], time.perf_counter()
        with_study = _rtf_windows(server.session, seconds)
        done1, w1 = api.get("/api/tune").json()["done"], time.perf_counter()
        api.delete("/api/tune")
    finally:
        server.stop()
    return alone, with_study, (done1 - done0) / (w1 - w0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=96)
    ap.add_argument("--population", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        one, all_, effs = [], [], []
        for k in range(args.repeats):
            one.append(study_rate(1, args.trials, args.population, tmp, k))
            all_.append(study_rate(cores, args.trials, args.population, tmp, k))
            effs.append(all_[-1] / one[-1] / cores)
            print(
                f"repeat {k + 1}: 1 worker {one[-1]:.2f} trials/s, {cores} workers {all_[-1]:.2f} trials/s, "
                f"efficiency {effs[-1]:.2f}",
                flush=True,
            )
        r1, rn, eff = statistics.median(one), statistics.median(all_), statistics.median(effs)
        print(f"fr3_paper_h1, {args.trials} trials (12 s runs), median of {args.repeats}:")
        print(f"  1 worker: {r1:.2f} trials/s; {cores} workers: {rn:.2f} trials/s; efficiency {eff:.2f} per core (target >= 0.8)")
        alone, with_study, rate = live_rtf(args.seconds, tmp)
        print(
            f"petc serve iiwa14_paper at 1x, live RTF per 1 s window: alone median {statistics.median(alone):.3f}, "
            f"worst {min(alone):.3f} ({len(alone)} windows)"
        )
        print(
            f"  with a Tune-tab study ({max(1, cores - 1)} niced worker): median {statistics.median(with_study):.3f}, "
            f"worst {min(with_study):.3f} ({len(with_study)} windows; target >= 0.95); study {rate:.2f} trials/s"
        )
    print(f"ratio={eff:.3f}")


if __name__ == "__main__":
    main()
