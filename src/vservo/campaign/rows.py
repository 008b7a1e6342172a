"""One chunk of runs, simulated: the worker's function and the row of one run.

:func:`run_chunk` is what an engine executes (in this process, in a worker process or on a
Dask worker): it builds the scenario of each run (:func:`vservo.campaign.plan.run_scenario`),
simulates them as one batch (:func:`simulate_runs`) and returns one row per run, plain
Python values keyed by :data:`COLUMNS` (the Parquet schema is :func:`arrow_schema`;
``docs/campaign.md`` documents every column).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from vservo.campaign.plan import (
    Chunk,
    StartDraw,
    run_scenario,
    run_scenarios,
)
from vservo.geometry import R_to_thetau, xyz_rpy_from_pose
from vservo.robots import SerialArm
from vservo.scenario import Scenario
from vservo.sim import RunResult, simulate_batch
from vservo.trajectory import JointLimits, minimum_time

#: Column name -> (Arrow type name, meaning). The order is the Parquet column order.
COLUMNS: dict[str, tuple[str, str]] = {
    "run_index": ("int64", "run number: controller_index * starts + start_index"),
    "start_index": ("int64", "which start draw (shared by every controller)"),
    "controller": ("string", "controller name"),
    "seed": ("int64", "seed of the run's measurement noise ([errors] seed of the export)"),
    "q_start_rad": ("list<double>", "start joint angles (rad); null on the free camera"),
    "camera_start_xyz_m": ("list<double>", "believed camera position at the start (m)"),
    "camera_start_rpy_rad": ("list<double>", "believed camera roll, pitch, yaw at the start (rad)"),
    "intrinsics_scale": ("double", "true fx, fy / believed fx, fy"),
    "principal_point_offset_px": ("list<double>", "true (cx, cy) - believed (px)"),
    "hand_eye_translation_error_m": (
        "list<double>",
        "translation of T_flange_cam_error (m): true T_flange_cam = believed @ error",
    ),
    "hand_eye_rotation_error_rad": ("list<double>", "theta-u of T_flange_cam_error (rad)"),
    "object_depth_error_m": ("double", "error on the believed goal depth (m)"),
    "pixel_noise_px": ("double", "standard deviation of the pixel noise (px)"),
    "status": ("string", "converged, timeout, stopped, features_lost, joint_limit, ..."),
    "convergence_time_s": ("double", "time the pixel error fell below tolerance for good (s)"),
    "final_error_px": ("double", "2-norm of the stacked pixel error at the end (px)"),
    "final_position_error_m": ("double", "camera position error at the end (m)"),
    "final_rotation_error_rad": ("double", "camera rotation error angle at the end (rad)"),
    "steps": ("int64", "control updates (before convergence when converged)"),
    "simulated_time_s": ("double", "simulated time at the end of the run (s)"),
    "trajectory_duration_s": ("double", "nmt: duration of the planned motion (s)"),
    "minimum_time_bound_s": ("double", "nmt: analytic minimum time of the planned motion (s)"),
    "vision_latency_s": ("double", "nmt, fast: latency charged before the first motion (s)"),
    "minimum_time_to_goal_s": (
        "double",
        "analytic minimum time from q_start to the goal joints under the arm's limits (s); "
        "null on the free camera",
    ),
    "message": ("string", "what ended the run"),
}


def arrow_schema() -> Any:
    """The :mod:`pyarrow` schema of a results part (imports pyarrow)."""
    import pyarrow as pa

    types = {
        "int64": pa.int64(),
        "double": pa.float64(),
        "string": pa.string(),
        "list<double>": pa.list_(pa.float64()),
    }
    return pa.schema([pa.field(name, types[t]) for name, (t, _) in COLUMNS.items()])


def simulate_runs(scenarios: Sequence[Scenario], controller: str) -> list[RunResult]:
    """Simulate one controller on each scenario: the one place a campaign calls the loop.

    One batch of :func:`vservo.sim.simulate_batch`; each element equals
    ``simulate_scenario(scenario, controller)`` (what ``vservo simulate`` runs) but for its
    time series, the last sample only (``series="last"``: all a row needs).
    """
    return simulate_batch(scenarios, controller, series="last")


@dataclass(frozen=True)
class ChunkTask:
    """What a worker needs for one chunk: the base scenario, the chunk, its start draws."""

    scenario: Scenario
    chunk: Chunk
    starts: int
    draws: tuple[StartDraw, ...]


def _float_or_none(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def make_row(
    run_index: int,
    draw: StartDraw,
    scenario: Scenario,
    result: RunResult,
    *,
    run: Scenario | None = None,
    limits: JointLimits | None = None,
) -> dict[str, Any]:
    """The row of one run (keys :data:`COLUMNS`, plain Python values, SI units).

    ``run``: the run's scenario, ``run_scenario(scenario, draw)`` (built here when None);
    ``limits``: ``JointLimits.from_robot(scenario.robot)`` for an arm (likewise).
    """
    sc = run_scenario(scenario, draw) if run is None else run
    xyz, rpy = xyz_rpy_from_pose(sc.T_base_cam_start)
    extra = result.extra
    move = result.planned_move  # what a look-then-move planned (nmt), None otherwise
    bound: float | None = None
    if isinstance(sc.robot, SerialArm) and sc.q_start is not None and sc.q_goal is not None:
        lim = JointLimits.from_robot(sc.robot) if limits is None else limits
        bound = minimum_time(sc.q_start, sc.q_goal, lim).duration_s
    err = sc.errors
    return {
        "run_index": run_index,
        "start_index": draw.start_index,
        "controller": result.controller,
        "seed": draw.seed,
        "q_start_rad": None if sc.q_start is None else sc.q_start.tolist(),
        "camera_start_xyz_m": xyz.tolist(),
        "camera_start_rpy_rad": rpy.tolist(),
        "intrinsics_scale": err.intrinsics_scale,
        "principal_point_offset_px": err.principal_point_offset_px.tolist(),
        "hand_eye_translation_error_m": err.T_flange_cam_error[:3, 3].tolist(),
        # theta-u of the drawn hand-eye rotation (the run's T_flange_cam_error)
        "hand_eye_rotation_error_rad": R_to_thetau(err.T_flange_cam_error[:3, :3]).tolist(),
        "object_depth_error_m": err.object_depth_error_m,
        "pixel_noise_px": err.pixel_noise_px
        if err.pixel_noise_px is not None
        else sc.sim.pixel_noise_px,
        "status": result.status.value,
        "convergence_time_s": result.convergence_time_s,
        "final_error_px": _float_or_none(result.final_pixel_error_px),
        "final_position_error_m": _float_or_none(result.final_position_error_m),
        "final_rotation_error_rad": _float_or_none(result.final_orientation_error_rad),
        "steps": result.steps,
        "simulated_time_s": float(result.t_s[-1]),
        "trajectory_duration_s": None if move is None else _float_or_none(move.duration_s),
        "minimum_time_bound_s": None if move is None else _float_or_none(move.bound_s),
        "vision_latency_s": _float_or_none(extra.get("vision_latency_s")),
        "minimum_time_to_goal_s": bound,
        "message": result.message,
    }


def run_chunk(task: ChunkTask) -> list[dict[str, Any]]:
    """Simulate the runs of one chunk (one batch); rows in run-index order."""
    scenarios = run_scenarios(task.scenario, task.draws)
    results = simulate_runs(scenarios, task.chunk.controller)
    indices = task.chunk.run_indices(task.starts)
    robot = task.scenario.robot
    limits = JointLimits.from_robot(robot) if isinstance(robot, SerialArm) else None
    return [
        make_row(k, d, task.scenario, r, run=sc, limits=limits)
        for k, d, r, sc in zip(indices, task.draws, results, scenarios, strict=True)
    ]
