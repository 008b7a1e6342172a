"""Helpers shared by the command modules: number lists, JSON output, option types."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np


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


def csv_floats(text: str) -> list[float]:
    """``argparse`` type: comma-separated floats of any length."""
    return float_list(text)


def positive_float(text: str) -> float:
    """``argparse`` type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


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
