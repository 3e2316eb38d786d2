"""The ``petc`` command line.

    petc presets
    petc simulate --preset NAME_OR_PATH [--set key.path=value ...]
                  [--duration S] [--out run.npz] [--json] [--engine E]
    petc bounds --preset NAME_OR_PATH [--json] [--samples N] [--seed S] [--duration S]
    petc serve [--preset NAME] [--host 127.0.0.1] [--port 8080]
               [--api-port P] [--rerun-port P] [--speed X] [--no-rerun] [--loop]
    petc compare a.npz b.npz [--out DIR]
    petc tune --preset NAME [--trials N] [--space FILE] [--objectives transmission,rmse]
              [--scenario FILE ...] [--jobs J] [--ray ADDRESS] [--storage PATH] [--seed S] [--out DIR]

Bad input (an unknown preset, a value out of range, a malformed file) ends
with a one-paragraph message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["main"]

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


class _Progress:
    """A one-line progress bar on stderr, shown only on a terminal and only
    once a run has taken longer than ``after_s``."""

    def __init__(self, label: str, *, after_s: float = 1.0, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.after_s = after_s
        self.t0 = time.perf_counter()
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.shown = False

    def __call__(self, frac: float) -> None:
        if not self.enabled or time.perf_counter() - self.t0 < self.after_s:
            return
        width = 30
        fill = int(round(frac * width))
        self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f}%")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def _times(info: dict[str, Any]) -> str:
    if not info["count"]:
        return "0"
    return f"{info['count']} (from {info['first_s']:.4f} s to {info['last_s']:.4f} s)"


def format_table(name: str, m: dict[str, Any], paper: dict[str, Any] | None) -> str:
    """The readable summary of a run, with the paper's figures beside ours."""
    from server.schema.units import fmt

    n = len(m["rmse_q_deg"])
    lines = [
        f"{name}: {m['sim_s']:g} s simulated in {m['wall_s']:.2f} s ({m['engine']} loop, setup {m['setup_s']:.2f} s)",
        "",
    ]
    p = paper or {}
    rows = [
        ("transmission [%]", fmt(m["transmission_pct"], ".2f"), fmt(p.get("transmission_pct"), ".2f")),
        ("events / samples / monitoring instants", f"{m['events']} / {m['samples']} / {m['monitoring_instants']}", "-"),
        ("events before T / after T", f"{m['events_transient']} / {m['events_steady']}", "-"),
        ("inter-event time min [s]", fmt(m["iet_min_s"], ".4g"), fmt(p.get("iet_min_s"), ".4g")),
        ("inter-event time mean [s]", fmt(m["iet_mean_s"], ".4g"), fmt(p.get("iet_mean_s"), ".4g")),
        ("inter-event time max [s]", fmt(m["iet_max_s"], ".4g"), fmt(p.get("iet_max_s"), ".4g")),
    ]
    w = max(len(r[0]) for r in rows) + 2
    lines.append(f"{'':{w}}{'ours':>22}  {'paper' if paper else '':>10}")
    for label, ours, theirs in rows:
        lines.append(f"{label:{w}}{ours:>22}  {theirs if paper else '':>10}")
    lines.append("")
    head = "".join(f"{'j' + str(i + 1):>8}" for i in range(n))
    lines.append(f"steady-state RMSE (t >= T){'':4}{head}")
    for key, label in (("rmse_q_deg", "q [deg]"), ("rmse_dq_deg_s", "dq [deg/s]")):
        lines.append(f"  {label:<12} ours {'':11}" + "".join(f"{v:8.3f}" for v in m[key]))
        if p.get(key):
            lines.append(f"  {'':<12} paper{'':11}" + "".join(f"{v:8.3f}" for v in p[key]))
    lines.append("")
    lines.append(f"violations of the limits (samples): q {_times(m['violation_times']['q'])}")
    lines.append(f"{'':36}dq {_times(m['violation_times']['dq'])}")
    lines.append(f"{'':36}u {_times(m['violation_times']['u'])}")
    lines.append(f"barrier breaches ||xi|| >= omega:    {_times(m['barrier_breach_times'])}")
    lines.append(f"max ||xi|| / omega:                  {fmt(m['max_xi_over_omega'], '.3f')}")
    lines.append(f"saturated monitoring instants:       {_times(m['saturated_instants'])}")
    lines.append(f"actuator clips (plant):              {m['actuator_clips']}")
    settle = m.get("settle_s")
    lines.append(f"||e|| < {math.degrees(m['settle_bound_rad']):g} deg from:               {fmt(settle, '.3f')} s")
    if m.get("mujoco_warnings"):
        lines.append(f"MuJoCo warnings: {m['mujoco_warnings']}")
    return "\n".join(lines)


