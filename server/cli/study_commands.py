"""The ``petc`` commands that run a study: ``sweep-h``, ``bounds``, ``reproduce``, ``compare`` and ``tune``.

Each ``_cmd_*`` takes the parsed arguments, checks them, runs the study and
returns the exit status (:data:`server.cli.common.EXIT_BAD_INPUT`
for bad input, :data:`server.cli.common.EXIT_FAILED` when a run failed, 130
when ``tune`` is interrupted). The studies themselves are in
:mod:`server.studies`, imported inside the commands.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from server.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, _Progress


def _cmd_sweep_h(args: argparse.Namespace) -> int:
    """petc sweep-h: one run per monitoring period h (Remark rem:PETC); CSV, PNG, table."""
    from pathlib import Path

    from server.schema import PresetError, load_preset
    from server.studies.sweep import SweepError, format_sweep_table, parse_h, plot, sweep_h, write_csv

    def bad(msg: str) -> int:
        print(f"petc sweep-h: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT

    overrides = list(args.set or ())
    if any(o.split("=", 1)[0].strip() == "trigger.h" for o in overrides):
        return bad("trigger.h is what --h sweeps; drop --set trigger.h=...")
    if args.jobs is not None and not 1 <= args.jobs <= 1024:
        return bad(f"--jobs {args.jobs} is outside the allowed range 1-1024")
    if args.h_star is not None and not (math.isfinite(args.h_star) and args.h_star > 0):
        return bad(f"--h-star {args.h_star:g} must be a positive number of seconds")
    try:
        preset = load_preset(args.preset, overrides)
        hs = parse_h(args.h, preset.simulation.dt)
    except (PresetError, SweepError) as e:
        return bad(str(e))
    h_star = args.h_star
    if h_star is None:
        try:
            from server.studies.bounds import h_star_for_preset
        except (ImportError, AttributeError):
            print("note: server.studies.bounds.h_star_for_preset is not available: no h* line (give --h-star S)")
        else:
            try:
                h_star = h_star_for_preset(preset)
            except Exception as e:  # a bound that cannot be computed must not cost the sweep
                print(f"note: h_star_for_preset failed ({type(e).__name__}: {e}): no h* line")
            else:
                if h_star is None or not math.isfinite(h_star) or h_star <= 0:
                    print(f"note: h_star_for_preset gave {h_star!r}: no h* line")
                    h_star = None
    if preset.trigger.mode != "petc":
        print(f"note: trigger.mode = {preset.trigger.mode} in this preset (kept as is)")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return bad(f"cannot create --out {args.out}: {e.strerror}")
    bar = _Progress(f"sweep-h {preset.name}", after_s=0.0)
    try:
        result = sweep_h(
            args.preset, hs, overrides=overrides, duration=args.duration, jobs=args.jobs, progress=bar, h_star=h_star
        )
    except (PresetError, SweepError) as e:
        return bad(str(e))
    finally:
        bar.close()
    stem = f"sweep_h_{preset.name}"
    try:
        csv_path = write_csv(result, out / f"{stem}.csv")
        png_path = plot(result, out / f"{stem}.png")
    except OSError as e:
        return bad(f"cannot write into --out {args.out}: {e.strerror}")
    print(
        f"{result.preset}: {len(hs)} values of h, {result.duration:g} s each, "
        f"{result.jobs} workers, {result.wall_s:.1f} s" + (f"; h* = {1e3 * h_star:.4g} ms" if h_star is not None else "")
    )
    print(format_sweep_table(result))
    print(f"\nwrote {csv_path}\n      {png_path}")
    return 0 if not any(r["error"] for r in result.rows) else EXIT_FAILED


def _cmd_bounds(args: argparse.Namespace) -> int:
    from server.engine.record import json_safe
    from server.engine.simulation import SimulationError
    from server.schema import PresetError, load_preset
    from server.studies.bounds import compute_bounds, format_bounds

    try:
        preset = load_preset(args.preset, args.set or ())
    except PresetError as e:
        print(f"petc bounds: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        b = compute_bounds(preset, samples=args.samples, seed=args.seed, duration=args.duration)
    except SimulationError as e:
        print(f"petc bounds: {e}", file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(json_safe(b)))
    else:
        print(format_bounds(b))
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    """petc reproduce: the iiwa comparison and the FR3 cases; report.md, CSVs, figures, npz."""
    from server.studies.reproduce import reproduce

    if args.jobs is not None and not 1 <= args.jobs <= 1024:
        print(f"petc reproduce: --jobs {args.jobs} is outside the allowed range 1-1024", file=sys.stderr)
        return EXIT_BAD_INPUT
    bar = _Progress("reproduce", after_s=0.0)
    try:
        result = reproduce(args.out, quick=args.quick, jobs=args.jobs, progress=bar)
    except OSError as e:
        print(f"petc reproduce: cannot write into --out {args.out}: {e.strerror or e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        bar.close()
    print(
        f"petc reproduce: {'quick' if result.quick else 'full'} runs, {result.jobs} worker{'s' if result.jobs != 1 else ''}, {result.wall_s:.1f} s"
    )
    for c in result.cases:
        what = f"{c.wall_s:.1f} s" if c.ok else f"{c.status}{': ' + c.note if c.note else ''}"
        print(f"  {c.method:<22} {c.preset:<22} {what}")
    for cl in result.claims:
        print(f"  {cl.line()}")
    print(f"wrote {len(result.files)} files into {result.out} (report: {result.out / 'report.md'})")
    return EXIT_FAILED if result.failed else 0


def _cmd_compare(args: argparse.Namespace) -> int:
    """petc compare a.npz b.npz: A against B, metric by metric; with --out the Markdown, CSV and figures."""
    from server.studies.compare import (
        CompareError,
        compare_metrics,
        format_diff,
        format_table,
        load_compare_run,
        settings_diff,
        write_outputs,
    )

    try:
        a = load_compare_run(args.a)
        b = load_compare_run(args.b)
    except CompareError as e:
        print(f"petc compare: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    rows = compare_metrics(a.metrics, b.metrics)
    print(f"A: {a.name}")
    print(f"B: {b.name}")
    print(f"settings that differ (A -> B): {format_diff(settings_diff(a.run.params, b.run.params), limit=50)}")
    print(format_table(rows, "A", "B"))
    if args.out is not None:
        try:
            paths = write_outputs(a, b, rows, args.out)
        except OSError as e:
            print(f"petc compare: cannot write into --out {args.out}: {e.strerror or e}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"wrote {', '.join(p.name for p in paths)} into {args.out}")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    """petc tune: a multi-objective study of the gains; trials.csv, pareto.csv, pareto.png, pareto/*.yaml."""
    import signal
    import threading
    from pathlib import Path

    from server.schema import PresetError, load_preset
    from server.studies import tune

    def bad(msg: str) -> int:
        print(f"petc tune: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT

    # Everything is checked before the storage or --out is touched: bad input writes nothing.
    if not 1 <= args.trials <= 100_000:
        return bad(f"--trials {args.trials} is outside the allowed range 1-100000")
    if args.jobs is not None and not 1 <= args.jobs <= 1024:
        return bad(f"--jobs {args.jobs} is outside the allowed range 1-1024")
    if args.population is not None and not 2 <= args.population <= 10_000:
        return bad(f"--population {args.population} is outside the allowed range 2-10000")
    if not 0 <= args.seed <= 2**32 - 1:
        return bad(f"--seed {args.seed} is outside the allowed range 0-4294967295")
    if args.ray and args.jobs is not None:
        return bad("--jobs counts local workers; with --ray the cluster's CPUs run the trials: drop one of them")
    try:
        preset = load_preset(args.preset, args.set or ())
    except PresetError as e:
        return bad(str(e))
    try:
        spec = tune.load_space_file(args.space) if args.space else None
        space = tune.build_space(preset, spec, source=f"--space {args.space}" if args.space else "space")
        objectives = tune.parse_objectives(args.objectives)
        cap = tune.parse_max_rmse(args.max_rmse)
        scenarios = [tune.load_scenario(f, preset, space) for f in args.scenario or ()]
        if args.duration is not None and args.duration < float(preset.controller.T) + 10 * float(preset.simulation.dt):
            return bad(f"--duration {args.duration:g} s ends before T = {preset.controller.T:g} s: no steady state to measure")
        cfg = tune.TuneConfig(
            preset=preset,
            space=space,
            objectives=objectives,
            scenarios=scenarios,
            trials=args.trials,
            population=args.population,
            sampler=args.sampler,
            seed=args.seed,
            jobs=args.jobs,
            ray=args.ray,
            storage=args.storage,
            out=Path(args.out),
            duration=args.duration,
            max_rmse=cap,
        )
        pool = tune.make_pool(cfg)
    except tune.TuneError as e:
        return bad(str(e))
    try:  # a stored study keeps its population (cfg.population is set from it)
        kept = len(tune.open_study(cfg).get_trials(deepcopy=False))
    except tune.TuneError as e:
        pool.close()
        return bad(str(e))
    dt = float(preset.simulation.dt)
    print(
        f"petc tune {preset.name}: {cfg.trials} trials, {cfg.sampler} (population {cfg.batch}), seed {cfg.seed}, on {pool.where}"
    )
    for d in space:
        print(f"  {d.describe(dt)}")
    print(
        f"  objectives: {', '.join(f'{o.name} ({o.direction})' for o in objectives)}; constraints: {', '.join(tune.CONSTRAINTS)} <= 0"
    )
    print(f"  error cap: {cap.describe(cap.deg)}")
    if scenarios:
        print(f"  scenarios (worst kept): {', '.join(s.name for s in scenarios)}")
    print(f"  study: {cfg.storage_url()}" + (f" (resumed: {kept} trials stored)" if kept else ""), flush=True)
    bar = _Progress("tune", after_s=0.0)
    # Ctrl+C stops the study at its next safe point (the trials running are cut short, what finished is
    # kept): a KeyboardInterrupt raised inside a storage write could leave the journal's lock behind.
    # A second Ctrl+C quits at once.
    stop = threading.Event()

    def on_sigint(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("\npetc tune: stopping (Ctrl+C again to quit at once)", file=sys.stderr, flush=True)

    old_handler = signal.signal(signal.SIGINT, on_sigint)
    try:
        try:
            result = tune.run_study(cfg, pool=pool, progress=lambda d, n: bar(d / n), stop=stop)
        except tune.TuneError as e:
            return bad(str(e))
        finally:
            bar.close()
            pool.close()
        try:
            paths = tune.write_outputs(result)
        except OSError as e:
            return bad(f"cannot write into --out {args.out}: {e.strerror or e}")
    except KeyboardInterrupt:  # the second Ctrl+C: the store holds every trial told so far
        print("\npetc tune: interrupted; the study keeps its finished trials: run the same command to resume", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGINT, old_handler)
    n_ok = sum(1 for r in result.rows if r["state"] == "COMPLETE")
    n_feas = sum(1 for r in result.rows if r["feasible"])
    rate = result.trials_run / result.wall_s if result.wall_s > 0 else float("nan")
    print(
        f"{len(result.rows)} trials in the study ({result.trials_run} run now in {result.wall_s:.1f} s, {rate:.2f}/s): "
        f"{n_ok} finished, {n_feas} feasible, {len(result.front)} on the front"
    )
    if cap.times is not None:
        print(f"error cap: {cap.describe(tune.cap_of(cfg, result.study))}")
    if result.start:
        st = result.start
        vals = ", ".join(f"{o.name} {st[o.name]:.4g}" for o in objectives) if not st.get("error") else st["error"]
        print(f"starting preset: {vals}" + ("" if st.get("feasible", True) else " (infeasible)"))
    if result.front:
        print(tune.format_front(result))
    print(f"wrote {paths[0].parent}/: trials.csv, pareto.csv, pareto.png, {len(paths) - 3} presets in pareto/")
    if result.interrupted:
        print("petc tune: interrupted; run the same command to resume the study", file=sys.stderr)
        return 130
    return 0
