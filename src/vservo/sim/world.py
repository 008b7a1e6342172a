"""The simulated world (what is true) and the belief (what controllers are told).

A scenario describes the believed model; its ``[errors]`` table says how the world differs
(:class:`vservo.scenario.ModelErrors`). :func:`build_world` builds both, in one place:

=======================  ==============================================  ======================
quantity                 true (:class:`World`, makes the measurements)   believed (:class:`Belief`)
=======================  ==============================================  ======================
intrinsics fx, fy        believed * ``intrinsics_scale``                 ``[camera]``
principal point cx, cy   believed + ``principal_point_offset_px``        ``[camera]``
distortion               ``distortion_true`` (else the believed one)     ``[camera] distortion``
hand-eye T_flange_cam    believed @ ``flange_to_camera_error``           ``[camera]``
object pose, points      ``[target]``                                    never given directly
robot kinematics         the robot model                                 the same model
=======================  ==============================================  ======================

The goal is the scenario's goal configuration (``q_goal`` for arms, the goal camera pose for
the free camera): the **desired features** are what the *true* camera sees there
(:attr:`World.goal_uv_px`), as when the desired image is taken by showing the robot the goal
(teaching by showing). Pose-based controllers get ``T_camd_obj`` estimated from that image
with the *believed* camera (PnP, :func:`estimate_T_cam_obj`), and the believed depth at the
goal is the estimated one plus ``object_depth_error_m``.

For the free camera the world frame plays the role of the base and there is no hand-eye
transform (``T_flange_cam = I``, the hand-eye error is ignored).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from vservo.camera import Camera, normalize_pixels, project_points
from vservo.control.base import Belief, CameraOnRobot, Goal
from vservo.control.ibvs import point_interaction_batch
from vservo.errors import VisionError
from vservo.geometry import invert, invert_batch, se3_exp_batch
from vservo.linalg import solve_task_batch
from vservo.robots import FreeCamera, Robot, SerialArm
from vservo.scenario import ModelErrors, Scenario, Target

Array = NDArray[np.float64]


@dataclass(frozen=True)
class World(CameraOnRobot):
    """The true world of one simulated run, with the belief. Immutable.

    Attributes
    ----------
    name:
        Scenario name.
    robot:
        The robot model (the same in world and belief).
    camera:
        True intrinsics and distortion (used to make measurements).
    T_flange_cam:
        (4, 4) true hand-eye transform.
    T_base_object:
        (4, 4) true object pose in the base (world) frame.
    points_obj_m:
        (N, 3) target points, object frame (m) (the same array as ``target.points_m``).
    target:
        The target's look (colours, circle radius, plate size), for rendered vision.
    belief:
        What controllers are told.
    goal:
        Desired features and pose as controllers get them.
    goal_uv_px:
        (N, 2) desired pixels, true camera at the goal (same array as ``goal.uv_px``).
    T_base_cam_start, T_base_cam_goal:
        (4, 4) true camera poses at the start and at the goal.
    q_start, q_goal:
        (n,) joint angles (rad) for arms, None for the free camera.
    pixel_noise_px, depth_noise_m:
        Standard deviations of the measurement noise (px, m).
    seed:
        Seed of the run's random generator.
    """

    name: str
    robot: Robot
    camera: Camera
    T_flange_cam: Array
    T_base_object: Array
    points_obj_m: Array
    target: Target
    belief: Belief
    goal: Goal
    goal_uv_px: Array
    T_base_cam_start: Array
    T_base_cam_goal: Array
    q_start: Array | None
    q_goal: Array | None
    pixel_noise_px: float
    depth_noise_m: float
    seed: int

    @cached_property
    def points_base_m(self) -> Array:
        """(N, 3) the target's points in the base frame (m)."""
        T = self.T_base_object
        return self.points_obj_m @ T[:3, :3].T + T[:3, 3]

    @cached_property
    def projection_constants(self) -> tuple[Array, Array, Array, bool]:
        """``(f, c, (width - 1, height - 1), has_distortion)`` of the true camera, the first
        three (N, 2) px: repeated for each point, as :func:`vservo.sim.measure.project_batch`
        takes them."""
        c = self.camera
        n = len(self.points_obj_m)

        def per_point(pair: tuple[float, float]) -> Array:
            return np.tile(np.array(pair, dtype=float), (n, 1))

        return (
            per_point((c.fx, c.fy)),
            per_point((c.cx, c.cy)),
            per_point((c.width_px - 1.0, c.height_px - 1.0)),
            c.has_distortion,
        )

    def project(self, T_base_cam: Array) -> tuple[Array, NDArray[np.bool_], Array]:
        """Noise-free projection with the true camera: ``(uv (N, 2) px, visible (N,), Z (N,) m)``."""
        return project_points(
            self.camera, invert(T_base_cam) @ self.T_base_object, self.points_obj_m
        )


