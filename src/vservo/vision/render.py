"""Synthetic camera images: the target plate with its coloured circles, and checkerboards.

Rendering is by inverse mapping, one sample per pixel, with analytic anti-aliasing:

1. each pixel centre (u, v) is undistorted into a viewing ray ``(x, y, 1)`` (the same model as
   :func:`vservo.camera.normalize_pixels`; the map depends only on the camera and is cached);
2. the ray is intersected with the plane of the object (its z = 0 plane), giving the plate
   point ``(X, Y)`` (m, object frame) the pixel looks at;
3. the signed distance ``d_m`` of that point to each shape edge (circle, plate border,
   checker line) is divided by the local size of a pixel on the plate in the direction of the
   edge normal (from the Jacobian of ``(X, Y)`` with respect to ``(u, v)``), which gives the
   distance ``d_px`` in pixels; the coverage of the pixel is ``clip(0.5 - d_px, 0, 1)``.

The coverage is the exact box-filter coverage of a straight edge parallel to a pixel axis and
an odd function of ``d_px`` about one half for every edge direction, so a blob's intensity
centroid has no first-order bias: the centre of a rendered circle is the centre of its
projected region to a few thousandths of a pixel, with or without lens distortion (tests in
``tests/test_vision_detect.py``). The plate itself is drawn faster, as its densely sampled
and distorted outline filled by ``cv2.fillPoly`` with anti-aliased edges, whenever that is
safe (:func:`_plate_polygon`); its edge never touches a circle. Colours, background, noise,
blur and brightness are set by :class:`RenderOptions`; randomness comes from the ``rng``
argument only (the sensor noise is drawn by OpenCV's generator seeded from ``rng``, which is
about five times faster than numpy's on a full frame).

Images are BGR ``uint8`` arrays of shape ``(height_px, width_px, 3)``, as OpenCV uses them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.camera import Camera, normalize_pixels, project_points
from vservo.errors import InputError
from vservo.geometry import check_transform

Array = NDArray[np.float64]
Image = NDArray[np.uint8]

#: BGR colours of the target's circles (saturated, but not pure primaries, like printed ink).
CIRCLE_BGR: dict[str, tuple[int, int, int]] = {
    "red": (40, 40, 210),
    "green": (60, 170, 40),
    "blue": (190, 70, 30),
    "yellow": (40, 215, 230),
    "magenta": (180, 50, 190),
    "cyan": (200, 190, 50),
}
#: Margin (px) around a circle's projected bounding box inside which coverage is computed.
BBOX_MARGIN_PX = 3
#: Number of boundary samples used to bound a projected circle.
BOUNDARY_SAMPLES = 72
#: Rays closer than this to parallel with the plane (|n . m|) see no plane.
PARALLEL_TOL = 1e-9
#: Boundary samples of the conic fit in :func:`projected_ellipse_centres` (distorted lenses).
FIT_SAMPLES = 360


@dataclass(frozen=True)
class RenderOptions:
    """How a rendered image looks. Immutable; all intensities in grey levels 0..255.

    Attributes
    ----------
    background_bgr:
        Colour of everything that is not the plate.
    plate_bgr:
        Colour of the plate (light grey by default).
    circle_bgr:
        Colour of each named circle colour (defaults: :data:`CIRCLE_BGR`).
    hidden_colors:
        Circle colours not drawn (to test detection failures: an occluded circle).
    brightness_gain:
        Every intensity is multiplied by this (1.0: unchanged).
    brightness_offset:
        Then this is added (grey levels).
    blur_sigma_px:
        Standard deviation of a Gaussian blur (px); 0 for none (defocus, motion).
    noise_sigma:
        Standard deviation of additive Gaussian sensor noise (grey levels); 0 for none.
    """

    background_bgr: tuple[int, int, int] = (70, 75, 80)
    plate_bgr: tuple[int, int, int] = (200, 200, 200)
    circle_bgr: dict[str, tuple[int, int, int]] = field(default_factory=lambda: dict(CIRCLE_BGR))
    hidden_colors: tuple[str, ...] = ()
    brightness_gain: float = 1.0
    brightness_offset: float = 0.0
    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0

    def __post_init__(self) -> None:
        if not (self.brightness_gain > 0 and math.isfinite(self.brightness_gain)):
            raise InputError(f"render: brightness_gain must be > 0, got {self.brightness_gain}")
        if self.blur_sigma_px < 0 or self.noise_sigma < 0:
            raise InputError(
                f"render: blur_sigma_px and noise_sigma must be >= 0, got "
                f"{self.blur_sigma_px}, {self.noise_sigma}"
            )


# --------------------------------------------------------------------------- ray map
def _camera_key(camera: Camera) -> tuple[Any, ...]:
    return (
        camera.width_px,
        camera.height_px,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        tuple(float(d) for d in camera.distortion),
    )


@functools.lru_cache(maxsize=8)
def _ray_map(key: tuple[Any, ...]) -> tuple[Array, Array]:
    w, h, fx, fy, cx, cy, dist = key
    camera = Camera(width_px=w, height_px=h, fx=fx, fy=fy, cx=cx, cy=cy, distortion=np.array(dist))
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xy = normalize_pixels(camera, np.stack([u.ravel(), v.ravel()], axis=1))
    x = xy[:, 0].reshape(h, w)
    y = xy[:, 1].reshape(h, w)
    x.setflags(write=False)
    y.setflags(write=False)
    return x, y


def ray_map(camera: Camera) -> tuple[Array, Array]:
    """Undistorted normalised coordinates ``(x, y)`` of every pixel centre, each (H, W).

    Cached per camera (read-only arrays).
    """
    return _ray_map(_camera_key(camera))


@functools.lru_cache(maxsize=8)
def _ray_map32(key: tuple[Any, ...]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    x, y = _ray_map(key)
    x32, y32 = x.astype(np.float32), y.astype(np.float32)
    x32.setflags(write=False)
    y32.setflags(write=False)
    return x32, y32


def _plane_xy(x: Any, y: Any, R: Array, t: Array) -> tuple[Any, Any, Any]:
    """Ray ``(x, y, 1)`` meets the object's z = 0 plane at ``(X, Y)``; ``valid`` in front."""
    dtype = x.dtype.type
    n = R[:, 2]
    denom = dtype(n[0]) * x + dtype(n[1]) * y + dtype(n[2])
    valid = np.abs(denom) > PARALLEL_TOL
    with np.errstate(divide="ignore", invalid="ignore"):
        s = dtype(n @ t) / denom
    valid &= s > 0
    s[~valid] = 0.0
    Rt_t = R.T @ t
    X = s * (dtype(R[0, 0]) * x + dtype(R[1, 0]) * y + dtype(R[2, 0])) - dtype(Rt_t[0])
    Y = s * (dtype(R[0, 1]) * x + dtype(R[1, 1]) * y + dtype(R[2, 1])) - dtype(Rt_t[1])
    return X, Y, valid


