"""Image-based visual servoing on point features (thesis eq. 2.29; Chaumette & Hutchinson 2006).

Task ``e = s - s*`` with ``s`` the (2N,) normalised coordinates ``(x_1, y_1, ..., x_N, y_N)``
of the points, ``de/dt = L_e v_c`` and the law ``v_c = -lambda L_e^+ e`` (realised by the
executor). ``L_e`` is an estimate of the interaction matrix of the points
(:func:`vservo.camera.interaction_matrix`):

* ``interaction = "current"``: ``L(s(t), Z(t))`` with the depths chosen by ``depth``:
  ``"true"`` (from the simulation), ``"desired"`` (``Z*`` for every step) or
  ``"estimated"`` (from the PnP pose estimate of the current image with the believed model);
* ``"desired"``: the constant ``L(s*, Z*)``;
* ``"mean"``: ``(L(s(t), Z(t)) + L(s*, Z*)) / 2`` (Malis 2004; ViSP's ``vpServo::MEAN``).

With ``fx == fy`` the law is the same as the pixel-coordinate one of Corke's toolbox.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from vservo.camera import interaction_matrix
from vservo.control.base import (
    BaseController,
    ControlContext,
    ControllerInfo,
    Observation,
    RowBatch,
    ServoOptions,
    TaskCommand,
    gain_for_batch,
)

Array = NDArray[np.float64]


def point_interaction(xy: Array, Z: Array) -> Array:
    """Interaction matrix (2N, 6) of points, as :func:`vservo.camera.interaction_matrix`
    (:func:`point_interaction_batch` of one run)."""
    return point_interaction_batch(xy[None], Z[None])[0]


#: ``_MONOMIALS @ _L_OF_MONOMIALS``: a point's two rows of the interaction matrix from the
#: products ``m_i m_j`` of ``m = (1, x, y, 1/Z)`` (flat index ``4 i + j``), each entry a sum of
#: +-1 times one or two of them: ``[-1/Z, 0, x/Z, x y, -(1 + x^2), y]`` and
#: ``[0, -1/Z, y/Z, 1 + y^2, -x y, -x]``.
_L_OF_MONOMIALS = np.zeros((16, 12))
for _m, _col, _sign in ((3, 0, -1), (7, 2, 1), (6, 3, 1), (0, 4, -1), (5, 4, -1), (2, 5, 1),
                        (3, 7, -1), (11, 8, 1), (0, 9, 1), (10, 9, 1), (6, 10, -1),
                        (1, 11, -1)):  # fmt: skip
    _L_OF_MONOMIALS[_m, _col] = _sign
_L_OF_MONOMIALS.setflags(write=False)


def point_interaction_batch(xy: Array, Z: Array) -> Array:
    """Interaction matrices (B, 2N, 6) of points ``xy`` (B, N, 2) at depths ``Z`` (B, N) m.

    Built from the products of ``(1, x, y, 1/Z)`` with one matrix product (the same numbers
    as writing the twelve entries one by one, in a few whole-array operations).
    """
    B, N = Z.shape
    m = np.empty((4, B * N))  # points along the last axis: long inner loops whatever B
    m[0] = 1.0
    m[1:3] = xy.reshape(B * N, 2).T
    np.divide(1.0, Z.reshape(B * N), out=m[3])
    products = (m[:, None, :] * m[None, :, :]).reshape(16, B * N)
    return (_L_OF_MONOMIALS.T @ products).T.reshape(B, 2 * N, 6)


def ibvs_task(
    xy: Array,
    Z: Array,
    xy_d: Array,
    Z_d: Array,
    *,
    interaction: str = "current",
    L_desired: Array | None = None,
) -> tuple[Array, Array]:
    """The IBVS task ``(e (2N,), L_e (2N, 6))`` for points ``xy`` (N, 2) at depths ``Z`` (N,) m.

    ``xy_d``, ``Z_d``: desired normalised coordinates and depths; ``L_desired`` a precomputed
    ``L(xy_d, Z_d)`` (optional, saves time in loops). :func:`ibvs_task_batch` of one run.
    """
    Ld = interaction_matrix(xy_d, Z_d) if L_desired is None else L_desired
    e, L = ibvs_task_batch(xy[None], Z[None], xy_d[None], Ld[None], interaction=interaction)
    return e[0], L[0]


def ibvs_task_batch(
    xy: Array, Z: Array, xy_d: Array, L_desired: Array, *, interaction: str = "current"
) -> tuple[Array, Array]:
    """IBVS tasks of B runs: ``(e (B, 2N), L_e (B, 2N, 6))`` for points ``xy`` (B, N, 2) at
    depths ``Z`` (B, N), desired points ``xy_d`` (B, N, 2) and ``L(xy_d, Z_d)`` (B, 2N, 6)."""
    e = (xy - xy_d).reshape(xy.shape[0], -1)
    if interaction == "current":
        return e, point_interaction_batch(xy, Z)
    if interaction == "desired":
        return e, L_desired
    return e, 0.5 * (point_interaction_batch(xy, Z) + L_desired)


def depths_from_pose(T_cam_obj: Array, points_obj_m: Array) -> Array:
    """Depth (N,) of the object's points (N, 3) in the camera frame at pose ``T_cam_obj``."""
    return depths_from_pose_batch(T_cam_obj[None], points_obj_m[None])[0]


