"""Pinhole camera with OpenCV-order lens distortion, and the interaction matrix of points.

Camera optical frame: z forward along the optical axis, x right, y down (``docs/conventions.md``).
Points are rows (N, 3) in metres; pixels are rows (N, 2) as (u, v); normalised image
coordinates are rows (N, 2) as (x, y) = (X / Z, Y / Z).

Distortion follows OpenCV's order and model (``k1, k2, p1, p2, k3``)::

    r2 = x^2 + y^2
    radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
    u = fx xd + cx,  v = fy yd + cy

which is the thesis's equation (2.12) with its (rho1, rho2) = (p1, p2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError

Array = NDArray[np.float64]

#: Iterations and tolerance of the fixed-point undistortion (:func:`normalize_pixels`).
UNDISTORT_ITERATIONS = 20
UNDISTORT_TOL = 1e-12


@dataclass(frozen=True)
class Camera:
    """Intrinsics of a pinhole camera with lens distortion. Immutable.

    Attributes
    ----------
    width_px, height_px:
        Image size in pixels.
    fx, fy:
        Focal lengths in pixels.
    cx, cy:
        Principal point in pixels.
    distortion:
        (5,) OpenCV order ``(k1, k2, p1, p2, k3)``, dimensionless.
    """

    width_px: int = 640
    height_px: int = 480
    fx: float = 800.0
    fy: float = 800.0
    cx: float = 320.0
    cy: float = 240.0
    distortion: Array = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        d = np.asarray(self.distortion, dtype=float).reshape(-1)
        if d.shape != (5,):
            raise InputError(
                f"camera distortion: expected 5 values (k1, k2, p1, p2, k3), got {d.size}"
            )
        object.__setattr__(self, "distortion", d)
        if self.width_px <= 0 or self.height_px <= 0:
            raise InputError(f"camera size must be positive, got {self.width_px}x{self.height_px}")
        if not (self.fx > 0 and self.fy > 0):
            raise InputError(
                f"camera focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )

    @property
    def K(self) -> Array:
        """The (3, 3) calibration matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0.0))

    def with_intrinsics(self, **changes: float) -> Camera:
        """A copy with some of ``fx, fy, cx, cy`` (or ``distortion``) replaced."""
        values = {
            "width_px": self.width_px,
            "height_px": self.height_px,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": self.distortion,
        }
        values.update(changes)
        return Camera(**values)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- distortion
