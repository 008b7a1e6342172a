"""How a joint-space plan reaches the drive unit: speed levels, move durations, commands.

The drive unit interpolates its own joint moves at one of ten speed levels (``SP 0..9``, with
``H``/``L`` for short/long acceleration). Its real speed table is **unknown** (``rvm1.md``
section 2). vservo assumes the table below, as fractions of the arm model's joint limits, and
that a joint move (``MJ``) is *synchronised*: every joint follows the same normalised
trapezoidal speed profile, so all joints start and arrive together and none exceeds its
assumed speed or acceleration:

=====  ==============================  =========================================
level  joint speed (x ``qd_max``)      joint acceleration (x ``qdd_max``)
=====  ==============================  =========================================
n      ``(n + 1) / 10``                ``H``: 1.0 x speed fraction; ``L``: 0.5 x
=====  ==============================  =========================================

(so level 9 with ``H`` is the model's limits, level 0 a tenth of the speed). These numbers are
assumptions to be replaced by measured ones (:class:`SpeedTable` is a parameter everywhere).

Mapping chosen for a time-optimal plan (``docs/robot-link.md``): **one ``MJ`` joint move** at
the *slowest* speed level whose predicted duration still fits in the plan's duration (the
fastest allowed level if none fits); the unit's own interpolation then executes it. For a
minimum-time plan that is level 9. :func:`plan_to_commands` returns the commands and the
predicted duration, so a run can report planned, predicted and measured times side by side.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError
from vservo.hardware.protocol import (
    UnitConvention,
    encode_move_joints,
    encode_speed,
    quantize_joints,
    unit_tenths_to_joints,
)
from vservo.hardware.safety import (
    SafetyLimits,
    check_joint_path,
    check_joint_speeds,
    check_speed_level,
)
from vservo.robots.dh import SerialArm

Array = NDArray[np.float64]

#: ASSUMED speed fractions of levels 0..9 (x the model's joint speed limits).
DEFAULT_SPEED_FRACTIONS: tuple[float, ...] = tuple((n + 1) / 10 for n in range(10))
#: Joint displacements below this (rad) count as not moving.
MOVING_EPS_RAD = 1e-12
#: Relative slack when deciding whether a level "fits" a plan's duration.
FIT_REL_TOL = 1e-6


@dataclass(frozen=True)
class SpeedTable:
    """ASSUMED mapping from ``SP`` level to joint speed and acceleration limits.

    Attributes
    ----------
    speed_fractions:
        (10,) fraction of the model's ``qd_max`` at levels 0..9.
    accel_fraction_h, accel_fraction_l:
        Acceleration as a fraction of the model's ``qdd_max`` times the level's speed
        fraction, for ``SP n,H`` (short acceleration time) and ``SP n,L`` (long).
    """

    speed_fractions: tuple[float, ...] = DEFAULT_SPEED_FRACTIONS
    accel_fraction_h: float = 1.0
    accel_fraction_l: float = 0.5

    def __post_init__(self) -> None:
        f = tuple(float(v) for v in self.speed_fractions)
        if len(f) != 10 or not all(math.isfinite(v) and v > 0 for v in f):
            raise InputError(f"speed_fractions must be 10 positive numbers, got {f}")
        if any(b < a for a, b in itertools.pairwise(f)):
            raise InputError("speed_fractions must not decrease with the level")
        for name in ("accel_fraction_h", "accel_fraction_l"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be > 0, got {v}")
        object.__setattr__(self, "speed_fractions", f)

    def joint_speed_limits(self, arm: SerialArm, level: int) -> Array:
        """(n,) joint speeds (rad/s) the unit is assumed to use at ``level``."""
        return self.speed_fractions[_level(level)] * arm.qd_max

    def joint_accel_limits(self, arm: SerialArm, level: int, acceleration: str = "H") -> Array:
        """(n,) joint accelerations (rad/s^2) assumed at ``level`` with ``H`` or ``L``."""
        if acceleration not in ("H", "L"):
            raise InputError(f"acceleration must be 'H' or 'L', got {acceleration!r}")
        k = self.accel_fraction_h if acceleration == "H" else self.accel_fraction_l
        return k * self.speed_fractions[_level(level)] * arm.qdd_max


def _level(level: int) -> int:
    if isinstance(level, bool) or not isinstance(level, int | np.integer) or not 0 <= level <= 9:
        raise InputError(f"speed level must be an integer in 0..9, got {level!r}")
    return int(level)


def trapezoid_duration(distance: float, v_max: float, a_max: float) -> float:
    """Rest-to-rest time (s) over ``distance`` with speed ``v_max`` and acceleration ``a_max``.

    Triangular profile ``2 sqrt(D / a)`` when the top speed is not reached, otherwise
    ``D / v + v / a``.
    """
    d = abs(float(distance))
    if d == 0.0:
        return 0.0
    if v_max <= 0 or a_max <= 0:
        raise InputError("trapezoid_duration: v_max and a_max must be > 0")
    if d <= v_max * v_max / a_max:
        return 2.0 * math.sqrt(d / a_max)
    return d / v_max + v_max / a_max


def minimum_time_trapezoid(dq_rad: ArrayLike, qd_max: ArrayLike, qdd_max: ArrayLike) -> float:
    """Lower bound (s) on a rest-to-rest move: the slowest joint alone at its own limits.

    Parameters
    ----------
    dq_rad:
        (n,) joint displacement (rad).
    qd_max, qdd_max:
        (n,) speed (rad/s) and acceleration (rad/s^2) limits.
    """
    dq = np.abs(np.asarray(dq_rad, dtype=float).reshape(-1))
    v = np.asarray(qd_max, dtype=float).reshape(-1)
    a = np.asarray(qdd_max, dtype=float).reshape(-1)
    dq = np.where(dq > MOVING_EPS_RAD, dq, 0.0)  # below MOVING_EPS_RAD: not moving
    return max(
        (trapezoid_duration(d, vi, ai) for d, vi, ai in zip(dq, v, a, strict=True)), default=0.0
    )


@dataclass(frozen=True)
class SyncMove:
    """A synchronised joint move: every joint follows one normalised trapezoidal profile.

    ``q(t) = q_start + s(t) * dq`` with ``s`` going from 0 to 1 under a normalised speed
    ``v_norm`` (1/s) and acceleration ``a_norm`` (1/s^2), chosen as the largest values that keep
    every joint within its speed and acceleration limits.

    Attributes
    ----------
    dq_rad:
        (n,) joint displacement (rad).
    v_norm, a_norm:
        Normalised peak speed (1/s) and acceleration (1/s^2); 0 for a null move.
    duration_s:
        Time (s) from start to arrival.
    """

    dq_rad: Array
    v_norm: float
    a_norm: float
    duration_s: float

    @classmethod
    def plan(cls, dq_rad: ArrayLike, qd_max: ArrayLike, qdd_max: ArrayLike) -> SyncMove:
        """The fastest synchronised move over ``dq_rad`` (n,) within ``qd_max``/``qdd_max`` (n,)."""
        dq = np.asarray(dq_rad, dtype=float).reshape(-1)
        v = np.asarray(qd_max, dtype=float).reshape(-1)
        a = np.asarray(qdd_max, dtype=float).reshape(-1)
        moving = np.abs(dq) > MOVING_EPS_RAD
        if not np.any(moving):
            return cls(dq_rad=dq, v_norm=0.0, a_norm=0.0, duration_s=0.0)
        v_norm = float(np.min(v[moving] / np.abs(dq[moving])))
        a_norm = float(np.min(a[moving] / np.abs(dq[moving])))
        return cls(
            dq_rad=dq,
            v_norm=v_norm,
            a_norm=a_norm,
            duration_s=trapezoid_duration(1.0, v_norm, a_norm),
        )

    @property
    def peak_speed_rad_s(self) -> Array:
        """(n,) peak joint speeds (rad/s, absolute)."""
        if self.duration_s == 0.0:
            return np.zeros_like(self.dq_rad)
        s_dot = min(self.v_norm, math.sqrt(self.a_norm))  # unit distance: triangular if v^2/a > 1
        return np.abs(self.dq_rad) * s_dot

    def fraction(self, t_s: float) -> float:
        """``s(t)`` in [0, 1]: the fraction of the move done ``t_s`` seconds after the start."""
        T = self.duration_s
        if T == 0.0 or t_s >= T:
            return 1.0
        if t_s <= 0.0:
            return 0.0
        v, a = self.v_norm, self.a_norm
        if v * v / a >= 1.0:  # triangular
            half = T / 2.0
            if t_s <= half:
                return 0.5 * a * t_s * t_s
            r = T - t_s
            return 1.0 - 0.5 * a * r * r
        t_acc = v / a
        if t_s <= t_acc:
            return 0.5 * a * t_s * t_s
        if t_s <= T - t_acc:
            return 0.5 * v * t_acc + v * (t_s - t_acc)
        r = T - t_s
        return 1.0 - 0.5 * a * r * r


def predicted_move(
    arm: SerialArm,
    dq_rad: ArrayLike,
    *,
    speed_level: int,
    acceleration: str = "H",
    speed_table: SpeedTable | None = None,
) -> SyncMove:
    """The synchronised move the unit is assumed to make for ``dq_rad`` (n,) at a speed level."""
    table = speed_table or SpeedTable()
    return SyncMove.plan(
        dq_rad,
        table.joint_speed_limits(arm, speed_level),
        table.joint_accel_limits(arm, speed_level, acceleration),
    )


@dataclass(frozen=True)
class ExecutionPlan:
    """The commands that execute one joint move on the drive unit, and its timing.

    Attributes
    ----------
    commands:
        Command lines to send, in order (``SP n,H|L`` then ``MJ ...``), without terminators.
    speed_level, acceleration:
        The chosen ``SP`` level (0..9) and ``"H"``/``"L"``.
    q_start_rad, q_goal_rad:
        (n,) start and target on the unit's 0.1 deg grid (rad, vservo convention).
    start_tenths, goal_tenths, increment_tenths:
        (5,) the same in the unit's convention, 0.1 deg counts; ``increment = goal - start``.
    plan_duration_s:
        Duration (s) of the plan this executes (given, or the trapezoidal lower bound).
    predicted_duration_s:
        Duration (s) the unit is predicted to take under the assumed :class:`SpeedTable`.
    peak_speed_rad_s:
        (n,) predicted peak joint speeds (rad/s).
    """

    commands: tuple[str, ...]
    speed_level: int
    acceleration: str
    q_start_rad: Array
    q_goal_rad: Array
    start_tenths: tuple[int, ...]
    goal_tenths: tuple[int, ...]
    increment_tenths: tuple[int, ...]
    plan_duration_s: float
    predicted_duration_s: float
    peak_speed_rad_s: Array = field(repr=False)


def plan_to_commands(
    arm: SerialArm,
    q_start_rad: ArrayLike,
    q_goal_rad: ArrayLike,
    *,
    plan_duration_s: float | None = None,
    speed_level: int | None = None,
    acceleration: str = "H",
    speed_table: SpeedTable | None = None,
    convention: UnitConvention | None = None,
    limits: SafetyLimits | None = None,
) -> ExecutionPlan:
    """Map a rest-to-rest joint move onto drive-unit commands (pure; nothing is sent).

    Parameters
    ----------
    arm:
        The arm model (limits, kinematics).
    q_start_rad, q_goal_rad:
        (5,) joint start and goal (rad, vservo convention). Both are rounded to the unit's
        0.1 deg grid; the start should already be on it (the driver's tracked state is).
    plan_duration_s:
        Duration (s) of the planned trajectory (e.g. ruckig's time-optimal duration). Default:
        the trapezoidal lower bound at the model's limits, :func:`minimum_time_trapezoid`.
    speed_level:
        Force this ``SP`` level; default: the slowest level whose predicted duration fits in
        ``plan_duration_s``, or the fastest allowed level if none fits.
    acceleration:
        ``"H"`` or ``"L"`` for the ``SP`` command.
    speed_table, convention, limits:
        The assumed speed table, the unit's sign convention, and the safety limits
        (default: built from ``arm`` with the default margin).

    Returns
    -------
    ExecutionPlan

    Raises
    ------
    SafetyError
        If the target or the path leaves the limits (less the margin), the level is above the
        safety's ``max_speed_level``, or the predicted joint speeds exceed the arm's limits.
    JointLimitError
        If a rounded value falls outside the hard limits.
    """
    conv = convention or UnitConvention()
    table = speed_table or SpeedTable()
    lim = limits or SafetyLimits.from_arm(arm)
    # Safety first on the values as given, then again on the 0.1 deg grid actually sent.
    check_joint_path(lim, q_start_rad, q_goal_rad, arm=arm)
    start_t = quantize_joints(
        q_start_rad,
        convention=conv,
        q_min_rad=arm.q_min,
        q_max_rad=arm.q_max,
        joint_names=arm.joint_names,
    )
    goal_t = quantize_joints(
        q_goal_rad,
        convention=conv,
        q_min_rad=arm.q_min,
        q_max_rad=arm.q_max,
        joint_names=arm.joint_names,
    )
    q0 = unit_tenths_to_joints(start_t, convention=conv)
    q1 = unit_tenths_to_joints(goal_t, convention=conv)
    check_joint_path(lim, q0, q1, arm=arm)
    dq = q1 - q0
    if plan_duration_s is None:
        plan_T = minimum_time_trapezoid(dq, arm.qd_max, arm.qdd_max)
    else:
        plan_T = float(plan_duration_s)
        if not (math.isfinite(plan_T) and plan_T >= 0):
            raise InputError(f"plan_duration_s must be >= 0, got {plan_duration_s!r}")
    if speed_level is None:
        level = lim.max_speed_level
        for n in range(lim.max_speed_level + 1):
            move = predicted_move(
                arm, dq, speed_level=n, acceleration=acceleration, speed_table=table
            )
            if move.duration_s <= plan_T * (1 + FIT_REL_TOL) + 1e-9:
                level = n
                break
    else:
        level = check_speed_level(lim, speed_level)
    move = predicted_move(arm, dq, speed_level=level, acceleration=acceleration, speed_table=table)
    check_joint_speeds(lim, move.peak_speed_rad_s, what=f"MJ at speed level {level}")
    check_joint_speeds(lim, table.joint_speed_limits(arm, level), what=f"speed level {level}")
    inc = tuple(g - s for g, s in zip(goal_t, start_t, strict=True))
    commands = (encode_speed(level, acceleration=acceleration), encode_move_joints(inc))
    return ExecutionPlan(
        commands=commands,
        speed_level=level,
        acceleration=acceleration,
        q_start_rad=q0,
        q_goal_rad=q1,
        start_tenths=start_t,
        goal_tenths=goal_t,
        increment_tenths=inc,
        plan_duration_s=plan_T,
        predicted_duration_s=move.duration_s,
        peak_speed_rad_s=move.peak_speed_rad_s,
    )
