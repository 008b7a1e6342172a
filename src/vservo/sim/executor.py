"""Command realisation: how a controller's command moves the robot over one step.

:class:`Executor` turns a :class:`~vservo.control.base.Command` into a :class:`Motion` of
the free camera or the arm over one period ``dt_s`` (shorter at a trajectory's end):

* :class:`TaskCommand` ``(e, L_e, lambda)``: free camera ``v_c = -lambda L_e^+ e``
  integrated with the exponential map after per-axis saturation; arm ``qd = -lambda J^+ e``
  with ``J = L_e cV_f fJ(q)`` (m, n), ``cV_f`` the twist transform of the *believed*
  hand-eye, ``fJ`` the flange-frame Jacobian, ``J^+`` from :func:`vservo.linalg.solve_task`
  (pseudo-inverse, damped near singularities, or constant damping ``mu``);
* :class:`TwistCommand`: the same with ``J = cV_f fJ`` (a camera twist);
* :class:`JointVelocityCommand`: ``qd`` directly (arms);
* :class:`TrajectoryCommand`: ``q(t)`` sampled from the trajectory (arms); it stays active
  until it ends or another command replaces it, and ``None`` follows it on.

Every joint motion goes through one place, :meth:`Executor.move_joints`: joint velocities
scaled down together (direction kept) so that no joint exceeds ``qd_max``
(:func:`saturate_joint_velocity`), a joint that would cross its position limit ends the run
``joint_limit`` before the step is taken (:func:`check_joint_limits`, never a silent clamp),
then the integration ``q + qd h`` and the camera twist realised through the *true* hand-eye.
A task Jacobian whose smallest singular value is below ``singular_rcond`` times its
largest, with no damping, ends the run ``singular``; a non-finite command ``diverged``.
Failures are raised as :class:`~vservo.sim.stop.StopRun`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from vservo.control.base import (
    Command,
    JointVelocityCommand,
    TaskCommand,
    TrajectoryCommand,
    TwistCommand,
)
from vservo.errors import InputError
from vservo.geometry import invert_batch, se3_exp_batch, twist_transform_batch
from vservo.linalg import solve_task_batch
from vservo.robots import FreeCamera, SerialArm
from vservo.sim.result import Status
from vservo.sim.stop import StopRun
from vservo.sim.world import World

Array = NDArray[np.float64]

#: Default relative singular-value threshold of the task Jacobian.
SINGULAR_RCOND = 1e-9


def exp_step(T: Array, xi: Array) -> Array:
    """``T @ se3_exp(xi)`` (4, 4) for a twist ``xi = (v, omega) * dt`` (6,): :func:`exp_step_batch`
    of one."""
    return exp_step_batch(T[None], xi[None])[0]


def exp_step_batch(T: Array, xi: Array) -> Array:
    """``T_b @ se3_exp(xi_b)`` (B, 4, 4) for poses (B, 4, 4) and twists ``(v, omega) * dt`` (B, 6)
    (:func:`vservo.geometry.se3_exp_batch`)."""
    return T @ se3_exp_batch(xi)


def saturate_batch(x: Array, limits: Array) -> Array:
    """Scale each row of ``x`` (B, k) so that no entry exceeds ``limits`` (k,) or (B, k) in
    magnitude, the direction kept: joint velocities, or a free camera's ``(v, omega)``."""
    r = np.abs(x) / limits
    if r.max() <= 1.0:  # nothing to scale (the usual case): x as it is
        return x
    ratio = r.max(axis=1)
    return np.where((ratio > 1.0)[:, None], x / np.maximum(ratio, 1.0)[:, None], x)


def saturate_joint_velocity(qd: Array, qd_max: Array) -> Array:
    """Scale ``qd`` (n,) so that no joint exceeds ``qd_max`` (direction kept)."""
    return saturate_batch(np.array(qd, dtype=float)[None], qd_max)[0]


def joint_limit_message(arm: SerialArm, q_new: Array, when_s: float) -> str | None:
    """Which joint of ``q_new`` (n,) is outside ``arm``'s limits at ``when_s`` (s); None if none."""
    below = q_new < arm.q_min - 1e-12
    above = q_new > arm.q_max + 1e-12
    if not (below.any() or above.any()):
        return None
    i = int(np.flatnonzero(below | above)[0])
    side, lim = ("lower", arm.q_min[i]) if below[i] else ("upper", arm.q_max[i])
    return (
        f"joint {i + 1} ({arm.joint_names[i]}) would cross its {side} limit "
        f"{math.degrees(lim):.2f} deg (reaching {math.degrees(q_new[i]):.2f} deg) "
        f"at t = {when_s:.3f} s"
    )


