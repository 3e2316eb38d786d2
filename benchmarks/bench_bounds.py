"""Sampled model constants (server.studies.model_constants) against the 2 s target.

Estimates the constants of Properties prope2-prope3 with
``estimate_constants(preset, samples=N)`` for each preset given: first a cold
call (MuJoCo compile, pinocchio load and the load-time check included), then
the median of a few warm calls (model cached). Prints samples/s and, as the
last line, ``ratio=<2 s target (scaled to N / 10 000) / worst warm wall time>``.
Target: ratio >= 1.

    python benchmarks/bench_bounds.py [--samples 10000] [--repeats 5] [--preset NAME ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

from server.schema import load_preset
from server.studies.model_constants import estimate_constants

TARGET_S = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--preset", nargs="+", default=["iiwa14_paper", "fr3_paper_h1", "fr3_paper_h1_payload"])
    args = ap.parse_args()
    worst = 0.0
    for name in args.preset:
        preset = load_preset(name)
        t0 = time.perf_counter()
        k = estimate_constants(preset, samples=args.samples)
        cold = time.perf_counter() - t0
        walls = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            estimate_constants(preset, samples=args.samples)
            walls.append(time.perf_counter() - t0)
        warm = statistics.median(walls)
        worst = max(worst, warm)
        print(
            f"{name:24s} {args.samples} samples: cold {cold:.3f} s, warm {warm:.3f} s "
            f"({args.samples / warm:,.0f} samples/s); m_lo={k.m_lo:.4g} m_hi={k.m_hi:.4g} "
            f"c_bar={k.c_bar:.4g} g_bar={k.g_bar:.4g} f_bar={k.f_bar:g} f_coulomb={k.f_coulomb:.4g}"
        )
    print(f"ratio={TARGET_S * args.samples / 10_000 / worst:.1f}")


if __name__ == "__main__":
    main()
