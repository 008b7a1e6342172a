"""Time-optimal joint trajectories: ruckig against the analytic bound, the sampler, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vservo.errors import InputError
from vservo.robots import SerialArm, load_robot
from vservo.trajectory import (
    JointLimits,
    limit_usage,
    minimum_time,
    minimum_time_1dof,
    plan_time_optimal,
)

#: Tolerances, per quantity.
DURATION_REL_TOL = 0.01  # the goal: ruckig's duration within 1 % of the analytic bound
DURATION_ABS_TOL_S = 1e-6  # what we actually expect from two exact computations
LIMIT_SLACK = 1e-6  # relative slack on velocity / acceleration usage
JERK_FD_SLACK = 1e-3  # finite-difference jerk estimate
POS_TOL_RAD = 1e-9


def _rvm1() -> SerialArm:
    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    return arm


def _rvm1_limits(jerk: bool) -> tuple[SerialArm, JointLimits]:
    arm = _rvm1()
    lim = JointLimits.from_robot(arm)
    if jerk:
        lim = JointLimits(lim.qd_max, lim.qdd_max, qddd_max=10.0 * lim.qdd_max)
    return arm, lim


# --------------------------------------------------------------------------- analytic, by hand
def test_trapezoid_and_triangle_by_hand() -> None:
    # D = 1, V = 1, A = 2: accelerate 0.5 s, cruise 0.5 s, decelerate 0.5 s.
    assert minimum_time_1dof(1.0, 1.0, 2.0) == pytest.approx(1.5)
    # D = 0.25 < V^2 / A = 0.5: triangle, 2 sqrt(D / A).
    assert minimum_time_1dof(0.25, 1.0, 2.0) == pytest.approx(2 * math.sqrt(0.125))
    assert minimum_time_1dof(-1.0, 1.0, 2.0) == pytest.approx(1.5)
    assert minimum_time_1dof(0.0, 1.0, 2.0) == 0.0


def test_scurve_branches_by_hand() -> None:
    # V J = 5 >= A^2 = 4: T_a(V) = V / A + A / J = 0.9; D = 1 >= V T_a: T = D / V + 0.9.
    assert minimum_time_1dof(1.0, 1.0, 2.0, 5.0) == pytest.approx(1.9)
    # Jerk-only branch: tiny distance, T = 4 (D / 2J)^(1/3).
    assert minimum_time_1dof(1e-3, 1.0, 2.0, 5.0) == pytest.approx(4 * (1e-3 / 10) ** (1 / 3))
    # inf jerk is no jerk limit.
    assert minimum_time_1dof(1.0, 1.0, 2.0, math.inf) == pytest.approx(1.5)


@settings(max_examples=300, deadline=None)
@given(
    D=st.floats(1e-4, 10.0),
    V=st.floats(0.1, 5.0),
    A=st.floats(0.1, 20.0),
    J=st.one_of(st.none(), st.floats(0.5, 500.0)),
)
def test_analytic_1dof_matches_ruckig(D: float, V: float, A: float, J: float | None) -> None:
    lim = JointLimits(np.array([V]), np.array([A]), None if J is None else np.array([J]))
    traj = plan_time_optimal(np.zeros(1), np.array([D]), lim)
    bound = minimum_time_1dof(D, V, A, J)
    assert traj.duration_s == pytest.approx(bound, rel=1e-6, abs=DURATION_ABS_TOL_S)


def test_analytic_bound_is_continuous_across_branches() -> None:
    # The S-curve branches meet at D = 2 A^3 / J^2 (constant-acceleration phase appears) and
    # D = V T_a(V) (cruise phase appears): T(D) must not jump there, and must be increasing.
    V, A, J = 1.0, 2.0, 5.0
    for D in (2 * A**3 / J**2, V * (V / A + A / J)):
        below = minimum_time_1dof(D * (1 - 1e-9), V, A, J)
        above = minimum_time_1dof(D * (1 + 1e-9), V, A, J)
        assert above == pytest.approx(below, rel=1e-6)
    D_grid = np.linspace(1e-4, 3.0, 4001)
    T = np.array([minimum_time_1dof(d, V, A, J) for d in D_grid])
    assert np.all(np.diff(T) > 0)


# --------------------------------------------------------------------------- RV-M1 random moves
@pytest.mark.parametrize("jerk", [False, True])
def test_ruckig_equals_bound_on_seeded_rvm1_moves(jerk: bool) -> None:
    arm, lim = _rvm1_limits(jerk)
    rng = np.random.default_rng(20261213)
    for _ in range(200):
        qs = rng.uniform(arm.q_min, arm.q_max)
        qg = rng.uniform(arm.q_min, arm.q_max)
        traj = plan_time_optimal(qs, qg, lim)
        bound = minimum_time(qs, qg, lim)
        assert traj.duration_s == pytest.approx(bound.duration_s, rel=DURATION_REL_TOL)
        assert abs(traj.duration_s - bound.duration_s) < DURATION_ABS_TOL_S
        assert np.allclose(traj.independent_durations_s, bound.per_joint_s, atol=1e-6)


@pytest.mark.parametrize("jerk", [False, True])
def test_sampled_trajectory_respects_limits_and_arrives_together(jerk: bool) -> None:
    arm, lim = _rvm1_limits(jerk)
    rng = np.random.default_rng(7)
    for _ in range(40):
        qs = rng.uniform(arm.q_min, arm.q_max)
        qg = rng.uniform(arm.q_min, arm.q_max)
        traj = plan_time_optimal(qs, qg, lim)
        s = traj.sample(np.linspace(0.0, traj.duration_s, 2001))
        use = limit_usage(s, lim)
        assert use.velocity <= 1 + LIMIT_SLACK
        assert use.acceleration <= 1 + LIMIT_SLACK
        assert use.jerk <= 1 + JERK_FD_SLACK
        np.testing.assert_allclose(s.q[0], qs, atol=POS_TOL_RAD)
        np.testing.assert_allclose(s.q[-1], qg, atol=POS_TOL_RAD)
        np.testing.assert_allclose(s.qd[[0, -1]], 0.0, atol=1e-9)
        # Rest-to-rest profiles are monotonic, so the box of the end points bounds the motion
        # (and the joint limits, which contain the end points).
        lo, hi = np.minimum(qs, qg), np.maximum(qs, qg)
        assert np.all(s.q >= lo - POS_TOL_RAD) and np.all(s.q <= hi + POS_TOL_RAD)
        # All joints arrive together: the slowest joint is still moving just before the end.
        k = int(np.argmax(traj.independent_durations_s))
        assert abs(s.qd[-2, k]) > 0


def test_sampler_matches_ruckig_at_time() -> None:
    from ruckig import InputParameter, Ruckig, Trajectory

    _, lim = _rvm1_limits(True)
    qs = np.radians([-100.0, 80.0, -100.0, 60.0, 170.0])
    qg = np.radians([120.0, -20.0, -5.0, -80.0, -150.0])
    traj = plan_time_optimal(qs, qg, lim)
    inp = InputParameter(5)
    inp.current_position, inp.target_position = qs.tolist(), qg.tolist()
    inp.max_velocity, inp.max_acceleration = lim.qd_max.tolist(), lim.qdd_max.tolist()
    assert lim.qddd_max is not None
    inp.max_jerk = lim.qddd_max.tolist()
    ref = Trajectory(5)
    Ruckig(5).calculate(inp, ref)
    ts = np.linspace(0, traj.duration_s, 97)
    s = traj.sample(ts)
    for m, t in enumerate(ts):
        p, v, a = ref.at_time(float(t))
        np.testing.assert_allclose(s.q[m], p, atol=1e-9)
        np.testing.assert_allclose(s.qd[m], v, atol=1e-9)
        np.testing.assert_allclose(s.qdd[m], a, atol=1e-7)


def test_sampler_vectorised_and_clamped() -> None:
    lim = JointLimits(np.array([1.0, 2.0]), np.array([2.0, 2.0]))
    traj = plan_time_optimal([0.0, 0.0], [1.0, -0.5], lim)
    s = traj.sample([-1.0, 0.75, 99.0])
    assert s.q.shape == (3, 2)
    np.testing.assert_allclose(s.q[0], [0.0, 0.0])
    np.testing.assert_allclose(s.q[2], [1.0, -0.5])
    np.testing.assert_allclose(s.qd[[0, 2]], 0.0)
    # Both joints at their midpoint at half time (symmetric profiles).
    np.testing.assert_allclose(s.q[1], [0.5, -0.25], atol=1e-12)
    u = traj.sample_uniform(0.1)
    assert u.t_s[-1] == pytest.approx(traj.duration_s)
    assert np.all(np.diff(u.t_s) > 0)


def test_zero_motion() -> None:
    lim = JointLimits(np.ones(3), np.ones(3))
    traj = plan_time_optimal(np.ones(3), np.ones(3), lim)
    assert traj.duration_s == 0.0
    assert minimum_time(np.ones(3), np.ones(3), lim).duration_s == 0.0
    np.testing.assert_allclose(traj.sample([0.0, 1.0]).q, 1.0)


def test_from_robot_scale_keeps_shape() -> None:
    arm = _rvm1()
    full = JointLimits.from_robot(arm)
    half = JointLimits.from_robot(arm, scale=0.5)
    qs, qg = np.zeros(5), np.radians([90.0, 50.0, -60.0, 40.0, 120.0])
    assert minimum_time(qs, qg, half).duration_s == pytest.approx(
        2 * minimum_time(qs, qg, full).duration_s
    )


# --------------------------------------------------------------------------- errors
def test_bad_limits_and_shapes() -> None:
    with pytest.raises(InputError, match="qd_max: limits must be > 0"):
        JointLimits(np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    with pytest.raises(InputError, match="qdd_max: expected 2 values"):
        JointLimits(np.array([1.0, 1.0]), np.array([1.0]))
    with pytest.raises(InputError, match="qd_max: limits must be finite"):
        JointLimits(np.array([math.inf]), np.array([1.0]))
    with pytest.raises(InputError, match="qddd_max: limits must be > 0"):
        JointLimits(np.array([1.0]), np.array([1.0]), np.array([-1.0]))
    lim = JointLimits(np.ones(2), np.ones(2))
    with pytest.raises(InputError, match="q_goal: the limits have 2 joints, got 3"):
        plan_time_optimal(np.zeros(2), np.zeros(3), lim)
    with pytest.raises(InputError, match="q_start: joint values must be finite"):
        minimum_time([math.nan, 0.0], [0.0, 0.0], lim)
    with pytest.raises(InputError, match="limit scale"):
        JointLimits.from_robot(_rvm1(), scale=0.0)
    with pytest.raises(InputError, match="j_max"):
        minimum_time_1dof(1.0, 1.0, 1.0, -2.0)