def check_joint_limits(arm: SerialArm, q_new: Array, when_s: float) -> None:
    """Raise :class:`StopRun` (``joint_limit``) if ``q_new`` is outside ``arm``'s limits."""
    msg = joint_limit_message(arm, q_new, when_s)
    if msg is not None:
        raise StopRun(Status.JOINT_LIMIT, msg)


def _rows_not_finite(x: Array) -> list[int]:
    """Rows of ``x`` (B, k) with a NaN or an infinity."""
    if math.isfinite(x.sum()):  # a finite sum: every entry finite (one call, the usual case)
        return []
    finite = np.isfinite(x)
    return [] if finite.all() else np.flatnonzero(~finite.all(axis=1)).tolist()


#: A run of a batch that a step ended: ``(row, status, message)``.
Stop = tuple[int, Status, str]


class BatchMotion(NamedTuple):
    """One step of B runs: the state after it, and the rows it ended (not advanced)."""

    T_base_cam: Array  #: (B, 4, 4) true camera poses
    q: Array | None  #: (B, n) joint angles (rad); None for free cameras
    twist_cam: Array  #: (B, 6) camera twists realised
    qd: Array | None  #: (B, n) joint velocities applied (rad/s)
    stops: list[Stop]  #: rows that end here (their state is not meaningful)


