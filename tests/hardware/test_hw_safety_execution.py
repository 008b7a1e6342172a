"""The safety layer and the plan-to-commands mapping (pure functions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vservo.errors import InputError, SafetyError
from vservo.hardware import execution as E
from vservo.hardware import safety as S
from vservo.hardware.protocol import UnitConvention, parse_command, parse_tenths
from vservo.robots import load_robot

ARM = load_robot("rv-m1")
LIM = S.SafetyLimits.from_arm(ARM)
M = LIM.margin_rad


def _deg(*v: float) -> np.ndarray:
    return np.radians(np.array(v, dtype=float))


# ---------------------------------------------------------------- safety
def test_limits_from_arm() -> None:
    assert LIM.q_min_rad == pytest.approx(ARM.q_min)
    assert LIM.qd_max_rad_s == pytest.approx(ARM.qd_max)
    assert LIM.joint_names == ARM.joint_names
    assert M == pytest.approx(math.radians(1.0))


def test_limits_validation() -> None:
    with pytest.raises(InputError, match="no room"):
        S.SafetyLimits.from_arm(ARM, margin_rad=math.radians(60))
    with pytest.raises(InputError, match="max_speed_level"):
        S.SafetyLimits.from_arm(ARM, max_speed_level=10)


def test_target_inside_passes_and_outside_names_the_joint() -> None:
    q = _deg(10, 20, -30, 40, 50)
    assert S.check_joint_target(LIM, q) == pytest.approx(q)
    with pytest.raises(SafetyError, match=r"joint 2 \(shoulder\) = 99.50 deg .*nothing sent"):
        S.check_joint_target(LIM, _deg(0, 99.5, -30, 0, 0))
    with pytest.raises(SafetyError, match="expected 5"):
        S.check_joint_target(LIM, [0.0, 0.0])
    with pytest.raises(SafetyError, match="finite"):
        S.check_joint_target(LIM, [0.0, math.inf, 0, 0, 0])


def test_a_joint_starting_in_the_margin_band_may_leave_it() -> None:
    origin = np.zeros(5)  # the elbow is at its limit (0 deg) after OG
    samples = S.check_joint_path(LIM, origin, _deg(0, 10, -30, 0, 0))
    assert samples[0] == pytest.approx(origin)
    assert samples[-1] == pytest.approx(_deg(0, 10, -30, 0, 0))
    # ... but a target in the band is still refused, even from inside the band.
    with pytest.raises(SafetyError, match="elbow"):
        S.check_joint_path(LIM, _deg(0, 0, -0.8, 0, 0), _deg(0, 0, -0.3, 0, 0))


def test_path_sampling_spacing() -> None:
    samples = S.sample_joint_path(LIM, np.zeros(5), _deg(100, 0, -50, 0, 0))
    steps = np.abs(np.diff(samples, axis=0)).max(axis=1)
    assert steps.max() <= LIM.path_step_rad + 1e-12
    assert len(samples) == 101


def test_floor_check_uses_forward_kinematics() -> None:
    lim = S.SafetyLimits.from_arm(ARM, z_min_flange_m=0.10)
    down = _deg(0, -20, -100, -60, 0)
    z = ARM.fk(down)[2, 3]
    assert z < 0.10
    with pytest.raises(SafetyError, match="below the floor"):
        S.check_joint_path(lim, _deg(0, 10, -30, 0, 0), down, arm=ARM)
    S.check_joint_path(lim, _deg(0, 10, -30, 0, 0), _deg(20, 30, -40, 10, 0), arm=ARM)
    with pytest.raises(InputError, match="arm is needed"):
        S.check_joint_path(lim, _deg(0, 10, -30, 0, 0), _deg(20, 30, -40, 10, 0))


def test_speed_checks() -> None:
    S.check_joint_speeds(LIM, ARM.qd_max)
    with pytest.raises(SafetyError, match=r"joint 1 \(waist\) would move at 132.0 deg/s"):
        S.check_joint_speeds(LIM, ARM.qd_max * np.array([1.1, 1, 1, 1, 1]))
    capped = S.SafetyLimits.from_arm(ARM, max_speed_level=5)
    assert S.check_speed_level(capped, 5) == 5
    for bad in (6, -1, 2.5, True):
        with pytest.raises(SafetyError, match="speed level"):
            S.check_speed_level(capped, bad)  # type: ignore[arg-type]


joint_values = st.tuples(
    *(
        st.floats(math.degrees(lo) - 20, math.degrees(hi) + 20, allow_nan=False)
        for lo, hi in zip(ARM.q_min, ARM.q_max, strict=True)
    )
)


@given(joint_values, joint_values)
@settings(max_examples=100)
def test_path_check_accepts_exactly_the_safe_moves(
    a: tuple[float, ...], b: tuple[float, ...]
) -> None:
    q0, q1 = np.radians(a), np.radians(b)
    start_ok = ARM.within_limits(q0)
    target_ok = ARM.within_limits(q1, margin=M)
    if start_ok and target_ok:
        samples = S.check_joint_path(LIM, q0, q1)
        assert np.all(samples >= ARM.q_min - 1e-12) and np.all(samples <= ARM.q_max + 1e-12)
    elif not target_ok:
        with pytest.raises(SafetyError):
            S.check_joint_path(LIM, q0, q1)


# ---------------------------------------------------------------- timing model
@pytest.mark.parametrize(
    ("d", "v", "a", "t"),
    [(0.0, 1.0, 1.0, 0.0), (1.0, 10.0, 1.0, 2.0), (4.0, 1.0, 1.0, 5.0), (-4.0, 1.0, 1.0, 5.0)],
)
def test_trapezoid_duration(d: float, v: float, a: float, t: float) -> None:
    assert E.trapezoid_duration(d, v, a) == pytest.approx(t)


@given(
    st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=5, max_size=5),
    st.integers(0, 9),
    st.sampled_from(["H", "L"]),
)
@settings(max_examples=60)
def test_sync_move_respects_every_joint_limit(dq: list[float], level: int, acc: str) -> None:
    """Differentiate the profile numerically and compare with the level's limits."""
    table = E.SpeedTable()
    move = E.predicted_move(ARM, dq, speed_level=level, acceleration=acc)
    vmax = table.joint_speed_limits(ARM, level)
    amax = table.joint_accel_limits(ARM, level, acc)
    T = move.duration_s
    assert T >= E.minimum_time_trapezoid(dq, vmax, amax) - 1e-9
    if T == 0.0:
        return
    t = np.linspace(0.0, T, 2001)
    s = np.array([move.fraction(x) for x in t])
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= -1e-12)
    q = s[:, None] * np.asarray(dq)[None, :]
    qd = np.diff(q, axis=0) / np.diff(t)[:, None]
    assert np.all(np.abs(qd) <= vmax * (1 + 1e-3) + 1e-9)
    assert np.abs(qd).max(axis=0) == pytest.approx(move.peak_speed_rad_s, rel=2e-2, abs=1e-6)
    qdd = np.diff(qd, axis=0) / np.diff(t)[1:, None]
    assert np.all(np.abs(qdd) <= amax * 1.01 + 1e-6)


