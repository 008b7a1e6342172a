"""Time-optimal rest-to-rest joint trajectories and their analytic minimum time.

Two independent computations of the same quantity, so each checks the other:

* :func:`plan_time_optimal` asks ``ruckig`` (Berscheid & Kröger 2021, offline
  ``Ruckig(dof).calculate``) for the fastest rest-to-rest motion under per-joint velocity,
  acceleration and optional jerk limits, with every joint arriving at the same time (time
  synchronisation: the slower joints are stretched to the duration of the slowest one);
* :func:`minimum_time` computes the same bound in closed form: for each joint the
  trapezoidal (or triangular) time when there is no jerk limit, the seven-phase S-curve time
  when there is one; the slowest joint sets the bound.

For rest-to-rest motions every duration at or above a joint's own minimum is feasible for it,
so the synchronised duration equals the analytic bound; ``tests/test_trajectory.py`` checks it.

Units: joint positions in rad, velocities rad/s, accelerations rad/s^2, jerks rad/s^3
(``docs/conventions.md``). Arrays of joint values are (n,); samples over time are (m, n).

Example
-------
>>> import numpy as np
>>> lim = JointLimits(qd_max=np.array([1.0]), qdd_max=np.array([2.0]))
>>> round(minimum_time(np.zeros(1), np.ones(1), lim).duration_s, 6)
1.5
>>> traj = plan_time_optimal(np.zeros(1), np.ones(1), lim)
>>> round(traj.duration_s, 6)
1.5
>>> s = traj.sample(np.array([0.0, 0.75, 1.5]))
>>> np.round(s.q[:, 0], 6).tolist()
[0.0, 0.5, 1.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError, TaskError

if TYPE_CHECKING:
    from vservo.robots.dh import SerialArm

Array = NDArray[np.float64]

#: Distances (rad) below this count as "no motion" for a joint in :func:`minimum_time_1dof`.
ZERO_DISTANCE_RAD = 1e-12


# --------------------------------------------------------------------------- limits
@dataclass(frozen=True)
class JointLimits:
    """Per-joint kinematic limits of a point-to-point motion (all symmetric, all > 0).

    Attributes
    ----------
    qd_max:
        (n,) velocity limits, rad/s.
    qdd_max:
        (n,) acceleration limits, rad/s^2.
    qddd_max:
        (n,) jerk limits, rad/s^3, or None for no jerk limit (trapezoidal profiles).
    """

    qd_max: Array
    qdd_max: Array
    qddd_max: Array | None = None

    def __post_init__(self) -> None:
        qd = _positive_vector(self.qd_max, "qd_max")
        object.__setattr__(self, "qd_max", qd)
        object.__setattr__(self, "qdd_max", _positive_vector(self.qdd_max, "qdd_max", n=qd.size))
        if self.qddd_max is not None:
            j = _positive_vector(self.qddd_max, "qddd_max", n=qd.size, allow_inf=True)
            object.__setattr__(self, "qddd_max", None if np.all(np.isinf(j)) else j)

    @property
    def dof(self) -> int:
        return int(self.qd_max.size)

    @property
    def has_jerk(self) -> bool:
        return self.qddd_max is not None

    @classmethod
    def from_robot(cls, robot: SerialArm, *, scale: float = 1.0) -> JointLimits:
        """The arm's own limits (``qd_max``, ``qdd_max``, ``qddd_max``), optionally scaled.

        ``scale`` (0 < scale <= 1) multiplies the velocity limits; accelerations are scaled by
        ``scale**2`` and jerks by ``scale**3`` so the profile shape is kept (a slower, similar
        motion), as when a robot's speed override is turned down.
        """
        if not (0.0 < scale <= 1.0):
            raise InputError(f"limit scale must be in (0, 1], got {scale!r}")
        jerk = None if robot.qddd_max is None else np.asarray(robot.qddd_max) * scale**3
        return cls(
            qd_max=np.asarray(robot.qd_max) * scale,
            qdd_max=np.asarray(robot.qdd_max) * scale**2,
            qddd_max=jerk,
        )


def _positive_vector(
    v: ArrayLike, name: str, *, n: int | None = None, allow_inf: bool = False
) -> Array:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 0:
        raise InputError(f"{name}: needs at least one value")
    if n is not None and a.size != n:
        raise InputError(f"{name}: expected {n} values (one per joint), got {a.size}")
    if np.any(np.isnan(a)) or (not allow_inf and not np.all(np.isfinite(a))):
        raise InputError(f"{name}: limits must be finite numbers, got {a.tolist()}")
    if np.any(a <= 0.0):
        raise InputError(f"{name}: limits must be > 0, got {a.tolist()}")
    return a


def _check_endpoints(
    q_start: ArrayLike, q_goal: ArrayLike, limits: JointLimits
) -> tuple[Array, Array]:
    qs = np.asarray(q_start, dtype=float).reshape(-1)
    qg = np.asarray(q_goal, dtype=float).reshape(-1)
    for name, q in (("q_start", qs), ("q_goal", qg)):
        if q.size != limits.dof:
            raise InputError(f"{name}: the limits have {limits.dof} joints, got {q.size} values")
        if not np.all(np.isfinite(q)):
            raise InputError(f"{name}: joint values must be finite, got {q.tolist()}")
    return qs, qg


# --------------------------------------------------------------------------- analytic bound
def minimum_time_1dof(
    distance: float, v_max: float, a_max: float, j_max: float | None = None
) -> float:
    """Minimum time (s) of a rest-to-rest motion of ``|distance|`` under symmetric limits.

    Without a jerk limit (``j_max`` None or inf), the bang-coast-bang (trapezoidal) profile::

        T = D / V + V / A        if D >= V^2 / A
        T = 2 sqrt(D / A)        otherwise (triangular: the velocity limit is not reached)

    With a jerk limit, the seven-phase S-curve; with ``T_a(v)`` the time to accelerate from
    rest to ``v`` (``v / A + A / J`` if ``v >= A^2 / J``, else ``2 sqrt(v / J)``), the
    distance of a rest-to-``v``-to-rest motion is ``v T_a(v)``, so::

        T = D / V + T_a(V)                         if D >= V T_a(V)
        T = 2 (v_p / A + A / J)                    if the peak v_p >= A^2 / J, where
                                                   v_p^2 / A + v_p A / J = D
        T = 4 (D / (2 J))^(1/3)                    otherwise (jerk-only phases)

    (e.g. Biagiotti & Melchiorri, *Trajectory Planning for Automatic Machines and Robots*,
    2008, sections 3.2.3 and 3.4).
    """
    D = abs(float(distance))
    V, A = float(v_max), float(a_max)
    if not (V > 0 and A > 0 and math.isfinite(V) and math.isfinite(A)):
        raise InputError(f"minimum_time_1dof: v_max and a_max must be finite and > 0, got {V}, {A}")
    if j_max is not None and not float(j_max) > 0:
        raise InputError(f"minimum_time_1dof: j_max must be > 0 or None, got {j_max}")
    if not math.isfinite(D):
        raise InputError(f"minimum_time_1dof: distance must be finite, got {distance}")
    if D <= ZERO_DISTANCE_RAD:
        return 0.0
    if j_max is None or math.isinf(float(j_max)):
        if D >= V * V / A:
            return D / V + V / A
        return 2.0 * math.sqrt(D / A)
    J = float(j_max)

    def t_acc(v: float) -> float:
        return v / A + A / J if v >= A * A / J else 2.0 * math.sqrt(v / J)

    if D >= V * t_acc(V):
        return D / V + t_acc(V)
    # Peak velocity below V. Try the branch with a constant-acceleration phase first.
    b = A / J
    v_p = 0.5 * A * (-b + math.sqrt(b * b + 4.0 * D / A))
    if v_p >= A * A / J:
        return 2.0 * (v_p / A + A / J)
    return 4.0 * (D / (2.0 * J)) ** (1.0 / 3.0)


@dataclass(frozen=True)
class MinimumTime:
    """The analytic minimum time of a synchronised rest-to-rest joint motion.

    Attributes
    ----------
    duration_s:
        The bound (s): the largest of the per-joint minimum times.
    per_joint_s:
        (n,) each joint's own minimum time (s) for its distance.
    limiting_joint:
        Index of the slowest joint (the one that sets the bound).
    """

    duration_s: float
    per_joint_s: Array
    limiting_joint: int


def minimum_time(q_start: ArrayLike, q_goal: ArrayLike, limits: JointLimits) -> MinimumTime:
    """Analytic minimum time of the rest-to-rest motion ``q_start -> q_goal`` (n,) rad.

    Independent of ruckig (:func:`minimum_time_1dof` per joint, slowest joint wins).
    """
    qs, qg = _check_endpoints(q_start, q_goal, limits)
    jerk = limits.qddd_max
    per = np.array(
        [
            minimum_time_1dof(
                qg[i] - qs[i],
                limits.qd_max[i],
                limits.qdd_max[i],
                None if jerk is None else float(jerk[i]),
            )
            for i in range(limits.dof)
        ]
    )
    k = int(np.argmax(per))
    return MinimumTime(duration_s=float(per[k]), per_joint_s=per, limiting_joint=k)


# --------------------------------------------------------------------------- trajectories
@dataclass(frozen=True)
class TrajectorySample:
    """Joint states at m instants.

    Attributes
    ----------
    t_s:
        (m,) times (s) from the start of the trajectory.
    q, qd, qdd:
        (m, n) positions (rad), velocities (rad/s), accelerations (rad/s^2).
    """

    t_s: Array
    q: Array
    qd: Array
    qdd: Array


@dataclass(frozen=True)
class JointTrajectory:
    """A synchronised rest-to-rest joint trajectory made of constant-jerk segments.

    Each joint i follows ``n_seg`` segments; on segment k, starting at time
    ``t_break[i, k]`` with state ``(p, v, a)[i, k]`` and jerk ``jerk[i, k]``, the position is
    ``p + v dt + a dt^2 / 2 + jerk dt^3 / 6`` (trapezoidal profiles have zero jerk and a
    constant acceleration per segment). Times before 0 give ``q_start`` at rest, times after
    ``duration_s`` give ``q_goal`` at rest.

    Attributes
    ----------
    q_start, q_goal:
        (n,) end points, rad.
    duration_s:
        Total duration (s), the same for every joint.
    limits:
        The limits it was planned under.
    t_break:
        (n, n_seg + 1) segment start times (s), the last one ``duration_s``.
    p, v, a:
        (n, n_seg + 1) position, velocity and acceleration at each segment start.
    jerk:
        (n, n_seg) jerk of each segment (rad/s^3).
    independent_durations_s:
        (n,) each joint's own minimum duration as found by the planner (before synchronisation).
    """

    q_start: Array
    q_goal: Array
    duration_s: float
    limits: JointLimits
    t_break: Array
    p: Array
    v: Array
    a: Array
    jerk: Array
    independent_durations_s: Array

    @property
    def dof(self) -> int:
        return int(self.q_start.size)

    def sample(self, t_s: ArrayLike) -> TrajectorySample:
        """Positions, velocities and accelerations at the times ``t_s`` (m,) s (vectorised)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float)).reshape(-1)
        if not np.all(np.isfinite(t)):
            raise InputError("sample: times must be finite")
        tc = np.clip(t, 0.0, self.duration_s)
        m, n = t.size, self.dof
        q = np.empty((m, n))
        qd = np.empty((m, n))
        qdd = np.empty((m, n))
        n_seg = self.jerk.shape[1]
        for i in range(n):
            k = np.clip(np.searchsorted(self.t_break[i], tc, side="right") - 1, 0, n_seg - 1)
            dt = tc - self.t_break[i, k]
            p0, v0, a0, j = self.p[i, k], self.v[i, k], self.a[i, k], self.jerk[i, k]
            q[:, i] = p0 + dt * (v0 + dt * (a0 / 2.0 + dt * j / 6.0))
            qd[:, i] = v0 + dt * (a0 + dt * j / 2.0)
            qdd[:, i] = a0 + dt * j
        outside = (t <= 0.0) | (t >= self.duration_s)
        q[t <= 0.0] = self.q_start
        q[t >= self.duration_s] = self.q_goal
        qd[outside] = 0.0
        qdd[outside] = 0.0
        return TrajectorySample(t_s=t, q=q, qd=qd, qdd=qdd)

    def sample_uniform(self, dt_s: float) -> TrajectorySample:
        """Samples every ``dt_s`` seconds from 0, the last one exactly at ``duration_s``."""
        if not dt_s > 0:
            raise InputError(f"dt_s must be > 0, got {dt_s}")
        k = max(1, math.ceil(self.duration_s / dt_s - 1e-9))
        t = np.minimum(np.arange(k + 1) * dt_s, self.duration_s)
        return self.sample(t)


