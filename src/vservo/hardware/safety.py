"""The safety layer: checks every motion before anything is sent to the drive unit.

A joint target, and every sample of the joint-interpolated path towards it, must lie inside
the joint limits shrunk by a margin, and (optionally) keep the flange above a floor height;
the joint speeds a speed level implies must not exceed the arm's limits. A violation raises
:class:`~vservo.errors.SafetyError` naming the joint, the value and the limit, and the caller
sends nothing. The functions are pure; :class:`SafetyLimits` is built once from the arm model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError, SafetyError
from vservo.robots.dh import SerialArm

Array = NDArray[np.float64]

#: Default margin (rad) kept inside every joint limit: 1 degree.
DEFAULT_MARGIN_RAD = math.radians(1.0)
#: Default largest joint step (rad) between two checked samples of a path: 1 degree.
DEFAULT_PATH_STEP_RAD = math.radians(1.0)


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the safety layer enforces (SI units, radians, vservo's joint convention).

    Attributes
    ----------
    q_min_rad, q_max_rad:
        (n,) hard joint limits (rad).
    qd_max_rad_s:
        (n,) joint speed limits (rad/s).
    margin_rad:
        Kept inside every joint limit (rad); a target closer than this to a limit is refused.
    path_step_rad:
        Largest joint change (rad) between two checked samples of a path.
    max_speed_level:
        Highest ``SP`` level allowed (0..9), e.g. lower for first trials.
    z_min_flange_m:
        If set, the flange origin must stay at least this high (m, base frame) along the path.
    joint_names:
        Names for the messages.
    """

    q_min_rad: Array
    q_max_rad: Array
    qd_max_rad_s: Array
    margin_rad: float = DEFAULT_MARGIN_RAD
    path_step_rad: float = DEFAULT_PATH_STEP_RAD
    max_speed_level: int = 9
    z_min_flange_m: float | None = None
    joint_names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        lo = np.array(self.q_min_rad, dtype=float).reshape(-1)
        hi = np.array(self.q_max_rad, dtype=float).reshape(-1)
        qd = np.array(self.qd_max_rad_s, dtype=float).reshape(-1)
        if not (lo.shape == hi.shape == qd.shape) or lo.size == 0:
            raise InputError(
                "safety limits: q_min_rad, q_max_rad, qd_max_rad_s must match in length"
            )
        if not (math.isfinite(self.margin_rad) and self.margin_rad >= 0):
            raise InputError(f"safety limits: margin_rad must be >= 0, got {self.margin_rad}")
        if np.any(hi - lo <= 2 * self.margin_rad):
            raise InputError("safety limits: the margin leaves no room inside some joint's limits")
        if not (math.isfinite(self.path_step_rad) and self.path_step_rad > 0):
            raise InputError(f"safety limits: path_step_rad must be > 0, got {self.path_step_rad}")
        if self.max_speed_level not in range(10):
            raise InputError(
                f"safety limits: max_speed_level must be 0..9, got {self.max_speed_level}"
            )
        if np.any(qd <= 0):
            raise InputError("safety limits: qd_max_rad_s must be > 0")
        object.__setattr__(self, "q_min_rad", lo)
        object.__setattr__(self, "q_max_rad", hi)
        object.__setattr__(self, "qd_max_rad_s", qd)
        if not self.joint_names:
            object.__setattr__(self, "joint_names", tuple(f"q{i + 1}" for i in range(lo.size)))

    @classmethod
    def from_arm(
        cls,
        arm: SerialArm,
        *,
        margin_rad: float = DEFAULT_MARGIN_RAD,
        path_step_rad: float = DEFAULT_PATH_STEP_RAD,
        max_speed_level: int = 9,
        z_min_flange_m: float | None = None,
    ) -> SafetyLimits:
        """Limits from an arm model (its joint and speed limits) plus the given margins."""
        return cls(
            q_min_rad=arm.q_min,
            q_max_rad=arm.q_max,
            qd_max_rad_s=arm.qd_max,
            margin_rad=margin_rad,
            path_step_rad=path_step_rad,
            max_speed_level=max_speed_level,
            z_min_flange_m=z_min_flange_m,
            joint_names=tuple(arm.joint_names),
        )

    @property
    def dof(self) -> int:
        return int(self.q_min_rad.size)


def _vector(limits: SafetyLimits, q: ArrayLike, name: str) -> Array:
    a = np.asarray(q, dtype=float).reshape(-1)
    if a.shape != (limits.dof,):
        raise SafetyError(f"{name}: expected {limits.dof} joint values, got {a.size}; nothing sent")
    if not np.all(np.isfinite(a)):
        raise SafetyError(f"{name}: joint values must be finite, got {a.tolist()}; nothing sent")
    return a


