"""The comparison table of simulated runs (the thesis's Table 5.1), as text.

:func:`comparison_rows` turns results into rows of plain values (degrees and millimetres
at this edge, the unit in every column name); :func:`format_table` lays them out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vservo.sim.result import RunResult

#: Columns of the table: (key, header).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("controller", "controller"),
    ("status", "status"),
    ("convergence_time_s", "time (s)"),
    ("thesis_time_s", "thesis (s)"),
    ("final_pixel_error_px", "pixel err (px)"),
    ("final_position_error_mm", "pos err (mm)"),
    ("final_orientation_error_deg", "rot err (deg)"),
    ("steps", "steps"),
)


def comparison_rows(
    results: Sequence[RunResult], thesis_s: Mapping[str, float | None] | None = None
) -> list[dict[str, Any]]:
    """One row per run: controller, status, times (s), final errors (px, mm, deg), steps."""
    rows = []
    for r in results:
        rows.append(
            {
                "controller": r.controller,
                "status": r.status.value,
                "convergence_time_s": r.convergence_time_s,
                "thesis_time_s": (thesis_s or {}).get(r.controller),
                "final_pixel_error_px": r.final_pixel_error_px,
                "final_position_error_mm": 1000.0 * r.final_position_error_m,
                "final_orientation_error_deg": math.degrees(r.final_orientation_error_rad),
                "steps": r.steps,
            }
        )
    return rows


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "nan" if not math.isfinite(value) else f"{value:.3f}"
    return str(value)


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Rows as an aligned text table with the headers of :data:`COLUMNS`."""
    cells = [[h for _, h in COLUMNS]] + [[_cell(r.get(k)) for k, _ in COLUMNS] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(COLUMNS))]
    lines = []
    for n, row in enumerate(cells):
        lines.append(
            "  ".join(
                c.ljust(w) if i < 2 else c.rjust(w)
                for i, (c, w) in enumerate(zip(row, widths, strict=True))
            )
        )
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
