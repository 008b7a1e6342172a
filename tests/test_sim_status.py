"""The simulator's statuses, commands, latency, noise and world/belief split."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vservo.control import (
    BaseController,
    JointVelocityCommand,
    Observation,
    ServoOptions,
    TaskCommand,
    TrajectoryCommand,
    adaptive_gain,
    make_controller,
)
from vservo.control.base import gain_for
from vservo.scenario import load_scenario, parse_scenario
from vservo.sim import (
    RunSettings,
    Status,
    build_world,
    simulate,
    simulate_scenario,
)
from vservo.trajectory import JointLimits, plan_time_optimal

DATA = Path(__file__).parent / "data"
POSE1 = Path(__file__).parents[1] / "src" / "vservo" / "scenarios" / "thesis-pose1.toml"


def test_point_leaving_the_image_ends_features_lost() -> None:
    r = simulate_scenario(load_scenario(DATA / "features-lost.toml"), "ibvs")
    assert r.status is Status.FEATURES_LOST
    assert "point 1 (red) left the 640x480 image" in r.message
    assert f"t = {r.t_s[-1]:.3f} s" in r.message
    assert r.convergence_time_s is None


def test_joint_crossing_its_limit_ends_joint_limit() -> None:
    r = simulate_scenario(load_scenario(DATA / "joint-limit.toml"), "ibvs")
    assert r.status is Status.JOINT_LIMIT
    assert "joint 5 (wrist roll) would cross its lower limit -180.00 deg" in r.message
    assert r.q is not None and r.q_min is not None
    # Never a silent clamp: every recorded configuration is inside the limits.
    assert np.all(r.q >= r.q_min - 1e-12)
    assert r.q[-1, 4] > math.radians(-180.0)


class _Trajectory(BaseController):
    """Follows the time-optimal trajectory to the goal after a planning latency."""

    name = "test-trajectory"

    def __init__(self, delay_s: float, q_goal: np.ndarray) -> None:
        super().__init__(ServoOptions())
        self.delay_s = delay_s
        self.q_goal = q_goal
        self.sent = False
        self.duration_s = math.nan

    def update(self, obs: Observation) -> TrajectoryCommand | None:
        if self.sent:
            return None
        self.sent = True
        assert obs.q is not None
        arm = self.context.belief.robot
        traj = plan_time_optimal(obs.q, self.q_goal, JointLimits.from_robot(arm))  # type: ignore[arg-type]
        self.duration_s = traj.duration_s
        return TrajectoryCommand(traj, delay_s=self.delay_s)

    def extra(self) -> dict[str, Any]:
        return {"trajectory_duration_s": self.duration_s}


def test_trajectory_command_with_latency_converges_at_its_end() -> None:
    sc = load_scenario("thesis-pose1")
    world = build_world(sc)
    assert world.q_goal is not None
    ctrl = _Trajectory(0.1, world.q_goal)
    r = simulate(world, ctrl, RunSettings(dt_s=0.04, max_time_s=10.0, tolerance_px=1.0))
    assert r.converged, r.message
    # The error reaches zero exactly when the trajectory ends (the last step is shortened).
    assert r.convergence_time_s == pytest.approx(0.1 + ctrl.duration_s, abs=1e-9)
    assert r.final_pixel_error_px < 1e-6
    assert r.extra["trajectory_duration_s"] == ctrl.duration_s
    # Standing still during the latency.
    assert r.q is not None and np.array_equal(r.q[0], r.q[1])
    assert r.t_s[1] == pytest.approx(0.1)


class _Fixed(BaseController):
    name = "test-fixed"

    def __init__(self, command: Any) -> None:
        super().__init__(ServoOptions())
        self.command = command

    def update(self, obs: Observation) -> Any:
        return self.command


def test_joint_velocity_command_is_saturated_preserving_direction() -> None:
    world = build_world(load_scenario("thesis-pose1"))
    arm = world.robot
    qd = np.array([10.0, 0.0, 0.0, 0.0, 1.0])  # rad/s, far above the waist's limit
    r = simulate(world, _Fixed(JointVelocityCommand(qd)), RunSettings(max_time_s=0.04))
    assert r.qd is not None
    applied = r.qd[0]
    assert applied[0] == pytest.approx(arm.qd_max[0])  # type: ignore[union-attr]
    np.testing.assert_allclose(applied / applied[0], qd / qd[0])


def test_rank_deficient_task_ends_singular() -> None:
    world = build_world(load_scenario("thesis-pose1"))
    L = np.zeros((8, 6))
    L[:, 0] = 1.0
    r = simulate(world, _Fixed(TaskCommand(np.ones(8), L, 0.5)), RunSettings())
    assert r.status is Status.SINGULAR
    assert "lost rank" in r.message


def test_positive_feedback_ends_diverged() -> None:
    sc = parse_scenario(
        (DATA / "features-lost.toml")
        .read_text()
        .replace("rpy_deg = [0.0, 8.0, 170.0]", "rpy_deg = [0.0, 0.0, 10.0]"),
        source="div",
    )
    world = build_world(sc)

    class Wrong(BaseController):
        name = "wrong"

        def update(self, obs: Observation) -> TaskCommand:
            e = (obs.xy - world.goal.xy).reshape(-1)
            from vservo.camera import interaction_matrix

            return TaskCommand(e, interaction_matrix(obs.xy, obs.Z_m), -0.5)

    r = simulate(world, Wrong(ServoOptions()), RunSettings(dt_s=0.1, diverge_factor=3.0))
    assert r.status is Status.DIVERGED, r.message
    assert "grew above 3 times the initial" in r.message


def test_timeout_when_the_time_is_too_short() -> None:
    sc = load_scenario("thesis-pose1")
    world = build_world(sc)
    r = simulate(
        world, make_controller("ibvs", ServoOptions(gain=0.5)), RunSettings(max_time_s=1.0)
    )
    assert r.status is Status.TIMEOUT
    assert "not converged after 1.00 s" in r.message
    assert r.steps == 25


def test_noise_is_seeded_and_reproducible() -> None:
    text = POSE1.read_text().replace(
        "tolerance_px = 1.0", "tolerance_px = 1.0\npixel_noise_px = 0.3\nseed = 7"
    )
    sc = parse_scenario(text, source="noisy")
    a = simulate_scenario(sc, "ibvs")
    b = simulate_scenario(sc, "ibvs")
    np.testing.assert_array_equal(a.features_px, b.features_px)
    sc2 = parse_scenario(text.replace("seed = 7", "seed = 8"), source="noisy")
    c = simulate_scenario(sc2, "ibvs")
    assert not np.array_equal(a.features_px[1], c.features_px[1])
    # The noise is what the controller sees; the status uses the noise-free image.
    d = a.features_px[0] - build_world(sc).project(a.T_base_cam[0])[0]
    assert 0.05 < float(np.std(d)) < 1.0


def test_world_differs_from_belief_as_the_errors_say() -> None:
    text = POSE1.read_text() + (
        "\n[errors]\nintrinsics_scale = 1.02\nprincipal_point_offset_px = [3.0, -2.0]\n"
        "flange_to_camera_error = { xyz_m = [0.002, 0.0, 0.0], rpy_deg = [0.0, 0.5, 0.0] }\n"
    )
    sc = parse_scenario(text, source="errors")
    world = build_world(sc)
    assert world.camera.fx == pytest.approx(800.0 * 1.02)
    assert world.camera.cx == pytest.approx(319.5 + 3.0)
    assert world.belief.camera.fx == 800.0
    assert not np.allclose(world.T_flange_cam, world.belief.T_flange_cam)
    # Desired features: the true camera at the goal configuration.
    assert sc.q_goal is not None
    uv, _, _ = world.project(world.robot.fk(sc.q_goal) @ world.T_flange_cam)  # type: ignore[union-attr]
    np.testing.assert_allclose(world.goal_uv_px, uv)
    # Closed loop still converges in the image despite the wrong model.
    r = simulate_scenario(sc, "ibvs")
    assert r.converged, r.message


def test_adaptive_gain_has_the_documented_limits() -> None:
    l0, linf, s0 = 4.0, 0.4, 30.0
    assert adaptive_gain(0.0, l0, linf, s0) == pytest.approx(l0)
    assert adaptive_gain(1e6, l0, linf, s0) == pytest.approx(linf)
    h = 1e-7
    slope = (adaptive_gain(h, l0, linf, s0) - adaptive_gain(0.0, l0, linf, s0)) / h
    assert slope == pytest.approx(-s0, rel=1e-5)
    opts = ServoOptions(adaptive_gain=(l0, linf, s0))
    assert gain_for(opts, np.array([0.0, -1e6])) == pytest.approx(linf)


def test_adaptive_gain_run_converges() -> None:
    sc = load_scenario("thesis-pose1")
    r = simulate_scenario(sc, "ibvs", ServoOptions(adaptive_gain=(2.0, 0.5, 20.0)))
    assert r.converged, r.message


def test_estimated_depth_matches_true_depth_without_errors() -> None:
    sc = load_scenario("thesis-pose1")
    a = simulate_scenario(sc, "ibvs", ServoOptions(gain=0.5, depth="true"))
    b = simulate_scenario(sc, "ibvs", ServoOptions(gain=0.5, depth="estimated"))
    assert a.steps == b.steps
    np.testing.assert_allclose(a.error_px, b.error_px, atol=1e-6)


def test_unknown_controller_and_bad_options_are_input_errors() -> None:
    from vservo.errors import InputError

    with pytest.raises(InputError, match="unknown controller 'nope'"):
        make_controller("nope")
    with pytest.raises(InputError, match="interaction = 'sideways'"):
        ServoOptions(interaction="sideways")
    with pytest.raises(InputError, match="adaptive_gain"):
        ServoOptions(adaptive_gain=(1.0, -1.0, 0.0))


def test_twist_command_moves_the_free_camera_by_the_exponential_map() -> None:
    from vservo.control import TwistCommand
    from vservo.geometry import se3_exp

    sc = parse_scenario((DATA / "features-lost.toml").read_text(), source="twist")
    world = build_world(sc)
    v = np.array([0.01, -0.02, 0.05, 0.02, -0.01, 0.1])
    r = simulate(world, _Fixed(TwistCommand(v)), RunSettings(dt_s=0.1, max_time_s=0.3))
    np.testing.assert_allclose(r.T_base_cam[1], r.T_base_cam[0] @ se3_exp(v * 0.1), atol=1e-12)
    np.testing.assert_allclose(r.twist_cam[0], v)


def test_twist_command_on_the_arm_realises_the_camera_twist() -> None:
    """On the arm, qd = (cV_f fJ)^+ v: the camera twist realised is v projected on what 5 joints allow."""
    from vservo.control import TwistCommand

    world = build_world(load_scenario("thesis-pose1"))
    v = np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.05])  # along and about the optical axis
    r = simulate(world, _Fixed(TwistCommand(v)), RunSettings(dt_s=0.04, max_time_s=0.08))
    assert r.qd is not None
    # The RV-M1 can move along and about its optical axis in this pose (roll joint, arm plane).
    np.testing.assert_allclose(r.twist_cam[0], v, atol=1e-6)


def test_a_plan_out_of_reach_ends_unreachable():
    """An UnreachableError raised by a controller's plan ends the run with its own status."""
    from vservo.control.base import BaseController
    from vservo.errors import UnreachableError
    from vservo.scenario import load_scenario
    from vservo.sim import simulate_scenario
    from vservo.sim.result import Status
    from vservo.sim.run import scenario_options, settings_from_scenario, simulate
    from vservo.sim.world import build_world

    class OutOfReach(BaseController):
        name = "out-of-reach"

        def update(self, obs):
            raise UnreachableError("pose out of reach: 0.120 m missing", missing_m=0.12)

    sc = load_scenario("thesis-pose1")
    opts = scenario_options(sc)
    r = simulate(build_world(sc), OutOfReach(opts), settings_from_scenario(sc, opts))
    assert r.status is Status.UNREACHABLE
    assert "planned pose unreachable at t = 0.000 s" in r.message and "0.120 m" in r.message
    assert not r.converged
    assert simulate_scenario(sc, "nmt").status is Status.CONVERGED
