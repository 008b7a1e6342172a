"""Camera: projection against OpenCV, undistortion, interaction matrix by finite differences."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vservo.camera import (
    Camera,
    interaction_matrix,
    interaction_matrix_px,
    normalize_pixels,
    project,
    project_points,
)
from vservo.errors import InputError
from vservo.geometry import invert, make_transform, rpy_to_R, se3_exp

DIST = np.array([-0.28, 0.11, 1.2e-3, -8e-4, -0.02])


def cam(dist=DIST) -> Camera:
    return Camera(640, 480, 812.5, 806.0, 318.2, 243.9, np.asarray(dist, dtype=float))


def random_points_in_view(rng, n=50):
    xy = rng.uniform(-0.35, 0.35, size=(n, 2))
    Z = rng.uniform(0.2, 2.0, size=n)
    return np.column_stack([xy * Z[:, None], Z])


@pytest.mark.parametrize("dist", [np.zeros(5), DIST])
def test_projection_matches_cv2_projectPoints(rng, dist):
    c = cam(dist)
    P_obj = random_points_in_view(rng)
    T_cam_obj = make_transform(rpy_to_R([0.02, -0.03, 0.1]), [0.01, -0.02, 0.05])
    uv, _, _ = project_points(c, T_cam_obj, P_obj)
    rvec, _ = cv2.Rodrigues(T_cam_obj[:3, :3])
    ref, _ = cv2.projectPoints(P_obj, rvec, T_cam_obj[:3, 3], c.K, c.distortion)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-7)


def test_normalize_matches_cv2_undistortPoints(rng):
    c = cam()
    P = random_points_in_view(rng)
    uv, _ = project(c, P)
    xy = normalize_pixels(c, uv)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), c.K, c.distortion).reshape(-1, 2)
    np.testing.assert_allclose(xy, ref, atol=1e-6)
    # and against the truth (our inversion iterates to convergence)
    np.testing.assert_allclose(xy, P[:, :2] / P[:, 2:], atol=1e-9)


def test_visibility_flags():
    c = cam(np.zeros(5))
    P = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1e-12]])
    uv, visible = project(c, P)
    assert visible.tolist() == [True, False, False, False]
    assert np.isnan(uv[1]).all()


def _seen_after(P_cam: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Static points (camera frame) seen after the camera moved by twist xi for 1 s."""
    T = invert(se3_exp(xi))
    return P_cam @ T[:3, :3].T + T[:3, 3]


def test_interaction_matrix_normalized_finite_differences(rng):
    P = random_points_in_view(rng, 6)
    xy = P[:, :2] / P[:, 2:]
    L = interaction_matrix(xy, P[:, 2])
    h = 1e-6
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        Pp, Pm = _seen_after(P, xi), _seen_after(P, -xi)
        d = (Pp[:, :2] / Pp[:, 2:] - Pm[:, :2] / Pm[:, 2:]).reshape(-1) / (2 * h)
        np.testing.assert_allclose(L[:, k], d, atol=1e-6)


def test_interaction_matrix_pixels_finite_differences(rng):
    c = cam(np.zeros(5))
    P = random_points_in_view(rng, 4)
    uv, _ = project(c, P)
    L = interaction_matrix_px(c, uv, P[:, 2])
    h = 1e-6
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        up, _ = project(c, _seen_after(P, xi))
        um, _ = project(c, _seen_after(P, -xi))
        np.testing.assert_allclose(L[:, k], (up - um).reshape(-1) / (2 * h), rtol=1e-5, atol=1e-3)


def test_camera_rejects_bad_distortion():
    with pytest.raises(InputError, match="distortion: expected 5 values"):
        Camera(distortion=np.zeros(4))
