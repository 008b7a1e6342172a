"""Helpers shared by the command modules: number lists, JSON output, option types."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from vservo.errors import InputError
from vservo.robots import FreeCamera, SerialArm, load_robot


def float_list(text: str, *, n: int | None = None, what: str = "value") -> list[float]:
    """Parse ``"a,b,c"`` into floats; ``argparse.ArgumentTypeError`` names the problem."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what}: expected comma-separated numbers, got {text!r}"
        ) from None
    if n is not None and len(values) != n:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} numbers, got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what}: values must be finite, got {text!r}")
    return values


def parse_floats(text: str, *, n: int | None = None, what: str = "value") -> list[float]:
    """:func:`float_list` for handlers: the problem raises :class:`InputError` (exit code 2)."""
    try:
        return float_list(text, n=n, what=what)
    except argparse.ArgumentTypeError as exc:
        raise InputError(str(exc)) from None


def load_arm(name: str, what: str) -> SerialArm:
    """The arm ``name`` (built-in or file); :class:`InputError` for the free camera."""
    robot = load_robot(name)
    if isinstance(robot, FreeCamera):
        raise InputError(f"{what}: the free camera has no joints")
    return robot


def to_jsonable(obj: Any) -> Any:
    """Convert numpy arrays and scalars (recursively) into plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(obj: Any, dest: str) -> None:
    """Write ``obj`` as JSON to the path ``dest``, or to stdout when ``dest`` is ``-``."""
    text = json.dumps(to_jsonable(obj), indent=2)
    if dest == "-":
        sys.stdout.write(text + "\n")
    else:
        path = Path(dest)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json",
        metavar="PATH|-",
        help="write the result as JSON to PATH, or to stdout with '-'",
    )
