"""Recording of a run's samples: one row per image, the motion applied after it.

:class:`Recorder` collects, at each control instant ``k``, the time, the true camera pose,
the measured pixels, the pixel error and the joint angles (:meth:`Recorder.sample`), and the
camera twist and joint velocities applied from ``t_k`` to ``t_{k+1}``
(:meth:`Recorder.motion`); :meth:`Recorder.series` closes the run (zero motion after the last
sample) and returns the arrays :class:`~vservo.sim.result.RunResult` holds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from vservo.control.base import Controller
from vservo.robots import SerialArm
from vservo.sim.result import RunResult, Status
from vservo.sim.world import World

if TYPE_CHECKING:
    from vservo.sim.run import RunSettings

Array = NDArray[np.float64]


class Series(NamedTuple):
    """The time series of a run (``m`` samples): see :class:`~vservo.sim.result.RunResult`."""

    t_s: Array
    q: Array | None
    qd: Array | None
    T_base_cam: Array
    features_px: Array
    error_px: Array
    twist_cam: Array


class Recorder:
    """Collects one run's samples (module docstring).

    ``dof`` is the number of joints of the arm, None for the free camera (no ``q``, ``qd``).
    """

    def __init__(self, dof: int | None) -> None:
        self._zero_twist = np.zeros(6)
        self._zero_qd = None if dof is None else np.zeros(dof)
        self.t_s: list[float] = []
        self._q: list[Array] = []
        self._qd: list[Array] = []
        self._T: list[Array] = []
        self._uv: list[Array] = []
        self.error_px: list[float] = []
        self._twist: list[Array] = []

    def sample(
        self, t_s: float, T_base_cam: Array, uv_px: Array, error_px: float, q: Array | None
    ) -> None:
        """One image at ``t_s``: true camera pose (4, 4), measured pixels (N, 2), error (px)."""
        self.t_s.append(t_s)
        self._T.append(T_base_cam)
        self._uv.append(uv_px)
        self.error_px.append(error_px)
        if q is not None:
            self._q.append(q)

    def motion(self, twist_cam: Array, qd: Array | None) -> None:
        """The camera twist (6,) and joint velocities (n,) applied after the last sample."""
        self._twist.append(twist_cam)
        if qd is not None:
            self._qd.append(qd)

    def series(self) -> Series:
        """The arrays of the run; the last sample gets zero motion."""
        self.motion(self._zero_twist, self._zero_qd)
        return Series(
            t_s=np.array(self.t_s),
            q=np.array(self._q) if self._q else None,
            qd=np.array(self._qd) if self._qd else None,
            T_base_cam=np.array(self._T),
            features_px=np.array(self._uv),
            error_px=np.array(self.error_px),
            twist_cam=np.array(self._twist),
        )


def last_sample(result: RunResult) -> RunResult:
    """``result`` with its time series cut to the last sample (everything else kept)."""
    r = result

    def last(a: Array | None) -> Array | None:
        return None if a is None else a[-1:].copy()

    return replace(
        r,
        t_s=r.t_s[-1:].copy(),
        q=last(r.q),
        qd=last(r.qd),
        T_base_cam=r.T_base_cam[-1:].copy(),
        features_px=r.features_px[-1:].copy(),
        error_px=r.error_px[-1:].copy(),
        twist_cam=r.twist_cam[-1:].copy(),
    )


def run_result(
    world: World,
    controller_name: str,
    status: Status,
    message: str,
    convergence_time_s: float | None,
    steps: int,
    settings: RunSettings,
    series: Series,
    options: Mapping[str, Any] | None,
    controller: Controller,
) -> RunResult:
    """The :class:`RunResult` of a finished run (the converged message is written here).

    ``steps``: control updates applied before the convergence time (all, if not
    converged); ``settings``: the run's :class:`~vservo.sim.run.RunSettings`; ``controller``
    adds its ``extra()`` fields and ``planned_move()``.
    """
    if status is Status.CONVERGED:
        assert convergence_time_s is not None
        message = (
            f"converged at t = {convergence_time_s:.3f} s after {steps} control updates "
            f"(pixel error {series.error_px[-1]:.3f} px < {settings.tolerance_px:g} px)"
        )
    else:
        convergence_time_s = None
    robot = world.robot
    arm = robot if isinstance(robot, SerialArm) else None
    return RunResult(
        scenario=world.name,
        controller=controller_name,
        status=status,
        message=message,
        convergence_time_s=convergence_time_s,
        steps=steps,
        tolerance_px=settings.tolerance_px,
        dt_s=settings.dt_s,
        **series._asdict(),
        goal_uv_px=world.goal_uv_px,
        T_base_cam_goal=world.T_base_cam_goal,
        T_base_object=world.T_base_object,
        points_obj_m=world.points_obj_m,
        q_goal=world.q_goal,
        q_min=None if arm is None else arm.q_min,
        q_max=None if arm is None else arm.q_max,
        image_size_px=(world.camera.width_px, world.camera.height_px),
        options=dict(options or {}),
        extra=dict(controller.extra()),
        planned_move=controller.planned_move(),
    )
