"""Scenes shared by the tests (imported as ``scenes``; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import math
from importlib import resources

from vservo.scenario import Scenario, parse_scenario

#: The model errors of the near-minimum-time goals: 3 % focal length, 5 mm and 2 deg on the
#: hand-eye transform, 0.5 px noise.
ERRORS_TOML = """
[errors]
intrinsics_scale = 1.03
flange_to_camera_error = {{ xyz_m = [0.003, 0.004, 0.0], rpy_deg = [2.0, 0.0, 0.0] }}
pixel_noise_px = 0.5
seed = {seed}
"""


def with_errors(name: str, seed: int) -> Scenario:
    """A built-in scenario with :data:`ERRORS_TOML` appended."""
    text = resources.files("vservo.scenarios").joinpath(f"{name}.toml").read_text()
    return parse_scenario(text + ERRORS_TOML.format(seed=seed), source=f"{name}+errors")


def classic_toml(
    *,
    dt_s: float,
    max_time_s: float,
    tolerance_px: float,
    gain: float | None = None,
    v_max_m_s: float | None = None,
    w_max_rad_s: float | None = None,
) -> str:
    """The classic scene of the literature (Corke's IBVS example; ViSP's servoSimuFourPoints).

    Free camera, four points on a 0.5 m square 3 m ahead (Corke's point order), start
    ``Trans(1, 1, -3) Rz(0.6)``, goal 1 m in front of the target, 1000x1000 camera with
    f = 800 px.
    """
    limits = ""
    if v_max_m_s is not None:
        limits += f"v_max_m_s = {v_max_m_s!r}\n"
    if w_max_rad_s is not None:
        limits += f"w_max_rad_s = {w_max_rad_s!r}\n"
    controller = "" if gain is None else f"[controller]\ngain = {gain!r}\n"
    return f"""
name = "classic"
[robot]
model = "free-camera"
camera_start = {{ xyz_m = [1.0, 1.0, -3.0], rpy_deg = [0.0, 0.0, {math.degrees(0.6)!r}] }}
camera_goal = {{ xyz_m = [0.0, 0.0, 2.0], rpy_deg = [0.0, 0.0, 0.0] }}
{limits}[camera]
width_px = 1000
height_px = 1000
fx_px = 800.0
fy_px = 800.0
cx_px = 500.0
cy_px = 500.0
[target]
base_to_object = {{ xyz_m = [0.0, 0.0, 3.0], rpy_deg = [0.0, 0.0, 0.0] }}
points_m = [[-0.25, -0.25, 0.0], [-0.25, 0.25, 0.0], [0.25, 0.25, 0.0], [0.25, -0.25, 0.0]]
[sim]
dt_s = {dt_s!r}
max_time_s = {max_time_s!r}
tolerance_px = {tolerance_px!r}
{controller}"""
