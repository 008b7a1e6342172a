"""Camera calibration (Zhang) on rendered checkerboards, and hand-eye calibration (AX = XB)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vservo.camera import Camera, project_points
from vservo.errors import CalibrationError, UnreachableError
from vservo.geometry import (
    invert,
    pose_from_xyz_rpy,
    rotx,
    roty,
    rotz,
    thetau_to_R,
    xyz_rpy_from_pose,
)
from vservo.robots import load_robot
from vservo.vision.calibrate import (
    calibrate_camera,
    camera_toml,
    distortion_field,
    find_board_corners,
    load_camera,
)
from vservo.vision.handeye import (
    METHODS,
    calibrate_handeye,
    calibrate_handeye_all,
    check_motions,
    load_handeye_data,
)
from vservo.vision.render import checkerboard_points, render_checkerboard

TRUE_CAMERA = Camera(
    fx=810.0, fy=805.0, cx=323.0, cy=236.0, distortion=np.array([-0.22, 0.08, 0.0012, -0.0008, 0.0])
)
PATTERN = (9, 6)
SQUARE_M = 0.025

#: Tolerances per quantity.
INTRINSICS_REL = 0.01
RMS_PX = 0.5
HANDEYE_ROT_DEG = 0.5
HANDEYE_TRANS_MM = 2.0


def board_views(rng: np.random.Generator, n: int, camera: Camera = TRUE_CAMERA) -> list[np.ndarray]:
    """N poses T_cam_board with the whole board inside the image (30 px margin)."""
    P = checkerboard_points(PATTERN, SQUARE_M)
    centre = P.mean(axis=0)
    out: list[np.ndarray] = []
    while len(out) < n:
        R = (
            rotz(rng.uniform(-0.5, 0.5))
            @ rotx(rng.uniform(-0.6, 0.6))
            @ roty(rng.uniform(-0.6, 0.6))
        )
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.35, 0.55)])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = t - R @ centre
        uv, vis, _ = project_points(camera, T, P)
        if vis.all() and (uv >= 30).all() and (uv[:, 0] <= 610).all() and (uv[:, 1] <= 450).all():
            out.append(T)
    return out


@pytest.fixture(scope="module")
def views() -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(0)
    poses = board_views(rng, 12)
    images = [
        render_checkerboard(
            TRUE_CAMERA, T, PATTERN, SQUARE_M, noise_sigma=2.0, blur_sigma_px=0.5, rng=rng
        )
        for T in poses
    ]
    return poses, images


def test_board_renderer_corners_match_projection(views) -> None:
    poses, images = views
    P = checkerboard_points(PATTERN, SQUARE_M)
    for T, img in zip(poses[:3], images[:3], strict=True):
        found = find_board_corners(img, PATTERN, detector="classic")
        assert found is not None
        uv, _, _ = project_points(TRUE_CAMERA, T, P)
        assert np.max(np.linalg.norm(found - uv, axis=1)) < 0.2  # ordered as the board frame


def test_sb_detector_agrees(views) -> None:
    poses, images = views
    sb = find_board_corners(images[0], PATTERN, detector="sb")
    uv, _, _ = project_points(TRUE_CAMERA, poses[0], checkerboard_points(PATTERN, SQUARE_M))
    assert sb is not None
    assert np.max(np.linalg.norm(sb - uv, axis=1)) < 0.3


def test_calibration_recovers_intrinsics(views) -> None:
    poses, images = views
    blank = np.full_like(images[0], 128)
    named = {f"img{i:02d}.png": im for i, im in enumerate(images)} | {"blank.png": blank}
    res = calibrate_camera(named, PATTERN, SQUARE_M, detector="classic")
    cam = res.camera
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(cam, name) == pytest.approx(getattr(TRUE_CAMERA, name), rel=INTRINSICS_REL)
    assert res.rms_px < RMS_PX
    assert set(res.per_view_rms_px) == {f"img{i:02d}.png" for i in range(12)}
    assert max(res.per_view_rms_px.values()) < RMS_PX
    assert res.rejected == [("blank.png", "no 9x6 board found")]
    # The distortion model itself: the displacement field agrees with the true one.
    _, _, du, dv = distortion_field(cam, step_px=80)
    _, _, du0, dv0 = distortion_field(TRUE_CAMERA, step_px=80)
    inner = np.hypot(du0, dv0) < 20  # where the boards were seen
    assert np.max(np.hypot(du - du0, dv - dv0)[inner]) < 1.0
    # Board poses are the true ones.
    for i, T in enumerate(poses):
        assert np.linalg.norm(res.T_cam_board[f"img{i:02d}.png"][:3, 3] - T[:3, 3]) < 0.003


def test_calibration_too_few_views_names_them(views) -> None:
    _, images = views
    blank = np.full_like(images[0], 128)
    with pytest.raises(
        CalibrationError, match=r"at least 4 views .* got 2 .*b1: no 9x6 board found"
    ):
        calibrate_camera(
            {"a": images[0], "b": images[1], "b1": blank}, PATTERN, SQUARE_M, detector="classic"
        )


def test_camera_toml_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "camera.toml"
    path.write_text(camera_toml(TRUE_CAMERA, comment="test"))
    cam = load_camera(path)
    assert cam.fx == pytest.approx(TRUE_CAMERA.fx) and cam.cy == pytest.approx(TRUE_CAMERA.cy)
    assert np.allclose(cam.distortion, TRUE_CAMERA.distortion)


# --------------------------------------------------------------------------- hand-eye
X_TRUE = pose_from_xyz_rpy([0.01, -0.02, 0.03], np.radians([2.0, -3.0, 90.0]))
T_BASE_BOARD = pose_from_xyz_rpy([0.0, 0.4, 0.0], np.radians([0.0, 0.0, 10.0]))


def stations(rng: np.random.Generator, n: int, *, rot_deg: float = 30.0, noise: bool = True):
    """Flange poses around a view of the board, and the (noisy) board poses they give."""
    T0 = T_BASE_BOARD @ invert(pose_from_xyz_rpy([0, 0, 0.4], [math.pi, 0, 0])) @ invert(X_TRUE)
    flange, board = [], []
    for _ in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        dT = np.eye(4)
        dT[:3, :3] = thetau_to_R(axis * math.radians(rng.uniform(0.3, 1.0) * rot_deg))
        dT[:3, 3] = rng.uniform(-0.08, 0.08, 3)
        Tf = T0 @ dT
        Tc = invert(X_TRUE) @ invert(Tf) @ T_BASE_BOARD
        if noise:  # PnP of a board at ~0.4 m: 0.1 deg, 0.5 mm; robot repeatability 0.3 mm
            Tc = Tc @ _perturb(rng, 0.1, 0.0005)
            Tf = Tf @ _perturb(rng, 0.02, 0.0003)
        flange.append(Tf)
        board.append(Tc)
    return flange, board


def _perturb(rng: np.random.Generator, rot_deg: float, trans_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = thetau_to_R(rng.normal(0, math.radians(rot_deg), 3))
    T[:3, 3] = rng.normal(0, trans_m, 3)
    return T


def _errors(T: np.ndarray) -> tuple[float, float]:
    E = invert(X_TRUE) @ T
    angle = math.degrees(math.acos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return angle, 1000 * float(np.linalg.norm(T[:3, 3] - X_TRUE[:3, 3]))


@pytest.mark.parametrize("method", list(METHODS))
def test_handeye_each_method_with_noise(method: str) -> None:
    flange, board = stations(np.random.default_rng(1), 12)
    res = calibrate_handeye(flange, board, method=method)
    rot, trans = _errors(res.T_flange_cam)
    assert rot < HANDEYE_ROT_DEG
    assert trans < HANDEYE_TRANS_MM
    assert res.n_stations == 12
    assert 0 < res.rotation_rms_deg < 1.0 and 0 < res.translation_rms_mm < 5.0


def test_handeye_exact_data_is_exact() -> None:
    flange, board = stations(np.random.default_rng(2), 6, noise=False)
    for name, res in calibrate_handeye_all(flange, board).items():
        rot, trans = _errors(res.T_flange_cam)
        assert rot < 1e-5 and trans < 1e-4, name
        assert res.rotation_max_deg < 1e-5


def test_handeye_too_few_stations() -> None:
    flange, board = stations(np.random.default_rng(3), 2)
    with pytest.raises(CalibrationError, match="at least 3 stations"):
        calibrate_handeye(flange, board)


def test_handeye_parallel_axes() -> None:
    """Only the wrist roll moves: every relative rotation is about the same axis."""
    rng = np.random.default_rng(4)
    T0 = T_BASE_BOARD @ invert(pose_from_xyz_rpy([0, 0, 0.4], [math.pi, 0, 0])) @ invert(X_TRUE)
    flange, board = [], []
    for k in range(6):
        Tf = T0 @ pose_from_xyz_rpy(rng.uniform(-0.05, 0.05, 3), [0, 0, math.radians(20 * k)])
        flange.append(Tf)
        board.append(invert(X_TRUE) @ invert(Tf) @ T_BASE_BOARD)
    with pytest.raises(CalibrationError, match="parallel"):
        check_motions(flange, board)


def test_handeye_too_little_rotation() -> None:
    flange, board = stations(np.random.default_rng(5), 8, rot_deg=3.0)
    with pytest.raises(CalibrationError, match="rotates at most"):
        calibrate_handeye(flange, board, method="park")


def test_handeye_data_file_with_joints_and_images(tmp_path: Path) -> None:
    """A data file with RV-M1 joint angles and checkerboard images (camera file needed)."""
    arm = load_robot("rv-m1")
    rng = np.random.default_rng(6)
    camera = TRUE_CAMERA
    (tmp_path / "camera.toml").write_text(camera_toml(camera))
    X = pose_from_xyz_rpy([0.005, -0.01, 0.03], np.radians([0.0, 0.0, 90.0]))
    pattern, square_m = (9, 6), 0.018
    P = checkerboard_points(pattern, square_m)
    q0 = np.radians([0.0, 20.0, -70.0, -40.0, 0.0])
    # The board lies on the table printed side up: its z axis points down, into the table.
    T_base_board = pose_from_xyz_rpy([0.0, 0.3, 0.0], [np.pi, 0.0, 0.0])
    T_base_board[:3, 3] -= T_base_board[:3, :3] @ P.mean(axis=0)
    centre = T_base_board[:3, :3] @ P.mean(axis=0) + T_base_board[:3, 3]
    lines = ['robot = "rv-m1"', 'camera = "camera.toml"', "pattern = [9, 6]", "square_mm = 18.0"]
    truth = []
    n = 0
    while n < 8:  # look at the board from around it; IK projects onto what the arm reaches
        el, az, roll = (
            rng.uniform(0.95, 1.57),
            rng.uniform(-np.pi, np.pi),
            rng.uniform(-np.pi, np.pi),
        )
        eye = centre + 0.33 * np.array(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
        )
        z = (centre - eye) / np.linalg.norm(centre - eye)
        x = np.cross([np.cos(roll), np.sin(roll), 0.0], z)
        x /= np.linalg.norm(x)
        T_look = np.eye(4)
        T_look[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T_look[:3, 3] = eye
        try:
            q = arm.ik(T_look @ invert(X), q_near=q0).q
        except UnreachableError:
            continue
        q_deg = np.round(np.degrees(q), 3)
        Tc = invert(X) @ invert(arm.fk(np.radians(q_deg))) @ T_base_board
        uv, vis, _ = project_points(camera, Tc, P)
        if not (
            vis.all() and (uv >= 20).all() and (uv[:, 0] < 620).all() and (uv[:, 1] < 460).all()
        ):
            continue
        img = render_checkerboard(camera, Tc, pattern, square_m, noise_sigma=1.0, rng=rng)
        cv2.imwrite(str(tmp_path / f"st{n}.png"), img)
        lines += ["[[station]]", f"q_deg = {q_deg.tolist()}", f'image = "st{n}.png"']
        truth.append(Tc)
        n += 1
    # One more station given by poses instead.
    q_extra = np.radians(q0)
    xyz, rpy = xyz_rpy_from_pose(arm.fk(q_extra))
    xyz_c, rpy_c = xyz_rpy_from_pose(invert(X) @ invert(arm.fk(q_extra)) @ T_base_board)
    lines += [
        "[[station]]",
        f"base_to_flange = {{ xyz_m = {xyz.tolist()}, rpy_deg = {np.degrees(rpy).tolist()} }}",
        f"camera_to_board = {{ xyz_m = {xyz_c.tolist()}, rpy_deg = {np.degrees(rpy_c).tolist()} }}",
    ]
    path = tmp_path / "handeye.toml"
    path.write_text("\n".join(lines) + "\n")
    data = load_handeye_data(path)
    assert len(data.T_cam_board) == 9
    for T_est, T in zip(data.T_cam_board, truth, strict=False):
        assert np.linalg.norm(T_est[:3, 3] - T[:3, 3]) < 0.002
    res = calibrate_handeye(data.T_base_flange, data.T_cam_board, method="tsai")
    E = invert(X) @ res.T_flange_cam
    assert math.degrees(math.acos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))) < HANDEYE_ROT_DEG
    assert 1000 * np.linalg.norm(E[:3, 3]) < HANDEYE_TRANS_MM


@pytest.mark.parametrize("turn_deg", [0, 90, 180, 270])
@pytest.mark.parametrize("detector", ["sb", "classic"])
def test_corner_order_is_the_board_frame_at_any_in_plane_turn(turn_deg: int, detector: str) -> None:
    """Corner 0 is always the board's origin, whichever way round OpenCV found the board."""
    P = checkerboard_points(PATTERN, SQUARE_M)
    R = rotz(math.radians(turn_deg + 7)) @ rotx(0.2)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([0.0, 0.0, 0.5]) - R @ P.mean(axis=0)
    img = render_checkerboard(TRUE_CAMERA, T, PATTERN, SQUARE_M)
    found = find_board_corners(img, PATTERN, detector=detector)
    assert found is not None
    uv, _, _ = project_points(TRUE_CAMERA, T, P)
    assert np.max(np.linalg.norm(found - uv, axis=1)) < 0.3