def distort_normalized(camera: Camera, xy: ArrayLike) -> Array:
    """Apply the lens distortion to normalised coordinates (N, 2) -> (N, 2)."""
    p = np.asarray(xy, dtype=float)
    k1, k2, p1, p2, k3 = camera.distortion
    x, y = p[:, 0], p[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def normalized_to_pixels(camera: Camera, xy: ArrayLike) -> Array:
    """Normalised coordinates (N, 2) to pixels (N, 2), through the distortion."""
    p = np.asarray(xy, dtype=float)
    if camera.has_distortion:
        p = distort_normalized(camera, p)
    return np.stack([camera.fx * p[:, 0] + camera.cx, camera.fy * p[:, 1] + camera.cy], axis=1)


def normalize_pixels(camera: Camera, uv: ArrayLike) -> Array:
    """Pixels (N, 2) to undistorted normalised coordinates (N, 2).

    Inverts the distortion by fixed-point iteration (as ``cv2.undistortPoints`` does), up to
    :data:`UNDISTORT_ITERATIONS` iterations or a change below :data:`UNDISTORT_TOL`.
    """
    q = np.asarray(uv, dtype=float)
    xd = (q[:, 0] - camera.cx) / camera.fx
    yd = (q[:, 1] - camera.cy) / camera.fy
    if not camera.has_distortion:
        return np.stack([xd, yd], axis=1)
    k1, k2, p1, p2, k3 = camera.distortion
    x, y = xd.copy(), yd.copy()
    for _ in range(UNDISTORT_ITERATIONS):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x_new = (xd - dx) / radial
        y_new = (yd - dy) / radial
        change = float(np.max(np.abs(x_new - x) + np.abs(y_new - y))) if x.size else 0.0
        x, y = x_new, y_new
        if change < UNDISTORT_TOL:
            break
    return np.stack([x, y], axis=1)


# --------------------------------------------------------------------------- projection
def project(camera: Camera, P_cam: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
    """Project points (N, 3) given in the camera frame (m) to pixels.

    Returns
    -------
    uv:
        (N, 2) pixels (u, v), through the lens distortion. Points at or behind the camera get
        NaN.
    visible:
        (N,) True where the point is in front of the camera (Z > 0) and its pixel lies inside
        the image, ``0 <= u <= width - 1`` and ``0 <= v <= height - 1``.
    """
    P = np.asarray(P_cam, dtype=float)
    Z = P[:, 2]
    front = Z > 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where(front[:, None], P[:, :2] / Z[:, None], np.nan)
    uv = normalized_to_pixels(camera, xy)
    inside = (
        (uv[:, 0] >= 0.0)
        & (uv[:, 0] <= camera.width_px - 1)
        & (uv[:, 1] >= 0.0)
        & (uv[:, 1] <= camera.height_px - 1)
    )
    return uv, front & inside


def project_points(
    camera: Camera, T_cam_obj: ArrayLike, P_obj: ArrayLike
) -> tuple[Array, NDArray[np.bool_], Array]:
    """Project object points (N, 3) seen from a camera at ``T_cam_obj``.

    Returns ``(uv (N, 2) px, visible (N,), Z (N,) depth in m)``.
    """
    T = np.asarray(T_cam_obj, dtype=float)
    P_cam = np.asarray(P_obj, dtype=float) @ T[:3, :3].T + T[:3, 3]
    uv, visible = project(camera, P_cam)
    return uv, visible, P_cam[:, 2].copy()


# --------------------------------------------------------------------------- interaction
def interaction_matrix(xy: ArrayLike, Z: ArrayLike) -> Array:
    """Interaction matrix (2N, 6) of N point features in normalised coordinates.

    Rows ``2i, 2i+1`` belong to point i; columns are the camera twist ``(v, omega)`` expressed
    in the camera frame, so that ``d(xy)/dt = L @ v_c`` for a static point (thesis Appendix A;
    Chaumette & Hutchinson 2006, eq. 11)::

        L_x = [-1/Z,    0, x/Z,     x y, -(1 + x^2),  y]
        L_y = [   0, -1/Z, y/Z, 1 + y^2,       -x y, -x]

    Parameters
    ----------
    xy:
        (N, 2) normalised coordinates (x, y), undistorted.
    Z:
        (N,) depth of each point in the camera frame (m), or a scalar for all.
    """
    p = np.asarray(xy, dtype=float)
    n = p.shape[0]
    x, y = p[:, 0], p[:, 1]
    iz = 1.0 / np.broadcast_to(np.asarray(Z, dtype=float), (n,))
    L = np.empty((n, 2, 6))
    L[:, 0, 0] = -iz
    L[:, 0, 1] = 0.0
    L[:, 0, 2] = x * iz
    L[:, 0, 3] = x * y
    L[:, 0, 4] = -(1.0 + x * x)
    L[:, 0, 5] = y
    L[:, 1, 0] = 0.0
    L[:, 1, 1] = -iz
    L[:, 1, 2] = y * iz
    L[:, 1, 3] = 1.0 + y * y
    L[:, 1, 4] = -x * y
    L[:, 1, 5] = -x
    return L.reshape(2 * n, 6)


def interaction_matrix_px(camera: Camera, uv: ArrayLike, Z: ArrayLike) -> Array:
    """Interaction matrix (2N, 6) of N point features in pixels: ``d(uv)/dt = L @ v_c``.

    ``L_px = diag(fx, fy) @ L_xy`` with ``xy`` the undistorted normalised coordinates of
    ``uv``; the distortion's own Jacobian is neglected, as ViSP and Corke's toolbox do.
    """
    xy = normalize_pixels(camera, uv)
    L = interaction_matrix(xy, Z)
    L[0::2] *= camera.fx
    L[1::2] *= camera.fy
    return L