def check_joint_target(
    limits: SafetyLimits,
    q_rad: ArrayLike,
    *,
    name: str = "target",
    q_from_rad: ArrayLike | None = None,
) -> Array:
    """Return ``q_rad`` (n,) if every joint is inside its limits shrunk by the margin.

    Parameters
    ----------
    limits:
        The limits to enforce.
    q_rad:
        (n,) joint vector to check (rad).
    name:
        What ``q_rad`` is, for the message.
    q_from_rad:
        (n,) where the motion starts (rad). A joint that starts inside the margin band (e.g. the
        elbow at 0 deg, its limit, after ``OG``) may stay in the band on its way out, as long as
        it gets no closer to the limit than where it started and stays inside the hard limit.

    Raises
    ------
    SafetyError
        Naming the first joint outside, its value and the allowed range (degrees).
    """
    q = _vector(limits, q_rad, name)
    lo = limits.q_min_rad + limits.margin_rad
    hi = limits.q_max_rad - limits.margin_rad
    if q_from_rad is not None:
        q0 = _vector(limits, q_from_rad, "start")
        lo = np.maximum(np.minimum(lo, q0), limits.q_min_rad)
        hi = np.minimum(np.maximum(hi, q0), limits.q_max_rad)
    for i in range(limits.dof):
        if not (lo[i] - 1e-12 <= q[i] <= hi[i] + 1e-12):
            raise SafetyError(
                f"{name}: joint {i + 1} ({limits.joint_names[i]}) = {math.degrees(q[i]):.2f} deg "
                f"is outside [{math.degrees(lo[i]):.2f}, {math.degrees(hi[i]):.2f}] deg "
                f"(limits less a {math.degrees(limits.margin_rad):.2f} deg margin); nothing sent"
            )
    return q


def sample_joint_path(limits: SafetyLimits, q_start_rad: ArrayLike, q_goal_rad: ArrayLike) -> Array:
    """Samples (m, n) of the joint-interpolated path, at most ``path_step_rad`` apart per joint.

    Both ends are included (``m >= 2``).
    """
    q0 = _vector(limits, q_start_rad, "start")
    q1 = _vector(limits, q_goal_rad, "target")
    n_steps = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / limits.path_step_rad))
    s = np.linspace(0.0, 1.0, n_steps + 1)[:, None]
    return q0 + s * (q1 - q0)


def check_joint_path(
    limits: SafetyLimits,
    q_start_rad: ArrayLike,
    q_goal_rad: ArrayLike,
    *,
    arm: SerialArm | None = None,
) -> Array:
    """Check a joint-interpolated move, sampled, before it is sent.

    Parameters
    ----------
    limits:
        The limits to enforce.
    q_start_rad, q_goal_rad:
        (n,) start and target (rad, vservo convention).
    arm:
        Needed only when ``limits.z_min_flange_m`` is set (forward kinematics of the samples).

    Returns
    -------
    ndarray
        (m, n) the checked samples.

    Raises
    ------
    SafetyError
        If the target or any sample is outside the limits less the margin (a joint starting in
        the margin band may leave it, see :func:`check_joint_target`), or the flange goes below
        ``z_min_flange_m``.
    """
    check_joint_target(limits, q_goal_rad, name="target")
    samples = sample_joint_path(limits, q_start_rad, q_goal_rad)
    for k, q in enumerate(samples):
        check_joint_target(
            limits, q, name=f"path sample {k}/{len(samples) - 1}", q_from_rad=samples[0]
        )
    if limits.z_min_flange_m is not None:
        if arm is None:
            raise InputError("check_joint_path: z_min_flange_m is set, so the arm is needed")
        for k, q in enumerate(samples):
            z = float(arm.fk(q)[2, 3])
            if z < limits.z_min_flange_m:
                raise SafetyError(
                    f"path sample {k}/{len(samples) - 1}: flange at z = {z:.4f} m is below "
                    f"the floor {limits.z_min_flange_m:.4f} m; nothing sent"
                )
    return samples


def check_joint_speeds(limits: SafetyLimits, qd_rad_s: ArrayLike, *, what: str = "speed") -> Array:
    """Return ``qd_rad_s`` (n,) if no joint speed exceeds its limit (rad/s); else SafetyError."""
    qd = _vector(limits, qd_rad_s, what)
    for i in range(limits.dof):
        if abs(qd[i]) > limits.qd_max_rad_s[i] * (1 + 1e-9):
            raise SafetyError(
                f"{what}: joint {i + 1} ({limits.joint_names[i]}) would move at "
                f"{math.degrees(abs(qd[i])):.1f} deg/s, above its limit "
                f"{math.degrees(limits.qd_max_rad_s[i]):.1f} deg/s; nothing sent"
            )
    return qd


def check_speed_level(limits: SafetyLimits, level: int) -> int:
    """Return ``level`` if it is an integer 0..``max_speed_level``; else SafetyError."""
    if isinstance(level, bool) or not isinstance(level, int | np.integer):
        raise SafetyError(f"speed level must be an integer, got {level!r}; nothing sent")
    if not 0 <= int(level) <= limits.max_speed_level:
        raise SafetyError(
            f"speed level {level} is outside 0..{limits.max_speed_level} (safety limit); nothing sent"
        )
    return int(level)
