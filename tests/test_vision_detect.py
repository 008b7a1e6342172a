"""Tests of the renderer and the coloured-circle detector on rendered images.

Ground truth is computed independently of the renderer's pixels: the centre of the conic fitted
to many projected circle-boundary points (``cv2.projectPoints``), which for a pinhole camera is
the centre of the projected ellipse.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vservo.camera import Camera, project_points
from vservo.errors import DetectionError
from vservo.geometry import pose_from_xyz_rpy, rotx
from vservo.scenario import Target, load_scenario
from vservo.vision.detect import DetectOptions, detect_circles
from vservo.vision.render import RenderOptions, projected_ellipse_centres, render_target

TARGET = load_scenario("thesis-pose1").target
COLORS = TARGET.colors
DISTORTED = Camera(cx=319.5, cy=239.5, distortion=np.array([-0.3, 0.12, 0.001, -0.001, 0.0]))
PINHOLE = Camera(cx=319.5, cy=239.5)

#: Centre error goals (px): noise-free renders, and with noise / blur / brightness change.
CLEAN_TOL_PX = 0.1
NOISY_TOL_PX = 0.3


def _fit_conic_centre(uv: np.ndarray) -> np.ndarray:
    m = uv.mean(axis=0)
    x, y = (uv - m).T
    D = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    a, b, c, d, e, _ = np.linalg.svd(D)[2][-1]
    return np.linalg.solve([[2 * a, b], [b, 2 * c]], [-d, -e]) + m


def true_centres(camera: Camera, T: np.ndarray, target: Target = TARGET) -> np.ndarray:
    """Conic centres of the projected circle boundaries, through cv2.projectPoints."""
    theta = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    out = []
    for p in target.points_m:
        ring = np.stack(
            [
                p[0] + target.circle_radius_m * np.cos(theta),
                p[1] + target.circle_radius_m * np.sin(theta),
                np.zeros_like(theta),
            ],
            axis=1,
        )
        uv, _ = cv2.projectPoints(ring, rvec, T[:3, 3], camera.K, camera.distortion)
        out.append(_fit_conic_centre(uv.reshape(-1, 2)))
    return np.array(out)


def random_view(rng: np.random.Generator, camera: Camera, *, z_range=(0.12, 0.45)) -> np.ndarray:
    """A random pose of the target with every circle fully inside the image (10 px margin)."""
    theta = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    while True:
        rpy = np.radians([rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-180, 180)])
        z = rng.uniform(*z_range)
        u, v = rng.uniform(200, 440), rng.uniform(150, 330)
        t = z * np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
        T = pose_from_xyz_rpy(t, rpy)
        ok = True
        for p in TARGET.points_m:
            ring = np.stack(
                [p[0] + 0.009 * np.cos(theta), p[1] + 0.009 * np.sin(theta), 0 * theta], axis=1
            )
            uv, vis, _ = project_points(camera, T, ring)
            inside = (uv >= 10).all() and (uv[:, 0] < camera.width_px - 10).all()
            ok &= bool(vis.all() and inside and (uv[:, 1] < camera.height_px - 10).all())
        if ok:
            return T


def test_renderer_geometry_matches_cv2_projectpoints() -> None:
    """The renderer's analytic centres and our projection agree with OpenCV's."""
    rng = np.random.default_rng(10)
    for camera in (PINHOLE, DISTORTED):
        for _ in range(5):
            T = random_view(rng, camera)
            ours = projected_ellipse_centres(camera, T, TARGET)
            assert np.max(np.abs(ours - true_centres(camera, T))) < 1e-3
            rvec, _ = cv2.Rodrigues(T[:3, :3])
            cv_uv, _ = cv2.projectPoints(
                TARGET.points_m, rvec, T[:3, 3], camera.K, camera.distortion
            )
            uv, _, _ = project_points(camera, T, TARGET.points_m)
            assert np.max(np.abs(uv - cv_uv.reshape(-1, 2))) < 1e-9


def test_rendered_region_centroid_is_the_ellipse_centre() -> None:
    """The anti-aliased coverage of a circle has its centroid at the true centre."""
    rng = np.random.default_rng(11)
    plate = np.array([200.0, 200.0, 200.0])
    for camera in (PINHOLE, DISTORTED):
        T = random_view(rng, camera)
        img = render_target(camera, T, TARGET).astype(float)
        ref = true_centres(camera, T)
        v, u = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
        gaps = np.linalg.norm(ref[:, None] - ref[None], axis=2) + 1e9 * np.eye(len(ref))
        for i, color in enumerate(COLORS):
            col = np.array(RenderOptions().circle_bgr[color], dtype=float)
            f = np.clip((img - plate) @ (col - plate) / ((col - plate) @ (col - plate)), 0, 1)
            f *= np.hypot(u - ref[i, 0], v - ref[i, 1]) < 0.5 * gaps[i].min()
            centroid = np.array([(f * u).sum(), (f * v).sum()]) / f.sum()
            assert np.linalg.norm(centroid - ref[i]) < 0.02


def test_render_is_seeded_and_shaped() -> None:
    T = pose_from_xyz_rpy([0, 0, 0.2], [0.1, 0, 0])
    opts = RenderOptions(noise_sigma=4.0)
    a = render_target(PINHOLE, T, TARGET, options=opts, rng=np.random.default_rng(5))
    b = render_target(PINHOLE, T, TARGET, options=opts, rng=np.random.default_rng(5))
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)


SETTINGS = [
    pytest.param(RenderOptions(), CLEAN_TOL_PX, id="clean"),
    pytest.param(RenderOptions(noise_sigma=4.0), NOISY_TOL_PX, id="noise4"),
    pytest.param(RenderOptions(noise_sigma=3.0, blur_sigma_px=1.2), NOISY_TOL_PX, id="blur"),
    pytest.param(
        RenderOptions(noise_sigma=3.0, brightness_gain=0.6, brightness_offset=-10),
        NOISY_TOL_PX,
        id="dark",
    ),
    pytest.param(
        RenderOptions(noise_sigma=2.0, brightness_gain=1.15, brightness_offset=15),
        NOISY_TOL_PX,
        id="bright",
    ),
]


@pytest.mark.parametrize("camera", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
@pytest.mark.parametrize(("options", "tol_px"), SETTINGS)
def test_detection_accuracy_at_random_poses(
    camera: Camera, options: RenderOptions, tol_px: float
) -> None:
    rng = np.random.default_rng(20)
    for _ in range(4):
        T = random_view(rng, camera)
        img = render_target(camera, T, TARGET, options=options, rng=rng)
        det = detect_circles(img, COLORS)
        err = np.linalg.norm(det.uv(COLORS) - true_centres(camera, T), axis=1)
        assert err.max() < tol_px, f"centre errors {err} px"


def test_hough_method_finds_moderate_views() -> None:
    rng = np.random.default_rng(21)
    opts = DetectOptions(method="hough")
    for _ in range(5):
        T = pose_from_xyz_rpy(
            [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(0.15, 0.3)],
            np.radians([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-180, 180)]),
        )
        img = render_target(PINHOLE, T, TARGET, options=RenderOptions(noise_sigma=3.0), rng=rng)
        det = detect_circles(img, COLORS, options=opts)
        err = np.linalg.norm(det.uv(COLORS) - true_centres(PINHOLE, T), axis=1)
        assert err.max() < NOISY_TOL_PX


def test_radius_reported() -> None:
    T = pose_from_xyz_rpy([0, 0, 0.2], [0, 0, 0])
    det = detect_circles(render_target(PINHOLE, T, TARGET), COLORS)
    for c in det.circles.values():
        assert c.radius_px == pytest.approx(800 * 0.008 / 0.2, rel=0.01)


def test_covered_colour_is_named() -> None:
    T = pose_from_xyz_rpy([0, 0, 0.2], [0, 0, 0])
    img = render_target(PINHOLE, T, TARGET, options=RenderOptions(hidden_colors=("yellow",)))
    with pytest.raises(DetectionError, match=r"yellow circle not found \(found: red, green, blue"):
        detect_circles(img, COLORS)


def test_partly_occluded_colour_is_rejected() -> None:
    T = pose_from_xyz_rpy([0, 0, 0.2], [0, 0, 0])
    img = render_target(PINHOLE, T, TARGET)
    uv, _, _ = project_points(PINHOLE, T, TARGET.points_m)
    u, v = uv[2].astype(int)  # blue
    img[v - 40 : v + 40, u : u + 40] = 200  # plate grey over its right half
    with pytest.raises(DetectionError, match="blue circle .* not an ellipse"):
        detect_circles(img, COLORS)


def test_circle_out_of_the_image_is_named() -> None:
    T = pose_from_xyz_rpy([0.075, 0, 0.2], [0, 0, 0])  # the right column leaves the image
    img = render_target(PINHOLE, T, TARGET)
    with pytest.raises(DetectionError, match="(green|blue)"):
        detect_circles(img, COLORS)


def test_circle_cut_by_the_border() -> None:
    T = pose_from_xyz_rpy([0.06, 0, 0.2], [0, 0, 0])  # green and blue straddle the right edge
    img = render_target(PINHOLE, T, TARGET)
    with pytest.raises(DetectionError, match="cut by the image border"):
        detect_circles(img, COLORS)


def test_two_candidates_of_one_colour_is_ambiguous() -> None:
    T = pose_from_xyz_rpy([0, 0, 0.3], [0, 0, 0])
    img = render_target(PINHOLE, T, TARGET)
    cv2.circle(img, (60, 60), 15, (40, 40, 210), -1)  # a second red disc
    with pytest.raises(DetectionError, match="red circle is ambiguous: 2 candidates"):
        detect_circles(img, COLORS)


def test_rotated_target_identifies_colours() -> None:
    """Identification is by colour, not position: rolled 180 deg, each colour moves."""
    T0 = pose_from_xyz_rpy([0, 0, 0.25], [0, 0, 0])
    T1 = T0.copy()
    T1[:3, :3] = T0[:3, :3] @ rotx(np.pi)[:3, :3] if rotx(np.pi).shape == (4, 4) else rotx(np.pi)
    T1[:3, 3] = T0[:3, 3]
    for T in (T0, T1):
        det = detect_circles(render_target(PINHOLE, T, TARGET), COLORS)
        assert np.max(np.abs(det.uv(COLORS) - true_centres(PINHOLE, T))) < CLEAN_TOL_PX


def test_clutter_of_the_same_colour_that_is_not_an_ellipse_is_ignored() -> None:
    """A red L-shaped object beside the plate: the shape check leaves the red circle alone."""
    T = pose_from_xyz_rpy([0, 0, 0.3], [0, 0, 0])
    img = render_target(PINHOLE, T, TARGET)
    cv2.rectangle(img, (40, 40), (110, 55), (40, 40, 210), -1)
    cv2.rectangle(img, (40, 40), (55, 120), (40, 40, 210), -1)
    det = detect_circles(img, COLORS)
    assert np.max(np.abs(det.uv(COLORS) - true_centres(PINHOLE, T))) < CLEAN_TOL_PX
