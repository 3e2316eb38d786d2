"""The ``petc`` commands that run a preset: ``presets``, ``simulate`` (with its table) and ``serve``.

Each ``_cmd_*`` takes the parsed arguments and returns the exit status
(:data:`server.cli.common.EXIT_BAD_INPUT` for bad input,
:data:`server.cli.common.EXIT_FAILED` for a failed run). The heavy imports
(the simulator, the dashboard) happen inside them, when the command runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from server.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, _Progress


def _times(info: dict[str, Any]) -> str:
    if not info["count"]:
        return "0"
    return f"{info['count']} (from {info['first_s']:.4f} s to {info['last_s']:.4f} s)"


def format_table(name: str, m: dict[str, Any], paper: dict[str, Any] | None, *, ran: str = "simulated") -> str:
    """The readable summary of a run, with the paper's figures beside ours (``ran``: "simulated", or "run" on a robot)."""
    from server.schema.units import fmt

    n = len(m["rmse_q_deg"])
    lines = [
        f"{name}: {m['sim_s']:g} s {ran} in {m['wall_s']:.2f} s ({m['engine']} loop, setup {m['setup_s']:.2f} s)",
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


def _robot_flags_problem(args: argparse.Namespace) -> str | None:
    """Why the ``--robot`` flags of ``petc serve`` cannot go together (None: they can)."""
    if args.robot and args.classroom:
        return "--robot and --classroom cannot go together: one real arm is driven by one session, not a seat per browser"
    if args.robot and not args.fci:
        return f"--robot {args.robot} needs --fci HOST, the arm's FCI address (the robot's IP, or 127.0.0.1 for franka-sim)"
    safety_set = (args.approach_speed, args.approach_max, args.watchdog_ms, args.stall_ms) != (0.25, 1.0, None, 100.0)
    if not args.robot and (args.fci or args.no_realtime or safety_set):
        return "--fci, --no-realtime, --approach-speed, --approach-max, --watchdog-ms and --stall-ms need --robot fr3"
    return None


def _cmd_serve(args: argparse.Namespace) -> int:
    from server.cli.robot_command import safety_of
    from server.engine.record import Spill, SpillError, default_spill_dir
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
        spill_dir=args.spill_dir,
        robot=args.robot,
        fci=args.fci,
        realtime=not args.no_realtime,
        safety=safety_of(args) if args.robot else None,
    )
    refused = _robot_flags_problem(args)
    if refused:
        print(f"petc serve: {refused}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.classroom and (
        args.instructor_token or args.max_sessions != 40 or args.idle_timeout != 30.0 or args.spill_dir is not None
    ):
        print("petc serve: --max-sessions, --idle-timeout, --instructor-token and --spill-dir need --classroom", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.classroom:
        try:
            Spill(args.spill_dir or default_spill_dir())
        except SpillError as e:
            print(f"petc serve: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        name = args.preset or ("fr3_paper_h1" if args.robot else "iiwa14_paper")
        preset = load_any(name, UserPresets(args.presets_dir), args.set or ())
    except PresetError as e:
        print(f"petc serve: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.robot and preset.plant.model != args.robot:
        print(
            f"petc serve: --robot {args.robot} drives an FR3, and preset {preset.name} is for plant.model "
            f"{preset.plant.model!r}; choose an {args.robot} preset (petc presets), e.g. --preset fr3_paper_h1",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    from server.engine.plant import SimulationError

    server = DashboardServer(preset, cfg)
    try:
        urls = server.start()
    except (PortError, PresetError, SpillError) as e:  # a port taken, a run too long to hold live, a bad --spill-dir
        print(f"petc serve: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SimulationError as e:  # --robot: the arm did not answer, or refused the connection
        print(f"petc serve: --fci {args.fci}: {e}", file=sys.stderr)
        return EXIT_FAILED
    if args.robot:
        print(
            f"petc serve: {preset.name} on the {args.robot.upper()} at {args.fci}: a REAL ARM; it moves when you press "
            "Start on the page (Stop on the page or POST /api/stop ends the motion)",
            flush=True,
        )
    else:
        print(
            f"petc serve: {preset.name} running" + (" (classroom: one session per browser)" if args.classroom else ""), flush=True
        )
    print(f"  dashboard     {urls['dashboard']}" + ("  (students open this)" if args.classroom else ""))
    if "instructor" in urls:
        print(f"  instructor    {urls['instructor']}  (keep this link to yourself: it holds the instructor's token)")
    print(f"  REST API      {urls['api']}  (docs: {urls['docs']})")
    if server.classroom is not None:
        print(f"  each seat     {server.classroom.capacity_text()}")
    if "rerun_viewer" in urls:
        print(f"  rerun viewer  {urls['rerun_viewer']}")
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"  note: listening on {args.host}: the dashboard is reachable from the network")
    print("Ctrl+C stops.", flush=True)
    server.serve_forever()  # Ctrl+C or SIGTERM (Docker stops containers with it) stops it; a second one is ignored
    print("petc serve: stopped", flush=True)
    return 0
