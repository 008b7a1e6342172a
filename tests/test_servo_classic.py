"""The classic scene of the visual servoing literature, on a free camera.

Corke, *Robotics, Vision and Control* (3rd ed., §15.2) and machinevision-toolbox's
``IBVS`` docstring: four points on a 0.5 m square, ``mkgrid(2, 0.5, pose=SE3.Tz(3))`` in the
world frame; the camera starts at ``T_world_cam = Trans(1, 1, -3) * Rz(0.6)``; the desired
image is the square 1 m in front of the camera, ``p* = 200 [[-1, -1, 1, 1], [-1, 1, 1, -1]] +
(500, 500)`` px, i.e. the camera at (0, 0, 2) looking along +z; ``CentralCamera.Default``:
1000x1000 px, f = 800 px, principal point (500, 500). Exact depth, dt = 1 s, no saturation,
lambda = 0.08, stop below 0.5 px. The step counts come from the literature (84 for the
current interaction matrix, as Corke's toolbox reaches it and as counted here from its own
run; 169 / 127 / 107 / 92 for the desired and mean matrices, PBVS theta-u and 2-1/2-D as
reported for the same scene with ViSP).
"""

from __future__ import annotations

import numpy as np
import pytest

from scenes import classic_toml
from vservo.camera import interaction_matrix_px
from vservo.control import ServoOptions, make_controller
from vservo.geometry import make_transform, rotz, se3_exp
from vservo.scenario import Scenario, parse_scenario
from vservo.sim import RunSettings, build_world, simulate, simulate_scenario

CLASSIC = classic_toml(dt_s=1.0, max_time_s=1000.0, tolerance_px=0.5, gain=0.08)

#: Corke's desired image (px), columns as in the toolbox: p* = 200 [...] + pp.
P_STAR_CORKE = 200.0 * np.array([[-1, -1, 1, 1], [-1, 1, 1, -1]]).T + 500.0


@pytest.fixture(scope="module")
def classic() -> Scenario:
    return parse_scenario(CLASSIC, source="classic")


def _steps(scenario: Scenario, controller: str, **options: object) -> int:
    r = simulate_scenario(scenario, controller, ServoOptions(gain=0.08, **options))  # type: ignore[arg-type]
    assert r.converged, r.message
    return r.steps


def test_desired_image_is_corkes(classic: Scenario) -> None:
    world = build_world(classic)
    np.testing.assert_allclose(world.goal_uv_px, P_STAR_CORKE, atol=1e-9)
    np.testing.assert_allclose(world.goal.Z_m, 1.0, atol=1e-9)


def test_ibvs_current_converges_in_84_updates(classic: Scenario) -> None:
    assert _steps(classic, "ibvs", interaction="current", depth="true") == 84


@pytest.mark.parametrize(
    ("controller", "options", "expected"),
    [
        ("ibvs", {"interaction": "desired", "depth": "desired"}, 169),
        ("ibvs", {"interaction": "mean", "depth": "true"}, 127),
        ("pbvs", {"rotation": "thetau"}, 107),
        ("hvs", {}, 92),
    ],
)
def test_other_laws_match_visp_counts(
    classic: Scenario, controller: str, options: dict[str, str], expected: int
) -> None:
    n = _steps(classic, controller, **options)
    assert abs(n - expected) <= 0.03 * expected, f"{controller} {options}: {n} vs {expected}"


def test_ibvs_step_count_equals_machinevision_toolbox(classic: Scenario) -> None:
    """Corke's own IBVS on the same scene applies 84 updates before its error is < 0.5 px."""
    import machinevisiontoolbox as mvtb
    from spatialmath import SE3

    cam = mvtb.CentralCamera.Default(pose=SE3.Trans(1, 1, -3) * SE3.Rz(0.6))
    P = mvtb.mkgrid(2, side=0.5, pose=SE3.Tz(3))
    ibvs = mvtb.IBVS(cam, P=P, p_d=P_STAR_CORKE.T, graphics=False, lmbda=0.08, eterm=0.5)
    ibvs.run(300)
    # The last history entry is the step whose error was first below eterm.
    corke_updates = len(ibvs.history) - 1
    assert corke_updates == _steps(classic, "ibvs") == 84


def test_one_ibvs_step_matches_machinevision_toolbox(classic: Scenario) -> None:
    """Same interaction matrix and same velocity as Corke's IBVS for the first step."""
    import machinevisiontoolbox as mvtb
    from spatialmath import SE3

    cam = mvtb.CentralCamera.Default(pose=SE3.Trans(1, 1, -3) * SE3.Rz(0.6))
    P = mvtb.mkgrid(2, side=0.5, pose=SE3.Tz(3))
    uv = cam.project_point(P)  # (2, N)
    Z = (cam.pose.inv() * P)[2, :]
    J_corke = cam.visjac_p(uv, Z)
    e_corke = (uv - P_STAR_CORKE.T).flatten(order="F")
    v_corke = -0.08 * np.linalg.pinv(J_corke) @ e_corke

    world = build_world(classic)
    np.testing.assert_allclose(J_corke, interaction_matrix_px(world.camera, uv.T, Z), rtol=1e-12)
    ctrl = make_controller("ibvs", ServoOptions(gain=0.08))
    r = simulate(world, ctrl, RunSettings(dt_s=1.0, max_time_s=1.0, tolerance_px=0.5))
    np.testing.assert_allclose(r.twist_cam[0], v_corke, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r.T_base_cam[0], make_transform(rotz(0.6), [1.0, 1.0, -3.0]))
    # Corke's pose update SE3.Delta is first order; ours is the exponential map.
    np.testing.assert_allclose(r.T_base_cam[1], r.T_base_cam[0] @ se3_exp(v_corke), atol=1e-12)
