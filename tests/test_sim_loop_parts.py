"""The loop's parts: stop rules, command realisation, one-pass kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vservo.control.base import JointVelocityCommand
from vservo.errors import InputError
from vservo.geometry import invert, se3_exp
from vservo.robots import load_robot
from vservo.scenario import load_scenario
from vservo.sim import Status, build_world
from vservo.sim.executor import Executor
from vservo.sim.stop import STATUS_CODES, BatchStopMonitor, StopMonitor, StopRules, StopRun
from vservo.sim.world import refine_T_cam_obj, refine_T_cam_obj_batch


def _run(monitor: StopMonitor, errors: list[float], dt: float = 0.1) -> tuple[Status | None, int]:
    for k, e in enumerate(errors):
        s = monitor.observe(round(k * dt, 12), e, k)
        if s is not None:
            return s, k
    return None, len(errors)


def test_settle_window_converges_at_the_first_crossing() -> None:
    m = StopMonitor(StopRules(tolerance_px=1.0, settle_s=0.3, max_time_s=100.0))
    # Crosses at k = 2, goes back above at k = 3, crosses again at k = 4 and stays.
    status, k = _run(m, [5.0, 2.0, 0.5, 1.5, 0.9, 0.8, 0.7, 0.6, 0.5])
    assert status is Status.CONVERGED
    assert k == 7  # 0.3 s after the second crossing at t = 0.4 s
    assert m.first_below_s == pytest.approx(0.4)
    assert m.steps_at_first_below == 4


def test_divergence_and_timeout() -> None:
    m = StopMonitor(StopRules(tolerance_px=1.0, settle_s=0.0, max_time_s=100.0, diverge_factor=3))
    assert _run(m, [2.0, 5.0, 7.0]) == (Status.DIVERGED, 2)
    assert "grew above 3 times the initial 2.0 px" in m.message
    m = StopMonitor(StopRules(tolerance_px=1.0, settle_s=1.0, max_time_s=0.25))
    assert _run(m, [2.0, 2.0, 2.0, 2.0])[0] is Status.TIMEOUT
    # Below the tolerance when time runs out: converged, the window cut short.
    m = StopMonitor(StopRules(tolerance_px=1.0, settle_s=1.0, max_time_s=0.25))
    assert _run(m, [2.0, 0.5, 0.5, 0.5]) == (Status.CONVERGED, 3)


def test_no_progress_is_off_by_default_and_bounds_the_images_when_set() -> None:
    # A limit cycle between 3 and 8 px (issue 10's IBVS on the unit's grid).
    cycle = [10.0, 8.0, 5.0, 3.0] + [8.0, 5.0, 3.0, 4.0] * 50
    off = StopMonitor(StopRules(tolerance_px=1.0, settle_s=0.0, max_time_s=1e6))
    assert _run(off, cycle) == (None, len(cycle))
    on = StopMonitor(
        StopRules(tolerance_px=1.0, settle_s=0.0, max_time_s=1e6, no_progress_images=6)
    )
    status, k = _run(on, cycle)
    # Best 3.0 px at image 3; six images later without a better one the run ends.
    assert (status, k) == (Status.NO_PROGRESS, 9)
    assert "within 6 images" in on.message
    # Improvements smaller than no_progress_min_px do not count as progress.
    slow = [10.0 - 0.01 * k for k in range(100)]
    m = StopMonitor(
        StopRules(
            tolerance_px=1.0,
            settle_s=0.0,
            max_time_s=1e6,
            no_progress_images=5,
            no_progress_min_px=0.1,
        )
    )
    assert _run(m, slow)[0] is Status.NO_PROGRESS
    # A steady decrease is progress.
    m = StopMonitor(StopRules(tolerance_px=1.0, settle_s=0.0, max_time_s=1e6, no_progress_images=2))
    assert _run(m, [10.0 * 0.9**k for k in range(60)])[0] is Status.CONVERGED


@pytest.mark.parametrize(
    "bad",
    [{"no_progress_images": 0}, {"no_progress_images": 2.5}, {"no_progress_min_px": -1.0}],
)
def test_bad_stop_rules_are_input_errors(bad: dict[str, float]) -> None:
    with pytest.raises(InputError):
        StopRules(tolerance_px=1.0, settle_s=0.0, max_time_s=1.0, **bad)  # type: ignore[arg-type]


def test_fk_jacobian_is_fk_and_the_flange_jacobian_and_batches_row_by_row(
    rng: np.random.Generator,
) -> None:
    for name in ("rv-m1", "puma560"):
        arm = load_robot(name)
        for _ in range(5):
            q = rng.uniform(arm.q_min, arm.q_max)
            T, J = arm.fk_jacobian(q)
            np.testing.assert_allclose(T, arm.fk(q), rtol=0, atol=1e-15)
            np.testing.assert_allclose(J, arm.jacobian(q, frame="flange"), rtol=0, atol=1e-14)
        # Batched (a campaign's lockstep size): each row as alone, bit for bit.
        Q = rng.uniform(arm.q_min, arm.q_max, size=(256, arm.dof))
        Tb, Jb = arm.fk_jacobian_batch(Q)
        assert Tb.shape == (256, 4, 4) and Jb.shape == (256, 6, arm.dof)
        for b in range(256):
            T1, J1 = arm.fk_jacobian_batch(Q[b : b + 1])
            assert np.array_equal(Tb[b], T1[0]) and np.array_equal(Jb[b], J1[0]), b
        # And inside a batch of another size.
        T7, J7 = arm.fk_jacobian_batch(Q[100:107])
        assert np.array_equal(T7, Tb[100:107]) and np.array_equal(J7, Jb[100:107])


def test_executor_saturates_checks_limits_and_integrates() -> None:
    world = build_world(load_scenario("thesis-pose1"))
    ex = Executor(world)
    arm = ex.arm
    assert arm is not None and world.q_start is not None
    q = world.q_start.copy()
    qd = np.zeros(arm.dof)
    qd[1] = 10.0 * arm.qd_max[1]
    qd[2] = -5.0 * arm.qd_max[2]
    mo = ex.realise(JointVelocityCommand(qd=qd), 0.0, 0.04, world.T_base_cam_start, q)
    # Scaled together: joint 2 at its limit speed, joint 3 at half of that ratio.
    assert mo.qd is not None and mo.q is not None
    assert mo.qd[1] == pytest.approx(arm.qd_max[1])
    assert mo.qd[2] == pytest.approx(-0.5 * arm.qd_max[2])
    np.testing.assert_allclose(mo.q, q + 0.04 * mo.qd, atol=0)
    np.testing.assert_allclose(mo.T_base_cam, arm.fk(mo.q) @ world.T_flange_cam, atol=1e-15)
    # The realised twist is the true camera's: compare with a finite difference of the pose.
    h = 1e-7
    T1 = arm.fk(q + h * mo.qd) @ world.T_flange_cam
    dT = np.linalg.inv(world.T_base_cam_start) @ T1
    np.testing.assert_allclose(mo.twist_cam[:3], dT[:3, 3] / h, atol=1e-5)
    # A step across a joint limit ends the run before it is taken.
    q_edge = q.copy()
    q_edge[0] = arm.q_max[0] - 1e-4
    with pytest.raises(StopRun) as stop:
        ex.realise(
            JointVelocityCommand(qd=np.eye(arm.dof)[0]), 1.0, 0.04, world.T_base_cam_start, q_edge
        )
    assert stop.value.status is Status.JOINT_LIMIT
    assert "joint 1" in stop.value.message and "upper limit" in stop.value.message
    assert math.isclose(float(q_edge[0]), arm.q_max[0] - 1e-4)


def test_batch_stop_monitor_is_the_monitors_of_each_run() -> None:
    rng = np.random.default_rng(3)
    rules = [
        StopRules(tolerance_px=1.0, settle_s=0.2, max_time_s=5.0),
        StopRules(tolerance_px=0.5, settle_s=0.0, max_time_s=5.0, diverge_factor=2.0),
        StopRules(tolerance_px=1.0, settle_s=0.0, max_time_s=5.0, no_progress_images=4),
    ]
    errors = np.abs(rng.normal(2.0, 1.5, size=(60, 3)))
    batch = BatchStopMonitor(rules)
    alone = [StopMonitor(r) for r in rules]
    ended: dict[int, tuple[Status, int, str]] = {}
    for k in range(60):
        t = round(0.1 * k, 12)
        codes = batch.observe(t, errors[k], k)
        for b in range(3):
            if b in ended:
                continue
            s = alone[b].observe(t, float(errors[k, b]), k)
            assert STATUS_CODES[int(codes[b])] is s
            if s is not None:
                assert batch.message(b, int(codes[b]), t, float(errors[k, b])) == alone[b].message
                ended[b] = (s, k, alone[b].message)
    assert len(ended) == 3


def test_pose_refinement_batch_finds_the_pose_row_by_row(rng: np.random.Generator) -> None:
    world = build_world(load_scenario("thesis-pose1"))
    P = world.belief.points_obj_m
    cam = world.belief.camera
    T_true = invert(world.T_base_cam_goal) @ world.T_base_object
    B = 5
    T_true_b = np.array([T_true @ se3_exp(rng.normal(0, 0.01, 6)) for _ in range(B)])
    Pc = P @ T_true_b[:, :3, :3].transpose(0, 2, 1) + T_true_b[:, None, :3, 3]
    uv = np.stack(
        [cam.fx * Pc[..., 0] / Pc[..., 2] + cam.cx, cam.fy * Pc[..., 1] / Pc[..., 2] + cam.cy],
        axis=-1,
    )
    T0 = np.array([T @ se3_exp(rng.normal(0, 0.003, 6)) for T in T_true_b])
    xy = (uv - [cam.cx, cam.cy]) / [cam.fx, cam.fy]
    T, ok = refine_T_cam_obj_batch(xy, np.array([P] * B), T0)
    assert ok.all()
    np.testing.assert_allclose(T, T_true_b, atol=1e-9)  # noise-free: the true poses
    for b in range(B):
        T1 = refine_T_cam_obj(world.belief, uv[b], T0[b])
        assert T1 is not None
        np.testing.assert_array_equal(T1, T[b])  # a row as alone, bit for bit