def plan_time_optimal(
    q_start: ArrayLike, q_goal: ArrayLike, limits: JointLimits
) -> JointTrajectory:
    """The time-optimal synchronised rest-to-rest trajectory ``q_start -> q_goal`` (ruckig).

    Parameters
    ----------
    q_start, q_goal:
        (n,) joint positions, rad.
    limits:
        Per-joint velocity, acceleration and optional jerk limits.

    Raises
    ------
    InputError
        Shapes or limits are wrong.
    TaskError
        ruckig reports a failure (the message carries its result code).
    """
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    qs, qg = _check_endpoints(q_start, q_goal, limits)
    n = limits.dof
    inp = InputParameter(n)
    inp.current_position = qs.tolist()
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = qg.tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = limits.qd_max.tolist()
    inp.max_acceleration = limits.qdd_max.tolist()
    jerk = limits.qddd_max
    inp.max_jerk = [math.inf] * n if jerk is None else jerk.tolist()
    traj = Trajectory(n)
    result = Ruckig(n).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise TaskError(f"ruckig could not plan q_start -> q_goal: {result}")
    profiles = traj.profiles[0]
    n_seg = len(profiles[0].t)
    t_break = np.empty((n, n_seg + 1))
    p = np.empty((n, n_seg + 1))
    v = np.empty((n, n_seg + 1))
    a = np.empty((n, n_seg + 1))
    j = np.empty((n, n_seg))
    for i, prof in enumerate(profiles):
        # Rest-to-rest: ruckig needs no brake pre-trajectory, so each profile starts at t = 0.
        t_break[i] = np.concatenate([[0.0], np.cumsum(prof.t)])
        p[i], v[i], a[i], j[i] = prof.p, prof.v, prof.a, prof.j
    duration = float(traj.duration)
    t_break[:, -1] = duration
    return JointTrajectory(
        q_start=qs,
        q_goal=qg,
        duration_s=duration,
        limits=limits,
        t_break=t_break,
        p=p,
        v=v,
        a=a,
        jerk=j,
        independent_durations_s=np.asarray(traj.independent_min_durations, dtype=float),
    )


