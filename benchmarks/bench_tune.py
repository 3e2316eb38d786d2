"""The tuner's speed: trials per second on one worker and on all cores, and the live arm while a study runs.

Measured in one run:

1. ``fr3_paper_h1`` (1 kHz, 12 s runs): the same study (``--trials`` trials of
   the default space, NSGA-II, seed 0, population ``--population``) run by
   ``server.studies.tune.run_study`` on a pool of 1 worker process, then on a
   pool of all cores; both pools are warmed first (numba's cached kernel and
   the reference loaded in every worker), and the study's own ask / tell /
   journal writes are counted. For a seed the trials are the same on both, so
   the work is the same. Repeated ``--repeats`` times; medians. Parallel
   efficiency = (rate on N cores / rate on 1) / N (target >= 0.8).
2. ``petc serve`` as a user starts it (default preset ``iiwa14_paper`` at 1x,
   rerun streaming), with a study started over ``POST /api/tune`` (the Tune
   tab's, on all cores but one, niced): the live real-time factor per 1 s
   window over ``--seconds``, median and worst (target >= 0.95), and the
   study's trials per second meanwhile.

The last line is ``ratio=<parallel efficiency>``.

    python benchmarks/bench_tune.py [--trials 48] [--population 24] [--repeats 3] [--seconds 30]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import httpx

from server.schema import load_preset
from server.studies import tune
from ui.app import DashboardServer, ServeConfig, free_port_block


def study_rate(jobs: int, trials: int, population: int, tmp: Path, k: int) -> float:
    """Trials per second of a whole study on ``jobs`` warmed worker processes."""
    p = load_preset("fr3_paper_h1")
    cfg = tune.TuneConfig(
        preset=p, space=tune.build_space(p), trials=trials, population=population, seed=0, jobs=jobs, out=tmp / f"j{jobs}-{k}"
    )
    pool = tune.LocalPool(jobs, in_process=False)
    try:
        warm = [tune._task(cfg, p.model_dump(mode="json"), {}) for _ in range(jobs)]
        pool.map(warm)  # every worker has loaded the kernel and the reference
        t0 = time.perf_counter()
        res = tune.run_study(cfg, pool=pool)
        wall = time.perf_counter() - t0
    finally:
        pool.close()
    assert len(res.rows) == trials, len(res.rows)
    return trials / wall


def live_rtf(seconds: float, tmp: Path) -> tuple[float, float, float]:
    """(median RTF, worst RTF, study trials/s) of petc serve's default session while a Tune-tab study runs."""
    base = free_port_block(4)
    cfg = ServeConfig(port=base, api_port=base + 1, rerun_port=base + 2, presets_dir=tmp / "user", tune_dir=tmp / "tune")
    server = DashboardServer(load_preset("iiwa14_paper"), cfg)
    server.start()
    try:
        api = httpx.Client(base_url=f"http://127.0.0.1:{base + 1}", timeout=10.0)
        time.sleep(3.0)  # the first segments: the page and rerun settle
        r = api.post("/api/tune", json={"trials": 2000, "population": 20})
        assert r.status_code == 202, r.text
        time.sleep(5.0)  # the workers start and warm up
        done0, w0 = api.get("/api/tune").json()["done"], time.perf_counter()
        s = server.session
        rtf: list[float] = []
        t_prev, w_prev = s.snapshot().t, time.perf_counter()
        end = w_prev + seconds
        while time.perf_counter() < end:
            time.sleep(1.0)
            snap, w = s.snapshot(), time.perf_counter()
            if snap.t > t_prev:  # a run that ended and restarted is skipped (t goes back)
                rtf.append((snap.t - t_prev) / (w - w_prev))
            t_prev, w_prev = snap.t, w
        done1, w1 = api.get("/api/tune").json()["done"], time.perf_counter()
        api.delete("/api/tune")
    finally:
        server.stop()
    return statistics.median(rtf), min(rtf), (done1 - done0) / (w1 - w0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=48)
    ap.add_argument("--population", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        one, all_ = [], []
        for k in range(args.repeats):
            one.append(study_rate(1, args.trials, args.population, tmp, k))
            all_.append(study_rate(cores, args.trials, args.population, tmp, k))
            print(f"repeat {k + 1}: 1 worker {one[-1]:.2f} trials/s, {cores} workers {all_[-1]:.2f} trials/s", flush=True)
        r1, rn = statistics.median(one), statistics.median(all_)
        eff = rn / r1 / cores
        print(f"fr3_paper_h1, {args.trials} trials (12 s runs), median of {args.repeats}:")
        print(f"  1 worker: {r1:.2f} trials/s; {cores} workers: {rn:.2f} trials/s; efficiency {eff:.2f} per core (target >= 0.8)")
        med, worst, rate = live_rtf(args.seconds, tmp)
        print(
            f"petc serve iiwa14_paper at 1x with a Tune-tab study ({max(1, cores - 1)} niced worker): "
            f"live RTF median {med:.3f}, worst {worst:.3f} over {args.seconds:g} s (target >= 0.95); study {rate:.2f} trials/s"
        )
    print(f"ratio={eff:.3f}")


if __name__ == "__main__":
    main()
