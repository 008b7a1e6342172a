"""Rigid-body geometry: SE(3) poses, rotations as theta-u and RPY, twist transforms.

Pure functions over numpy arrays; see ``docs/conventions.md``:

* ``T_a_b`` is the (4, 4) pose of frame b in frame a; it maps b-coordinates to a-coordinates,
  so ``T_a_c = T_a_b @ T_b_c``.
* A twist is the 6-vector ``(v, omega)``: linear velocity (m/s) then angular velocity (rad/s).
* RPY: ``rpy = (roll, pitch, yaw)`` in radians with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* theta-u: the rotation vector ``theta * u`` (rad), ``|theta| <= pi``.

The public functions validate their inputs (:func:`check_transform`, :func:`check_rotation`);
the ``_``-prefixed fast paths used in inner loops do not.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.errors import InputError

Array = NDArray[np.float64]

#: Tolerance on ``R.T @ R - I`` accepted by :func:`check_rotation`.
ORTHONORMAL_TOL = 1e-6


# --------------------------------------------------------------------------- validation
def check_rotation(R: ArrayLike, name: str = "R") -> Array:
    """Return ``R`` as a (3, 3) float array, or raise :class:`InputError` naming ``name``."""
    Rm = np.asarray(R, dtype=float)
    if Rm.shape != (3, 3):
        raise InputError(f"{name}: expected a (3, 3) rotation matrix, got shape {Rm.shape}")
    if not np.all(np.isfinite(Rm)):
        raise InputError(f"{name}: rotation matrix has non-finite entries")
    err = float(np.max(np.abs(Rm.T @ Rm - np.eye(3))))
    if err > ORTHONORMAL_TOL or np.linalg.det(Rm) < 0:
        raise InputError(f"{name}: not a rotation matrix (orthonormality error {err:.2e})")
    return Rm


def check_transform(T: ArrayLike, name: str = "T") -> Array:
    """Return ``T`` as a (4, 4) float array, or raise :class:`InputError` naming ``name``."""
    Tm = np.asarray(T, dtype=float)
    if Tm.shape != (4, 4):
        raise InputError(f"{name}: expected a (4, 4) homogeneous transform, got shape {Tm.shape}")
    if not np.all(np.isfinite(Tm)):
        raise InputError(f"{name}: transform has non-finite entries")
    if not np.allclose(Tm[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{name}: last row must be [0, 0, 0, 1], got {Tm[3].tolist()}")
    check_rotation(Tm[:3, :3], name=f"{name} rotation")
    return Tm


# --------------------------------------------------------------------------- building blocks
def skew(w: ArrayLike) -> Array:
    """The (3, 3) skew-symmetric matrix ``[w]x`` with ``[w]x @ p == cross(w, p)``."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotx(angle: float) -> Array:
    """Rotation (3, 3) about x by ``angle`` (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def roty(angle: float) -> Array:
    """Rotation (3, 3) about y by ``angle`` (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotz(angle: float) -> Array:
    """Rotation (3, 3) about z by ``angle`` (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_transform(R: ArrayLike | None = None, t: ArrayLike | None = None) -> Array:
    """The (4, 4) transform with rotation ``R`` (3, 3) and translation ``t`` (3,) in metres."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def invert(T: ArrayLike) -> Array:
    """Inverse of a rigid transform: ``invert(T_a_b) == T_b_a``."""
    Tm = np.asarray(T, dtype=float)
    R = Tm[:3, :3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ Tm[:3, 3]
    return Ti


def compose(*Ts: ArrayLike) -> Array:
    """Product of transforms left to right: ``compose(T_a_b, T_b_c) == T_a_c``."""
    out = np.eye(4)
    for T in Ts:
        out = out @ np.asarray(T, dtype=float)
    return out


def transform_points(T_a_b: ArrayLike, P_b: ArrayLike) -> Array:
    """Map points (N, 3) from frame b to frame a."""
    T = np.asarray(T_a_b, dtype=float)
    P = np.asarray(P_b, dtype=float)
    return P @ T[:3, :3].T + T[:3, 3]


# --------------------------------------------------------------------------- RPY
def rpy_to_R(rpy: ArrayLike) -> Array:
    """``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from ``rpy = (roll, pitch, yaw)`` in radians."""
    roll, pitch, yaw = np.asarray(rpy, dtype=float)
    return rotz(float(yaw)) @ roty(float(pitch)) @ rotx(float(roll))


def R_to_rpy(R: ArrayLike) -> Array:
    """Inverse of :func:`rpy_to_R`: ``(roll, pitch, yaw)`` in radians, pitch in [-pi/2, pi/2].

    At pitch = +-pi/2 (gimbal lock) roll is set to 0 and yaw carries the whole rotation.
    """
    Rm = np.asarray(R, dtype=float)
    sp = -Rm[2, 0]
    sp = max(-1.0, min(1.0, sp))
    pitch = math.asin(sp)
    if abs(sp) > 1.0 - 1e-12:
        roll = 0.0
        yaw = math.atan2(-Rm[0, 1], Rm[1, 1])
    else:
        roll = math.atan2(Rm[2, 1], Rm[2, 2])
        yaw = math.atan2(Rm[1, 0], Rm[0, 0])
    return np.array([roll, pitch, yaw])


def pose_from_xyz_rpy(xyz: ArrayLike, rpy: ArrayLike) -> Array:
    """(4, 4) pose from a position (m) and RPY angles (rad), as in scenario files."""
    return make_transform(rpy_to_R(rpy), np.asarray(xyz, dtype=float))


def xyz_rpy_from_pose(T: ArrayLike) -> tuple[Array, Array]:
    """Inverse of :func:`pose_from_xyz_rpy`: ``(xyz_m, rpy_rad)``."""
    Tm = np.asarray(T, dtype=float)
    return Tm[:3, 3].copy(), R_to_rpy(Tm[:3, :3])


# --------------------------------------------------------------------------- theta-u, SO(3)
def thetau_to_R(thetau: ArrayLike) -> Array:
    """Rodrigues' formula: the rotation of angle ``|thetau|`` about ``thetau / |thetau|``."""
    w = np.asarray(thetau, dtype=float)
    theta = math.sqrt(float(w @ w))
    W = skew(w)
    if theta < 1e-9:
        return np.eye(3) + W + 0.5 * W @ W
    return (
        np.eye(3) + (math.sin(theta) / theta) * W + ((1.0 - math.cos(theta)) / theta**2) * (W @ W)
    )


def R_to_thetau(R: ArrayLike) -> Array:
    """The rotation vector ``theta * u`` (rad) of ``R``, with theta in [0, pi].

    Accurate near 0 and near pi (where the axis is taken from the symmetric part of R).
    """
    Rm = np.asarray(R, dtype=float)
    cos_t = max(-1.0, min(1.0, 0.5 * (Rm[0, 0] + Rm[1, 1] + Rm[2, 2] - 1.0)))
    vee = 0.5 * np.array([Rm[2, 1] - Rm[1, 2], Rm[0, 2] - Rm[2, 0], Rm[1, 0] - Rm[0, 1]])
    sin_t = math.sqrt(float(vee @ vee))
    theta = math.atan2(sin_t, cos_t)
    if theta < 1e-9:
        return vee  # first order: R ~ I + [w]x
    if math.pi - theta > 1e-4:
        return vee * (theta / sin_t)
    # Near pi: R ~ 2 u u^T - I (+ small antisymmetric part giving the sign).
    B = 0.5 * (Rm + Rm.T) - cos_t * np.eye(3)
    B /= 1.0 - cos_t
    i = int(np.argmax(np.diag(B)))
    u = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
    if float(u @ vee) < 0:
        u = -u
    return u * theta


def rotation_angle(R: ArrayLike) -> float:
    """The angle (rad, in [0, pi]) of the rotation ``R``."""
    return float(np.linalg.norm(R_to_thetau(R)))


def rotation_between(a: ArrayLike, b: ArrayLike) -> Array:
    """The smallest rotation (3, 3) taking unit vector ``a`` onto unit vector ``b``."""
    av = np.asarray(a, dtype=float)
    bv = np.asarray(b, dtype=float)
    axis = np.cross(av, bv)
    s = float(np.linalg.norm(axis))
    c = float(av @ bv)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Opposite vectors: a half turn about any axis perpendicular to a.
        perp = np.cross(av, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(av, [0.0, 1.0, 0.0])
        return thetau_to_R(perp / np.linalg.norm(perp) * math.pi)
    return thetau_to_R(axis / s * math.atan2(s, c))


# --------------------------------------------------------------------------- SE(3) exp / log
def se3_exp(twist: ArrayLike) -> Array:
    """Exponential map: the (4, 4) displacement of a constant twist ``(v, omega)`` over 1 s.

    For a twist expressed in the moving frame, ``T_a_b(t + dt) = T_a_b(t) @ se3_exp(dt * xi)``.
    """
    xi = np.asarray(twist, dtype=float)
    v, w = xi[:3], xi[3:]
    theta = math.sqrt(float(w @ w))
    W = skew(w)
    W2 = W @ W
    if theta < 1e-9:
        R = np.eye(3) + W + 0.5 * W2
        V = np.eye(3) + 0.5 * W + W2 / 6.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta**2
        c = (theta - math.sin(theta)) / theta**3
        R = np.eye(3) + a * W + b * W2
        V = np.eye(3) + b * W + c * W2
    return make_transform(R, V @ v)


def se3_log(T: ArrayLike) -> Array:
    """Logarithm of a rigid transform: the twist ``(v, omega)`` with ``se3_exp(xi) == T``."""
    Tm = np.asarray(T, dtype=float)
    w = R_to_thetau(Tm[:3, :3])
    theta = math.sqrt(float(w @ w))
    W = skew(w)
    if theta < 1e-9:
        V_inv = np.eye(3) - 0.5 * W + (W @ W) / 12.0
    else:
        half = 0.5 * theta
        coef = (1.0 - half * math.cos(half) / math.sin(half)) / theta**2
        V_inv = np.eye(3) - 0.5 * W + coef * (W @ W)
    return np.concatenate([V_inv @ Tm[:3, 3], w])


# --------------------------------------------------------------------------- twists
def twist_transform(T_a_b: ArrayLike) -> Array:
    """The (6, 6) velocity twist matrix ``aVb`` of two rigidly attached frames.

    It maps the twist ``(v, omega)`` of frame b expressed in b to the twist of frame a
    expressed in a: ``xi_a = aVb @ xi_b`` with ``aVb = [[R, [t]x R], [0, R]]`` where
    ``R, t`` are the rotation and translation of ``T_a_b`` (ViSP's vpVelocityTwistMatrix).
    """
    return twist_transform_batch(np.asarray(T_a_b, dtype=float)[None])[0]


def twist_transform_batch(T_a_b: Array) -> Array:
    """:func:`twist_transform` of transforms (B, 4, 4): (B, 6, 6)."""
    R = T_a_b[:, :3, :3]
    V = np.zeros((T_a_b.shape[0], 6, 6))
    V[:, :3, :3] = R
    V[:, :3, 3:] = skew_batch(T_a_b[:, :3, 3]) @ R
    V[:, 3:, 3:] = R
    return V


def pose_error(T_a: ArrayLike, T_b: ArrayLike) -> tuple[float, float]:
    """Position (m) and rotation (rad) distance between two poses of the same frame."""
    Ta = np.asarray(T_a, dtype=float)
    Tb = np.asarray(T_b, dtype=float)
    dp = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    return dp, rotation_angle(Ta[:3, :3].T @ Tb[:3, :3])


# --------------------------------------------------------------------------- batches
# Vectorised over a leading run axis (the lockstep loop of vservo.sim.lockstep): each row's
# numbers depend on that row alone.
#: ``[w]x`` flattened, entry by entry: which component of ``w`` and with which sign.
_SKEW_FROM = np.array([0, 2, 1, 2, 0, 0, 1, 0, 0])
_SKEW_SIGN = np.array([0.0, -1.0, 1.0, 1.0, 0.0, -1.0, -1.0, 1.0, 0.0])


def skew_batch(w: Array) -> Array:
    """``[w_b]x`` (B, 3, 3) for vectors (B, 3)."""
    return (w[:, _SKEW_FROM] * _SKEW_SIGN).reshape(w.shape[0], 3, 3)


def invert_batch(T: Array) -> Array:
    """Inverses (B, 4, 4) of rigid transforms (B, 4, 4) (:func:`invert`, row by row)."""
    Rt = T[:, :3, :3].transpose(0, 2, 1)
    out = np.zeros_like(T)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -(Rt @ T[:, :3, 3:4])[:, :, 0]
    out[:, 3, 3] = 1.0
    return out


#: ``xi @ _HAT``: the 4 x 4 twist matrices ``[[[w]x, v], [0, 0]]`` (flattened) of twists
#: ``xi = (v, w)`` (B, 6); each entry is one component of ``xi`` or 0.
_HAT = np.zeros((6, 16))
for _i, _j, _sign in ((0, 3, 1), (1, 7, 1), (2, 11, 1), (5, 1, -1), (4, 2, 1), (5, 4, 1),
                      (3, 6, -1), (4, 8, -1), (3, 9, 1)):  # fmt: skip
    _HAT[_i, _j] = _sign
_HAT.setflags(write=False)
_I4 = np.eye(4)
_I4.setflags(write=False)


def se3_exp_batch(xi: Array) -> Array:
    """:func:`se3_exp` of twists (B, 6): displacements (B, 4, 4).

    With ``X`` the 4 x 4 twist matrix and ``theta = |w|``, ``X^4 = -theta^2 X^2`` gives the
    series in closed form, ``exp(X) = I + X + b X^2 + c X^3`` with ``b = (1 - cos theta) /
    theta^2`` and ``c = (theta - sin theta) / theta^3`` (its rotation block is Rodrigues'
    formula, its translation ``V v``): a few whole-array operations, whatever B.
    """
    B = xi.shape[0]
    w = xi[:, 3:]
    th2 = (w * w).sum(axis=1)
    small = th2 < 1e-18 if th2.min() < 1e-18 else None
    if small is not None:  # near-zero rotations take the series' limits b = 1/2, c = 1/6
        th2 = np.where(small, 1.0, th2)
    th = np.sqrt(th2)
    b = (1.0 - np.cos(th)) / th2
    c = (th - np.sin(th)) / (th2 * th)
    if small is not None:
        b[small] = 0.5
        c[small] = 1.0 / 6.0
    X = (xi @ _HAT).reshape(B, 4, 4)
    X2 = X @ X
    E = X + _I4
    E += b[:, None, None] * X2
    E += c[:, None, None] * (X2 @ X)
    return E


def R_to_thetau_batch(R: Array) -> Array:
    """:func:`R_to_thetau` of rotations (B, 3, 3): rotation vectors (B, 3), theta in [0, pi].

    The rows near pi (``pi - theta <= 1e-4``) take :func:`R_to_thetau` itself.
    """
    cos_t = np.clip(0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0), -1.0, 1.0)
    vee = 0.5 * np.stack(
        [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1
    )
    sin_t = np.sqrt((vee * vee).sum(axis=1))
    theta = np.arctan2(sin_t, cos_t)
    with np.errstate(all="ignore"):
        out = np.where((theta < 1e-9)[:, None], vee, vee * (theta / sin_t)[:, None])
    for b in np.flatnonzero(math.pi - theta <= 1e-4):
        out[b] = R_to_thetau(R[b])
    return out


def R_to_rpy_batch(R: Array) -> Array:
    """:func:`R_to_rpy` of rotations (B, 3, 3): ``(roll, pitch, yaw)`` (B, 3), radians."""
    sp = np.clip(-R[:, 2, 0], -1.0, 1.0)
    pitch = np.arcsin(sp)
    lock = np.abs(sp) > 1.0 - 1e-12
    roll = np.where(lock, 0.0, np.arctan2(R[:, 2, 1], R[:, 2, 2]))
    yaw = np.where(lock, np.arctan2(-R[:, 0, 1], R[:, 1, 1]), np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    return np.stack([roll, pitch, yaw], axis=1)
