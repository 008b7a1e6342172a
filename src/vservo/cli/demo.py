"""``vservo demo``: the main job on built-in defaults (no hardware, no configuration)."""

from __future__ import annotations

import argparse

from vservo.cli.robot import format_robot
from vservo.cli.scenario import cmd_check
from vservo.robots import load_robot
from vservo.scenario import BUILTIN_SCENARIOS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the main job on built-in defaults",
        description="Show the RV-M1 model and check the built-in scenarios.",
    )
    p.add_argument("--out", default="out", help="folder for figures and JSON (default: out)")
    p.set_defaults(handler=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    print(format_robot(load_robot("rv-m1")))
    print()
    for name in BUILTIN_SCENARIOS:
        cmd_check(argparse.Namespace(scenario=name, json=None))
        print()
    return 0
