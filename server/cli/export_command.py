"""``petc export``: a preset's settings as a ROS 2 parameter file, a Python dict literal or the preset's YAML.

    petc export --preset NAME_OR_PATH [--set KEY.PATH=VALUE ...] --format ros2|python|yaml
                [--node NODE] [--out FILE]

The settings are those ``petc simulate`` would run (the same ``--preset`` and
``--set``); the formats are :mod:`server.schema.export`'s (``ros2``,
``python``) and :meth:`Preset.to_yaml` (``yaml``). The text goes to stdout,
or to ``--out`` once it is whole: on bad input (exit 2) nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from server.cli.common import EXIT_BAD_INPUT
from server.schema.export import FORMATS


def _node(text: str) -> str:
    """The argparse type of ``--node``: a valid ROS 2 node name."""
    from server.schema.export import node_name_problem

    bad = node_name_problem(text)
    if bad:
        raise argparse.ArgumentTypeError(bad)
    return text


def add_export_parser(sub: Any) -> None:
    """The ``export`` subcommand and its flags."""
    se = sub.add_parser("export", help="write a preset's settings as a ROS 2 parameter file, a Python dict or YAML")
    se.add_argument("--preset", required=True, metavar="NAME_OR_PATH", help="a shipped preset name or a file")
    se.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override a preset value (repeatable)")
    se.add_argument(
        "--format",
        required=True,
        choices=FORMATS,
        help="ros2: <node>: {ros__parameters: {controller.omega: ..., ...}}; python: a dict literal; yaml: the preset",
    )
    se.add_argument("--node", type=_node, metavar="NODE", help="with --format ros2: the node name (default petc_controller)")
    se.add_argument("--out", metavar="FILE", help="write the file here instead of stdout")
    se.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from server.schema import PresetError, load_preset

    if args.node is not None and args.format != "ros2":
        print(f"petc export: --node names the ROS 2 node; it goes with --format ros2, not {args.format}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        preset = load_preset(args.preset, args.set or ())
    except PresetError as e:
        print(f"petc export: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from server.schema.export import export_text

    text, _ = export_text(preset, args.format, args.node)
    if not args.out:
        sys.stdout.write(text)
        return 0
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as e:
        print(f"petc export: cannot write --out {args.out}: {e.strerror or e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"petc export: {preset.name} as {args.format} in {args.out}", file=sys.stderr)
    return 0
