"""``petc robot``: the preset's law on a real FR3 through libfranka, beside the simulation's prediction.

Exit status: 0 when the run went to its end; :data:`EXIT_INTERRUPTED` (130)
after Ctrl+C (the motion finished, the record saved); :data:`EXIT_FAILED`
when the robot or a safety rule stopped it (the reason printed, the record
saved up to that instant) or nothing answered; :data:`EXIT_BAD_INPUT` for bad
input.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from typing import Any

from server.cli.arg_types import _in_range, _positive_duration
from server.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, _Progress

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl+C (128 + SIGINT, as a shell reports it)."""


def add_robot_parser(sub: Any) -> None:
    """The ``robot`` subcommand and its flags."""
    sr = sub.add_parser("robot", help="run a preset's law on a Franka Research 3 through libfranka (pip install '.[robot]')")
    sr.add_argument(
        "--preset", required=True, metavar="NAME_OR_PATH", help="a shipped preset name or a YAML file (an FR3 preset)"
    )
    sr.add_argument("--fci", required=True, metavar="HOST", help="the robot's FCI address (a protocol simulator: 127.0.0.1)")
    sr.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value (repeatable)")
    sr.add_argument("--out", metavar="RUN.npz", help="write the run record (.npz), with u_sent, the torque written")
    sr.add_argument(
        "--no-realtime",
        action="store_true",
        help="libfranka's kIgnore: no realtime kernel needed (a simulator, CI); a real arm wants the default kEnforce",
    )
    sr.add_argument("--json", action="store_true", help="print one JSON object (robot and prediction) instead of the tables")
    sr.add_argument("--no-prediction", action="store_true", help="do not simulate the same preset for comparison")
    add_safety_flags(sr)
    sr.add_argument("--duration", type=_positive_duration, metavar="S", help="run time [s], overrides simulation.duration")
    sr.set_defaults(func=_cmd_robot)


def add_safety_flags(p: Any) -> None:
    """The flags of the safety rules (``server.robot.SafetyConfig``), for ``petc robot`` and ``petc serve --robot``."""
    _safety_flag(
        p,
        "--approach-speed",
        "approach_speed",
        "RAD_S",
        "rad/s",
        1.0,
        0.25,
        "peak joint speed of the move to the initial posture (default 0.25)",
    )
    _safety_flag(
        p,
        "--approach-max",
        "approach_max_rad",
        "RAD",
        "rad",
        1.0,
        1.0,
        "refuse when the arm is farther than this from the initial posture on any joint (default 1.0)",
    )
    _safety_flag(
        p,
        "--watchdog-ms",
        "overrun_s",
        "MS",
        "ms",
        1e3,
        None,
        "end the run when the law's computation of one cycle takes longer (default 5 ms on a realtime kernel, 20 ms with --no-realtime, where the FCI's own limit of 20 lost cycles is the bound)",
    )
    _safety_flag(
        p, "--stall-ms", "stall_s", "MS", "ms", 1e3, 100.0, "end the run when the robot's next state is this late (default 100)"
    )


def safety_of(args: argparse.Namespace) -> Any:
    """The ``SafetyConfig`` of the flags of :func:`add_safety_flags` (``args.no_realtime`` sets the watchdog's default)."""
    from server.robot import SafetyConfig

    return SafetyConfig(
        approach_speed=args.approach_speed,
        approach_max_rad=args.approach_max,
        overrun_s=(args.watchdog_ms or (20.0 if args.no_realtime else 5.0)) / 1e3,
        stall_s=args.stall_ms / 1e3,
    )


def _safety_flag(sr: Any, flag: str, field: str, metavar: str, unit: str, scale: float, default: float | None, text: str) -> None:
    """A flag for one :class:`~server.robot.safety.SafetyConfig` field (in ``unit``: the field times ``scale``), its range the field's."""
    from server.robot.safety import SAFETY_RANGES

    lo, hi = (scale * v for v in SAFETY_RANGES[field])
    sr.add_argument(
        flag,
        type=_in_range(float, lo, hi, f"a number of {unit}", f" {unit}"),
        default=default,
        metavar=metavar,
        help=f"{text}; allowed {lo:g}-{hi:g} {unit}",
    )