class BatchExecutor:
    """The physics of B runs on the same robot model, vectorised over the run axis.

    Every command realisation goes through here, for one run (:class:`Executor`) or many
    (:mod:`vservo.sim.lockstep`): ``T_base_cam`` (B, 4, 4), ``q`` (B, n) in, the state after
    one step out. Per run: the believed and the true hand-eye (``cV_f``, ``T_flange_cam``)
    and, for free cameras, the velocity limits.
    """

    def __init__(
        self,
        worlds: Sequence[World],
        *,
        damping: float = 0.0,
        singular_rcond: float = SINGULAR_RCOND,
    ) -> None:
        robot = worlds[0].robot
        self.arm = robot if isinstance(robot, SerialArm) else None
        self.damping = damping
        self.rcond = singular_rcond
        self.T_flange_cam = np.array([w.T_flange_cam for w in worlds])
        self.cV_f_belief = twist_transform_batch(
            invert_batch(np.array([w.belief.T_flange_cam for w in worlds]))
        )
        self.cV_f_true = twist_transform_batch(invert_batch(self.T_flange_cam))
        lims = []
        for w in worlds:
            r = w.robot
            lims.append(
                [r.v_max_m_s] * 3 + [r.w_max_rad_s] * 3
                if isinstance(r, FreeCamera)
                else [math.inf] * 6
            )
        self.twist_limits = np.array(lims)
        #: The joint limits with the 1e-12 rad slack of :func:`joint_limit_message`.
        self.q_lo = None if self.arm is None else self.arm.q_min - 1e-12
        self.q_hi = None if self.arm is None else self.arm.q_max + 1e-12
        self.unlimited = bool(np.isinf(self.twist_limits).all())
        #: (B, 6, n) flange Jacobian at the current joints (set by :meth:`camera_pose`).
        self.fJ: Array | None = None

    def take(self, rows: Any) -> BatchExecutor:
        """The executor of a subset of the runs (``rows``: indices or a mask)."""
        out = object.__new__(BatchExecutor)
        out.__dict__.update(self.__dict__)
        for name in ("cV_f_belief", "cV_f_true", "T_flange_cam", "twist_limits"):
            setattr(out, name, getattr(self, name)[rows])
        out.fJ = None if self.fJ is None else self.fJ[rows]
        return out

    def camera_pose(self, q: Array) -> Array:
        """True camera poses (B, 4, 4) at joints ``q`` (B, n); keeps ``fJ(q)`` for the step."""
        assert self.arm is not None
        T_flange, self.fJ = self.arm.fk_jacobian_batch(q)
        return T_flange @ self.T_flange_cam

    def task_step(
        self,
        L: Array | None,
        e: Array,
        gain: Array,
        t_s: float,
        h_s: float,
        T: Array,
        q: Array | None,
        feedforward: Array | None = None,
    ) -> BatchMotion:
        """Realise ``-gain L^+ e`` (task, ``L`` (B, m, 6)) or the twist ``e`` (B, 6) (``L`` None,
        ``gain`` -1) over ``h_s`` seconds from ``t_s``: module docstring. ``feedforward``
        (B, 6): a camera twist added outside the inversion (:class:`TaskCommand`)."""
        stops: list[Stop] = []
        if self.arm is None:
            if L is None:
                v = e.copy()
            else:
                x, ratio = solve_task_batch(L, e, self.damping, self.rcond)
                for b in _rows_not_finite(x):
                    stops.append(
                        (
                            int(b),
                            Status.SINGULAR,
                            f"interaction matrix ({L.shape[1]}x6) lost rank at t = {t_s:.3f} s "
                            f"(sigma_min / sigma_max = {ratio[b]:.2e})",
                        )
                    )
                v = -gain[:, None] * x
            if feedforward is not None:
                v = v + feedforward
            twist = v if self.unlimited else saturate_batch(v, self.twist_limits)
            T_new = exp_step_batch(T, twist * h_s)
            # A finite solution and gain give a finite twist: check only when needed.
            checked = L is not None and not stops and feedforward is None
            return self._finish(stops, t_s, T_new, None, twist, None, checked=checked)
        assert q is not None and self.fJ is not None
        J_cam = self.cV_f_belief @ self.fJ
        J = J_cam if L is None else L @ J_cam
        x, ratio = solve_task_batch(J, e, self.damping, self.rcond)
        for b in _rows_not_finite(x):
            stops.append(
                (
                    int(b),
                    Status.SINGULAR,
                    f"task Jacobian J = L cV_f fJ ({J.shape[1]}x{J.shape[2]}) lost rank "
                    f"at t = {t_s:.3f} s, q = {np.round(np.degrees(q[b]), 2).tolist()} deg "
                    f"(sigma_min / sigma_max = {ratio[b]:.2e}); set damping > 0",
                )
            )
        qd = -gain[:, None] * x
        checked = not stops  # x finite: so are qd and the twist (finite gains and models)
        if feedforward is not None:
            ff = solve_task_batch(J_cam, feedforward, max(self.damping, 1e-9), self.rcond)[0]
            qd = qd + ff
            checked = False
        qd = saturate_batch(qd, self.arm.qd_max)
        return self.joint_step(q, q + qd * h_s, qd, t_s, t_s + h_s, stops, checked=checked)

    def joint_step(
        self,
        q: Array,
        q_new: Array,
        qd: Array,
        t_s: float,
        when_s: float,
        stops: list[Stop] | None = None,
        *,
        checked: bool = False,
    ) -> BatchMotion:
        """Move the joints from ``q`` to ``q_new`` (B, n) with the (saturated) velocity ``qd``:
        the limits at ``when_s``, then the realised twist ``cV_f(true) fJ(q) qd`` and the new
        camera pose."""
        assert self.arm is not None and self.fJ is not None
        stops = [] if stops is None else stops
        arm = self.arm
        assert self.q_lo is not None and self.q_hi is not None
        if (q_new < self.q_lo).any() or (q_new > self.q_hi).any():
            outside = (q_new < self.q_lo) | (q_new > self.q_hi)
            ended = {b for b, _, _ in stops}
            for b in np.flatnonzero(outside.any(axis=1)):
                if int(b) not in ended:
                    msg = joint_limit_message(arm, q_new[b], when_s)
                    assert msg is not None
                    stops.append((int(b), Status.JOINT_LIMIT, msg))
            checked = False
        twist = np.einsum("bij,bj->bi", self.cV_f_true, np.einsum("bij,bj->bi", self.fJ, qd))
        return self._finish(stops, t_s, None, q_new, twist, qd, checked=checked)

    def _finish(
        self,
        stops: list[Stop],
        t_s: float,
        T: Array | None,
        q: Array | None,
        twist: Array,
        qd: Array | None,
        *,
        checked: bool = False,
    ) -> BatchMotion:
        """The state after the step; ``checked``: the command is known finite (no test)."""
        if not checked:
            ended = {b for b, _, _ in stops}
            bad = _rows_not_finite(twist)
            if qd is not None:
                bad = sorted(set(bad) | set(_rows_not_finite(qd)))
            for b in bad:
                if int(b) not in ended:
                    stops.append(
                        (int(b), Status.DIVERGED, f"non-finite command at t = {t_s:.3f} s")
                    )
        if q is not None:
            T = self.camera_pose(q)
        assert T is not None
        return BatchMotion(T, q, twist, qd, stops)


@dataclass(frozen=True)
class Motion:
    """What one realised step did. Immutable.

    Attributes
    ----------
    T_base_cam:
        (4, 4) true camera pose at the end of the step.
    q:
        (n,) joint angles (rad) at the end, None for the free camera.
    twist_cam:
        (6,) camera twist realised during the step (true hand-eye), camera frame.
    qd:
        (n,) joint velocities applied (rad/s), None for the free camera.
    duration_s:
        Length of the step (s): ``dt_s``, or less at a trajectory's end.
    """

    T_base_cam: Array
    q: Array | None
    twist_cam: Array
    qd: Array | None
    duration_s: float


