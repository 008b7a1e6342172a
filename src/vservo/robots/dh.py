"""A serial arm described by standard Denavit-Hartenberg parameters.

Each joint i is revolute with ``theta_i = q_i + offset_i`` and the link transform::

    A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)

The last DH frame is the flange. ``fk`` returns ``T_base_flange``; the geometric Jacobian
returns the flange origin's twist ``(v, omega)`` in the base or the flange frame.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError, JointLimitError, UnreachableError
from vservo.geometry import R_to_thetau, check_transform, rotation_angle

Array = NDArray[np.float64]

#: Default limits of the generic numerical IK (damped least squares).
NUMERIC_IK_ITERATIONS = 200
NUMERIC_IK_RESTARTS = 48  # a tool-down Puma pose converges from ~1 random start in 10
NUMERIC_IK_TOL = 1e-10


@dataclass(frozen=True)
class IKSolution:
    """One IK solution: joint vector (rad), a label, and whether it is inside the limits."""

    q: Array
    label: str
    within_limits: bool


@dataclass(frozen=True)
class IKResult:
    """What inverse kinematics found for one requested flange pose.

    Attributes
    ----------
    q:
        (n,) chosen solution (rad): inside the limits, nearest ``q_near`` (Euclidean).
    solutions:
        Every solution found, inside the limits or not.
    T_base_flange:
        (4, 4) the pose actually reached (the request projected onto the reachable set).
    dropped_rotation_rad:
        Angle (rad) of the rotation given up by the projection; 0 for reachable poses.
    """

    q: Array
    solutions: tuple[IKSolution, ...]
    T_base_flange: Array
    dropped_rotation_rad: float


class Kinematics(enum.Enum):
    """What an arm's structure lets inverse kinematics and task-space tracking do.

    The value is the robot file's ``ik_solver`` key.
    """

    #: A 5-DOF arm shaped like the RV-M1 (waist, shoulder, elbow, wrist pitch, wrist roll):
    #: closed-form IK with every solution (:func:`vservo.robots.rvm1.ik_rvm1`); the reachable
    #: task is the position, the pitch and the roll, the rest of a pose is projected away.
    FIVE_DOF_WRIST = "rvm1"
    #: Any chain: damped least squares on the full pose, one solution
    #: (:meth:`SerialArm._ik_numeric`); the task is the full 6-D pose.
    GENERIC = "numeric"


#: The robot file's ``ik_solver`` values.
IK_SOLVER_NAMES: tuple[str, ...] = tuple(k.value for k in Kinematics)


def dh_transform(theta: float, d: float, a: float, alpha: float) -> Array:
    """Standard DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` (4, 4)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _base_jacobian(Ts: Array) -> Array:
    """Geometric Jacobian (6, n) in the base frame from the frames ``fk_all`` returns."""
    n = Ts.shape[0] - 1
    z = Ts[:-1, :3, 2]  # (n, 3) joint axes
    d = Ts[-1, :3, 3] - Ts[:-1, :3, 3]  # (n, 3) joint origin to flange
    J = np.empty((6, n))
    J[0] = z[:, 1] * d[:, 2] - z[:, 2] * d[:, 1]
    J[1] = z[:, 2] * d[:, 0] - z[:, 0] * d[:, 2]
    J[2] = z[:, 0] * d[:, 1] - z[:, 1] * d[:, 0]
    J[3:] = z.T
    return J


@dataclass(frozen=True)
class SerialArm:
    """An immutable standard-DH arm with joint and speed limits (SI units, radians).

    Attributes
    ----------
    name:
        Model name (``"rv-m1"``, ``"puma560"``, or the robot file's ``name``).
    dh:
        (n, 4) rows ``(a_m, alpha_rad, d_m, offset_rad)``.
    q_min, q_max:
        (n,) joint limits (rad).
    qd_max, qdd_max:
        (n,) velocity (rad/s) and acceleration (rad/s^2) limits.
    qddd_max:
        (n,) jerk limits (rad/s^3) or None when there is no jerk limit.
    ik_solver:
        ``"rvm1"`` for the closed-form 5-DOF solver of :mod:`vservo.robots.rvm1`,
        ``"numeric"`` for damped least squares on the full pose (the values of
        :class:`Kinematics`; ask :attr:`kinematics`, not this name).
    description, source:
        Free text; where the values come from.
    """

    name: str
    dh: Array
    q_min: Array
    q_max: Array
    qd_max: Array
    qdd_max: Array
    qddd_max: Array | None = None
    ik_solver: str = "numeric"
    description: str = ""
    source: str = ""
    joint_names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        dh = np.array(self.dh, dtype=float)
        if dh.ndim != 2 or dh.shape[1] != 4 or dh.shape[0] < 1:
            raise InputError(f"robot {self.name}: dh must be (n, 4), got shape {dh.shape}")
        n = dh.shape[0]
        object.__setattr__(self, "dh", dh)
        for attr in ("q_min", "q_max", "qd_max", "qdd_max"):
            v = np.array(getattr(self, attr), dtype=float).reshape(-1)
            if v.shape != (n,):
                raise InputError(f"robot {self.name}: {attr} must have {n} values, got {v.size}")
            object.__setattr__(self, attr, v)
        if self.qddd_max is not None:
            j = np.array(self.qddd_max, dtype=float).reshape(-1)
            if j.shape != (n,):
                raise InputError(f"robot {self.name}: qddd_max must have {n} values")
            object.__setattr__(self, "qddd_max", j)
        if np.any(self.q_min >= self.q_max):
            raise InputError(f"robot {self.name}: every q_min must be below its q_max")
        if np.any(self.qd_max <= 0) or np.any(self.qdd_max <= 0):
            raise InputError(f"robot {self.name}: speed and acceleration limits must be > 0")
        if not self.joint_names:
            object.__setattr__(self, "joint_names", tuple(f"q{i + 1}" for i in range(n)))
        if self.ik_solver not in IK_SOLVER_NAMES:
            raise InputError(f"robot {self.name}: unknown ik solver {self.ik_solver!r}")

    @cached_property
    def _dh_rows(self) -> tuple[tuple[float, float, float, float], ...]:
        """The DH table as Python floats (faster than numpy rows in the FK loop)."""
        return tuple((float(a), float(al), float(d), float(o)) for a, al, d, o in self.dh)

    # ------------------------------------------------------------------ basic facts
    @property
    def dof(self) -> int:
        return int(self.dh.shape[0])

    @property
    def kind(self) -> str:
        return "arm"

    @property
    def kinematics(self) -> Kinematics:
        """The structure of the arm (:class:`Kinematics`): which IK, which task space."""
        return Kinematics(self.ik_solver)

    def check_q(self, q: ArrayLike, name: str = "q") -> Array:
        """Return ``q`` as a finite (n,) array (rad) or raise :class:`InputError`."""
        a = np.asarray(q, dtype=float).reshape(-1)
        if a.shape != (self.dof,):
            raise InputError(f"{name}: {self.name} has {self.dof} joints, got {a.size} values")
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name}: joint values must be finite, got {a.tolist()}")
        return a

    def within_limits(self, q: ArrayLike, margin: float = 0.0) -> bool:
        """True if every joint is within its limits shrunk by ``margin`` (rad)."""
        a = np.asarray(q, dtype=float)
        return bool(
            np.all(a >= self.q_min + margin - 1e-12) and np.all(a <= self.q_max - margin + 1e-12)
        )

    def check_limits(self, q: ArrayLike, name: str = "q") -> Array:
        """Return ``q`` or raise :class:`JointLimitError` naming the first joint outside."""
        a = self.check_q(q, name)
        for i in range(self.dof):
            if not (self.q_min[i] - 1e-12 <= a[i] <= self.q_max[i] + 1e-12):
                raise JointLimitError(
                    f"{name}: joint {i + 1} ({self.joint_names[i]}) = {math.degrees(a[i]):.2f} deg "
                    f"is outside its limits [{math.degrees(self.q_min[i]):.1f}, "
                    f"{math.degrees(self.q_max[i]):.1f}] deg"
                )
        return a

    # ------------------------------------------------------------------ kinematics
    def fk_all(self, q: ArrayLike) -> Array:
        """Poses of every DH frame: (n + 1, 4, 4), ``[0]`` the base, ``[n]`` the flange."""
        qa = np.asarray(q, dtype=float)
        out = np.empty((self.dof + 1, 4, 4))
        out[0] = np.eye(4)
        for i, (a, alpha, d, offset) in enumerate(self._dh_rows):
            np.matmul(out[i], dh_transform(float(qa[i]) + offset, d, a, alpha), out=out[i + 1])
        return out

    def fk(self, q: ArrayLike) -> Array:
        """``T_base_flange`` (4, 4) at joint angles ``q`` (n,) in radians."""
        qa = np.asarray(q, dtype=float)
        T = np.eye(4)
        for i, (a, alpha, d, offset) in enumerate(self._dh_rows):
            T = T @ dh_transform(float(qa[i]) + offset, d, a, alpha)
        return T

    def jacobian(self, q: ArrayLike, frame: str = "base") -> Array:
        """Geometric Jacobian (6, n) of the flange origin, rows ``(v, omega)``.

        ``frame="base"``: twist expressed in the base frame (``J_base``);
        ``frame="flange"``: expressed in the flange frame (``J_flange = diag(R, R)^T J_base``).
        """
        Ts = self.fk_all(q)
        J = _base_jacobian(Ts)
        if frame == "base":
            return J
        if frame == "flange":
            R = Ts[-1, :3, :3]
            return np.vstack([R.T @ J[:3], R.T @ J[3:]])
        raise InputError(f"jacobian frame must be 'base' or 'flange', got {frame!r}")

    def fk_jacobian(self, q: ArrayLike) -> tuple[Array, Array]:
        """``(T_base_flange (4, 4), J_flange (6, n))`` at ``q``: :meth:`fk_jacobian_batch` of one."""
        T, J = self.fk_jacobian_batch(np.asarray(q, dtype=float).reshape(1, -1))
        return T[0], J[0]

    @cached_property
    def _dh_link_coefficients(self) -> tuple[Array, Array]:
        """Constants of :meth:`fk_jacobian_batch`: ``(offsets (n,), K (n, 3, 16))``.

        Link i's transform, flattened row by row, is ``[1, cos(theta_i), sin(theta_i)] @ K[i]``::

            A = [[c, -s ca,  s sa, a c],
                 [s,  c ca, -c sa, a s],
                 [0,  sa,    ca,   d  ],
                 [0,  0,     0,    1  ]]

        Each entry has at most one non-zero coefficient, so the product is exact (the
        coefficient times ``cos`` or ``sin``, rounded once) whatever the summation order.
        """
        K = np.zeros((self.dof, 3, 16))
        for i, (a, alpha, d, _) in enumerate(self._dh_rows):
            ca, sa = math.cos(alpha), math.sin(alpha)
            K[i, 0, [9, 10, 11, 15]] = [sa, ca, d, 1.0]
            K[i, 1, [0, 3, 5, 6]] = [1.0, a, ca, -sa]
            K[i, 2, [1, 2, 4, 7]] = [-ca, sa, 1.0, a]
        return np.array([r[3] for r in self._dh_rows]), K

    def fk_jacobian_batch(self, q: Array) -> tuple[Array, Array]:
        """Flange poses (B, 4, 4) and flange-frame Jacobians (B, 6, n) at joint vectors (B, n).

        The loops need the camera pose and the Jacobian at every step, of one run (B = 1: the
        cost is the number of numpy calls, here n + 9 besides views) or of many in lockstep
        (B ~ 100-256: the cost is the work per row). One backward pass over the DH chain,
        every row at once:

        1. all link transforms ``A_i`` (n, B, 4, 4) in one ``matmul`` of
           ``[1, cos, sin](theta)`` with the constants of :attr:`_dh_link_coefficients`;
        2. ``U_i = A_i A_(i+1) ... A_(n-1)``, the flange pose in DH frame i, by n - 1
           stacked 4 x 4 ``matmul`` over ``A`` in place; the last, ``U_0``, is
           ``T_base_flange`` (returned as a view of that array);
        3. joint i turns about ``z`` of frame i; with ``U_i = (R, p)`` its flange-frame
           column is ``omega = R^T z = R[2, :]`` and ``v = R^T (z x p) = p_x R[1, :] - p_y R[0, :]``
           (the backward recursion of Corke's ``jacobe``): neither a base-frame Jacobian
           nor its rotation into the flange frame is formed.

        Step 3 reads ``U`` (n, B, 4, 4) as ``[row, column, link, b]``, so that its elementwise
        products run along the batch (long loops) on few views. Only elementwise
        operations and per-row matrix products: each row depends on its own ``q`` alone, bit
        for bit whatever B. Equal to :meth:`fk` and :meth:`jacobian` (``frame="flange"``) to
        rounding (the chain is associated from the flange; the test suite checks 1e-15 on
        poses and 1e-14 on Jacobians).
        """
        offsets, K = self._dh_link_coefficients
        B, n = q.shape
        W = np.empty((3, B, n))  # [1, cos(theta), sin(theta)]; W.T is (n, B, 3)
        W[0] = 1.0
        theta = q + offsets
        np.cos(theta, out=W[1])
        np.sin(theta, out=W[2])
        U = np.matmul(W.T, K).reshape(n, B, 4, 4)  # A_i, overwritten by U_i from the flange
        right = U[n - 1]
        for i in range(n - 2, -1, -1):
            left = U[i]
            np.matmul(left, right, out=left)
            right = left
        U_cols = U.transpose(2, 3, 0, 1)  # U[row, column, i, b]
        # (R[0] p_y, R[1] p_x) of every link, (2, 3, n, B), computed along b.
        Rp = np.multiply(U_cols[:2, :3], U_cols[1::-1, 3:], order="C")
        J = np.empty((B, 6, n))
        J_rows = J.transpose(1, 2, 0)  # J[twist row, i, b]
        np.subtract(Rp[1], Rp[0], out=J_rows[:3])
        J_rows[3:] = U_cols[2, :3]
        return right, J

    def manipulability(self, q: ArrayLike) -> float:
        """Yoshikawa's measure ``sqrt(det(J^T J))`` of the base Jacobian (n <= 6)."""
        J = self.jacobian(q)
        return float(np.sqrt(max(np.linalg.det(J.T @ J), 0.0)))

    # ------------------------------------------------------------------ inverse kinematics
    def ik(self, T_base_flange: ArrayLike, q_near: ArrayLike | None = None) -> IKResult:
        """Inverse kinematics of a flange pose; see :class:`IKResult`.

        For :attr:`Kinematics.FIVE_DOF_WRIST` every closed-form solution is returned and the requested
        orientation is projected onto what a 5-DOF arm can reach; otherwise a damped
        least-squares solve on the full pose returns one solution: from ``q_near`` when it
        converges from there (the solution continuous with it), else the one nearest
        ``q_near`` among :data:`NUMERIC_IK_RESTARTS` seeded random starts (without
        ``q_near``: the first that converges, from the middle of the ranges, then random).
        Raises :class:`UnreachableError` when no solution inside the joint limits exists.
        """
        T = check_transform(T_base_flange, "T_base_flange")
        qn = None if q_near is None else self.check_q(q_near, "q_near")
        if self.kinematics is Kinematics.FIVE_DOF_WRIST:
            from vservo.robots.rvm1 import ik_rvm1  # rvm1 builds on this module

            return ik_rvm1(self, T, q_near=qn)
        return self._ik_numeric(T, qn)

    def _ik_numeric(self, T: Array, q_near: Array | None) -> IKResult:
        rng = np.random.default_rng(0)
        starts = [q_near if q_near is not None else 0.5 * (self.q_min + self.q_max)]
        starts += [rng.uniform(self.q_min, self.q_max) for _ in range(NUMERIC_IK_RESTARTS)]
        best: tuple[float, Array] | None = None
        for q0 in starts:
            q = np.clip(np.array(q0, dtype=float), self.q_min, self.q_max)
            lam = 1e-2
            for _ in range(NUMERIC_IK_ITERATIONS):
                Tq = self.fk(q)
                e = np.concatenate(
                    [T[:3, 3] - Tq[:3, 3], Tq[:3, :3] @ R_to_thetau(Tq[:3, :3].T @ T[:3, :3])]
                )
                if float(e @ e) < NUMERIC_IK_TOL**2:
                    break
                J = self.jacobian(q)
                dq = J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(6), e)
                q = np.clip(q + dq, self.q_min, self.q_max)
            Tq = self.fk(q)
            err = float(np.linalg.norm(Tq[:3, 3] - T[:3, 3])) + rotation_angle(
                Tq[:3, :3].T @ T[:3, :3]
            )
            score = err + (1e-3 * float(np.linalg.norm(q - q_near)) if q_near is not None else 0.0)
            if err < 1e-6 and (best is None or score < best[0]):
                best = (score, q)
                if q_near is None or q0 is starts[0]:
                    break  # the warm start (continuous with q_near), or any start without one
        if best is None:
            raise UnreachableError(
                f"{self.name}: no joint vector inside the limits reaches the pose "
                f"(numerical IK from {len(starts)} starts did not converge)"
            )
        q = best[1]
        sol = IKSolution(q=q, label="numeric", within_limits=True)
        return IKResult(q=q, solutions=(sol,), T_base_flange=self.fk(q), dropped_rotation_rad=0.0)
