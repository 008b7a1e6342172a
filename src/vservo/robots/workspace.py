"""Reachable workspace of a DH arm's flange and wrist centre, with the joint limits applied.

In standard DH the first joint turns about the base z axis, so the distance of any point of
the arm from that axis (the *radius*) and its height do not depend on the first joint. The
workspace is therefore a solid of revolution of one *side section* (radius, height), swept
over the first joint's range. :func:`compute_workspace` finds that section by

1. dense sampling of the joints that move the point (among joints 2 .. k: a grid within the
   limits with as many points as ``samples_per_joint`` over three joints),
2. the analytic candidates: every combination of each joint at its limits and at the angles
   that align or square its link with the previous one (0, +-90, 180 deg, where allowed), which
   contains the full stretch (``a2 + a3 + d5 = 0.482 m`` for the RV-M1) whenever the limits
   allow it,
3. a bounded local optimisation (L-BFGS-B) of each extreme (max / min radius, max / min
   height) started from the best sample, so the reported reach is exact, not the grid's.

The *wrist centre* is the origin of the frame of the last joint axis (frame ``n - 1``, the
intersection of pitch and roll for the RV-M1, of the three wrist axes for a Puma).

All lengths are metres, angles radians. The module computes; :mod:`vservo.report.robot_figures`
draws.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.errors import InputError
from vservo.robots.dh import SerialArm

Array = NDArray[np.float64]

#: Grid points per sampled joint (default of :func:`compute_workspace`).
SAMPLES_PER_JOINT = 61
#: Cap on the number of grid samples (the per-joint count is reduced to stay under it).
MAX_SAMPLES = 400_000
#: Starts of the local optimisation of each extreme.
OPTIMISER_STARTS = 4


@dataclass(frozen=True)
class Reach:
    """Extremes of one point of the arm over the joint limits (metres).

    Attributes
    ----------
    radius_min_m, radius_max_m:
        Smallest and largest distance from the waist (base z) axis.
    radial_min_m, radial_max_m:
        Range of the signed radial coordinate in the arm plane (negative: behind the waist
        axis, reaching over the top).
    z_min_m, z_max_m:
        Height range above the base frame origin.
    q_radius_max, q_z_min, q_z_max:
        (n,) joint vectors (rad) attaining those extremes (first joint 0).
    """

    radius_min_m: float
    radius_max_m: float
    radial_min_m: float
    radial_max_m: float
    z_min_m: float
    z_max_m: float
    q_radius_max: Array
    q_z_min: Array
    q_z_max: Array


@dataclass(frozen=True)
class Workspace:
    """The sampled side section and the reach of the flange and of the wrist centre.

    Attributes
    ----------
    arm_name:
        The model's name.
    flange_rz, wrist_rz:
        (N, 2) samples ``(radial_m, z_m)`` of the side section (signed radial coordinate along
        frame 1's x axis, i.e. in the arm plane, and height in the base frame).
    flange_lateral:
        (N,) signed distance (m) of each flange sample from the arm plane (0 for the RV-M1;
        the shoulder offset of a Puma), for the top view.
    flange_lateral_m:
        Largest ``|flange_lateral|``.
    flange, wrist:
        :class:`Reach` of each point.
    waist_min_rad, waist_max_rad:
        The first joint's range: the top view is the section swept over it.
    n_samples:
        Number of grid samples (without the analytic candidates).
    """

    arm_name: str
    flange_rz: Array
    wrist_rz: Array
    flange_lateral: Array
    flange_lateral_m: float
    flange: Reach
    wrist: Reach
    waist_min_rad: float
    waist_max_rad: float
    n_samples: int


# --------------------------------------------------------------------------- batched FK
def frame_origins(arm: SerialArm, Q: Array) -> Array:
    """Origins (M, n + 1, 3) of every DH frame in the base frame for joint vectors Q (M, n).

    A vectorised :meth:`SerialArm.fk_all` (positions only), metres.
    """
    Qa = np.atleast_2d(np.asarray(Q, dtype=float))
    M = Qa.shape[0]
    T = np.broadcast_to(np.eye(4), (M, 4, 4)).copy()
    out = np.zeros((M, arm.dof + 1, 3))
    for i, (a, alpha, d, offset) in enumerate(arm.dh):
        th = Qa[:, i] + offset
        ct, st = np.cos(th), np.sin(th)
        ca, sa = math.cos(alpha), math.sin(alpha)
        A = np.zeros((M, 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, d
        A[:, 3, 3] = 1.0
        T = T @ A
        out[:, i + 1] = T[:, :3, 3]
    return out


def _arm_plane_coords(arm: SerialArm, Q: Array, frame: int) -> tuple[Array, Array, Array]:
    """(radial, lateral, z) of the origin of ``frame`` with the first joint at 0."""
    Q0 = np.array(Q, dtype=float)
    Q0[:, 0] = 0.0
    p = frame_origins(arm, Q0)[:, frame]
    # Frame 1's x axis at q1 = 0 is the radial direction of the arm plane (a2 runs along it).
    th1 = arm.dh[0, 3]
    u = np.array([math.cos(th1), math.sin(th1)])
    v = np.array([-u[1], u[0]])
    radial = p[:, :2] @ u
    lateral = p[:, :2] @ v
    return radial, lateral, p[:, 2]


def _moving_joints(arm: SerialArm, frame: int) -> list[int]:
    """Indices (0-based, > 0) of the joints that move the origin of ``frame``.

    Found numerically: a joint counts when turning it by 0.1 rad moves the point at one of a
    few seeded random configurations (a wrist joint whose axis passes through the point does
    not: the Puma's flange is its wrist centre).
    """
    rng = np.random.default_rng(0)
    Q = rng.uniform(arm.q_min, arm.q_max, size=(8, arm.dof))
    base = frame_origins(arm, Q)[:, frame]
    joints = []
    for j in range(1, frame):
        Qj = Q.copy()
        Qj[:, j] += 0.1
        if float(np.max(np.abs(frame_origins(arm, Qj)[:, frame] - base))) > 1e-9:
            joints.append(j)
    return joints


def _grid(arm: SerialArm, joints: list[int], per_joint: int, max_samples: int) -> Array:
    # As many samples as a grid of per_joint points over three joints, capped.
    k = max(len(joints), 1)
    per = max(2, min(int(per_joint ** (3.0 / k)), int(max_samples ** (1.0 / k))))
    axes = [np.linspace(arm.q_min[j], arm.q_max[j], per) for j in joints]
    Q = np.zeros((per ** len(joints) if joints else 1, arm.dof))
    if joints:
        mesh = np.meshgrid(*axes, indexing="ij")
        for j, m in zip(joints, mesh, strict=True):
            Q[:, j] = m.reshape(-1)
    return Q


def _candidates(arm: SerialArm, joints: list[int]) -> Array:
    """Analytic candidates: each joint at its limits or at 0 / +-90 / 180 deg if allowed."""
    values = []
    for j in joints:
        v = [arm.q_min[j], arm.q_max[j]]
        v += [
            x
            for x in (0.0, math.pi / 2, -math.pi / 2, math.pi, -math.pi)
            if arm.q_min[j] <= x <= arm.q_max[j]
        ]
        values.append(sorted(set(v)))
    rows = list(itertools.product(*values)) if joints else [()]
    Q = np.zeros((len(rows), arm.dof))
    for r, combo in enumerate(rows):
        for j, x in zip(joints, combo, strict=True):
            Q[r, j] = x
    return Q


def _refine(
    arm: SerialArm, frame: int, joints: list[int], Q: Array, values: Array, sign: float, what: str
) -> tuple[float, Array]:
    """Maximise ``sign * what(q)`` from the best samples with bounded L-BFGS-B."""
    from scipy.optimize import minimize

    order = np.argsort(-sign * values)
    best_val = float(values[order[0]])
    best_q = Q[order[0]].copy()
    if not joints:
        return best_val, best_q
    bounds = [(arm.q_min[j], arm.q_max[j]) for j in joints]

    def f(x: Array) -> float:
        q = np.zeros((1, arm.dof))
        q[0, joints] = x
        radial, lateral, z = _arm_plane_coords(arm, q, frame)
        if what == "radius":
            val = math.hypot(float(radial[0]), float(lateral[0]))
        elif what == "radial":
            val = float(radial[0])
        else:
            val = float(z[0])
        return -sign * val

    for idx in order[:OPTIMISER_STARTS]:
        res = minimize(f, Q[idx, joints], method="L-BFGS-B", bounds=bounds)
        val = -sign * float(res.fun)
        if sign * val > sign * best_val:
            best_val = val
            best_q = np.zeros(arm.dof)
            best_q[joints] = res.x
    return best_val, best_q


def _reach(
    arm: SerialArm, frame: int, per_joint: int, max_samples: int
) -> tuple[Reach, Array, Array]:
    joints = _moving_joints(arm, frame)
    Q = np.vstack([_grid(arm, joints, per_joint, max_samples), _candidates(arm, joints)])
    radial, lateral, z = _arm_plane_coords(arm, Q, frame)
    radius = np.hypot(radial, lateral)
    r_max, q_r_max = _refine(arm, frame, joints, Q, radius, +1.0, "radius")
    r_min, _ = _refine(arm, frame, joints, Q, radius, -1.0, "radius")
    rad_max, _ = _refine(arm, frame, joints, Q, radial, +1.0, "radial")
    rad_min, _ = _refine(arm, frame, joints, Q, radial, -1.0, "radial")
    z_max, q_z_max = _refine(arm, frame, joints, Q, z, +1.0, "z")
    z_min, q_z_min = _refine(arm, frame, joints, Q, z, -1.0, "z")
    reach = Reach(
        radius_min_m=r_min,
        radius_max_m=r_max,
        radial_min_m=rad_min,
        radial_max_m=rad_max,
        z_min_m=z_min,
        z_max_m=z_max,
        q_radius_max=q_r_max,
        q_z_min=q_z_min,
        q_z_max=q_z_max,
    )
    return reach, np.column_stack([radial, z]), lateral


def compute_workspace(
    arm: SerialArm,
    *,
    samples_per_joint: int = SAMPLES_PER_JOINT,
    max_samples: int = MAX_SAMPLES,
) -> Workspace:
    """The reachable side section and reach of ``arm``'s flange and wrist centre.

    Parameters
    ----------
    arm:
        A DH arm (its joint limits are applied).
    samples_per_joint:
        Grid density (>= 2): the grid has about ``samples_per_joint ** 3`` points whatever the
        number of joints that move the point (``samples_per_joint`` per joint for three), and
        at most ``max_samples``.

    Examples
    --------
    >>> from vservo.robots import load_robot
    >>> ws = compute_workspace(load_robot("rv-m1"), samples_per_joint=11)
    >>> round(ws.flange.radius_max_m, 6), round(ws.wrist.radius_max_m, 6)
    (0.482, 0.41)
    """
    if not isinstance(arm, SerialArm):
        raise InputError(f"workspace: needs a DH arm, got {type(arm).__name__}")
    if samples_per_joint < 2:
        raise InputError(f"workspace: samples_per_joint must be >= 2, got {samples_per_joint}")
    if arm.dof < 2:
        raise InputError(f"workspace: {arm.name} needs at least 2 joints")
    n = arm.dof
    flange, flange_rz, lateral = _reach(arm, n, samples_per_joint, max_samples)
    wrist, wrist_rz, _ = _reach(arm, n - 1, samples_per_joint, max_samples)
    return Workspace(
        arm_name=arm.name,
        flange_rz=flange_rz,
        wrist_rz=wrist_rz,
        flange_lateral=lateral,
        flange_lateral_m=float(np.max(np.abs(lateral))),
        flange=flange,
        wrist=wrist,
        waist_min_rad=float(arm.q_min[0]),
        waist_max_rad=float(arm.q_max[0]),
        n_samples=int(flange_rz.shape[0]),
    )


def reach_summary(ws: Workspace) -> dict[str, object]:
    """The reach as a JSON-ready dict (metres, radians; keys carry the unit)."""

    def one(r: Reach) -> dict[str, object]:
        return {
            "radius_min_m": r.radius_min_m,
            "radius_max_m": r.radius_max_m,
            "radial_min_m": r.radial_min_m,
            "radial_max_m": r.radial_max_m,
            "z_min_m": r.z_min_m,
            "z_max_m": r.z_max_m,
            "q_radius_max_rad": r.q_radius_max.tolist(),
            "q_z_min_rad": r.q_z_min.tolist(),
            "q_z_max_rad": r.q_z_max.tolist(),
        }

    return {
        "robot": ws.arm_name,
        "flange": one(ws.flange),
        "wrist_centre": one(ws.wrist),
        "flange_lateral_offset_m": ws.flange_lateral_m,
        "waist_range_rad": [ws.waist_min_rad, ws.waist_max_rad],
        "n_samples": ws.n_samples,
    }
