"""The inner loop's fast paths agree with the generic functions they replace."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from vservo.camera import Camera, interaction_matrix, project_points
from vservo.control.ibvs import point_interaction
from vservo.geometry import invert, pose_from_xyz_rpy, se3_exp
from vservo.linalg import solve_task
from vservo.scenario import load_scenario, parse_scenario
from vservo.sim import build_world
from vservo.sim.executor import exp_step
from vservo.sim.measure import measure_ideal

FREE = """
name = "free"
[robot]
model = "free-camera"
camera_start = { xyz_m = [0.0, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }
camera_goal = { xyz_m = [0.0, 0.0, 0.5], rpy_deg = [0.0, 0.0, 0.0] }
[camera]
[target]
base_to_object = { xyz_m = [0.0, 0.0, 1.0], rpy_deg = [0.0, 0.0, 0.0] }
points_m = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]
"""


def test_exp_step_equals_se3_exp(rng: np.random.Generator) -> None:
    T = pose_from_xyz_rpy([0.1, -0.2, 0.3], [0.3, -0.2, 1.0])
    for scale in (1e-12, 1e-6, 0.1, 1.0, 3.0):
        xi = rng.normal(size=6) * scale
        np.testing.assert_allclose(exp_step(T, xi), T @ se3_exp(xi), atol=1e-12)
    np.testing.assert_allclose(exp_step(T, np.zeros(6)), T, atol=0)


def test_point_interaction_equals_camera_interaction_matrix(rng: np.random.Generator) -> None:
    xy = rng.uniform(-0.5, 0.5, (5, 2))
    Z = rng.uniform(0.2, 3.0, 5)
    np.testing.assert_allclose(point_interaction(xy, Z), interaction_matrix(xy, Z), rtol=1e-15)


def test_solve_task_equals_pseudo_inverse(rng: np.random.Generator) -> None:
    for shape in ((8, 6), (8, 5), (6, 6), (6, 5), (2, 5)):
        J = rng.normal(size=shape)
        e = rng.normal(size=shape[0])
        x, ratio = solve_task(J, e, 0.0, 1e-9)
        np.testing.assert_allclose(x, np.linalg.pinv(J) @ e, atol=1e-10)
        s = np.linalg.svd(J, compute_uv=False)
        # A lower bound of sigma_min / sigma_max: the SVD's own ratio, or the bound the fast
        # path certified (10 DLS_RATIO) when it took the row.
        assert ratio <= s[-1] / s[0] * (1 + 1e-12)
        assert ratio == pytest.approx(s[-1] / s[0], rel=1e-9) or ratio == pytest.approx(1e-4)
    J = rng.normal(size=(8, 6))
    J[:, 5] = J[:, 4]  # rank 5
    x, ratio = solve_task(J, rng.normal(size=8), 0.0, 1e-9)
    assert np.isnan(x).all() and ratio < 1e-9
    mu = 0.1
    e = rng.normal(size=8)
    x, _ = solve_task(J, e, mu, 1e-9)
    np.testing.assert_allclose(x, np.linalg.solve(J.T @ J + mu**2 * np.eye(6), J.T @ e), atol=1e-12)


def test_measure_ideal_equals_project_points(rng: np.random.Generator) -> None:
    for world in (
        build_world(load_scenario("thesis-pose1")),
        build_world(parse_scenario(FREE, source="free")),
    ):
        for k in range(20):
            T = world.T_base_cam_start @ pose_from_xyz_rpy(
                rng.normal(size=3) * 0.1 * k / 10, rng.normal(size=3) * 0.5 * k / 10
            )
            m = measure_ideal(world, T, rng)
            uv, vis, Z = project_points(
                world.camera, invert(T) @ world.T_base_object, world.points_obj_m
            )
            np.testing.assert_array_equal(m.visible, vis)
            np.testing.assert_allclose(m.Z_true_m, Z, atol=1e-12)
            ok = np.isfinite(uv)
            np.testing.assert_allclose(m.uv_true_px[ok], uv[ok], atol=1e-9)


def test_distorted_camera_takes_the_general_path() -> None:
    text = FREE.replace("[camera]", "[camera]\ndistortion = [-0.2, 0.05, 0.001, -0.001, 0.0]")
    world = build_world(parse_scenario(text, source="dist"))
    cam = Camera(cx=319.5, cy=239.5, distortion=np.array([-0.2, 0.05, 0.001, -0.001, 0.0]))
    assert world.camera.cx == cam.cx and np.array_equal(world.camera.distortion, cam.distortion)
    T = world.T_base_cam_start
    m = measure_ideal(world, T, np.random.default_rng(0))
    uv, _, _ = project_points(cam, invert(T) @ world.T_base_object, world.points_obj_m)
    np.testing.assert_allclose(m.uv_px, uv, atol=1e-9)


def test_the_fast_path_takes_only_rows_it_certifies(rng: np.random.Generator) -> None:
    """Rows well above 10 DLS_RATIO take the normal equations (r returned: the certified
    bound); rows near or below it go to the SVD (r measured), in the same batch."""
    from vservo.linalg import DLS_RATIO, solve_task_batch

    # sigma = (5, 3, 1, 0.5, 5 r): trace(J^T J) = 35.25 + 25 r^2, lambda_min = 25 r^2, so the
    # certificate lambda_min > 1e-8 trace holds for r above 1.19e-4 only.
    ratios = [0.3, 1e-3, 3e-4, 0.9e-4, 3e-5, 1e-7]
    tasks = [_task_with_ratio(rng, r) for r in ratios]
    J = np.array([t[0] for t in tasks])
    e = np.array([t[1] for t in tasks])
    x, r = solve_task_batch(J, e, 0.0, 1e-9)
    for k in range(3):  # certified: the normal equations, r = the bound
        assert r[k] == pytest.approx(10 * DLS_RATIO)
        np.testing.assert_allclose(x[k], np.linalg.pinv(J[k]) @ e[k], rtol=1e-7, atol=1e-12)
    for k in range(3, 6):  # the SVD: r measured (and x damped below DLS_RATIO)
        assert r[k] == pytest.approx(ratios[k], rel=1e-6)
    np.testing.assert_allclose(x[3], np.linalg.pinv(J[3]) @ e[3], rtol=1e-6)


def _task_with_ratio(
    rng: np.random.Generator, ratio: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """An (8, 5) J = U diag(s) V^T with sigma_min / sigma_max = ratio, and e = U 1."""
    U, _ = np.linalg.qr(rng.normal(size=(8, 5)))
    V, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    s = np.array([5.0, 3.0, 1.0, 0.5, 5.0 * ratio])
    return U @ np.diag(s) @ V.T, U @ np.ones(5), V, s


def test_near_singular_task_is_damped_not_blown_up(rng: np.random.Generator) -> None:
    """Between rank loss (rcond) and DLS_RATIO the solve is damped (bounded joint rates)."""
    from vservo.linalg import DLS_MAX

    J, e, V, s = _task_with_ratio(rng, 1e-7)  # inside the damped region
    x, ratio = solve_task(J, e, 0.0, 1e-9)
    assert ratio == pytest.approx(1e-7, rel=1e-6)
    # x is a Tikhonov solution (J^T J + mu^2 I) x = J^T e: one mu^2 explains every component
    # of x in the right singular basis (e has a unit component along each left vector).
    mu2 = s / (V.T @ x) - s * s
    np.testing.assert_allclose(mu2, mu2[0], rtol=1e-6)
    # ... and near rank loss the damping is the documented largest, DLS_MAX sigma_max.
    assert math.sqrt(mu2[0]) == pytest.approx(DLS_MAX * s[0], rel=1e-3)
    assert np.linalg.norm(x) <= np.linalg.norm(e) / (2.0 * math.sqrt(mu2[0])) + 1e-12
    assert np.linalg.norm(x) < 1e-3 * np.linalg.norm(np.linalg.pinv(J) @ e)


def test_the_damping_grows_from_zero_at_the_border_to_its_largest_at_rank_loss(
    rng: np.random.Generator,
) -> None:
    """Variable damping: the pseudo-inverse above DLS_RATIO; below, a damping that grows
    as the ratio falls, up to DLS_MAX sigma_max (docs of solve_task)."""
    from vservo.linalg import DLS_MAX, DLS_RATIO

    J, e, _, _ = _task_with_ratio(rng, 2.0 * DLS_RATIO)
    x, _ = solve_task(J, e, 0.0, 1e-12)
    np.testing.assert_allclose(x, np.linalg.lstsq(J, e, rcond=None)[0], rtol=1e-9)
    mus = []
    for factor in (0.999, 0.5, 1e-2):
        J, e, V, s = _task_with_ratio(rng, factor * DLS_RATIO)
        x, _ = solve_task(J, e, 0.0, 1e-12)
        mu2 = s / (V.T @ x) - s * s
        np.testing.assert_allclose(mu2, mu2[0], rtol=1e-5)  # a Tikhonov solution again
        mus.append(math.sqrt(mu2[0]))
    assert 0.0 < mus[0] < mus[1] < mus[2] <= DLS_MAX * 5.0


def test_the_solve_without_numpys_private_gufuncs_is_the_same(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where numpy does not expose its linalg gufuncs, the public functions row by row give
    the same solutions and the same rows certified (a singular row included)."""
    from vservo import linalg

    J = rng.normal(size=(5, 8, 6))
    J[2, :, 5] = J[2, :, 4]  # rank 5: not certified, the SVD says singular
    e = rng.normal(size=(5, 8))
    x0, r0 = linalg.solve_task_batch(J, e, 0.0, 1e-9)
    monkeypatch.setattr(linalg, "_gufunc_cholesky", None)
    monkeypatch.setattr(linalg, "_gufunc_solve1", None)
    x1, r1 = linalg.solve_task_batch(J, e, 0.0, 1e-9)
    np.testing.assert_allclose(x1, x0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(r1, r0, rtol=1e-9)
    assert np.isnan(x1[2]).all() and not np.isnan(np.delete(x1, 2, axis=0)).any()