@dataclass(frozen=True)
class PlaneMap:
    """Where each pixel's ray meets the object's z = 0 plane, over the whole image.

    Attributes
    ----------
    X, Y:
        (H, W) plane coordinates (m, object frame); meaningless where ``valid`` is False.
        ``float32`` when built with ``precise=False`` (then only for masks and edge bands);
        :meth:`window` recomputes a window in ``float64``.
    valid:
        (H, W) True where the ray meets the plane in front of the camera.
    """

    X: Any
    Y: Any
    valid: Any
    key: tuple[Any, ...]
    R: Array
    t: Array
    shape: tuple[int, int]

    def window(self, sl: tuple[slice, slice]) -> tuple[Array, Array, NDArray[np.bool_]]:
        """``(X, Y, valid)`` in float64 on the window ``sl`` (two slices)."""
        x, y = _ray_map(self.key)
        X, Y, valid = _plane_xy(x[sl], y[sl], self.R, self.t)
        return X, Y, valid

    def jacobian(self, sl: tuple[slice, slice]) -> tuple[Array, Array, Array, Array]:
        """``(dX/du, dX/dv, dY/du, dY/dv)`` (m/px) on the window ``sl``, central differences."""
        return self.window_and_jacobian(sl)[3]

    def window_and_jacobian(
        self, sl: tuple[slice, slice]
    ) -> tuple[Array, Array, Any, tuple[Array, Array, Array, Array]]:
        """:meth:`window` and :meth:`jacobian` together, from one evaluation of the rays."""
        h, w = self.shape
        v0, v1 = max(0, sl[0].start - 1), min(h, sl[0].stop + 1)
        u0, u1 = max(0, sl[1].start - 1), min(w, sl[1].stop + 1)
        inner = (
            slice(sl[0].start - v0, sl[0].stop - v0),
            slice(sl[1].start - u0, sl[1].stop - u0),
        )
        X, Y, valid = self.window((slice(v0, v1), slice(u0, u1)))
        if X.shape[0] < 2 or X.shape[1] < 2:
            z = np.zeros((sl[0].stop - sl[0].start, sl[1].stop - sl[1].start))
            return X[inner], Y[inner], valid[inner], (z, z, z, z)
        dXdv, dXdu = cast(list[Array], np.gradient(X))
        dYdv, dYdu = cast(list[Array], np.gradient(Y))
        jac = (dXdu[inner], dXdv[inner], dYdu[inner], dYdv[inner])
        return X[inner], Y[inner], valid[inner], jac


