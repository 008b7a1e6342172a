"""SE(3), theta-u, RPY and twist transforms: round trips, closed forms, finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vservo.errors import InputError
from vservo.geometry import (
    R_to_rpy,
    R_to_thetau,
    check_transform,
    compose,
    invert,
    make_transform,
    pose_from_xyz_rpy,
    rotation_angle,
    rotation_between,
    rpy_to_R,
    se3_exp,
    se3_log,
    skew,
    thetau_to_R,
    twist_transform,
)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return make_transform(
        Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.normal(size=3)
    )


def test_rpy_matches_scipy_extrinsic_xyz(rng):
    # R = Rz(yaw) Ry(pitch) Rx(roll) is scipy's extrinsic "xyz" with angles (roll, pitch, yaw).
    for _ in range(50):
        rpy = rng.uniform([-math.pi, -math.pi / 2, -math.pi], [math.pi, math.pi / 2, math.pi])
        R = rpy_to_R(rpy)
        np.testing.assert_allclose(R, Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(R_to_rpy(R), rpy, atol=1e-9)


def test_rpy_gimbal_lock_round_trip():
    R = rpy_to_R([0.3, math.pi / 2, -0.2])
    np.testing.assert_allclose(rpy_to_R(R_to_rpy(R)), R, atol=1e-12)


def test_thetau_matches_scipy_rotvec(rng):
    for _ in range(100):
        rv = Rotation.random(random_state=rng.integers(1 << 30)).as_rotvec()
        np.testing.assert_allclose(
            thetau_to_R(rv), Rotation.from_rotvec(rv).as_matrix(), atol=1e-12
        )
        np.testing.assert_allclose(R_to_thetau(thetau_to_R(rv)), rv, atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, math.pi - 1e-3, math.pi - 1e-7, math.pi])
def test_thetau_near_zero_and_pi(angle):
    u = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    R = thetau_to_R(u * angle)
    tu = R_to_thetau(R)
    assert abs(np.linalg.norm(tu) - angle) < 1e-7
    np.testing.assert_allclose(thetau_to_R(tu), R, atol=1e-9)


def test_se3_exp_log_round_trip(rng):
    for _ in range(100):
        T = random_pose(rng)
        np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=1e-9)
    xi = np.array([0.1, -0.2, 0.3, 1e-12, 0.0, 0.0])
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-12)


def test_se3_exp_is_the_flow_of_a_constant_twist():
    # Integrate T' = T [xi]^ with many small Euler-exact steps: matches the closed form.
    xi = np.array([0.3, -0.1, 0.2, 0.4, 0.5, -0.6])
    T = np.eye(4)
    n = 20000
    hat = np.zeros((4, 4))
    hat[:3, :3] = skew(xi[3:])
    hat[:3, 3] = xi[:3]
    for _ in range(n):
        T = T @ (np.eye(4) + hat / n + hat @ hat / (2 * n * n))
    np.testing.assert_allclose(T, se3_exp(xi), atol=1e-6)


def test_invert_and_compose(rng):
    T = random_pose(rng)
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert(T), np.linalg.inv(T), atol=1e-12)
    T2 = random_pose(rng)
    np.testing.assert_allclose(compose(T, T2, invert(T2)), T, atol=1e-12)
    np.testing.assert_allclose(compose(T, T2), T @ T2, atol=1e-12)


def test_twist_transform_against_finite_motion(rng):
    # Frame b rigidly attached to frame a: moving a with twist xi_a (in a) moves b with
    # xi_b = bVa xi_a (in b). Check with a small finite displacement.
    T_a_b = random_pose(rng)
    xi_a = rng.normal(size=6)
    h = 1e-7
    T_w_a1 = se3_exp(h * xi_a)  # a at time h, world = a at time 0
    T_w_b0 = T_a_b
    T_w_b1 = T_w_a1 @ T_a_b
    xi_b_fd = se3_log(invert(T_w_b0) @ T_w_b1) / h
    np.testing.assert_allclose(twist_transform(invert(T_a_b)) @ xi_a, xi_b_fd, atol=1e-5)


def test_rotation_between_is_smallest(rng):
    for _ in range(20):
        a, b = rng.normal(size=(2, 3))
        a /= np.linalg.norm(a)
        b /= np.linalg.norm(b)
        R = rotation_between(a, b)
        np.testing.assert_allclose(R @ a, b, atol=1e-12)
        assert abs(rotation_angle(R) - math.acos(np.clip(a @ b, -1, 1))) < 1e-9
    R = rotation_between(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, -1.0], atol=1e-12)


def test_pose_from_xyz_rpy():
    T = pose_from_xyz_rpy([1, 2, 3], [0, 0, math.pi / 2])
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)


def test_check_transform_names_the_argument():
    with pytest.raises(InputError, match="T_base_flange: expected a \\(4, 4\\)"):
        check_transform(np.eye(3), "T_base_flange")
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match="T_x rotation: not a rotation matrix"):
        check_transform(bad, "T_x")
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(InputError, match="last row"):
        check_transform(bad, "T")