def test_speed_table_validation() -> None:
    with pytest.raises(InputError, match="10 positive"):
        E.SpeedTable(speed_fractions=(1.0,))
    with pytest.raises(InputError, match="decrease"):
        E.SpeedTable(speed_fractions=(1.0,) + (0.5,) * 9)


# ---------------------------------------------------------------- plan -> commands
def test_minimum_time_plan_runs_at_level_9() -> None:
    q0, q1 = np.zeros(5), _deg(40, 30, -60, 20, 90)
    plan = E.plan_to_commands(ARM, q0, q1)
    assert plan.speed_level == 9
    assert plan.commands[0] == "SP 9,H"
    bound = E.minimum_time_trapezoid(q1 - q0, ARM.qd_max, ARM.qdd_max)
    assert plan.plan_duration_s == pytest.approx(bound)
    assert plan.predicted_duration_s >= bound - 1e-9


def test_slowest_level_that_fits_is_chosen() -> None:
    q0, q1 = np.zeros(5), _deg(40, 30, -60, 20, 90)
    fast = E.plan_to_commands(ARM, q0, q1, speed_level=9)
    plan = E.plan_to_commands(ARM, q0, q1, plan_duration_s=3.0 * fast.predicted_duration_s)
    assert plan.predicted_duration_s <= plan.plan_duration_s
    slower = E.plan_to_commands(ARM, q0, q1, speed_level=plan.speed_level - 1)
    assert slower.predicted_duration_s > plan.plan_duration_s
    assert 0 < plan.speed_level < 9