def true_camera(believed: Camera, scenario: Scenario) -> Camera:
    """The true intrinsics given the believed ones and ``scenario.errors``."""
    return true_camera_of(believed, scenario.errors)


def true_camera_of(believed: Camera, e: ModelErrors) -> Camera:
    """The true intrinsics given the believed ones and the errors ``e`` (:func:`true_camera`)."""
    dist = believed.distortion if e.distortion_true is None else e.distortion_true
    return believed.with_intrinsics(
        fx=believed.fx * e.intrinsics_scale,
        fy=believed.fy * e.intrinsics_scale,
        cx=believed.cx + float(e.principal_point_offset_px[0]),
        cy=believed.cy + float(e.principal_point_offset_px[1]),
        distortion=dist,  # type: ignore[arg-type]
    )


#: Gauss-Newton iterations and step tolerance of :func:`refine_T_cam_obj`.
REFINE_ITERATIONS = 30
REFINE_TOL = 1e-10


def refine_T_cam_obj(belief: Belief, uv_px: Array, T_init: Array) -> Array | None:
    """Refine a pose ``T_cam_obj`` (4, 4) to fit pixels (N, 2) with the believed camera.

    :func:`refine_T_cam_obj_batch` of one run; None when it does not converge (the caller
    falls back to PnP).
    """
    xy = normalize_pixels(belief.camera, uv_px)
    T, ok = refine_T_cam_obj_batch(xy[None], belief.points_obj_m[None], T_init[None])
    return T[0] if ok[0] else None


def refine_T_cam_obj_batch(
    xy_meas: Array, points_obj_m: Array, T_init: Array
) -> tuple[Array, NDArray[np.bool_]]:
    """Refine B poses ``T_cam_obj`` (B, 4, 4) to fit normalised points ``xy_meas`` (B, N, 2)
    of the object points (B, N, 3): ``(T (B, 4, 4), converged (B,))``.

    Gauss-Newton on the normalised reprojection error (virtual visual servoing, Marchand &
    Chaumette 2002): the virtual camera moves by ``v = -L^+ (x(T) - x_meas)`` (normal
    equations) until the step is below :data:`REFINE_TOL`
    (at most :data:`REFINE_ITERATIONS` steps; a run whose step is then above 1e-8, whose
    points go behind the camera or whose step is not finite has not converged). Started
    from the previous estimate, it converges in a few iterations. Each run iterates on its
    own (finished runs are masked), so a row's result depends on that row alone.
    """
    B = xy_meas.shape[0]
    T = T_init.copy()
    ok = np.zeros(B, dtype=bool)
    v_max = np.full(B, np.inf)
    idx = np.arange(B)
    for _ in range(REFINE_ITERATIONS):
        full = idx.size == B  # every run still iterating: no gathers, no scatters
        Ti = T if full else T[idx]
        P = points_obj_m if full else points_obj_m[idx]
        Pc = P @ Ti[:, :3, :3].transpose(0, 2, 1) + Ti[:, None, :3, 3]
        Z = Pc[:, :, 2]
        front = (Z > 0).all(axis=1)
        with np.errstate(all="ignore"):
            xy = Pc[:, :, :2] / Z[:, :, None]
            r = (xy - (xy_meas if full else xy_meas[idx])).reshape(len(idx), -1)
            v = -_least_squares(point_interaction_batch(xy, Z), r)
        good = front & np.isfinite(v).all(axis=1)
        if not good.all():
            idx, v, Ti = idx[good], v[good], Ti[good]
            full = False
        T_new = invert_batch(se3_exp_batch(v)) @ Ti
        v_new = np.abs(v).max(axis=1)
        if full:
            T, v_max = T_new, v_new
        else:
            T[idx] = T_new
            v_max[idx] = v_new
        done = v_new < REFINE_TOL
        if done.any():
            ok[idx[done]] = True
            idx = idx[~done]
            if not idx.size:
                break
    ok[idx] = v_max[idx] < 1e-8
    return T, ok