def depths_from_pose_batch(T_cam_obj: Array, points_obj_m: Array) -> Array:
    """Depths (B, N) of points (B, N, 3) at poses ``T_cam_obj`` (B, 4, 4)."""
    return (points_obj_m @ T_cam_obj[:, 2, :3, None])[:, :, 0] + T_cam_obj[:, 2, 3:4]


class IBVSBatch(RowBatch):
    """IBVS for B runs at once: one set of options but the constant gain, per-run goals.

    ``task(xy (B, N, 2), Z (B, N), T_cam_obj (B, 4, 4) | None) -> (e, L_e, gain (B,))``;
    ``needs_pose``: the law reads ``T_cam_obj`` (``depth = "estimated"``).
    """

    def __init__(self, laws: Sequence[IBVS]) -> None:
        o = laws[0].options
        self.options = o
        self.needs_pose = o.depth == "estimated"
        self.gains = np.array([law.options.gain for law in laws])
        self.xy_d = np.array([law.context.goal.xy for law in laws])
        self.Z_d = np.array([law.context.goal.Z_m for law in laws])
        self.L_d = point_interaction_batch(self.xy_d, self.Z_d)
        self.P_obj = np.array([law.context.belief.points_obj_m for law in laws])

    def task(self, xy: Array, Z: Array, T_cam_obj: Array | None) -> tuple[Array, Array, Array]:
        depth = self.options.depth
        if depth == "desired":
            Z = self.Z_d
        elif depth == "estimated":
            assert T_cam_obj is not None
            Z = depths_from_pose_batch(T_cam_obj, self.P_obj)
        e, L = ibvs_task_batch(xy, Z, self.xy_d, self.L_d, interaction=self.options.interaction)
        return e, L, gain_for_batch(self.options, self.gains, e)


class IBVS(BaseController):
    """IBVS with the options ``gain``, ``adaptive_gain``, ``interaction`` and ``depth``."""

    name = "ibvs"
    #: The law for many runs at once (the lockstep loop); :meth:`update` is its batch of one.
    batch_law = IBVSBatch

    def __init__(self, options: ServoOptions) -> None:
        super().__init__(options)
        self._one: IBVSBatch | None = None

    def reset(self, context: ControlContext) -> None:
        super().reset(context)
        self._one = None  # made at the first update (a run in lockstep never needs it)

    def update(self, obs: Observation) -> TaskCommand:
        if self._one is None:
            self._one = IBVSBatch([self])
        T = obs.T_cam_obj[None] if self._one.needs_pose else None
        e, L, gain = self._one.task(obs.xy[None], obs.Z_m[None], T)
        return TaskCommand(error=e[0], interaction=L[0], gain=float(gain[0]))


#: How the registry builds this law (listed in :data:`vservo.control.base.BUILTIN_CONTROLLERS`).
CONTROLLER = ControllerInfo(
    "ibvs",
    IBVS,
    description="image-based visual servoing on the points (v = -lambda L^+ (s - s*))",
    thesis_time_s=21.20,
)