@dataclass(frozen=True)
class LimitViolation:
    """The worst use of each limit by sampled motion, as a fraction of the limit (<= 1 is ok).

    Attributes
    ----------
    velocity, acceleration:
        Largest ``|qd_i| / qd_max_i`` and ``|qdd_i| / qdd_max_i`` over samples and joints.
    jerk:
        Largest ``|qddd_i| / qddd_max_i`` estimated by finite differences of ``qdd``; 0 when
        there is no jerk limit.
    """

    velocity: float
    acceleration: float
    jerk: float


def limit_usage(sample: TrajectorySample, limits: JointLimits) -> LimitViolation:
    """How much of each limit the sampled motion uses (see :class:`LimitViolation`)."""
    vel = float(np.max(np.abs(sample.qd) / limits.qd_max)) if sample.qd.size else 0.0
    acc = float(np.max(np.abs(sample.qdd) / limits.qdd_max)) if sample.qdd.size else 0.0
    jerk = 0.0
    if limits.qddd_max is not None and sample.t_s.size > 2:
        dt = np.diff(sample.t_s)[:, None]
        ok = dt[:, 0] > 0
        jd = np.diff(sample.qdd, axis=0)[ok] / dt[ok]
        jerk = float(np.max(np.abs(jd) / limits.qddd_max)) if jd.size else 0.0
    return LimitViolation(velocity=vel, acceleration=acc, jerk=jerk)