def plane_map(
    camera: Camera, T_cam_obj: ArrayLike, *, precise: bool = True, full: bool = True
) -> PlaneMap:
    """Intersect every pixel's ray with the object's z = 0 plane (see :class:`PlaneMap`).

    ``full=False`` skips the whole-image map (``X``, ``Y``, ``valid`` are then None) for
    callers that only use :meth:`PlaneMap.window`.
    """
    T = check_transform(T_cam_obj, "T_cam_obj")
    key = _camera_key(camera)
    R, t = T[:3, :3].copy(), T[:3, 3].copy()
    shape = (camera.height_px, camera.width_px)
    if not full:
        return PlaneMap(None, None, None, key, R, t, shape)
    x, y = _ray_map(key) if precise else _ray_map32(key)
    X, Y, valid = _plane_xy(x, y, R, t)
    return PlaneMap(X, Y, valid, key, R, t, shape)


#: Samples per plate edge of the polygon fast path.
POLYGON_EDGE_SAMPLES = 48
#: Sub-pixel bits of ``cv2.fillPoly`` in the polygon fast path.
POLYGON_SHIFT = 4


def _plate_polygon(camera: Camera, T: Array, half_w: float, half_h: float) -> Array | None:
    """The plate's outline (M, 2, px) when it can be drawn as a polygon, else None.

    Safe when every outline point is in front of the camera and within the radius where the
    radial distortion is still monotonic (beyond it the model folds back).
    """
    s = np.linspace(-1.0, 1.0, POLYGON_EDGE_SAMPLES, endpoint=False)
    one = np.ones_like(s)
    edges = [
        np.stack([s * half_w, -half_h * one], axis=1),
        np.stack([half_w * one, s * half_h], axis=1),
        np.stack([-s * half_w, half_h * one], axis=1),
        np.stack([-half_w * one, -s * half_h], axis=1),
    ]
    P = np.concatenate([np.column_stack([e, np.zeros(len(e))]) for e in edges])
    Pc = P @ T[:3, :3].T + T[:3, 3]
    if np.any(Pc[:, 2] <= 1e-3):
        return None
    xy = Pc[:, :2] / Pc[:, 2:3]
    if camera.has_distortion:
        k1, k2, _, _, k3 = camera.distortion
        r = np.linspace(0.0, float(np.sqrt(np.max(np.sum(xy * xy, axis=1)))), 64)
        r2 = r * r
        if np.any(1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2 + 7.0 * k3 * r2**3 <= 0.05):
            return None
    uv, _, _ = project_points(camera, T, P)
    if not np.all(np.isfinite(uv)) or np.max(np.abs(uv)) > 2.0e4:
        return None
    return uv