class Executor:
    """Realises commands on the world's robot (module docstring); one per run.

    The physics is :class:`BatchExecutor`'s, for a batch of one; this class adds what only
    per-run loops have: trajectory commands and joint-velocity commands.

    Parameters
    ----------
    world:
        The run's world: its robot, the true hand-eye (for the realised twist and the camera
        pose) and the belief's hand-eye (for the task Jacobian).
    damping:
        mu of the constant damped least squares (0: pseudo-inverse, damped near
        singularities).
    singular_rcond:
        ``sigma_min / sigma_max`` below which the task Jacobian is singular (no damping).
    """

    def __init__(
        self, world: World, *, damping: float = 0.0, singular_rcond: float = SINGULAR_RCOND
    ) -> None:
        self.world = world
        self.batch = BatchExecutor([world], damping=damping, singular_rcond=singular_rcond)
        self.arm = self.batch.arm
        self.zero_twist = np.zeros(6)
        self.zero_qd = None if self.arm is None else np.zeros(self.arm.dof)
        self._trajectory: TrajectoryCommand | None = None
        self._traj_t0 = 0.0
        self._traj_duration = 0.0
        self._q_kin: Array | None = None

    @property
    def following_trajectory(self) -> bool:
        """True while a trajectory command is active (the robot is not standing still)."""
        return self._trajectory is not None

    def standing_still(self, T_base_cam: Array, q: Array | None) -> Motion:
        """A step of no motion (latency before a delayed command; the last sample)."""
        return Motion(T_base_cam, q, self.zero_twist, self.zero_qd, 0.0)

    def _kinematics_at(self, q: Array) -> None:
        """Make the batch's flange Jacobian the one at ``q``."""
        if q is not self._q_kin or self.batch.fJ is None:
            self.batch.camera_pose(q[None])
            self._q_kin = q

    def realise(
        self, cmd: Command | None, t_s: float, dt_s: float, T_base_cam: Array, q: Array | None
    ) -> Motion:
        """Realise ``cmd`` from time ``t_s`` for one period ``dt_s`` (module docstring).

        ``T_base_cam`` (4, 4) and ``q`` (n,) are the true state before the step; ``None``
        follows the active trajectory, or stands still. Raises :class:`StopRun`.
        """
        arm = self.arm
        is_traj = type(cmd) is TrajectoryCommand
        if is_traj:
            if arm is None:
                raise InputError("a trajectory command needs an arm, not a free camera")
            assert isinstance(cmd, TrajectoryCommand)
            self._trajectory, self._traj_t0 = cmd, t_s
            self._traj_duration = cmd.resolved_duration_s()
        elif cmd is not None:
            self._trajectory = None
        if q is not None:
            self._kinematics_at(q)
        traj = self._trajectory
        h = dt_s
        if traj is not None and (cmd is None or is_traj):
            assert q is not None
            remaining = self._traj_t0 + self._traj_duration - t_s
            if remaining <= 1e-12:
                self._trajectory = None
                return Motion(T_base_cam, q, self.zero_twist, self.zero_qd, dt_s)
            h = min(dt_s, remaining)
            q_new, _ = traj.at(t_s + h - self._traj_t0)
            m = self.batch.joint_step(q[None], q_new[None], ((q_new - q) / h)[None], t_s, t_s + h)
        elif isinstance(cmd, TaskCommand | TwistCommand):
            ff = None
            if isinstance(cmd, TwistCommand):
                L, e, gain = None, cmd.twist_cam, -1.0
            else:
                L, e, gain = cmd.interaction[None], cmd.error, cmd.gain
                ff = None if cmd.feedforward is None else cmd.feedforward[None]
            m = self.batch.task_step(
                L,
                np.asarray(e, dtype=float)[None],
                np.array([gain]),
                t_s,
                h,
                T_base_cam[None],
                None if q is None else q[None],
                ff,
            )
        elif isinstance(cmd, JointVelocityCommand):
            if arm is None or q is None:
                raise InputError("a joint-velocity command needs an arm, not a free camera")
            qd = saturate_batch(np.array(cmd.qd, dtype=float)[None], arm.qd_max)
            m = self.batch.joint_step(q[None], q[None] + qd * h, qd, t_s, t_s + h)
        else:
            return Motion(T_base_cam, q, self.zero_twist, self.zero_qd, dt_s)
        if m.stops:
            _, status, message = m.stops[0]
            raise StopRun(status, message)
        q_out = None if m.q is None else m.q[0]
        self._q_kin = q_out
        return Motion(m.T_base_cam[0], q_out, m.twist_cam[0], None if m.qd is None else m.qd[0], h)
