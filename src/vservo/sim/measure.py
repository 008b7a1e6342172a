"""Measurements: what the camera delivers at a camera pose (the swappable vision hook).

A measure function has the signature ``measure(world, T_base_cam, rng) -> Measurement``:
``T_base_cam`` (4, 4) is the *true* camera pose, ``rng`` the run's
:class:`numpy.random.Generator`. :func:`measure_ideal` projects the target's points with the
true camera and adds Gaussian pixel and depth noise; a rendered pipeline (render the image,
detect the circles, estimate the pose) plugs in with :func:`register_measure` under the name
``[sim] vision = "rendered"``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.errors import InputError
from vservo.geometry import invert
from vservo.sim.world import World

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Measurement:
    """One image's worth of features.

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


MeasureFn = Callable[[World, Array, np.random.Generator], Measurement]


def measure_ideal(world: World, T_base_cam: Array, rng: np.random.Generator) -> Measurement:
    """Project the target with the true camera; add ``pixel_noise_px`` and ``depth_noise_m``."""
    T_cam_obj = invert(T_base_cam) @ world.T_base_object
    from vservo.camera import project_points

    uv, visible, Z = project_points(world.camera, T_cam_obj, world.points_obj_m)
    uv_meas = uv
    Z_meas = Z
    if world.pixel_noise_px > 0:
        uv_meas = uv + rng.normal(0.0, world.pixel_noise_px, size=uv.shape)
    if world.depth_noise_m > 0:
        Z_meas = Z + rng.normal(0.0, world.depth_noise_m, size=Z.shape)
    return Measurement(uv_px=uv_meas, visible=visible, Z_m=Z_meas, uv_true_px=uv, Z_true_m=Z)


_MEASURES: dict[str, MeasureFn] = {"ideal": measure_ideal}


def register_measure(name: str, fn: MeasureFn) -> None:
    """Make ``fn`` available as ``[sim] vision = name``."""
    _MEASURES[name] = fn


def get_measure(name: str) -> MeasureFn:
    """The measure function for ``[sim] vision = name``."""
    if name == "rendered" and name not in _MEASURES:
        try:  # the vision package registers its pipeline when imported
            import importlib

            importlib.import_module("vservo.vision.rendered")
        except ModuleNotFoundError:
            pass
    if name not in _MEASURES:
        raise InputError(
            f"[sim] vision = {name!r} is not available; available: {', '.join(_MEASURES)}"
        )
    return _MEASURES[name]