def format_beside(robot: dict[str, Any], sim: dict[str, Any] | None) -> str:
    """The robot's metrics beside the simulation's prediction, one row each."""
    from server.schema.units import fmt

    def row(label: str, key: str, spec: str, pick=lambda m, k: m.get(k)) -> str:
        ours = fmt(pick(robot, key), spec)
        theirs = fmt(pick(sim, key), spec) if sim is not None else "-"
        return f"  {label:<34}{ours:>14}{theirs:>14}"

    rmax = lambda m, k: max(m[k]) if m.get(k) else None  # noqa: E731
    count = lambda m, k: m[k]["count"] if isinstance(m.get(k), dict) else m.get(k)  # noqa: E731
    lines = [f"  {'':<34}{'robot':>14}{'simulation':>14}"]
    lines += [
        row("time run [s]", "sim_s", ".3f"),
        row("transmission [%]", "transmission_pct", ".2f"),
        row("events", "events", ".0f"),
        row("inter-event time min [s]", "iet_min_s", ".4g"),
        row("inter-event time mean [s]", "iet_mean_s", ".4g"),
        row("steady-state RMSE q, worst joint [deg]", "rmse_q_deg", ".4f", rmax),
        row("barrier breaches", "barrier_breach_times", ".0f", count),
        row("max ||xi|| / omega", "max_xi_over_omega", ".3f"),
        row("torque clipped or rate limited", "actuator_clips", ".0f"),
    ]
    return "\n".join(lines)


def _cmd_robot(args: argparse.Namespace) -> int:
    from server.engine.record import json_safe
    from server.schema import PresetError, load_preset

    try:
        preset = load_preset(args.preset, args.set or ())
    except PresetError as e:
        print(f"petc robot: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if preset.plant.model != "fr3":
        print(f"petc robot: plant.model = {preset.plant.model!r}; the robot is an FR3 (allowed: fr3)", file=sys.stderr)
        return EXIT_BAD_INPUT
    from server.engine.simulation import SimulationError
    from server.robot import FrankaPlant, RobotStop, predict, run_on_robot

    safety = safety_of(args)
    print(f"petc robot: connecting to {args.fci} ...", file=sys.stderr, flush=True)
    try:
        plant = FrankaPlant.connect(args.fci, preset, realtime=not args.no_realtime, safety=safety)
    except RobotStop as e:
        print(f"petc robot: {e}", file=sys.stderr)
        return EXIT_FAILED
    previous = signal.signal(signal.SIGINT, lambda *_: plant.request_stop("interrupted"))
    try:
        print(f"petc robot: moving the arm to the initial posture of {preset.name} (Ctrl+C stops)", file=sys.stderr, flush=True)
        bar = _Progress(preset.name)
        try:
            result = run_on_robot(
                preset,
                plant,
                duration=args.duration,
                progress=bar,
                on_start=lambda: print("petc robot: at the initial posture; the law runs", file=sys.stderr, flush=True),
            )
        finally:
            bar.close()
    except RobotStop as e:  # before the law started: nothing to record
        print(f"petc robot: {e}; nothing was recorded", file=sys.stderr)
        return EXIT_INTERRUPTED if e.reason == "interrupted" else EXIT_FAILED
    except SimulationError as e:
        print(f"petc robot: {e}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        signal.signal(signal.SIGINT, previous)
        plant.close()
    m = result.metrics
    if args.out:
        try:
            m["out"] = str(result.record.save_npz(args.out))
        except OSError as e:
            print(f"petc robot: cannot write --out {args.out}: {e.strerror}", file=sys.stderr)
            return EXIT_BAD_INPUT
    sim = None
    if not args.no_prediction and m["sim_s"] > 0:
        sim = predict(preset, duration=m["sim_s"] if result.stop is not None else args.duration)
    if args.json:
        print(json.dumps(json_safe({"preset": preset.name, **m, "prediction": sim})))
    else:
        from server.cli.run_commands import format_table

        print(format_table(f"{preset.name} on the robot at {args.fci}", m, None, ran="run"))
        r = m["robot"]
        print(
            f"\nrobot: {r['cycles']} cycles, success rate {_pct(r['success_rate'])}, worst gap between states "
            f"{1e3 * r['worst_gap_s']:.1f} ms; torque clipped in {r['clipped']} cycles, rate limited in {r['rate_limited']}"
        )
        print("\nthe robot beside the simulation's prediction of the same preset:")
        print(format_beside(m, sim))
        if args.out:
            print(f"\nrun record: {m['out']}")
    if result.stop is not None:
        print(
            f"petc robot: stopped at t = {m['sim_s']:.3f} s: {result.stop}; the record holds the run up to there", file=sys.stderr
        )
        return EXIT_INTERRUPTED if result.stop.reason == "interrupted" else EXIT_FAILED
    return 0


def _pct(x: float) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.1f} %"