def _least_squares(L: Array, r: Array) -> Array:
    """``L_b^+ r_b`` (B, 6) for full-column-rank ``L`` (B, m, 6): the normal equations, or
    :func:`vservo.linalg.solve_task_batch` for a run whose normal matrix is singular (run by
    run then, so that a row's result never depends on the others)."""
    Lt = L.transpose(0, 2, 1)
    A, y = Lt @ L, Lt @ r[:, :, None]
    try:
        return np.asarray(np.linalg.solve(A, y)[:, :, 0], dtype=float)
    except np.linalg.LinAlgError:
        out = np.empty((L.shape[0], L.shape[2]))
        for b in range(L.shape[0]):
            try:
                out[b] = np.linalg.solve(A[b : b + 1], y[b : b + 1])[0, :, 0]
            except np.linalg.LinAlgError:
                out[b] = solve_task_batch(L[b : b + 1], r[b : b + 1], 0.0, 0.0)[0][0]
        return out


def estimate_T_cam_obj(belief: Belief, uv_px: Array, T_init: Array | None = None) -> Array:
    """``T_cam_obj`` (4, 4) from pixels (N, 2) with the believed camera (PnP, Appendix F).

    With ``T_init`` (the previous estimate, as in a servo loop) the pose is refined from it
    (:func:`refine_T_cam_obj`); otherwise, or if that fails,
    :func:`vservo.vision.pose.estimate_pose` (OpenCV IPPE + Levenberg-Marquardt) solves it.
    Raises :class:`~vservo.errors.VisionError` when the pose cannot be estimated.
    """
    if T_init is not None:
        T = refine_T_cam_obj(belief, uv_px, T_init)
        if T is not None:
            return T
    from vservo.vision.pose import estimate_pose

    return estimate_pose(belief.camera, uv_px, belief.points_obj_m).T_cam_obj


def build_world(scenario: Scenario) -> World:
    """The true world and the belief of ``scenario`` (see the module docstring)."""
    return build_worlds([scenario])[0]


def build_worlds(scenarios: Sequence[Scenario]) -> list[World]:
    """:func:`build_world` of every scenario, in order; each world equals the one built alone.

    The costly part of a world, the refinement of the desired view, runs once for all the
    scenarios with the same number of points (:func:`refine_T_cam_obj_batch`, row by row);
    forward kinematics at equal joints on the same robot are computed once (a campaign's
    runs share their goal).
    """
    fk_memo: dict[tuple[int, bytes], Array] = {}

    def fk(robot: Robot, q: Array) -> Array:
        key = (id(robot), np.asarray(q, dtype=float).tobytes())
        T = fk_memo.get(key)
        if T is None:
            assert isinstance(robot, SerialArm)
            T = fk_memo[key] = robot.fk(q)
        return T

    parts = [_world_part(s, fk) for s in scenarios]
    # The desired views: refined together (per number of points), PnP where that fails.
    T_camd_obj: dict[int, Array] = {}
    by_points: dict[int, list[int]] = {}
    for i, p in enumerate(parts):
        by_points.setdefault(len(p.belief.points_obj_m), []).append(i)
    for idx in by_points.values():
        T, ok = refine_T_cam_obj_batch(
            np.array([parts[i].xy_goal for i in idx]),
            np.array([parts[i].belief.points_obj_m for i in idx]),
            np.array([parts[i].T_camd_obj_init for i in idx]),
        )
        for j, i in enumerate(idx):
            T_camd_obj[i] = T[j] if ok[j] else estimate_T_cam_obj(parts[i].belief, parts[i].uv_goal)
    return [
        _finish_world(s, p, T_camd_obj[i])
        for i, (s, p) in enumerate(zip(scenarios, parts, strict=True))
    ]


