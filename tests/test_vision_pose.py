"""Tests of vservo.vision.pose: PnP from exact and noisy pixels, the planar ambiguity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vservo.camera import Camera, project_points
from vservo.errors import VisionError
from vservo.geometry import pose_error, pose_from_xyz_rpy
from vservo.vision.pose import PoseEstimate, estimate_pose

PLATE = np.array([[-0.02, -0.02, 0.0], [0.02, -0.02, 0.0], [0.02, 0.02, 0.0], [-0.02, 0.02, 0.0]])
DISTORTED = Camera(distortion=np.array([-0.25, 0.12, 0.001, -0.0015, -0.02]))

#: Tolerances per quantity.
EXACT_T_TOL = 1e-6
NOISY_ROT_DEG = 3.0
NOISY_TRANS_M = 0.005


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    xyz = [rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.12, 0.4)]
    rpy = np.radians([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-180, 180)])
    return pose_from_xyz_rpy(xyz, rpy)


@pytest.mark.parametrize("camera", [Camera(), DISTORTED], ids=["pinhole", "distorted"])
def test_exact_projections_recover_pose(camera: Camera) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = _random_pose(rng)
        uv, _, _ = project_points(camera, T, PLATE)
        est = estimate_pose(camera, uv, PLATE)
        assert isinstance(est, PoseEstimate)
        assert est.planar
        assert np.max(np.abs(est.T_cam_obj - T)) < EXACT_T_TOL
        assert est.reprojection_error_px < 1e-6


def test_non_planar_points() -> None:
    rng = np.random.default_rng(2)
    P = rng.uniform(-0.05, 0.05, size=(6, 3))
    T = _random_pose(rng)
    T[2, 3] += 0.2
    uv, _, _ = project_points(DISTORTED, T, P)
    est = estimate_pose(DISTORTED, uv, P)
    assert not est.planar
    assert est.alternative is None
    assert np.max(np.abs(est.T_cam_obj - T)) < EXACT_T_TOL


def test_noisy_pixels() -> None:
    rng = np.random.default_rng(3)
    camera = Camera()
    for _ in range(20):
        T = pose_from_xyz_rpy(
            [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0.15],
            np.radians([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-90, 90)]),
        )
        uv, _, _ = project_points(camera, T, PLATE)
        uv_noisy = uv + rng.normal(0.0, 0.3, uv.shape)
        est = estimate_pose(camera, uv_noisy, PLATE)
        trans, rot = pose_error(est.T_cam_obj, T)
        assert math.degrees(rot) < NOISY_ROT_DEG
        assert trans < NOISY_TRANS_M
        assert 0.0 <= est.reprojection_error_px < 1.0


def test_ambiguity_flagged_small_far_target() -> None:
    """A 4 cm plate 2 m away, tilted 8 deg: the two IPPE poses fit the noisy pixels alike."""
    rng = np.random.default_rng(4)
    camera = Camera()
    T = pose_from_xyz_rpy([0.0, 0.0, 2.0], np.radians([8.0, 0.0, 0.0]))
    uv, _, _ = project_points(camera, T, PLATE)
    est = estimate_pose(camera, uv + rng.normal(0.0, 0.1, uv.shape), PLATE)
    assert est.ambiguous
    assert est.alternative is not None
    assert est.alternative_error_px < 2.0 * max(est.reprojection_error_px, 0.25)


def test_close_tilted_target_not_ambiguous() -> None:
    camera = Camera()
    T = pose_from_xyz_rpy([0.0, 0.0, 0.15], np.radians([25.0, -10.0, 30.0]))
    uv, _, _ = project_points(camera, T, PLATE)
    est = estimate_pose(camera, uv, PLATE)
    assert not est.ambiguous
    assert est.alternative is not None
    assert est.alternative_error_px > 1.0


def test_fewer_than_four_points() -> None:
    uv, _, _ = project_points(Camera(), pose_from_xyz_rpy([0, 0, 0.3], [0, 0, 0]), PLATE)
    with pytest.raises(VisionError, match="at least 4"):
        estimate_pose(Camera(), uv[:3], PLATE[:3])


def test_collinear_object_points() -> None:
    P = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]])
    uv = np.array([[300.0, 240], [310, 240], [320, 240], [330, 240]])
    with pytest.raises(VisionError, match="collinear"):
        estimate_pose(Camera(), uv, P)


def test_collinear_pixels() -> None:
    uv = np.array([[300.0, 240], [310, 240], [320, 240], [330, 240]])
    with pytest.raises(VisionError, match="image points are collinear"):
        estimate_pose(Camera(), uv, PLATE)


def test_shape_mismatch_and_nan() -> None:
    uv = np.full((4, 2), 100.0)
    with pytest.raises(VisionError, match="5 object points"):
        estimate_pose(Camera(), uv, np.zeros((5, 3)))
    uv = np.array([[300.0, 240], [310, 250], [np.nan, 240], [330, 260]])
    with pytest.raises(VisionError, match="finite"):
        estimate_pose(Camera(), uv, PLATE)


def test_pose_from_rendered_image() -> None:
    from vservo.scenario import load_scenario
    from vservo.vision.pose import pose_from_image
    from vservo.vision.render import RenderOptions, render_target

    sc = load_scenario("thesis-pose1")
    rng = np.random.default_rng(7)
    camera = DISTORTED
    T = pose_from_xyz_rpy([0.01, -0.01, 0.2], np.radians([15.0, -10.0, 40.0]))
    img = render_target(camera, T, sc.target, options=RenderOptions(noise_sigma=3.0), rng=rng)
    det, est = pose_from_image(img, camera, sc.target)
    assert set(det.circles) == set(sc.target.colors)
    trans, rot = pose_error(est.T_cam_obj, T)
    assert trans < 0.002
    assert math.degrees(rot) < 1.0
    assert est.reprojection_error_px < 0.3


def test_perspective_bias_correction_on_a_close_tilted_view() -> None:
    from vservo.scenario import load_scenario
    from vservo.vision.pose import pose_from_image
    from vservo.vision.render import render_target

    sc = load_scenario("thesis-pose1")
    camera = Camera(cx=319.5, cy=239.5)
    T = pose_from_xyz_rpy([0.0, 0.0, 0.15], np.radians([35.0, 0.0, 20.0]))
    img = render_target(camera, T, sc.target)
    _, raw = pose_from_image(img, camera, sc.target, correct_bias=False)
    _, fixed = pose_from_image(img, camera, sc.target)
    raw_t, raw_r = pose_error(raw.T_cam_obj, T)
    fix_t, fix_r = pose_error(fixed.T_cam_obj, T)
    assert fix_t < 0.2 * raw_t and fix_r < 0.2 * raw_r
    assert fix_t < 2e-4 and math.degrees(fix_r) < 0.05
