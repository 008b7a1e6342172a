"""Measurements: what the camera delivers at a camera pose (the swappable vision hook).

A measure function has the signature ``measure(world, T_base_cam, rng) -> Measurement``:
``T_base_cam`` (4, 4) is the *true* camera pose, ``rng`` the run's
:class:`numpy.random.Generator`. :func:`measure_ideal` projects the target's points with the
true camera and adds Gaussian pixel and depth noise; the rendered pipeline
(:mod:`vservo.sim.rendered`: render the image, detect the circles) is ``[sim] vision =
"rendered"``. The in-tree ones are listed in :data:`BUILTIN_MEASURES`; plug-ins add theirs
with :func:`register_measure`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from vservo.errors import InputError
from vservo.geometry import invert
from vservo.sim.world import World

Array = NDArray[np.float64]


class Measurement(NamedTuple):
    """One image's worth of features (an immutable named tuple: made once per step).

    Attributes
    ----------
    uv_px:
        (N, 2) measured pixels (u, v), noise included; NaN for points behind the camera.
    visible:
        (N,) True where the point was seen (in front of the camera and inside the image).
    Z_m:
        (N,) depth of each point in the camera frame (m), with depth noise.
    uv_true_px:
        (N, 2) noise-free pixels with the true camera (for the status and the figures).
    Z_true_m:
        (N,) noise-free depth (m).
    """

    uv_px: Array
    visible: NDArray[np.bool_]
    Z_m: Array
    uv_true_px: Array
    Z_true_m: Array


def project_batch(
    points_base_m: Array, T_base_cam: Array, f: Array, c: Array, hi: Array
) -> tuple[Array, Array, NDArray[np.bool_] | None]:
    """Pinhole projection (no distortion) of B runs' points: ``(uv (B, N, 2), Z (B, N),
    visible (B, N) or None)``.

    ``points_base_m`` (B, N, 3) in the base frame, true camera poses ``T_base_cam`` (B, 4, 4);
    focal lengths ``f``, principal points ``c`` and the last pixels ``hi = (width - 1,
    height - 1)``, px, per point (B, N, 2) (one run's camera repeated for its points: every
    operation then runs along the points of all runs at once). Points at or behind the
    camera get NaN pixels; a point is visible when in front and inside the image (as
    :func:`vservo.camera.project`); ``visible`` is None when every point is (the usual
    case, decided by three minima over the batch).
    """
    P_cam = (points_base_m - T_base_cam[:, None, :3, 3]) @ T_base_cam[:, :3, :3]  # R^T (p - t)
    B, N = P_cam.shape[:2]
    P = P_cam.reshape(B * N, 3)
    Z = P[:, 2]
    fp, cp = f.reshape(B * N, 2), c.reshape(B * N, 2)
    uv = np.empty((B, N, 2))
    u = uv.reshape(B * N, 2)
    front = None if Z.min() > 1e-9 else Z > 1e-9  # None: every point in front
    Zs = Z if front is None else np.where(front, Z, 1.0)
    for j in range(2):  # f x / z + c, coordinate by coordinate along all the points
        np.multiply(fp[:, j], P[:, j], out=u[:, j])
        u[:, j] /= Zs
        u[:, j] += cp[:, j]
    if front is not None:
        u[~front] = np.nan
    elif u.min() >= 0.0 and (hi.reshape(B * N, 2) - u).min() >= 0.0:
        return uv, P_cam[:, :, 2], None
    # Inside the image: 0 <= uv <= hi, both coordinates (NaN: not inside).
    inside = np.minimum(uv, hi - uv) >= 0.0
    visible = inside[:, :, 0] & inside[:, :, 1]
    if front is not None:
        visible &= front.reshape(B, N)
    return uv, P_cam[:, :, 2], visible


def pixel_error_batch(
    uv_true_px: Array, goal_uv_px: Array, visible: NDArray[np.bool_] | None
) -> Array:
    """2-norms (B,) of the stacked noise-free pixel errors; NaN where a point is lost
    (``visible`` (B, N); None: every point seen)."""
    d = (uv_true_px - goal_uv_px).reshape(uv_true_px.shape[0], -1)
    err = np.sqrt((d * d).sum(axis=1))
    if visible is not None:
        err[~visible.all(axis=1)] = np.nan
    return err


MeasureFn = Callable[[World, Array, np.random.Generator], Measurement]


def measure_ideal(world: World, T_base_cam: Array, rng: np.random.Generator) -> Measurement:
    """Project the target with the true camera; add ``pixel_noise_px`` and ``depth_noise_m``.

    Without lens distortion this is :func:`project_batch` of one run (the lockstep loop of
    :mod:`vservo.sim.lockstep` projects many with it); otherwise
    :func:`vservo.camera.project_points`.
    """
    f, c, hi, distorted = world.projection_constants
    if distorted:
        from vservo.camera import project_points

        uv, visible, Z = project_points(
            world.camera, invert(T_base_cam) @ world.T_base_object, world.points_obj_m
        )
    else:
        uvb, Zb, vb = project_batch(
            world.points_base_m[None], T_base_cam[None], f[None], c[None], hi[None]
        )
        uv, Z = uvb[0], Zb[0]
        visible = np.ones(len(uv), dtype=bool) if vb is None else vb[0]
    uv_meas = uv
    Z_meas = Z
    if world.pixel_noise_px > 0:
        uv_meas = uv + rng.normal(0.0, world.pixel_noise_px, size=uv.shape)
    if world.depth_noise_m > 0:
        Z_meas = Z + rng.normal(0.0, world.depth_noise_m, size=Z.shape)
    return Measurement(uv_px=uv_meas, visible=visible, Z_m=Z_meas, uv_true_px=uv, Z_true_m=Z)


#: The in-tree measurements by ``[sim] vision`` name: ``"module:function"``, imported when
#: asked for (``rendered`` loads OpenCV); an import that fails is an error.
BUILTIN_MEASURES: dict[str, str] = {
    "ideal": "vservo.sim.measure:measure_ideal",
    "rendered": "vservo.sim.rendered:measure_rendered",
}

#: Measurements registered at run time by plug-ins (:func:`register_measure`); a name
#: registered here takes the place of an in-tree one.
_PLUGINS: dict[str, MeasureFn] = {}


def register_measure(name: str, fn: MeasureFn) -> None:
    """Make ``fn`` available as ``[sim] vision = name`` (plug-ins)."""
    _PLUGINS[name] = fn


def get_measure(name: str) -> MeasureFn:
    """The measure function for ``[sim] vision = name``."""
    if name in _PLUGINS:
        return _PLUGINS[name]
    if name not in BUILTIN_MEASURES:
        known = [*BUILTIN_MEASURES, *(k for k in _PLUGINS if k not in BUILTIN_MEASURES)]
        raise InputError(f"[sim] vision = {name!r} is not available; available: {', '.join(known)}")
    module, attr = BUILTIN_MEASURES[name].split(":")
    fn: MeasureFn = getattr(importlib.import_module(module), attr)
    return fn


def pixel_error_px(m: Measurement, goal_uv_px: Array) -> float:
    """2-norm (px) of the stacked noise-free pixel error ``s - s*``; NaN if a point is lost."""
    return float(pixel_error_batch(m.uv_true_px[None], goal_uv_px[None], m.visible[None])[0])


def lost_point_message(world: World, m: Measurement, t_s: float) -> str | None:
    """Which point is not visible in ``m`` and why (behind the camera, out of the image),
    at ``t_s``; None when every point is seen."""
    return lost_point_sentence(world, m.visible, m.Z_true_m, m.uv_true_px, t_s)


def lost_point_sentence(
    world: World, visible: NDArray[np.bool_], Z_true_m: Array, uv_true_px: Array, t_s: float
) -> str | None:
    """:func:`lost_point_message` from one run's arrays: ``visible`` (N,), the noise-free
    depths (N,) and pixels (N, 2)."""
    if visible.all():
        return None
    i = int(np.flatnonzero(~visible)[0])
    if not Z_true_m[i] > 0:
        why = f"went behind the camera (depth {Z_true_m[i]:.3f} m)"
    else:
        u, v = uv_true_px[i]
        why = (
            f"left the {world.camera.width_px}x{world.camera.height_px} image at "
            f"({u:.1f}, {v:.1f}) px"
        )
    return f"point {i + 1} ({world.belief.colors[i]}) {why} at t = {t_s:.3f} s"