class _WorldPart(NamedTuple):
    """What :func:`build_worlds` computes of a world before the desired view."""

    camera: Camera
    belief: Belief
    T_fc_true: Array
    T_start: Array
    T_goal: Array
    uv_goal: Array
    xy_goal: Array
    T_camd_obj_init: Array


def _world_part(scenario: Scenario, fk: Callable[[Robot, Array], Array]) -> _WorldPart:
    e = scenario.errors
    believed_cam = scenario.camera
    cam = true_camera(believed_cam, scenario)
    robot = scenario.robot
    if isinstance(robot, FreeCamera):
        T_fc_belief = np.eye(4)
        T_fc_true = np.eye(4)
        T_start = scenario.T_base_cam_start
        T_goal = scenario.T_base_cam_goal
    else:
        T_fc_belief = scenario.T_flange_cam
        T_fc_true = scenario.T_flange_cam @ e.T_flange_cam_error
        assert scenario.q_start is not None and scenario.q_goal is not None
        T_start = fk(robot, scenario.q_start) @ T_fc_true
        T_goal = fk(robot, scenario.q_goal) @ T_fc_true
    belief = Belief(
        robot=robot,
        camera=believed_cam,
        T_flange_cam=T_fc_belief,
        points_obj_m=scenario.target.points_m,
        colors=scenario.target.colors,
    )
    uv_goal, visible, _ = project_points(
        cam, invert(T_goal) @ scenario.T_base_object, scenario.target.points_m
    )
    if not np.all(visible):
        i = int(np.flatnonzero(~visible)[0])
        raise VisionError(
            f"scenario {scenario.name}: point {i + 1} ({scenario.target.colors[i]}) is not "
            "visible to the true camera at the goal, so there is no desired image"
        )
    # The desired view from the desired image, refined from the pose the belief predicts at
    # the goal (the reprojection minimum nearest it; PnP when that fails). No OpenCV is needed
    # when the refinement converges, so a simulation starts without importing it.
    if isinstance(robot, FreeCamera):
        T_goal_belief = T_goal
    else:
        assert scenario.q_goal is not None
        T_goal_belief = fk(robot, scenario.q_goal) @ T_fc_belief
    return _WorldPart(
        camera=cam,
        belief=belief,
        T_fc_true=T_fc_true,
        T_start=T_start,
        T_goal=T_goal,
        uv_goal=uv_goal,
        xy_goal=normalize_pixels(believed_cam, uv_goal),
        T_camd_obj_init=invert(T_goal_belief) @ scenario.T_base_object,
    )


def _finish_world(scenario: Scenario, p: _WorldPart, T_camd_obj: Array) -> World:
    e = scenario.errors
    Z_goal = (scenario.target.points_m @ T_camd_obj[:3, :3].T + T_camd_obj[:3, 3])[:, 2]
    Z_goal = Z_goal + e.object_depth_error_m
    goal = Goal(uv_px=p.uv_goal, xy=p.xy_goal, Z_m=Z_goal, T_camd_obj=T_camd_obj)
    noise = e.pixel_noise_px if e.pixel_noise_px is not None else scenario.sim.pixel_noise_px
    seed = e.seed if e.seed is not None else scenario.sim.seed
    return World(
        name=scenario.name,
        robot=scenario.robot,
        camera=p.camera,
        T_flange_cam=p.T_fc_true,
        T_base_object=scenario.T_base_object,
        points_obj_m=scenario.target.points_m,
        target=scenario.target,
        belief=p.belief,
        goal=goal,
        goal_uv_px=p.uv_goal,
        T_base_cam_start=p.T_start,
        T_base_cam_goal=p.T_goal,
        q_start=scenario.q_start,
        q_goal=scenario.q_goal,
        pixel_noise_px=float(noise),
        depth_noise_m=float(scenario.sim.depth_noise_m),
        seed=int(seed),
    )
