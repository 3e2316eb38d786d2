"""The reproduction tables of the README: the paper's cases and their sensitivities.

Runs, in parallel across the cores, the five paper presets, the iiwa case at
joint damping 0.5 (the authors' model), 5 and 20 N m s/rad (docs/paper-map.md §7),
the Menagerie inertial set with and without a reflected rotor inertia, and the
four FR3 cases under seeded velocity-measurement noise; prints Markdown
tables with the paper's figures beside ours.

    python benchmarks/sensitivity.py [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

from server.schema.units import fmt_ms

IIWA = [
    ("iiwa14_authors, damping 0.5 (preset)", ()),
    ("iiwa14_authors, damping 5", ("plant.damping=5",)),
    ("iiwa14_authors, damping 20", ("plant.damping=20",)),
    ("iiwa14 (Menagerie), armature 0.1", ("plant.model=iiwa14", "plant.armature=0.1")),
    ("iiwa14 (Menagerie), no armature", ("plant.model=iiwa14",)),
]
FR3 = ["fr3_paper_h1", "fr3_paper_h2", "fr3_paper_h1_payload", "fr3_paper_h2_payload"]
NOISE = [0.0, 0.005, 0.0075, 0.01, 0.02]


def _ms(x) -> str:
    return fmt_ms(x, ".2f")


def _run(job):
    name, overrides = job
    from server.engine.simulation import simulate
    from server.schema import load_preset

    res = simulate(load_preset(name, overrides))
    return job, res.metrics, (res.preset.paper.model_dump() if res.preset.paper else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    jobs = [("iiwa14_paper", ov) for _, ov in IIWA]
    jobs += [(n, (f"simulation.noise.dq_std={s}",) if s else ()) for s in NOISE for n in FR3]
    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        results = {job: (m, paper) for job, m, paper in ex.map(_run, jobs)}

    print("### iiwa 14, the paper's parameters (10 s)\n")
    print(
        "| plant | transmission % | mean / min / max IET [ms] | max RMSE q [deg] (joint) | max RMSE dq [deg/s] | barrier breaches | dq violations (last) |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, ov in IIWA:
        m, paper = results[("iiwa14_paper", ov)]
        rq = m["rmse_q_deg"]
        j = max(range(len(rq)), key=rq.__getitem__)
        vt = m["violation_times"]["dq"]
        viol = str(vt["count"]) if vt["last_s"] is None else f"{vt['count']} ({vt['last_s']:.2f} s)"
        print(
            f"| {label} | {m['transmission_pct']:.2f} | {_ms(m['iet_mean_s'])} / {_ms(m['iet_min_s'])} / {_ms(m['iet_max_s'])} "
            f"| {rq[j]:.3f} (j{j + 1}) | {max(m['rmse_dq_deg_s']):.2f} | {m['barrier_breaches']} | {viol} |"
        )
    print(
        f"| **paper** | **{paper['transmission_pct']:.2f}** | **{_ms(paper['iet_mean_s'])} / {_ms(paper['iet_min_s'])} / {_ms(paper['iet_max_s'])}** "
        f"| **{max(paper['rmse_q_deg']):.3f}** | **{max(paper['rmse_dq_deg_s']):.1f}** | - | - |"
    )

    print("\n### FR3, the paper's parameters (12 s), against velocity-measurement noise\n")
    print("| case | paper transmission % | " + " | ".join(f"dq noise {s:g} rad/s" for s in NOISE) + " |")
    print("|---|---|" + "---|" * len(NOISE))
    for n in FR3:
        cells = []
        for s in NOISE:
            m, paper = results[(n, (f"simulation.noise.dq_std={s}",) if s else ())]
            cells.append(
                f"{m['transmission_pct']:.2f} (RMSE {max(m['rmse_q_deg']):.2f} deg, {max(m['rmse_dq_deg_s']):.2f} deg/s)"
            )
        print(f"| {n} | {paper['transmission_pct']:.2f} | " + " | ".join(cells) + " |")
    print("\nminimum inter-event time [ms] (the robot's: = h):\n")
    print("| case | " + " | ".join(f"{s:g} rad/s" for s in NOISE) + " |")
    print("|---|" + "---|" * len(NOISE))
    for n in FR3:
        mins = [_ms(results[(n, (f"simulation.noise.dq_std={s}",) if s else ())][0]["iet_min_s"]) for s in NOISE]
        print(f"| {n} | " + " | ".join(mins) + " |")


if __name__ == "__main__":
    main()