def _cmd_presets(args: argparse.Namespace) -> int:
    from server.schema import list_presets

    items = list_presets()
    w = max(len(n) for n, _ in items)
    for name, desc in items:
        print(f"{name:<{w}}  {desc}")
    return 0


def _positive_duration(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--duration {text!r} is not a number; allowed: (0, 3600] s") from None
    if not (0 < v <= 3600):
        raise argparse.ArgumentTypeError(f"--duration {text} is outside the allowed range (0, 3600] s")
    return v


def _cmd_simulate(args: argparse.Namespace) -> int:
    from server.engine.record import json_safe
    from server.schema import PresetError, load_preset

    try:
        preset = load_preset(args.preset, args.set or ())
    except PresetError as e:
        print(f"petc simulate: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from server.engine.simulation import Simulation, SimulationError

    try:
        sim = Simulation(preset, duration=args.duration, engine=args.engine)
        bar = _Progress(preset.name)
        try:
            result = sim.run(progress=bar)
        finally:
            bar.close()
    except SimulationError as e:
        print(f"petc simulate: {e}", file=sys.stderr)
        return EXIT_FAILED
    m = result.metrics
    if args.out:
        try:
            path = result.record.save_npz(args.out)
        except OSError as e:
            print(f"petc simulate: cannot write --out {args.out}: {e.strerror}", file=sys.stderr)
            return EXIT_BAD_INPUT
        m["out"] = str(path)
    paper = preset.paper.model_dump() if preset.paper is not None else None
    if args.json:
        print(json.dumps(json_safe({"preset": preset.name, **m, "paper": paper})))
    else:
        print(format_table(preset.name, m, paper))
        if args.out:
            print(f"\nrun record: {m['out']}")
    return 0


def _in_range(parse: type, lo: float, hi: float, what: str, unit: str = ""):
    """An argparse type: ``parse(text)`` within [lo, hi], else a message naming what is allowed."""

    def check(text: str) -> Any:
        try:
            v = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}; allowed: {lo:g}-{hi:g}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text.strip()} is outside the allowed range {lo:g}-{hi:g}{unit}")
        return v

    return check


_port = _in_range(int, 1, 65535, "a port number")
_sessions = _in_range(int, 1, 200, "a whole number")
_minutes = _in_range(float, 1, 1440, "a number of minutes", " minutes")


_HOST_NAME = re.compile(
    r"(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*\.?"
)


def _host_name(text: str) -> str:
    if not _HOST_NAME.fullmatch(text):
        raise argparse.ArgumentTypeError(
            f"{text[:80]!r} is not a host name; allowed: a DNS name such as mylab-pc or mylab-pc.local (IP addresses need no flag)"
        )
    return text.lower()


def _speed(text: str) -> float:
    if text.strip().lower() in ("max", "inf"):
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed: 0.1-100 or max") from None
    if not 0.1 <= v <= 100:
        raise argparse.ArgumentTypeError(f"{text} is outside the allowed range 0.1-100 (or max)")
    return v


