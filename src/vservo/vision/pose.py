"""Pose of a target from point correspondences (PnP; thesis Appendix F).

:func:`estimate_pose` returns the pose ``T_cam_obj`` of an object whose points ``P_obj``
(N, 3, metres, object frame) are seen at pixels ``uv`` (N, 2, distorted pixel coordinates as
the detector reports them); the camera's lens distortion is applied by OpenCV, so callers do
not undistort.

Planar targets (the thesis's plate) are solved with OpenCV's IPPE (Collins & Bartoli 2014,
"Infinitesimal Plane-Based Pose Estimation"), which returns the *two* poses a plane's
homography allows: the true one and the one mirrored about the line of sight. Both are refined
by Levenberg-Marquardt (``cv2.solvePnPRefineLM``) and ranked by RMS reprojection error. When
the target is small, far and nearly fronto-parallel, both explain the pixels equally well: the
estimate is then flagged :attr:`PoseEstimate.ambiguous`, and the other pose is returned in
:attr:`PoseEstimate.alternative`. Non-planar point sets are solved with SQPnP (Terzakis &
Lourakis 2020) and refined the same way; they have no alternative.

The ambiguity test (documented defaults in :data:`AMBIGUITY_RATIO`,
:data:`AMBIGUITY_NOISE_PX`, :data:`AMBIGUITY_MIN_ROTATION_DEG`)::

    ambiguous = alternative_error_px < AMBIGUITY_RATIO * max(reprojection_error_px, noise_px)
                and angle(R_best^T R_alternative) > AMBIGUITY_MIN_ROTATION_DEG

that is, the second solution's error is within a factor 2 of the best one (or of the pixel
noise level, so that exact data on a tiny target are also called ambiguous), and the two
poses actually differ (fronto-parallel views make the two IPPE solutions coincide, and two
equal poses are not an ambiguity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.camera import Camera
from vservo.errors import VisionError
from vservo.vision.detect import Detections, DetectOptions, detect_circles

Array = NDArray[np.float64]

#: The alternative pose is "close" when its RMS error is below this factor times the best one.
AMBIGUITY_RATIO = 2.0
#: Pixel noise level (px) below which errors count as equal (the floor of the ratio test).
AMBIGUITY_NOISE_PX = 0.25
#: Two solutions closer than this in rotation (deg) are the same pose, not an ambiguity.
AMBIGUITY_MIN_ROTATION_DEG = 1.0
#: Relative singular-value threshold for collinear (and, for the third, coplanar) points.
COLLINEAR_TOL = 1e-6
COPLANAR_TOL = 1e-9
#: Levenberg-Marquardt refinement: iteration limit and tolerance (on the error change).
REFINE_MAX_ITER = 50
REFINE_EPS = 1e-12


@dataclass(frozen=True)
class PoseEstimate:
    """A PnP pose estimate. Immutable.

    Attributes
    ----------
    T_cam_obj:
        (4, 4) pose of the object in the camera frame (m).
    reprojection_error_px:
        RMS reprojection error of ``T_cam_obj`` over the points (px).
    ambiguous:
        True when a second, different pose explains the pixels nearly as well (see the
        module docstring); PBVS and look-then-move should not trust the rotation then.
    alternative:
        (4, 4) the second pose (the other IPPE solution, refined) or None (non-planar
        targets, or when OpenCV returned one solution).
    alternative_error_px:
        RMS reprojection error of ``alternative`` (px); ``inf`` when there is none.
    planar:
        True when the object points are coplanar (IPPE was used).
    """

    T_cam_obj: Array
    reprojection_error_px: float
    ambiguous: bool
    alternative: Array | None
    alternative_error_px: float
    planar: bool = True


def _check_inputs(uv_px: ArrayLike, points_obj_m: ArrayLike) -> tuple[Array, Array]:
    uv = np.asarray(uv_px, dtype=float)
    P = np.asarray(points_obj_m, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise VisionError(f"pose: pixels must be (N, 2) rows (u, v), got shape {uv.shape}")
    if P.ndim != 2 or P.shape[1] != 3:
        raise VisionError(f"pose: object points must be (N, 3) rows in m, got shape {P.shape}")
    if uv.shape[0] != P.shape[0]:
        raise VisionError(f"pose: {uv.shape[0]} pixels for {P.shape[0]} object points")
    if uv.shape[0] < 4:
        raise VisionError(f"pose: need at least 4 point correspondences, got {uv.shape[0]}")
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(P))):
        raise VisionError("pose: pixels and object points must be finite (a feature is missing?)")
    return uv, P


def _singular_values(X: Array) -> Array:
    return np.linalg.svd(X - X.mean(axis=0), compute_uv=False)


def _to_T(rvec: NDArray[np.float64], tvec: NDArray[np.float64]) -> Array:
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(tvec, dtype=float).reshape(3)
    return T


def _rms(camera: Camera, P: Array, uv: Array, rvec: Array, tvec: Array) -> float:
    proj, _ = cv2.projectPoints(P, rvec, tvec, camera.K, camera.distortion)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - uv) ** 2, axis=1))))


def estimate_pose(
    camera: Camera,
    uv_px: ArrayLike,
    points_obj_m: ArrayLike,
    *,
    refine: bool = True,
    ambiguity_ratio: float = AMBIGUITY_RATIO,
    noise_px: float = AMBIGUITY_NOISE_PX,
    min_rotation_deg: float = AMBIGUITY_MIN_ROTATION_DEG,
) -> PoseEstimate:
    """Estimate ``T_cam_obj`` from N >= 4 correspondences (thesis Appendix F).

    Parameters
    ----------
    camera:
        Intrinsics and distortion; the pixels are distorted (as detected).
    uv_px:
        (N, 2) pixel coordinates (u, v) of the points in the image (px).
    points_obj_m:
        (N, 3) the same points in the object frame (m), in the same order.
    refine:
        Refine each candidate with Levenberg-Marquardt (``cv2.solvePnPRefineLM``).
    ambiguity_ratio, noise_px, min_rotation_deg:
        The ambiguity test (module docstring): a second pose with RMS error below
        ``ambiguity_ratio * max(best_error, noise_px)`` that differs from the best by more
        than ``min_rotation_deg`` degrees makes the estimate ambiguous.

    Returns
    -------
    PoseEstimate
        The pose with the smallest RMS reprojection error, and the other IPPE solution.

    Raises
    ------
    VisionError
        Fewer than 4 points, shape mismatch, non-finite values, collinear object points,
        collinear (or coincident) pixels, or OpenCV finding no solution.

    Examples
    --------
    >>> import numpy as np
    >>> from vservo.camera import Camera, project_points
    >>> cam = Camera()
    >>> P = np.array([[-0.02, -0.02, 0], [0.02, -0.02, 0], [0.02, 0.02, 0], [-0.02, 0.02, 0]])
    >>> T = np.eye(4); T[:3, 3] = [0.01, 0.0, 0.3]
    >>> uv, _, _ = project_points(cam, T, P)
    >>> est = estimate_pose(cam, uv, P)
    >>> bool(np.allclose(est.T_cam_obj, T, atol=1e-6))
    True
    """
    uv, P = _check_inputs(uv_px, points_obj_m)
    s_obj = _singular_values(P)
    if s_obj[0] <= 0.0 or s_obj[1] < COLLINEAR_TOL * s_obj[0]:
        raise VisionError("pose: the object points are collinear (or coincident); pose undefined")
    s_img = _singular_values(uv)
    if s_img[0] <= 0.0 or s_img[1] < COLLINEAR_TOL * s_img[0]:
        raise VisionError(
            "pose: the image points are collinear (target seen edge-on?) or coincident"
        )
    planar = bool(s_obj[2] < COPLANAR_TOL * s_obj[0] + 1e-15)
    flag = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
    K = camera.K
    dist = camera.distortion.astype(float)
    obj = np.ascontiguousarray(P.reshape(-1, 1, 3))
    img = np.ascontiguousarray(uv.reshape(-1, 1, 2))
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=flag)
    except cv2.error as exc:
        raise VisionError(f"pose: OpenCV solvePnPGeneric failed: {exc}") from None
    if n < 1:
        raise VisionError("pose: PnP found no solution")
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, REFINE_MAX_ITER, REFINE_EPS)
    candidates: list[tuple[float, Array, float, Array]] = []  # refined, then raw IPPE
    for rvec, tvec in zip(rvecs[:n], tvecs[:n], strict=True):
        r0 = np.asarray(rvec, dtype=float).reshape(3, 1).copy()
        t0 = np.asarray(tvec, dtype=float).reshape(3, 1).copy()
        r, t = r0, t0
        if refine:
            r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r0.copy(), t0.copy(), criteria=criteria)
        T = _to_T(r, t)
        if not np.all(np.isfinite(T)):
            continue
        candidates.append(
            (_rms(camera, P, uv, r, t), T, _rms(camera, P, uv, r0, t0), _to_T(r0, t0))
        )
    if not candidates:
        raise VisionError("pose: PnP returned no finite solution")
    candidates.sort(key=lambda c: c[0])
    best_err, T_best = candidates[0][0], candidates[0][1]
    if len(candidates) < 2:
        return PoseEstimate(T_best, best_err, False, None, math.inf, planar)
    alt_err, T_alt = candidates[1][0], candidates[1][1]
    if _angle_deg(T_best, T_alt) <= min_rotation_deg:
        # Both refinements fell into the same basin: there is no second minimum. Report the
        # unrefined IPPE solution that fits worse as the alternative.
        _, _, alt_err, T_alt = max(candidates[:2], key=lambda c: c[2])
    ambiguous = bool(
        alt_err < ambiguity_ratio * max(best_err, noise_px)
        and _angle_deg(T_best, T_alt) > min_rotation_deg
    )
    return PoseEstimate(T_best, best_err, ambiguous, T_alt, alt_err, planar)


def _angle_deg(T_a: Array, T_b: Array) -> float:
    R_rel = T_a[:3, :3].T @ T_b[:3, :3]
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R_rel)) - 1.0) / 2.0))))


def pose_from_image(
    image: ArrayLike,
    camera: Camera,
    target: Any,
    *,
    detect_options: DetectOptions | None = None,
) -> tuple[Detections, PoseEstimate]:
    """Detect the target's circles in ``image`` and estimate ``T_cam_obj`` from their centres.

    Parameters
    ----------
    image:
        (H, W, 3) uint8 BGR image.
    camera:
        The camera that took it (intrinsics, distortion); the detected centres are distorted
        pixels and OpenCV undistorts them.
    target:
        A :class:`vservo.scenario.Target`: ``points_m`` (N, 3) and their ``colors``.
    detect_options:
        Options of :func:`vservo.vision.detect.detect_circles`.

    Returns
    -------
    (Detections, PoseEstimate)

    Raises
    ------
    DetectionError
        A circle missing, ambiguous, cut or occluded (the message names it).
    VisionError
        The pose cannot be estimated from the centres.
    """
    detections = detect_circles(image, tuple(target.colors), options=detect_options)
    uv = detections.uv(tuple(target.colors))
    return detections, estimate_pose(camera, uv, target.points_m)