def _coverage(
    d_m: Array, gX: Array, gY: Array, jac: tuple[Array, Array, Array, Array], valid: Any
) -> Array:
    """Coverage ``clip(0.5 - d_px, 0, 1)`` of a shape with signed distance ``d_m`` (m).

    ``(gX, gY)`` is the unit gradient of the distance on the plane, ``jac`` the plane map's
    Jacobian ``(dX/du, dX/dv, dY/du, dY/dv)`` at the same pixels.
    """
    dXdu, dXdv, dYdu, dYdv = jac
    du = gX * dXdu + gY * dYdu
    dv = gX * dXdv + gY * dYdv
    scale = np.hypot(du, dv)  # metres of d per pixel
    with np.errstate(divide="ignore", invalid="ignore"):
        d_px = np.where(scale > 0, d_m / scale, np.inf)
    cov = np.clip(0.5 - d_px, 0.0, 1.0)
    return np.where(valid, cov, 0.0)


def _rect_distance(
    X: Array, Y: Array, cx: float, cy: float, half_x: float, half_y: float
) -> tuple[Array, Array, Array]:
    """Signed distance (m) to an axis-aligned rectangle and its unit gradient."""
    ex = np.abs(X - cx) - half_x
    ey = np.abs(Y - cy) - half_y
    use_x = ex >= ey
    d = np.where(use_x, ex, ey)
    gX = np.where(use_x, np.sign(X - cx), 0.0)
    gY = np.where(use_x, 0.0, np.sign(Y - cy))
    return d, gX, gY