def test_plan_commands_and_increments() -> None:
    q0 = _deg(10, 20, -30, 0, 0)
    q1 = _deg(-20, 25.04, -35.06, 10, 5)
    plan = E.plan_to_commands(ARM, q0, q1, speed_level=4, acceleration="L")
    assert plan.commands[0] == "SP 4,L"
    cmd = parse_command(plan.commands[1])
    inc = tuple(parse_tenths(a) for a in cmd.args)
    assert inc == plan.increment_tenths == (300, 50, -51, 100, 50)
    assert tuple(g - s for g, s in zip(plan.goal_tenths, plan.start_tenths, strict=True)) == inc
    flipped = E.plan_to_commands(
        ARM, q0, q1, speed_level=4, convention=UnitConvention(waist_sign=1)
    )
    assert flipped.increment_tenths[0] == -300


def test_plan_refuses_unsafe_moves() -> None:
    with pytest.raises(SafetyError, match="shoulder"):
        E.plan_to_commands(ARM, np.zeros(5), _deg(0, 120, -30, 0, 0))
    capped = S.SafetyLimits.from_arm(ARM, max_speed_level=3)
    plan = E.plan_to_commands(ARM, np.zeros(5), _deg(10, 10, -10, 0, 0), limits=capped)
    assert plan.speed_level <= 3
    with pytest.raises(SafetyError, match="speed level 7"):
        E.plan_to_commands(ARM, np.zeros(5), _deg(10, 10, -10, 0, 0), limits=capped, speed_level=7)
    too_fast = E.SpeedTable(speed_fractions=tuple((n + 1) / 5 for n in range(10)))
    with pytest.raises(SafetyError, match="deg/s"):
        E.plan_to_commands(
            ARM, np.zeros(5), _deg(60, 10, -10, 0, 0), speed_level=9, speed_table=too_fast
        )


@given(st.lists(st.floats(-2.5, 2.5, allow_nan=False), min_size=5, max_size=5))
@settings(max_examples=30)
def test_trapezoid_bound_agrees_with_the_trajectory_module(dq: list[float]) -> None:
    """Two implementations: execution's trapezoid bound vs trajectory.minimum_time (no jerk)."""
    from vservo.trajectory import JointLimits, minimum_time

    limits = JointLimits(qd_max=ARM.qd_max, qdd_max=ARM.qdd_max)
    ours = E.minimum_time_trapezoid(dq, ARM.qd_max, ARM.qdd_max)
    theirs = minimum_time(np.zeros(5), np.asarray(dq), limits).duration_s
    assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-12)
    # At level 9 with H the unit's synchronised move is never faster than the bound.
    move = E.predicted_move(ARM, dq, speed_level=9)
    assert move.duration_s >= ours - 1e-12


def test_ruckig_plan_duration_maps_to_level_9() -> None:
    from vservo.trajectory import JointLimits, plan_time_optimal

    q0, q1 = _deg(0, 10, -20, 0, 0), _deg(50, 40, -70, 20, 60)
    traj = plan_time_optimal(q0, q1, JointLimits.from_robot(ARM))
    plan = E.plan_to_commands(ARM, q0, q1, plan_duration_s=traj.duration_s)
    assert plan.speed_level == 9
    assert plan.plan_duration_s == pytest.approx(traj.duration_s)
