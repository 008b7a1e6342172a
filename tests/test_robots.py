"""Arm models: FK / Jacobians against roboticstoolbox-python and finite differences, the
RV-M1 closed-form IK (round trips, limits, underactuation projection), singularities, files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import roboticstoolbox as rtb
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from vservo.errors import InputError, RobotFileError, UnreachableError
from vservo.geometry import make_transform, pose_error, rotation_angle, rpy_to_R, se3_exp
from vservo.robots import (
    FreeCamera,
    SerialArm,
    Singularity,
    classify_singularities,
    load_robot,
)
from vservo.robots.rvm1 import arm_plane_normal, project_to_reachable

ARMS = ["rv-m1", "puma560"]


def rtb_model(arm: SerialArm) -> rtb.DHRobot:
    links = [
        rtb.RevoluteDH(a=a, alpha=alpha, d=d, offset=off, qlim=[lo, hi])
        for (a, alpha, d, off), lo, hi in zip(arm.dh, arm.q_min, arm.q_max, strict=True)
    ]
    return rtb.DHRobot(links, name=arm.name)


@pytest.mark.parametrize("name", ARMS)
def test_fk_and_jacobians_match_roboticstoolbox(name, rng):
    arm = load_robot(name)
    assert isinstance(arm, SerialArm)
    ref = rtb_model(arm)
    for _ in range(25):
        q = rng.uniform(arm.q_min, arm.q_max)
        np.testing.assert_allclose(arm.fk(q), ref.fkine(q).A, atol=1e-12)
        np.testing.assert_allclose(arm.jacobian(q, "base"), ref.jacob0(q), atol=1e-12)
        np.testing.assert_allclose(arm.jacobian(q, "flange"), ref.jacobe(q), atol=1e-12)
    # The simulator's batched path (one backward pass for pose and flange Jacobian).
    Q = rng.uniform(arm.q_min, arm.q_max, size=(25, arm.dof))
    Tb, Jb = arm.fk_jacobian_batch(Q)
    for b in range(len(Q)):
        np.testing.assert_allclose(Tb[b], ref.fkine(Q[b]).A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Jb[b], ref.jacobe(Q[b]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ARMS)
def test_jacobian_matches_central_differences_of_fk(name, rng):
    arm = load_robot(name)
    assert isinstance(arm, SerialArm)
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(arm.q_min, arm.q_max)
        J = arm.jacobian(q)
        T0 = arm.fk(q)
        for i in range(arm.dof):
            dq = np.zeros(arm.dof)
            dq[i] = h
            Tp, Tm = arm.fk(q + dq), arm.fk(q - dq)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            Wd = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T0[:3, :3].T  # [omega]x
            w = np.array([Wd[2, 1], Wd[0, 2], Wd[1, 0]])
            np.testing.assert_allclose(J[:3, i], v, atol=1e-7)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-7)


def test_rvm1_reference_pose():
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    T = arm.fk(np.zeros(5))
    # shared/rvm1.md: stretched horizontally along +Y, flange at (0, 0.482, 0.300) m
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.482, 0.300], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)  # approach along +Y
    # Closed-form FK of rvm1.md section 1.3 (radius and height), with our waist sign
    q = np.radians([20.0, 30.0, -50.0, -40.0, 10.0])
    T = arm.fk(q)
    c2, c23, c234 = math.cos(q[1]), math.cos(q[1] + q[2]), math.cos(q[1] + q[2] + q[3])
    s2, s23, s234 = math.sin(q[1]), math.sin(q[1] + q[2]), math.sin(q[1] + q[2] + q[3])
    R = 0.25 * c2 + 0.16 * c23 + 0.072 * c234
    z = 0.3 + 0.25 * s2 + 0.16 * s23 + 0.072 * s234
    np.testing.assert_allclose(T[:3, 3], [-R * math.sin(q[0]), R * math.cos(q[0]), z], atol=1e-12)


def test_rvm1_ik_round_trip_on_fk_poses(rng):
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    for _ in range(500):
        q = rng.uniform(arm.q_min, arm.q_max)
        T = arm.fk(q)
        res = arm.ik(T, q_near=q)
        dp, dr = pose_error(arm.fk(res.q), T)
        assert dp < 1e-9 and dr < 1e-8
        assert res.dropped_rotation_rad < 1e-8
        np.testing.assert_allclose(res.q, q, atol=1e-7)  # nearest solution is the original
        for s in res.solutions:
            inside = bool(np.all(s.q >= arm.q_min - 1e-12) and np.all(s.q <= arm.q_max + 1e-12))
            assert s.within_limits == inside
            # every solution, inside the limits or not, reaches the same pose
            dp, dr = pose_error(arm.fk(s.q), T)
            assert dp < 1e-9 and dr < 1e-8


def test_rvm1_ik_finds_elbow_up_and_down_and_flip():
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    T = arm.fk(np.radians([0, 30, -60, -60, 0]))
    labels = {s.label for s in arm.ik(T).solutions}
    assert labels == {
        "elbow-up, forward",
        "elbow-down, forward",
        "elbow-up, flipped",
        "elbow-down, flipped",
    }


def test_rvm1_projection_loses_the_least_rotation(rng):
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    for _ in range(15):
        q = rng.uniform(arm.q_min * 0.7, arm.q_max * 0.7)
        T = arm.fk(q)
        T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
        res = arm.ik(T) if _reachable(arm, T) else None
        T_proj, dropped = project_to_reachable(T)
        # the projection is reachable orientation-wise: approach in the arm plane
        n = arm_plane_normal(T[:3, 3], T[:3, 2])
        assert abs(T_proj[:3, 2] @ n) < 1e-12
        assert abs(rotation_angle(T[:3, :3].T @ T_proj[:3, :3]) - dropped) < 1e-9
        # no reachable orientation is closer: minimise the angle over the 2-parameter set
        # R = Rot(n, a) @ R0 @ Rz(b) of orientations whose approach lies in the plane.
        R0 = np.column_stack([np.cross(n, T_proj[:3, 2]), n, T_proj[:3, 2]])
        R0[:, 1] = np.cross(R0[:, 2], R0[:, 0])

        def angle(x, R0=R0, T=T, n=n):
            R = se3_exp(np.r_[0, 0, 0, n * x[0]])[:3, :3] @ R0 @ rpy_to_R([0, 0, x[1]])
            return rotation_angle(T[:3, :3].T @ R)

        best = min(
            minimize(angle, x0, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12}).fun
            for x0 in rng.uniform(-math.pi, math.pi, size=(8, 2))
        )
        assert dropped <= best + 1e-7
        if res is not None:
            assert abs(res.dropped_rotation_rad - dropped) < 1e-12


def _reachable(arm: SerialArm, T: np.ndarray) -> bool:
    try:
        arm.ik(T)
    except UnreachableError:
        return False
    return True


def test_rvm1_unreachable_reports_missing_distance():
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    # tool pointing down 0.6 m out along +Y at shoulder height + 0.072: wrist centre at
    # radius 0.6, height 0 above the shoulder: 0.6 - 0.41 = 0.19 m too far.
    T = make_transform(rpy_to_R([math.pi, 0, 0]), [0.0, 0.6, 0.3 - 0.072])
    with pytest.raises(UnreachableError, match="out of reach") as info:
        arm.ik(T)
    assert info.value.missing_m == pytest.approx(0.19, abs=1e-9)


def test_rvm1_ik_outside_limits_is_unreachable():
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    # Behind the robot, low: needs the waist beyond +-150 deg and no flipped solution fits.
    T = make_transform(rpy_to_R([math.pi, 0, 0]), [0.0, -0.3, 0.1])
    with pytest.raises(UnreachableError, match="outside the joint limits"):
        arm.ik(T)


def test_singularity_classification():
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    regular = classify_singularities(arm, np.radians([0, 16, -63, -43, 0]))  # grasp view
    assert not regular.singular
    stretched = classify_singularities(arm, np.radians([10, 20, 0, -20, 0]))
    assert stretched.kinds == {Singularity.ELBOW}
    assert stretched.sigma_min < 1e-9  # rank lost
    # wrist centre on the waist axis: 0.25 cos q2 + 0.16 cos(q2 + q3) = 0
    q2 = math.radians(99.0)
    q3 = math.acos(-0.25 * math.cos(q2) / 0.16) - q2  # about -24.7 deg, inside the limits
    q = np.array([0.3, q2, q3, 0.2, 0.0])
    rep = classify_singularities(arm, q)
    assert rep.shoulder_radius_m < 1e-9
    assert Singularity.SHOULDER in rep.kinds
    # and with the tool vertical too: roll axis on the waist axis, rank lost
    q[3] = -math.pi / 2 - q[1] - q[2]
    rep = classify_singularities(arm, q)
    assert rep.kinds >= {Singularity.SHOULDER, Singularity.WRIST}
    assert rep.sigma_min < 1e-9


def test_puma_numeric_ik_round_trip(rng):
    arm = load_robot("puma560")
    assert isinstance(arm, SerialArm)
    for _ in range(5):
        q = rng.uniform(arm.q_min * 0.8, arm.q_max * 0.8)
        res = arm.ik(arm.fk(q), q_near=q + 0.05)
        dp, dr = pose_error(arm.fk(res.q), arm.fk(q))
        assert dp < 1e-9 and dr < 1e-9
        assert arm.within_limits(res.q)


def test_free_camera_saturation_keeps_direction():
    cam = FreeCamera(v_max_m_s=1.0, w_max_rad_s=math.pi / 2)
    xi = np.array([2.0, 0.5, 0.0, 0.0, 0.0, 1.0])
    s = cam.saturate(xi)
    np.testing.assert_allclose(s, xi / 2.0)
    assert cam.saturate(xi / 10).tolist() == (xi / 10).tolist()


ROBOT_FILE = """
name = "two-link"
[[joint]]
a_m = 0.3
alpha_deg = 0
d_m = 0
offset_deg = 0
q_min_deg = -90
q_max_deg = 90
qd_max_deg_s = 100
qdd_max_deg_s2 = 500
"""


def test_robot_file_loads(tmp_path):
    p = tmp_path / "arm.toml"
    p.write_text(ROBOT_FILE + ROBOT_FILE.split('name = "two-link"')[1])
    arm = load_robot(p)
    assert isinstance(arm, SerialArm)
    assert arm.dof == 2
    np.testing.assert_allclose(arm.fk([0, 0])[:3, 3], [0.6, 0, 0], atol=1e-12)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("a_m = 0.3", 'a_m = "x"'), r"joint 1\.a_m must be a number"),
        (("q_min_deg = -90", "q_min_deg = 95"), r"joint 1: q_min_deg = 95.0 must be below"),
        (("qd_max_deg_s = 100", "qd_max_deg_s = 0"), r"joint 1\.qd_max_deg_s must be > 0"),
        (("d_m = 0\n", "d_m = 0\nspeed = 3\n"), r"joint 1: unknown key\(s\) \['speed'\]"),
        (("a_m = 0.3\n", ""), r"joint 1: missing key\(s\) \['a_m'\]"),
        (('name = "two-link"', 'name = "x"\nik_solver = "magic"'), r"ik_solver = 'magic'"),
        (('name = "two-link"', 'name = "x"\nik_solver = "rvm1"'), r"rvm1 IK solver needs 5"),
        (("[[joint]]", '[[joint]]\ntype = "prismatic"'), r"only revolute joints"),
    ],
)
def test_robot_file_errors_name_the_field(tmp_path, edit, match):
    p = tmp_path / "bad.toml"
    p.write_text(ROBOT_FILE.replace(*edit))
    with pytest.raises(RobotFileError, match=match):
        load_robot(p)


def test_unknown_robot_name():
    with pytest.raises(RobotFileError, match="unknown robot 'rv-m2'"):
        load_robot("rv-m2")


def test_check_q_errors():
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    with pytest.raises(InputError, match="has 5 joints, got 4"):
        arm.check_q([0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"joint 3 \(elbow\) = 10.00 deg is outside"):
        arm.check_limits(np.radians([0, 0, 10, 0, 0]))