def _rect_coverage(
    pm: PlaneMap, cx: float, cy: float, half_x: float, half_y: float
) -> tuple[NDArray[np.bool_], Any, Array]:
    """A rectangle on the plane: the hard inside mask, and the anti-aliased coverage on the band
    of pixels within one pixel of its edge (indices ``band``, values ``cov``)."""
    inside = pm.valid & (np.abs(pm.X - cx) <= half_x) & (np.abs(pm.Y - cy) <= half_y)
    m8 = inside.view(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    band_mask = cv2.dilate(m8, kernel) != cv2.erode(m8, kernel)
    band = np.nonzero(band_mask)
    vv, uu = band
    h, w = pm.X.shape
    up, um = np.minimum(uu + 1, w - 1), np.maximum(uu - 1, 0)
    vp, vm = np.minimum(vv + 1, h - 1), np.maximum(vv - 1, 0)
    du_n = np.maximum(up - um, 1)
    dv_n = np.maximum(vp - vm, 1)
    jac = (
        (pm.X[vv, up] - pm.X[vv, um]) / du_n,
        (pm.X[vp, uu] - pm.X[vm, uu]) / dv_n,
        (pm.Y[vv, up] - pm.Y[vv, um]) / du_n,
        (pm.Y[vp, uu] - pm.Y[vm, uu]) / dv_n,
    )
    d, gX, gY = _rect_distance(pm.X[band], pm.Y[band], cx, cy, half_x, half_y)
    return inside, band, _coverage(d, gX, gY, jac, pm.valid[band])


def _circle_window(
    camera: Camera, T_cam_obj: Array, centre: Array, radius: float
) -> tuple[slice, slice] | None:
    theta = np.linspace(0.0, 2.0 * math.pi, BOUNDARY_SAMPLES, endpoint=False)
    ring = np.stack(
        [
            centre[0] + radius * np.cos(theta),
            centre[1] + radius * np.sin(theta),
            np.zeros_like(theta),
        ],
        axis=1,
    )
    pts = np.vstack([ring, [[centre[0], centre[1], 0.0]]])
    uv, _, Z = project_points(camera, T_cam_obj, pts)
    if np.any(Z <= 0) or not np.all(np.isfinite(uv)):
        return (slice(0, camera.height_px), slice(0, camera.width_px))
    u0 = max(0, math.floor(uv[:, 0].min()) - BBOX_MARGIN_PX)
    u1 = min(camera.width_px, math.ceil(uv[:, 0].max()) + BBOX_MARGIN_PX + 1)
    v0 = max(0, math.floor(uv[:, 1].min()) - BBOX_MARGIN_PX)
    v1 = min(camera.height_px, math.ceil(uv[:, 1].max()) + BBOX_MARGIN_PX + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return (slice(v0, v1), slice(u0, u1))


def _finish(img: Any, options: RenderOptions, rng: np.random.Generator | None) -> Image:
    """Blur, brightness, noise on a uint8 image (OpenCV saturating arithmetic)."""
    if options.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=options.blur_sigma_px)
    if options.brightness_gain != 1.0 or options.brightness_offset != 0.0:
        img = cv2.addWeighted(img, options.brightness_gain, img, 0.0, options.brightness_offset)
    if options.noise_sigma > 0:
        if rng is None:
            raise InputError("render: noise_sigma > 0 needs a random generator (rng=...)")
        # OpenCV's normal generator is ~5x faster than numpy's on a full frame; it is seeded
        # from ``rng`` so the image is a function of the caller's generator alone.
        noise = np.empty(img.shape, dtype=np.float32)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        sigma = float(options.noise_sigma)
        cv2.randn(noise, np.zeros(3), np.full(3, sigma))
        img = cv2.add(img, noise, dtype=cv2.CV_8U)
    return np.asarray(img, dtype=np.uint8)


def _to_uint8(img: Any) -> Image:
    return np.clip(img + np.float32(0.5), 0, 255).astype(np.uint8)


def _blend(img8: Image, cov: Array, bgr: tuple[int, int, int]) -> None:
    """Blend colour ``bgr`` with coverage ``cov`` into the uint8 window ``img8`` in place."""
    c = cov.astype(np.float32)[..., None]
    win = img8.astype(np.float32)
    win += c * (np.asarray(bgr, dtype=np.float32) - win)
    img8[...] = _to_uint8(win)


# --------------------------------------------------------------------------- target
def render_target(
    camera: Camera,
    T_cam_obj: ArrayLike,
    target: Any,
    *,
    options: RenderOptions | None = None,
    rng: np.random.Generator | None = None,
) -> Image:
    """The BGR image the camera sees of the target plate at ``T_cam_obj``.

    Parameters
    ----------
    camera:
        Intrinsics and lens distortion of the (true) camera.
    T_cam_obj:
        (4, 4) pose of the object (plate) in the camera frame (m).
    target:
        A :class:`vservo.scenario.Target`: circle centres ``points_m`` (N, 3) on the object's
        z = 0 plane, ``colors``, ``circle_radius_m``, ``plate_size_m`` (2,).
    options:
        Colours, noise, blur, brightness (:class:`RenderOptions`; defaults if None).
    rng:
        Random generator for the sensor noise (required when ``options.noise_sigma > 0``).

    Returns
    -------
    ndarray
        (height_px, width_px, 3) uint8 BGR image.
    """
    opts = options if options is not None else RenderOptions()
    T = check_transform(T_cam_obj, "T_cam_obj")
    points = np.asarray(target.points_m, dtype=float)
    if np.any(np.abs(points[:, 2]) > 1e-12):
        raise InputError("render: the target's points must lie on its z = 0 plane")
    half_w, half_h = 0.5 * float(target.plate_size_m[0]), 0.5 * float(target.plate_size_m[1])
    plate = np.asarray(opts.plate_bgr, dtype=np.float32)
    background = np.asarray(opts.background_bgr, dtype=np.float32)
    outline = _plate_polygon(camera, T, half_w, half_h)
    if outline is not None:
        # Fast path: the plate's (densely sampled, distorted) outline filled by OpenCV with
        # anti-aliased edges; the plate's edge does not touch the circles' centroids.
        pm = plane_map(camera, T, full=False)
        img = np.empty((camera.height_px, camera.width_px, 3), np.uint8)
        img[:] = np.asarray(opts.background_bgr, dtype=np.uint8)
        pts = np.round(outline * (1 << POLYGON_SHIFT)).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(img, [pts], opts.plate_bgr, lineType=cv2.LINE_AA, shift=POLYGON_SHIFT)
    else:
        pm = plane_map(camera, T, precise=False)
        inside, band, cov = _rect_coverage(pm, 0.0, 0.0, half_w, half_h)
        imgf = np.where(inside[..., None], plate, background)
        c = cov.astype(np.float32)[:, None]
        imgf[band] = (1.0 - c) * background + c * plate
        img = _to_uint8(imgf)

    radius = float(target.circle_radius_m)
    for centre, color in zip(points, target.colors, strict=True):
        if color in opts.hidden_colors:
            continue
        sl = _circle_window(camera, T, centre, radius)
        if sl is None:
            continue
        X, Y, valid, jac = pm.window_and_jacobian(sl)
        dx = X - centre[0]
        dy = Y - centre[1]
        rho = np.hypot(dx, dy)
        with np.errstate(divide="ignore", invalid="ignore"):
            gx = np.where(rho > 0, dx / rho, 1.0)
            gy = np.where(rho > 0, dy / rho, 0.0)
        cov = _coverage(rho - radius, gx, gy, jac, valid)
        _blend(img[sl], cov, opts.circle_bgr[color])
    return _finish(img, opts, rng)


def projected_ellipse_centres(camera: Camera, T_cam_obj: ArrayLike, target: Any) -> Array:
    """Centres (N, 2, px) of the regions the target's circles project to (distorted pixels).

    Without distortion the circle of radius r about ``c`` on the object's z = 0 plane maps by
    the homography ``H = [r1 r2 t]`` (normalised coordinates) to the conic
    ``A = H^-T C H^-1``, whose centre is ``-A[:2, :2]^-1 A[:2, 2]`` (Hartley & Zisserman,
    sec. 2.2.3): this is the centre of the projected ellipse, not the projection of the
    circle's centre (the perspective bias, see ``docs/vision.md``). With lens distortion the
    projected boundary is no longer an exact ellipse; the centre is then that of the conic
    fitted (least squares) to :data:`FIT_SAMPLES` projected boundary points, which agrees with
    the rendered region's centroid to about 0.005 px.
    """
    T = check_transform(T_cam_obj, "T_cam_obj")
    points = np.asarray(target.points_m, dtype=float)
    radius = float(target.circle_radius_m)
    if camera.has_distortion:
        theta = np.linspace(0.0, 2.0 * math.pi, FIT_SAMPLES, endpoint=False)
        out = []
        for c in points:
            ring = np.stack(
                [
                    c[0] + radius * np.cos(theta),
                    c[1] + radius * np.sin(theta),
                    np.zeros_like(theta),
                ],
                axis=1,
            )
            uv, _, _ = project_points(camera, T, ring)
            out.append(fit_conic_centre(uv))
        return np.array(out)
    H = np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
    Hinv = np.linalg.inv(H)
    centres = []
    for c in points:
        C = np.array(
            [
                [1.0, 0.0, -c[0]],
                [0.0, 1.0, -c[1]],
                [-c[0], -c[1], c[0] ** 2 + c[1] ** 2 - radius**2],
            ]
        )
        A = Hinv.T @ C @ Hinv
        centres.append(-np.linalg.solve(A[:2, :2], A[:2, 2]))
    xy = np.array(centres)
    return np.stack([camera.fx * xy[:, 0] + camera.cx, camera.fy * xy[:, 1] + camera.cy], axis=1)


def fit_conic_centre(uv: ArrayLike) -> Array:
    """Centre (2,) of the conic fitted by least squares (smallest singular vector) to (N, 2)."""
    p = np.asarray(uv, dtype=float)
    m = p.mean(axis=0)
    x, y = p[:, 0] - m[0], p[:, 1] - m[1]
    scale = float(np.sqrt(np.mean(x * x + y * y))) or 1.0
    x, y = x / scale, y / scale
    D = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    a, b, c, d, e, _ = np.linalg.svd(D)[2][-1]
    centre = np.linalg.solve(np.array([[2.0 * a, b], [b, 2.0 * c]]), [-d, -e])
    return np.asarray(centre * scale + m, dtype=float)


# --------------------------------------------------------------------------- checkerboard
def checkerboard_points(pattern: tuple[int, int], square_m: float) -> Array:
    """Inner corners (cols * rows, 3) of a checkerboard in its own frame (m), row by row.

    ``pattern = (cols, rows)`` counts inner corners as OpenCV does; corner ``(i, j)`` is at
    ``(i * square_m, j * square_m, 0)``, in the order ``findChessboardCorners`` reports them
    for an unrotated view.
    """
    cols, rows = pattern
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_m, j.ravel() * square_m, np.zeros(cols * rows)], axis=1)


