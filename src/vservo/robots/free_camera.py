"""A free-flying 6-DOF camera, as in most of the visual servoing literature.

It has no joints: its state is the pose ``T_base_cam`` and it moves with the twist it is
commanded, saturated per axis (preserving direction) by ``v_max_m_s`` and ``w_max_rad_s``,
and integrated with the exponential map (:func:`vservo.geometry.se3_exp`), as ViSP's
``vpSimulatorCamera`` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError
from vservo.geometry import se3_exp

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FreeCamera:
    """A free-flying camera with per-axis velocity limits (inf: no saturation)."""

    name: str = "free-camera"
    v_max_m_s: float = math.inf
    w_max_rad_s: float = math.inf
    description: str = "free-flying 6-DOF camera (no arm), for comparison with the literature"

    def __post_init__(self) -> None:
        if not (self.v_max_m_s > 0 and self.w_max_rad_s > 0):
            raise InputError(
                f"free-camera limits must be > 0, got v_max_m_s={self.v_max_m_s}, "
                f"w_max_rad_s={self.w_max_rad_s}"
            )

    @property
    def dof(self) -> int:
        return 6

    @property
    def kind(self) -> str:
        return "free"

    def with_limits(self, v_max_m_s: float, w_max_rad_s: float) -> FreeCamera:
        return FreeCamera(self.name, float(v_max_m_s), float(w_max_rad_s), self.description)

    def saturate(self, twist: ArrayLike) -> Array:
        """Scale the twist ``(v, omega)`` so no axis exceeds its limit (direction kept)."""
        xi = np.asarray(twist, dtype=float)
        lim = np.array([self.v_max_m_s] * 3 + [self.w_max_rad_s] * 3)
        ratio = float(np.max(np.abs(xi) / lim))
        return xi / ratio if ratio > 1.0 else xi

    def step(self, T_base_cam: ArrayLike, twist_cam: ArrayLike, dt_s: float) -> Array:
        """Pose after applying the (saturated) twist, expressed in the camera frame, for dt_s."""
        return np.asarray(T_base_cam, dtype=float) @ se3_exp(self.saturate(twist_cam) * dt_s)