def _token(text: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_-]{16,128}", text):
        raise argparse.ArgumentTypeError(
            "a token of 16-128 letters, digits, '-' or '_' (e.g. from: python -c 'import secrets; print(secrets.token_urlsafe(16))')"
        )
    return text


def _cmd_serve(args: argparse.Namespace) -> int:
    import signal

    from server.schema import PresetError
    from server.schema.store import UserPresets, load_any
    from ui.app import DashboardServer, PortError, ServeConfig

    cfg = ServeConfig(
        host=args.host,
        port=args.port,
        api_port=args.api_port,
        rerun_port=args.rerun_port,
        rerun=not args.no_rerun,
        speed=args.speed,
        loop_runs=args.loop,
        presets_dir=args.presets_dir,
        allowed_hosts=tuple(args.allowed_host or ()),
        classroom=args.classroom,
        max_sessions=args.max_sessions,
        idle_timeout_s=60.0 * args.idle_timeout,
        instructor_token=args.instructor_token,
        tune_dir=args.tune_dir,
    )
    if not args.classroom and (args.instructor_token or args.max_sessions != 40 or args.idle_timeout != 30.0):
        print("petc serve: --max-sessions, --idle-timeout and --instructor-token need --classroom", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        preset = load_any(args.preset, UserPresets(args.presets_dir), args.set or ())
    except PresetError as e:
        print(f"petc serve: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    server = DashboardServer(preset, cfg)
    try:
        urls = server.start()
    except (PortError, PresetError) as e:  # a port taken, or a run too long to hold live
        print(f"petc serve: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    # Docker stops containers with SIGTERM: stop as cleanly as for Ctrl+C.
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    print(f"petc serve: {preset.name} running" + (" (classroom: one session per browser)" if args.classroom else ""), flush=True)
    print(f"  dashboard     {urls['dashboard']}" + ("  (students open this)" if args.classroom else ""))
    if "instructor" in urls:
        print(f"  instructor    {urls['instructor']}  (keep this link to yourself: it holds the instructor's token)")
    print(f"  REST API      {urls['api']}  (docs: {urls['docs']})")
    if "rerun_viewer" in urls:
        print(f"  rerun viewer  {urls['rerun_viewer']}")
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"  note: listening on {args.host}: the dashboard is reachable from the network")
    print("Ctrl+C stops.", flush=True)
    server.serve_forever()
    print("petc serve: stopped", flush=True)
    return 0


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


def _samples(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; allowed: 100-1000000") from None
    if not 100 <= v <= 1_000_000:
        raise argparse.ArgumentTypeError(f"{v} is outside the allowed range 100-1000000")
    return v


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
        )
        pool = tune.make_pool(cfg)
    except tune.TuneError as e:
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
    if scenarios:
        print(f"  scenarios (worst kept): {', '.join(s.name for s in scenarios)}")
    print(f"  study: {cfg.storage_url()}", flush=True)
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


def build_parser() -> argparse.ArgumentParser:
    from server.engine.simulation import ENGINES
    from server.studies.tune import OBJECTIVES

    ap = argparse.ArgumentParser(prog="petc", description="PETC prescribed-time control of 7-DoF arms: simulation and tuning")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sp = sub.add_parser("presets", help="list the shipped presets")
    sp.set_defaults(func=_cmd_presets)
    ss = sub.add_parser("simulate", help="run a preset headless and print its metrics")
    ss.add_argument(
        "--preset", required=True, metavar="NAME_OR_PATH", help="a shipped preset name (see `petc presets`) or a YAML file"
    )
    ss.add_argument(
        "--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value, e.g. trigger.alpha=0.01 (repeatable)"
    )
    ss.add_argument("--duration", type=_positive_duration, metavar="S", help="simulated time [s], overrides simulation.duration")
    ss.add_argument("--out", metavar="RUN.npz", help="write the run record (.npz)")
    ss.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ss.add_argument(
        "--engine", choices=ENGINES, default="auto", help="closed-loop engine (default: compiled if numba is present)"
    )
    ss.set_defaults(func=_cmd_simulate)
    sb = sub.add_parser("bounds", help="the paper's bounds (eps_bar, a, l_1, nu, h*) beside what a run measured")
    sb.add_argument("--preset", required=True, metavar="NAME_OR_PATH", help="a shipped preset name or a YAML file")
    sb.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value (repeatable)")
    sb.add_argument(
        "--samples",
        type=_samples,
        default=10_000,
        help="states of the constraint box sampled for the model constants (default 10000)",
    )
    sb.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    sb.add_argument(
        "--duration", type=_positive_duration, metavar="S", help="simulated time of the run [s] (default: the preset's)"
    )
    sb.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    sb.set_defaults(func=_cmd_bounds)
    sv = sub.add_parser("serve", help="the live dashboard: viser page, REST API and rerun viewer")
    sv.add_argument(
        "--preset",
        default="iiwa14_paper",
        metavar="NAME_OR_PATH",
        help="shipped or user preset, or a YAML file (default: iiwa14_paper)",
    )
    sv.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value (repeatable)")
    sv.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1; 0.0.0.0 exposes the dashboard to the network)",
    )
    sv.add_argument("--port", type=_port, default=8080, help="the dashboard page (default 8080)")
    sv.add_argument("--api-port", type=_port, metavar="P", help="the REST API (default: port + 1)")
    sv.add_argument("--rerun-port", type=_port, metavar="P", help="rerun gRPC (default: port + 2; its web viewer on P + 1)")
    sv.add_argument("--speed", type=_speed, default=1.0, metavar="X", help="target real-time factor 0.1-100, or max (default 1)")
    sv.add_argument("--no-rerun", action="store_true", help="do not stream to rerun")
    sv.add_argument(
        "--loop",
        action="store_true",
        help="start a run again when it ends (default: a run holds at its end with its metrics; POST /api/loop changes it live)",
    )
    sv.add_argument(
        "--allowed-host",
        action="append",
        type=_host_name,
        metavar="NAME",
        help="a host name the dashboard answers besides IP addresses and localhost, e.g. the machine's name "
        "when students reach it with --host 0.0.0.0 (repeatable); other names are refused (DNS rebinding)",
    )
    sv.add_argument(
        "--presets-dir",
        metavar="DIR",
        help="user presets folder (default $PETC_PRESETS_DIR or ~/.local/share/petc-dashboard/presets)",
    )
    sv.add_argument(
        "--classroom",
        action="store_true",
        help="one private session per browser, and an instructor view (printed with its token); rerun is off",
    )
    sv.add_argument(
        "--max-sessions", type=_sessions, default=40, metavar="N", help="with --classroom: sessions at most (default 40)"
    )
    sv.add_argument(
        "--idle-timeout",
        type=_minutes,
        default=30.0,
        metavar="MIN",
        help="with --classroom: free a session after this many minutes without its browser (default 30)",
    )
    sv.add_argument(
        "--instructor-token", type=_token, metavar="TOKEN", help="with --classroom: the instructor's token (default: generated)"
    )
    sv.add_argument(
        "--tune-dir",
        metavar="DIR",
        help="where the Tune tab's studies go, one folder each (default $PETC_TUNE_DIR or ~/.local/share/petc-dashboard/tune)",
    )
    sv.set_defaults(func=_cmd_serve)
    sw = sub.add_parser("sweep-h", help="sweep the monitoring period h (Remark rem:PETC): CSV, plot, table")
    sw.add_argument("--preset", required=True, metavar="NAME_OR_PATH", help="a shipped preset name or a YAML file")
    sw.add_argument(
        "--h",
        required=True,
        metavar="A:B:N|h1,h2,...",
        help="N values from A to B s inclusive, linear (1 <= N <= 200), or a comma list [s]; each is "
        "rounded to the nearest whole multiple of simulation.dt and duplicates dropped",
    )
    sw.add_argument("--out", default="out", metavar="DIR", help="where sweep_h_<preset>.csv and .png go (default out/)")
    sw.add_argument("--duration", type=_positive_duration, metavar="S", help="simulated time per run [s] (default: the preset's)")
    sw.add_argument("--jobs", type=int, metavar="N", help="worker processes (default: the number of cores)")
    sw.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value in every run (repeatable)")
    sw.add_argument(
        "--h-star", type=float, metavar="S", help="draw h* [s] (default: server.studies.bounds.h_star_for_preset, if present)"
    )
    sw.set_defaults(func=_cmd_sweep_h)
    sr = sub.add_parser("reproduce", help="the paper's tables and figures: iiwa comparison and FR3 cases, claims checked")
    sr.add_argument(
        "--out", default="out/reproduce", metavar="DIR", help="where report.md, the CSVs, PNGs and npz go (default out/reproduce)"
    )
    sr.add_argument("--quick", action="store_true", help="short runs (iiwa 5 s, FR3 6 s) instead of the presets' durations")
    sr.add_argument("--jobs", type=int, metavar="N", help="worker processes (default: the number of cores)")
    sr.set_defaults(func=_cmd_reproduce)
    sc = sub.add_parser("compare", help="two run records side by side: metrics, B - A, and with --out Markdown, CSV, figures")
    sc.add_argument("a", metavar="A.npz", help="record A (petc simulate --out, GET /api/run.npz or /api/runs/{id}/run.npz)")
    sc.add_argument("b", metavar="B.npz", help="record B")
    sc.add_argument("--out", metavar="DIR", help="write compare.md, compare.csv, compare_norms.png and compare_iet.png into DIR")
    sc.set_defaults(func=_cmd_compare)
    st = sub.add_parser("tune", help="search the gains for the best trade-off (optuna): the Pareto front and its presets")
    st.add_argument("--preset", required=True, metavar="NAME_OR_PATH", help="a shipped preset name or a YAML file")
    st.add_argument(
        "--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value in every trial (repeatable)"
    )
    st.add_argument(
        "--trials", type=int, default=100, metavar="N", help="trials in the study (default 100; a rerun resumes to N)"
    )
    st.add_argument(
        "--space", metavar="FILE", help="YAML: field -> [lo, hi] | {lo, hi, log} | fixed, narrowing or widening the default space"
    )
    st.add_argument(
        "--objectives",
        default="transmission,rmse",
        metavar="A,B",
        help=f"objectives by name (default transmission,rmse); allowed: {', '.join(OBJECTIVES)}",
    )
    st.add_argument(
        "--scenario",
        action="append",
        metavar="FILE",
        help="YAML of field -> value (e.g. plant.payload_kg: 1.0): each trial runs every scenario, the worst kept (repeatable)",
    )
    st.add_argument("--jobs", type=int, metavar="J", help="local worker processes (default: all cores)")
    st.add_argument(
        "--ray", metavar="auto|ADDRESS", help="run the trials as Ray tasks on that cluster (pip install '.[cluster]')"
    )
    st.add_argument(
        "--storage", metavar="PATH", help="the optuna storage: a journal file, or a .db for SQLite (default OUT/study.journal)"
    )
    st.add_argument("--seed", type=int, default=0, help="the sampler's seed (default 0)")
    st.add_argument(
        "--out",
        default="out/tune",
        metavar="DIR",
        help="where trials.csv, pareto.csv, pareto.png and pareto/ go (default out/tune)",
    )
    st.add_argument("--sampler", choices=("nsga2", "tpe"), default="nsga2", help="optuna's sampler (default nsga2)")
    st.add_argument(
        "--population", type=int, metavar="N", help="trials asked at once, NSGA-II's population (default min(trials, 40))"
    )
    st.add_argument("--duration", type=_positive_duration, metavar="S", help="simulated time per run [s] (default: the preset's)")
    st.set_defaults(func=_cmd_tune)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