def render_checkerboard(
    camera: Camera,
    T_cam_board: ArrayLike,
    pattern: tuple[int, int],
    square_m: float,
    *,
    margin_squares: float = 1.0,
    noise_sigma: float = 0.0,
    blur_sigma_px: float = 0.0,
    rng: np.random.Generator | None = None,
) -> Image:
    """A BGR image of a checkerboard with ``pattern = (cols, rows)`` inner corners.

    The board has ``cols + 1`` by ``rows + 1`` squares of side ``square_m`` (m), starting
    with a black square at the corner ``(-square_m, -square_m)``, on a white sheet extending
    ``margin_squares`` squares beyond them, in front of a mid-grey background. Corner ``(i, j)``
    of :func:`checkerboard_points` is at ``(i * square_m, j * square_m, 0)`` in the board frame,
    placed at ``T_cam_board`` (4, 4) in the camera frame. Anti-aliasing as for the target.
    """
    cols, rows = pattern
    if cols < 2 or rows < 2 or square_m <= 0:
        raise InputError(
            f"checkerboard: need >= 2x2 inner corners and square_m > 0, got {pattern}, {square_m}"
        )
    pm = plane_map(camera, T_cam_board, precise=False)
    dXdv, dXdu = cast(list[Array], np.gradient(pm.X))
    dYdv, dYdu = cast(list[Array], np.gradient(pm.Y))
    s = float(square_m)
    # Square wave of each axis, anti-aliased: +1 inside an even square, -1 in an odd one.
    waves = []
    for coord, dcu, dcv in ((pm.X, dXdu, dXdv), (pm.Y, dYdu, dYdv)):
        f = coord * np.float32(1.0 / s) + np.float32(1.0)  # grid lines at integers
        frac = f - np.floor(f)
        dist_m = np.float32(s) * (0.5 - np.abs(frac - 0.5))  # distance to the nearest grid line
        sign = np.where(np.floor(f).astype(np.int32) % 2 == 0, np.float32(1.0), np.float32(-1.0))
        px = np.hypot(dcu, dcv)
        with np.errstate(divide="ignore", invalid="ignore"):
            d_px = np.where(px > 0, dist_m / px, np.inf)
        waves.append(sign * np.clip(2.0 * d_px, 0.0, 1.0))
    checker = 0.5 - 0.5 * waves[0] * waves[1]  # 0 black (even-even), 1 white
    # Inside the squares region, checker; outside it, white sheet; beyond, background.
    x0, x1 = -s, cols * s
    y0, y1 = -s, rows * s
    cxm, cym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)

    def rect_cov(half_x: float, half_y: float) -> Array:
        d, gX, gY = _rect_distance(pm.X, pm.Y, cxm, cym, half_x, half_y)
        return _coverage(d, gX, gY, (dXdu, dXdv, dYdu, dYdv), pm.valid)

    squares = rect_cov(0.5 * (x1 - x0), 0.5 * (y1 - y0))
    m = margin_squares * s
    sheet = rect_cov(0.5 * (x1 - x0) + m, 0.5 * (y1 - y0) + m)
    grey = 128.0 * (1.0 - sheet) + 245.0 * sheet
    value = grey * (1.0 - squares) + squares * (20.0 + 225.0 * checker)
    img = np.repeat(_to_uint8(value)[..., None], 3, axis=2)
    opts = RenderOptions(blur_sigma_px=blur_sigma_px, noise_sigma=noise_sigma)
    return _finish(img, opts, rng)
