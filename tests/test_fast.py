"""The fast closed-loop scheme: converges under 1 px where NMT cannot, within 1.3x NMT's
time; on the free camera, within 10 % of the kinematic lower bound of the classic scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenes import classic_toml, with_errors
from vservo.camera import project_points
from vservo.control.fast import FastArmLaw, FastController, FastFreeCameraLaw
from vservo.errors import InputError
from vservo.geometry import invert
from vservo.robots import FreeCamera
from vservo.scenario import Scenario, load_scenario, parse_scenario
from vservo.sim import RunResult, simulate_scenario

#: The goals, per quantity.
FAST_VS_NMT_TIME = 1.3  # fast converges within this factor of NMT's time
FREE_CAMERA_LIMIT_S = 5.5  # classic scene: ViSP's best proportional law 6.08 s, bound 5.0 s
FREE_CAMERA_BOUND_S = 5.0

#: The classic literature scene (Corke's IBVS example; ViSP's servoSimuFourPoints): four
#: points on a 0.5 m square 3 m ahead, start Trans(1, 1, -3) Rz(0.6), goal 1 m in front of
#: the target, 1000x1000 camera with f = 800 px; per-axis limits 1 m/s and 90 deg/s.
CLASSIC_TOML = classic_toml(
    dt_s=0.04, max_time_s=20.0, tolerance_px=1.0, v_max_m_s=1.0, w_max_rad_s=math.radians(90.0)
)


#: A fixed vision latency (s, one frame) for both schemes, so the times do not depend on how
#: long planning takes on the test machine.
LATENCY_S = 0.04


def run(sc: Scenario, controller: str) -> RunResult:
    from vservo.sim.run import scenario_options

    return simulate_scenario(sc, controller, scenario_options(sc, {"vision_latency_s": LATENCY_S}))


def nmt_time_s(result_extra: dict[str, float]) -> float:
    return result_extra["vision_latency_s"] + result_extra["trajectory_duration_s"]


@pytest.mark.parametrize("name", ["thesis-pose1", "thesis-pose2"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fast_converges_under_1px_within_1_3_nmt_with_model_errors(name: str, seed: int) -> None:
    sc = with_errors(name, seed)
    nmt = run(sc, "nmt")
    assert not nmt.converged and nmt.final_pixel_error_px > 3.0
    fast = run(sc, "fast")
    assert fast.converged, fast.message
    assert fast.final_pixel_error_px < 1.0
    assert fast.convergence_time_s is not None
    assert fast.convergence_time_s <= FAST_VS_NMT_TIME * nmt_time_s(dict(nmt.extra)), (
        fast.convergence_time_s,
        nmt_time_s(dict(nmt.extra)),
    )
    # Joint motion within the velocity limits at every period.
    assert fast.qd is not None
    assert np.all(np.abs(fast.qd) <= sc.arm.qd_max * (1 + 1e-9))


@pytest.mark.parametrize("name", ["thesis-pose1", "thesis-pose2"])
def test_fast_with_perfect_model_is_close_to_nmt(name: str) -> None:
    sc = load_scenario(name)
    nmt = run(sc, "nmt")
    fast = run(sc, "fast")
    assert fast.converged and nmt.converged
    assert fast.convergence_time_s is not None and nmt.convergence_time_s is not None
    assert fast.convergence_time_s <= FAST_VS_NMT_TIME * nmt.convergence_time_s


def test_fast_free_camera_classic_scene_near_the_kinematic_bound() -> None:
    sc = parse_scenario(CLASSIC_TOML, source="classic")
    fast = run(sc, "fast")
    assert fast.converged, fast.message
    assert fast.convergence_time_s is not None
    assert FREE_CAMERA_BOUND_S <= fast.convergence_time_s <= FREE_CAMERA_LIMIT_S
    # NMT on the free camera is the straight screw at the limits: exactly the bound.
    nmt = run(sc, "nmt")
    assert nmt.extra["minimum_time_bound_s"] == pytest.approx(FREE_CAMERA_BOUND_S, rel=1e-9)
    assert nmt.convergence_time_s == pytest.approx(LATENCY_S + FREE_CAMERA_BOUND_S, abs=1e-9)


def test_gauss_newton_step_removes_a_small_error() -> None:
    """Near the goal one Gauss-Newton step from an exact image removes most of the error."""
    sc = load_scenario("thesis-pose1")
    assert sc.q_goal is not None
    arm = sc.arm

    def uv_at(q: np.ndarray) -> np.ndarray:
        uv, _, _ = project_points(
            sc.camera, invert(sc.T_base_cam(q)) @ sc.T_base_object, sc.target.points_m
        )
        return uv

    uvd = uv_at(sc.q_goal)
    law = FastArmLaw(arm, sc.camera, sc.T_flange_cam, sc.target.points_m, uvd, sc.q_goal, dt_s=0.04)
    q = sc.q_goal + np.radians([1.0, -1.0, 1.5, 1.0, -2.0])
    uv = uv_at(q)
    e0 = np.linalg.norm(uv - uvd)
    J = law.image_jacobian(q, uv)
    q1 = q + law.gauss_newton_step(J, (uv - uvd).reshape(-1))
    assert np.linalg.norm(uv_at(q1) - uvd) < 0.1 * e0


def test_bad_options_are_refused() -> None:
    sc = load_scenario("thesis-pose1")
    assert sc.q_start is not None
    uv = np.zeros((4, 2))
    with pytest.raises(InputError, match="target_gain must be in"):
        FastArmLaw(
            sc.arm,
            sc.camera,
            sc.T_flange_cam,
            sc.target.points_m,
            uv,
            sc.q_start,
            dt_s=0.04,
            target_gain=0.0,
        )
    with pytest.raises(InputError, match="dt_s must be > 0"):
        FastArmLaw(sc.arm, sc.camera, sc.T_flange_cam, sc.target.points_m, uv, sc.q_start, dt_s=0.0)
    free = parse_scenario(CLASSIC_TOML, source="classic")
    assert isinstance(free.robot, FreeCamera)
    with pytest.raises(InputError, match="final_gain must be in"):
        FastFreeCameraLaw(
            free.robot,
            free.camera,
            free.target.points_m,
            np.eye(4),
            dt_s=0.04,
            final_gain=1.5,
        )


def test_fast_controller_is_registered() -> None:
    from vservo.control import available_controllers, make_controller

    assert "fast" in available_controllers()
    assert isinstance(make_controller("fast"), FastController)
