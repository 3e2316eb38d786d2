"""The ``petc`` command line (entry point ``petc = "server.cli:main"``; also ``python -m server.cli``).

    petc presets
    petc simulate --preset NAME_OR_PATH [--set key.path=value ...]
                  [--duration S] [--out run.npz] [--json] [--engine E]
    petc bounds --preset NAME_OR_PATH [--json] [--samples N] [--seed S] [--duration S]
    petc serve [--preset NAME] [--host 127.0.0.1] [--port 8080]
               [--api-port P] [--rerun-port P] [--speed X] [--no-rerun] [--loop]
               [--classroom [--max-sessions N] [--idle-timeout MIN] [--instructor-token TOKEN] [--spill-dir DIR]]
               [--robot fr3 --fci HOST [--no-realtime] [--approach-speed RAD_S] [--approach-max RAD]
                [--watchdog-ms MS] [--stall-ms MS]]
    petc sweep-h --preset NAME_OR_PATH --h A:B:N|h1,h2,... [--out DIR] [--duration S] [--jobs N]
                 [--set key.path=value ...] [--h-star S]
    petc reproduce [--out DIR] [--quick] [--jobs N]
    petc compare a.npz b.npz [--out DIR]
    petc export --preset NAME_OR_PATH [--set key.path=value ...] --format ros2|python|yaml [--node NODE] [--out FILE]
    petc tune --preset NAME [--trials N] [--space FILE] [--objectives transmission,rmse]
              [--scenario FILE ...] [--max-rmse DEG|Nx] [--jobs J] [--ray ADDRESS] [--storage PATH] [--seed S] [--out DIR]

Bad input (an unknown preset, a value out of range, a malformed file) ends
with a one-paragraph message on stderr and exit status 2, never a traceback.

This module builds the parser (:func:`build_parser`) and runs a command
(:func:`main`); the commands and the flags' types are in:

====================  ==========================================================
module                holds
====================  ==========================================================
``common``            the exit statuses and the progress bar on stderr
``arg_types``         the argparse types: durations [s], ports, speed, host
                      names, tokens, sample counts, each with its range
``run_commands``      ``presets``, ``simulate`` (and its table), ``serve``
``study_commands``    ``sweep-h``, ``bounds``, ``reproduce``, ``compare``, ``tune``
``export_command``    ``export``: the settings as ROS 2 parameters, Python or YAML
====================  ==========================================================
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from server.cli.arg_types import _fci_host, _host_name, _minutes, _port, _positive_duration, _samples, _sessions, _speed, _token
from server.cli.common import EXIT_BAD_INPUT, EXIT_FAILED
from server.cli.export_command import add_export_parser
from server.cli.robot_command import add_robot_parser, add_safety_flags
from server.cli.run_commands import _cmd_presets, _cmd_serve, _cmd_simulate, format_table
from server.cli.study_commands import _cmd_bounds, _cmd_compare, _cmd_reproduce, _cmd_sweep_h, _cmd_tune

__all__ = ["main", "build_parser", "format_table", "EXIT_BAD_INPUT", "EXIT_FAILED"]


def build_parser() -> argparse.ArgumentParser:
    """The ``petc`` parser: one subcommand each, its ``func`` the command to run (``args.func(args)``)."""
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
    add_robot_parser(sub)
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
        metavar="NAME_OR_PATH",
        help="shipped or user preset, or a YAML file (default: iiwa14_paper; with --robot fr3_paper_h1)",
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
        "--spill-dir",
        type=Path,
        metavar="DIR",
        help="with --classroom: where the seats' run records go instead of memory, as files deleted once mapped "
        "(default $XDG_CACHE_HOME/petc/records or ~/.cache/petc/records; a folder on a disk, not /dev/shm)",
    )
    sv.add_argument(
        "--tune-dir",
        metavar="DIR",
        help="where the Tune tab's studies go, one folder each (default $PETC_TUNE_DIR or ~/.local/share/petc-dashboard/tune)",
    )
    sv.add_argument(
        "--robot",
        choices=("fr3",),
        help="drive a real arm through libfranka instead of MuJoCo (its simulated twin pinned as A); needs --fci",
    )
    sv.add_argument("--fci", type=_fci_host, metavar="HOST", help="with --robot: the arm's FCI address (the robot's IP)")
    sv.add_argument(
        "--no-realtime",
        action="store_true",
        help="with --robot: do not ask libfranka for a realtime kernel (for a protocol simulator and CI)",
    )
    add_safety_flags(sv)  # with --robot: the safety rules, as petc robot's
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
        "--population",
        type=int,
        metavar="N",
        help="trials asked at once, NSGA-II's population (default min(trials, 40); a stored study keeps its own)",
    )
    st.add_argument("--duration", type=_positive_duration, metavar="S", help="simulated time per run [s] (default: the preset's)")
    st.add_argument(
        "--max-rmse",
        default="none",
        metavar="DEG|Nx|none",
        help="error cap, a constraint: a trial whose max steady-state RMSE of q is above DEG degrees (or N times "
        "the starting point's, e.g. 10x) is infeasible, off the front (default none)",
    )
    st.set_defaults(func=_cmd_tune)
    add_export_parser(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the command; returns its exit status."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))
