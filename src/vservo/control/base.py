"""The small interface every controller implements, its commands, options and the registry.

A controller is a stateful object (gains, memory) with two methods::

    reset(context: ControlContext) -> None      # once per run, before the first update
    update(obs: Observation) -> Command | None  # once per control period

and the simulator (:mod:`vservo.sim`) realises the command it returns, on a free camera or an
arm. Commands are frozen dataclasses:

* :class:`TaskCommand` ``(error e (m,), interaction L_e (m, 6), gain)``: a task function with
  ``de/dt = L_e v_c`` where ``v_c = (v, omega)`` is the camera twist in the camera frame. The
  executor realises ``v_c = -gain L_e^+ e`` on a free camera, and
  ``qd = -gain J^+ e`` with ``J = L_e cV_f fJ(q)`` (m, n) on an arm (damped least squares
  with ``damping``), so a law is written once for both;
* :class:`TwistCommand`: a camera twist (6,) in the camera frame;
* :class:`JointVelocityCommand`: joint velocities (n,) rad/s (arms only);
* :class:`TrajectoryCommand`: follow a joint trajectory from now on (arms only): an object
  with ``sample(t_s)`` returning ``.q`` / ``.qd`` (such as
  :class:`vservo.trajectory.JointTrajectory`), or a callable ``t_s -> (q, qd)``; ``t_s``
  counts from the moment the trajectory starts.

Every command has ``delay_s``: the robot stands still that long before the command takes
effect (planning or vision latency), and the time counts in the convergence time.
Returning ``None`` from ``update`` means "carry on": keep following the active trajectory, or
stand still when there is none.

The in-tree laws are listed in :data:`BUILTIN_CONTROLLERS` (name -> module; each module
describes its law in a ``CONTROLLER`` value and is imported when that law is first asked
for); plug-ins from outside add theirs with :func:`register_controller`.
:func:`make_controller` builds one from :class:`ServoOptions`: the options the laws share,
and each law's own (one frozen dataclass per law, unknown keys refused).

This module holds the whole contract between a law and what runs it (options, observations,
commands, the interface, the registry) in one place: a law imports only from here, and the
options check needs the registry (a ``[controller.NAME]`` table is checked against NAME's
dataclass), so the pieces would import each other if split.
"""

from __future__ import annotations

import importlib
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vservo.camera import Camera
from vservo.errors import InputError
from vservo.robots import Robot, SerialArm

Array = NDArray[np.float64]


# --------------------------------------------------------------------------- options
@dataclass(frozen=True)
class ServoOptions:
    """Options for the controllers (scenario ``[controller]`` table and command line).

    The fields up to ``vision_latency_s`` are shared by the laws (each law reads those it
    uses); a law's own options are one frozen dataclass per law (``ControllerInfo.options``,
    for example :class:`vservo.control.fast.FastOptions`), given here in :attr:`laws` (the
    scenario's ``[controller.NAME]`` tables) or :attr:`extra` and checked against that
    dataclass when the controller is built (:func:`law_options`): an unknown key is an error.

    Attributes
    ----------
    gain:
        lambda (1/s) of ``de/dt = -lambda e``.
    interaction:
        IBVS: interaction matrix at the ``"current"`` features, the ``"desired"`` ones, or the
        ``"mean"`` of the two (Malis 2004: ``(L + L*) / 2``).
    depth:
        IBVS with the current matrix: depth of each point from the simulation (``"true"``), the
        desired depth for all steps (``"desired"``), or from the PnP pose estimate
        (``"estimated"``).
    rotation:
        PBVS: rotation error as ``"thetau"`` or ``"rpy"`` (the thesis's choice).
    adaptive_gain:
        ``(lambda0, lambda_inf, slope0)``: ViSP's ``lambda(x) = a exp(-b x) + c`` of
        ``x = ||e||_inf`` with ``lambda(0) = lambda0``, ``lambda(inf) = lambda_inf`` and
        ``lambda'(0) = -slope0`` (so ``a = lambda0 - lambda_inf``, ``b = slope0 / a``,
        ``c = lambda_inf``); None: the constant ``gain``.
    damping:
        mu of the damped least squares ``J^T (J J^T + mu^2 I)^-1`` (0: plain pseudo-inverse).
    vision_latency_s:
        Time (s) from taking an image to acting on it, charged by look-then-move controllers;
        None: their stated default (:data:`vservo.control.nmt.DEFAULT_VISION_LATENCY_S`).
    laws:
        ``{law name: {option: value}}``: each law's own options (``[controller.fast]``); a
        law reads only its own table, so one ``ServoOptions`` serves several laws.
    extra:
        Own options of the one law being built (``make_controller("hvs", {"hvs_point": 0})``);
        merged under ``laws[name]``.
    """

    gain: float = 0.5
    interaction: str = "current"
    depth: str = "true"
    rotation: str = "thetau"
    adaptive_gain: tuple[float, float, float] | None = None
    damping: float = 0.0
    vision_latency_s: float | None = None
    laws: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise InputError(f"gain must be > 0 (1/s), got {self.gain!r}")
        _choice("interaction", self.interaction, ("current", "desired", "mean"))
        _choice("depth", self.depth, ("true", "desired", "estimated"))
        _choice("rotation", self.rotation, ("thetau", "rpy"))
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise InputError(f"damping must be >= 0, got {self.damping!r}")
        if self.vision_latency_s is not None and not (
            math.isfinite(self.vision_latency_s) and self.vision_latency_s >= 0
        ):
            raise InputError(f"vision_latency_s must be >= 0, got {self.vision_latency_s!r}")
        if self.adaptive_gain is not None:
            g = tuple(float(x) for x in self.adaptive_gain)
            if len(g) != 3 or not all(math.isfinite(x) for x in g):
                raise InputError(
                    f"adaptive_gain must be 3 numbers [lambda0, lambda_inf, slope0], got {g!r}"
                )
            if g[0] <= 0 or g[1] <= 0 or g[2] < 0:
                raise InputError(
                    f"adaptive_gain = {list(g)}: lambda0, lambda_inf must be > 0, slope0 >= 0"
                )
            object.__setattr__(self, "adaptive_gain", g)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], *, source: str | None = None) -> ServoOptions:
        """Options from a mapping such as a scenario's ``[controller]`` table.

        Shared keys become fields; a table value (``[controller.fast]``) is that law's own
        options, checked now against its dataclass (errors name ``source``, the table, the key
        and the value); other keys go to :attr:`extra` (checked when a law is built).
        ``None`` values are ignored.
        """
        kwargs: dict[str, Any] = {}
        laws: dict[str, Mapping[str, Any]] = {}
        extra: dict[str, Any] = {}
        for k, v in values.items():
            if v is None:
                continue
            if k in SHARED_OPTIONS:
                kwargs[k] = tuple(v) if k == "adaptive_gain" else v
            elif isinstance(v, Mapping):
                info = controller_info(k, where=_where(source, "[controller]"))
                law_options(info.options_class, v, where=_where(source, f"[controller.{k}]"))
                laws[k] = dict(v)
            else:
                extra[k] = v
        return cls(**kwargs, laws=laws, extra=extra)

    @classmethod
    def from_scenario(cls, scenario: Any) -> ServoOptions:
        """Options from a :class:`vservo.scenario.Scenario`'s ``[controller]`` tables (errors
        name its file)."""
        return cls.from_mapping(scenario.controller, source=scenario.source)

    def updated(self, values: Mapping[str, Any]) -> ServoOptions:
        """A copy with the non-None entries of ``values`` replacing these (command line)."""
        merged: dict[str, Any] = dict(self.extra)
        merged.update({k: getattr(self, k) for k in SHARED_OPTIONS})
        merged.update({k: v for k, v in values.items() if v is not None})
        return replace(ServoOptions.from_mapping(merged), laws=self.laws)

    def for_law(self, name: str) -> dict[str, Any]:
        """The own options given to law ``name``: :attr:`extra` under ``laws[name]``."""
        return {**self.extra, **self.laws.get(name, {})}

    def as_dict(self) -> dict[str, Any]:
        """Plain dictionary (for JSON)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["adaptive_gain"] = None if self.adaptive_gain is None else list(self.adaptive_gain)
        out["laws"] = {k: dict(v) for k, v in self.laws.items()}
        out["extra"] = dict(self.extra)
        return out


#: The options every law may read (the fields of :class:`ServoOptions` that are not tables).
SHARED_OPTIONS: tuple[str, ...] = (
    "gain",
    "interaction",
    "depth",
    "rotation",
    "adaptive_gain",
    "damping",
    "vision_latency_s",
)


@dataclass(frozen=True)
class NoOptions:
    """The own options of a law that has none (it reads only the shared ones)."""


def _where(source: str | None, table: str) -> str:
    return f"{source}: {table}" if source else table


def _check_type(value: Any, hint: Any) -> str | None:
    """None if ``value`` fits the annotation ``hint`` (float, int, str, bool, unions of
    them), else what was expected."""
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for t in options:
        if t is float and isinstance(value, int | float) and not isinstance(value, bool):
            if math.isfinite(value):
                return None
        elif t is int and isinstance(value, int) and not isinstance(value, bool):
            return None
        elif t in (str, bool) and isinstance(value, t):
            return None
        elif t not in (float, int, str, bool):
            return None  # not checked here: the dataclass checks it
    names = {float: "a finite number", int: "an integer", str: "a string", bool: "true or false"}
    return "expected " + " or ".join(names.get(t, str(t)) for t in options)


_TYPE_HINTS: dict[type[Any], dict[str, Any]] = {}


def _type_hints(cls: type[Any]) -> dict[str, Any]:
    """``typing.get_type_hints(cls)``, once per options class (every controller asks)."""
    hints = _TYPE_HINTS.get(cls)
    if hints is None:
        hints = _TYPE_HINTS[cls] = typing.get_type_hints(cls)
    return hints


def law_options(
    cls: type[Any], values: Mapping[str, Any], *, where: str, shared: bool = False
) -> Any:
    """An instance of the law's options dataclass ``cls`` from ``values``.

    Raises :class:`InputError` naming ``where`` (e.g. ``"FILE: [controller.fast]"``), the key
    and the value for an unknown key (with the known ones listed, and the shared ones when
    ``shared``: they were accepted beside), a value of the wrong type, or one the dataclass
    refuses.
    """
    hints = _type_hints(cls)
    own = [f.name for f in fields(cls)]
    for key, value in values.items():
        if key not in hints:
            known = ", ".join(sorted([*own, *(SHARED_OPTIONS if shared else ())])) or "(none)"
            raise InputError(f"{where} {key} = {value!r}: unknown option; known: {known}")
        problem = _check_type(value, hints[key])
        if problem:
            raise InputError(f"{where} {key} = {value!r}: {problem}")
    try:
        return cls(**values)
    except InputError as exc:
        raise InputError(f"{where} {exc}") from None


def _choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise InputError(f"{name} = {value!r}: must be one of {', '.join(map(repr, choices))}")


def adaptive_gain(x: Any, lambda0: float, lambda_inf: float, slope0: float) -> Any:
    """ViSP's adaptive gain ``lambda(x) = a exp(-b x) + c`` (vpAdaptiveGain).

    ``a = lambda0 - lambda_inf``, ``b = slope0 / a``, ``c = lambda_inf``; so ``lambda(0) =
    lambda0``, ``lambda(inf) = lambda_inf`` and the slope at 0 is ``-slope0``. ``x`` is the
    infinity norm of the task error (a number or an array of them). With ``lambda0 ==
    lambda_inf`` the gain is constant.
    """
    a = lambda0 - lambda_inf
    if a == 0.0:
        return lambda_inf + 0.0 * np.asarray(x) if np.ndim(x) else lambda_inf
    b = slope0 / a
    return a * np.exp(-b * np.asarray(x)) + lambda_inf


def gain_for(options: ServoOptions, e: Array) -> float:
    """The gain to use for task error ``e``: adaptive if configured, else ``options.gain``."""
    return float(gain_for_batch(options, np.array([options.gain]), e[None])[0])


def gain_for_batch(options: ServoOptions, gains: Array, e: Array) -> Array:
    """The gains (B,) for the task errors ``e`` (B, m) of B runs sharing ``options`` but for
    their constant gains ``gains`` (B,): adaptive if configured (the same for all), else
    ``gains``."""
    if options.adaptive_gain is None:
        return gains
    x = np.abs(e).max(axis=1) if e.shape[1] else np.zeros(e.shape[0])
    return np.asarray(adaptive_gain(x, *options.adaptive_gain), dtype=float)


class RowBatch:
    """Mixin of the batched laws (``Law.batch_law``): the state of B runs in arrays with a
    leading run axis; :meth:`take` keeps a subset of the runs (the loop drops finished ones).
    """

    def take(self, rows: Any) -> Any:
        """A copy holding the runs ``rows`` (indices or a mask) only."""
        out = object.__new__(type(self))
        for k, v in self.__dict__.items():
            setattr(out, k, v[rows] if isinstance(v, np.ndarray) else v)
        return out


# --------------------------------------------------------------------------- observations
class CameraOnRobot:
    """``is_arm`` and ``T_base_cam(q)`` of a model with a ``robot`` and a camera on its
    flange at ``T_flange_cam`` (4, 4): the belief here, the true world in
    :mod:`vservo.sim.world`."""

    robot: Robot
    T_flange_cam: Array

    @property
    def is_arm(self) -> bool:
        return isinstance(self.robot, SerialArm)

    def T_base_cam(self, q: Array) -> Array:
        """Camera pose (4, 4) at joint angles ``q`` (rad): ``fk(q) @ T_flange_cam``."""
        assert isinstance(self.robot, SerialArm)
        return self.robot.fk(q) @ self.T_flange_cam


@dataclass(frozen=True)
class Belief(CameraOnRobot):
    """The model controllers use. Immutable.

    Attributes
    ----------
    robot:
        The arm (or free camera) model.
    camera:
        Believed intrinsics and distortion.
    T_flange_cam:
        (4, 4) believed hand-eye transform (identity for the free camera).
    points_obj_m:
        (N, 3) the target's points in the object frame (m).
    colors:
        N colour names of the points (for messages).
    """

    robot: Robot
    camera: Camera
    T_flange_cam: Array
    points_obj_m: Array
    colors: tuple[str, ...]


@dataclass(frozen=True)
class Goal:
    """What a controller knows of the goal, all from the desired image and the belief.

    Attributes
    ----------
    uv_px:
        (N, 2) desired pixels: what the (true) camera sees at the goal configuration.
    xy:
        (N, 2) their normalised coordinates with the believed camera.
    Z_m:
        (N,) believed depth of each point at the goal (m): from :attr:`T_camd_obj` plus the
        scenario's ``object_depth_error_m``.
    T_camd_obj:
        (4, 4) pose of the object in the desired camera frame, estimated from the desired
        image with the believed camera model (PnP).
    """

    uv_px: Array
    xy: Array
    Z_m: Array
    T_camd_obj: Array


@dataclass(frozen=True)
class ControlContext:
    """Everything a controller is told once per run.

    Attributes
    ----------
    belief:
        The believed model (:class:`Belief`): robot, camera, hand-eye,
        target points; controllers never see the true world.
    goal:
        The desired features and pose.
    dt_s:
        Control period (s).
    q_start:
        (n,) initial joint angles (rad), None for a free camera.
    joint_resolution_rad:
        None: the executor follows commands continuously (the simulator's default). A
        number: it is a rest-to-rest unit (the RV-M1's drive unit) that moves in counts of
        this size (rad); every image is taken at rest and every command becomes one move
        (:mod:`vservo.sim.unit`).
    """

    belief: Belief
    goal: Goal
    dt_s: float
    q_start: Array | None = None
    joint_resolution_rad: float | None = None


@dataclass(frozen=True)
class Observation:
    """One measurement as a controller sees it (at time ``t_s``).

    Attributes
    ----------
    t_s:
        Time since the start of the run (s).
    uv_px:
        (N, 2) measured pixels (u, v) (noise included).
    xy:
        (N, 2) normalised coordinates of ``uv_px`` with the believed camera (undistorted).
    Z_m:
        (N,) depth of each point (m) as the simulation knows it (true depth plus depth noise);
        what ``depth = "true"`` uses.
    q:
        (n,) joint angles (rad) read from the encoders, None for a free camera.
    pose_fn:
        Callable returning ``T_cam_obj`` (4, 4) estimated from ``uv_px`` with the believed
        model; called lazily through :attr:`T_cam_obj` (pose estimation costs time).
    """

    t_s: float
    uv_px: Array
    xy: Array
    Z_m: Array
    q: Array | None
    pose_fn: Callable[[], Array] = field(repr=False, compare=False)

    @cached_property
    def T_cam_obj(self) -> Array:
        """(4, 4) estimated pose of the object in the current camera frame (cached)."""
        return self.pose_fn()


# --------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class TaskCommand:
    """Regulate the task error ``e`` (m,) with ``de/dt = L_e v_c``, ``L_e`` (m, 6).

    The executor applies ``v_c = -gain L_e^+ e`` (free camera) or ``qd = -gain J^+ e`` with
    ``J = L_e cV_f fJ`` (arm). ``feedforward`` (6,) is an optional camera twist the law adds
    outside the inversion (unused by the laws here, kept for plug-ins).
    """

    error: Array
    interaction: Array
    gain: float
    delay_s: float = 0.0
    feedforward: Array | None = None


@dataclass(frozen=True)
class TwistCommand:
    """Move the camera with twist ``(v, omega)`` (6,) in m/s, rad/s, camera frame."""

    twist_cam: Array
    delay_s: float = 0.0


@dataclass(frozen=True)
class JointVelocityCommand:
    """Move the arm's joints at ``qd`` (n,) rad/s (saturated by the arm's limits)."""

    qd: Array
    delay_s: float = 0.0


@runtime_checkable
class Sampler(Protocol):
    """Anything with ``sample(t_s)`` returning an object with ``.q`` and ``.qd`` arrays."""

    def sample(self, t_s: Any) -> Any: ...


@dataclass(frozen=True)
class TrajectoryCommand:
    """Follow a joint trajectory from now (arms only).

    Attributes
    ----------
    trajectory:
        A :class:`Sampler` (e.g. :class:`vservo.trajectory.JointTrajectory`; ``.q`` may be
        (n,) or (1, n)) or a callable ``t_s -> (q, qd)``; ``t_s`` is the time since the
        trajectory started (after ``delay_s``).
    duration_s:
        How long it lasts (s); None: read ``trajectory.duration_s``. After it the arm stays at
        the trajectory's end and the controller is asked again.
    delay_s:
        Planning / vision latency (s) before the motion starts; the arm stands still.
    """

    trajectory: Sampler | Callable[[float], tuple[Array, Array]]
    duration_s: float | None = None
    delay_s: float = 0.0

    def resolved_duration_s(self) -> float:
        d = self.duration_s
        if d is None:
            d = getattr(self.trajectory, "duration_s", None)
        if d is None or not math.isfinite(float(d)) or float(d) < 0:
            raise InputError("TrajectoryCommand: give duration_s (s) or a trajectory with one")
        return float(d)

    def at(self, t_s: float) -> tuple[Array, Array]:
        """``(q (n,), qd (n,))`` at ``t_s`` seconds into the trajectory."""
        tr = self.trajectory
        if isinstance(tr, Sampler):
            s = tr.sample(np.array([t_s]))
            return np.asarray(s.q, dtype=float).reshape(-1), np.asarray(s.qd, dtype=float).reshape(
                -1
            )
        q, qd = tr(t_s)
        return np.asarray(q, dtype=float).reshape(-1), np.asarray(qd, dtype=float).reshape(-1)


Command = TaskCommand | TwistCommand | JointVelocityCommand | TrajectoryCommand


# --------------------------------------------------------------------------- planned moves
@dataclass(frozen=True)
class PlannedMove:
    """The motion a look-then-move controller planned from its image (``nmt``): what it adds
    to a run's result (:attr:`vservo.sim.result.RunResult.planned_move`) for summaries and
    figures.

    Attributes
    ----------
    duration_s:
        Duration of the planned motion (s): the time-optimal joint trajectory (arm) or the
        screw (free camera).
    bound_s:
        The analytic minimum time of that motion (s).
    q_goal_rad:
        (n,) the planned goal joint angles (rad); None for the free camera.
    limiting_joint:
        Index (0-based) of the joint that sets the minimum time; None for the free camera.
    dropped_rotation_rad:
        Rotation given up by the 5-DOF projection of the goal (rad).
    """

    duration_s: float
    bound_s: float
    q_goal_rad: Array | None = None
    limiting_joint: int | None = None
    dropped_rotation_rad: float = 0.0

    def as_extra(self) -> dict[str, Any]:
        """The fields it adds to the run's JSON (``trajectory_duration_s``, ...;
        docs/servoing.md); the arm-only ones only for an arm."""
        out: dict[str, Any] = {
            "trajectory_duration_s": self.duration_s,
            "minimum_time_bound_s": self.bound_s,
        }
        if self.q_goal_rad is not None:
            out.update(
                limiting_joint=self.limiting_joint,
                q_final_rad=np.asarray(self.q_goal_rad).tolist(),
                dropped_rotation_deg=math.degrees(self.dropped_rotation_rad),
            )
        return out


# --------------------------------------------------------------------------- interface
@runtime_checkable
class Controller(Protocol):
    """What the simulator (and the robot driver) needs from a controller."""

    name: str

    def reset(self, context: ControlContext) -> None:
        """Start a run: remember the goal and the belief, clear any memory."""

    def update(self, obs: Observation) -> Command | None:
        """The command for this control period; None: carry on (see the module docstring)."""

    def extra(self) -> Mapping[str, Any]:
        """Fields to add to the run's result (JSON), e.g. a planned trajectory's duration."""

    def planned_move(self) -> PlannedMove | None:
        """The motion a look-then-move planned (None for the other laws)."""


class BaseController:
    """Convenience base: stores options and context; subclasses write :meth:`update`.

    A law with options of its own names their frozen dataclass in :attr:`Options`; the
    instance built from ``options.for_law(name)`` is :attr:`own` (an unknown key is an
    :class:`InputError` listing the known ones).
    """

    name = "base"
    #: The frozen dataclass of the law's own options.
    Options: ClassVar[type[Any]] = NoOptions

    def __init__(self, options: ServoOptions) -> None:
        self.options = options
        self.own: Any = law_options(
            type(self).Options,
            options.for_law(self.name),
            where=f"controller {self.name!r}:",
            shared=True,
        )
        self._context: ControlContext | None = None

    @property
    def context(self) -> ControlContext:
        if self._context is None:
            raise RuntimeError(f"controller {self.name}: reset() was not called")
        return self._context

    def reset(self, context: ControlContext) -> None:
        self._context = context

    def update(self, obs: Observation) -> Command | None:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def finished(self) -> bool:
        """True when an open-loop controller has issued all it will: once the robot stands
        still, the simulator ends the run (``stopped`` if above the tolerance)."""
        return False

    def extra(self) -> Mapping[str, Any]:
        return {}

    def planned_move(self) -> PlannedMove | None:
        return None


# --------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class ControllerInfo:
    """A controller the registry can build.

    Attributes
    ----------
    name:
        Name on the command line (``--controller NAME``).
    factory:
        ``factory(options: ServoOptions) -> Controller``.
    description:
        One line for ``--help`` and tables.
    thesis_time_s:
        The thesis's convergence time for it (Table 5.1), None if it has none.
    options:
        The frozen dataclass of the law's own options, whose fields (with their defaults)
        are the keys of ``[controller.NAME]``; None: the factory's ``Options`` (see
        :class:`BaseController`), else :class:`NoOptions`.
    """

    name: str
    factory: Callable[[ServoOptions], Controller]
    description: str = ""
    thesis_time_s: float | None = None
    options: type[Any] | None = None

    def __post_init__(self) -> None:
        if self.options is None:
            object.__setattr__(self, "options", getattr(self.factory, "Options", NoOptions))

    @property
    def options_class(self) -> type[Any]:
        """The law's options dataclass (never None)."""
        return self.options or NoOptions


#: The in-tree laws: name -> the module whose ``CONTROLLER`` (a :class:`ControllerInfo`)
#: describes it. A module is imported when its law is first asked for; an import that fails
#: is an error. Order: as listed by ``available_controllers`` and ``vservo compare``.
BUILTIN_CONTROLLERS: dict[str, str] = {
    "ibvs": "vservo.control.ibvs",
    "pbvs": "vservo.control.pbvs",
    "hvs": "vservo.control.hvs",
    "nmt": "vservo.control.nmt",
    "fast": "vservo.control.fast",
    "partitioned": "vservo.control.partitioned",
    "polar": "vservo.control.polar",
    "switching": "vservo.control.switching",
    "planned": "vservo.control.planned",
    "broyden": "vservo.control.broyden",
}

#: Controllers registered at run time by plug-ins (:func:`register_controller`); a name
#: registered here takes the place of an in-tree law of the same name.
_PLUGINS: dict[str, ControllerInfo] = {}


def register_controller(
    name: str,
    factory: Callable[[ServoOptions], Controller],
    *,
    description: str = "",
    thesis_time_s: float | None = None,
    options: type[Any] | None = None,
) -> None:
    """Register (or replace) a plug-in controller under ``name`` (see :class:`ControllerInfo`)."""
    _PLUGINS[name] = ControllerInfo(name, factory, description, thesis_time_s, options)


def _builtin(name: str) -> ControllerInfo:
    info = importlib.import_module(BUILTIN_CONTROLLERS[name]).CONTROLLER
    assert isinstance(info, ControllerInfo) and info.name == name, BUILTIN_CONTROLLERS[name]
    return info


def controller_info(name: str, *, where: str | None = None) -> ControllerInfo:
    """The :class:`ControllerInfo` of ``name``; :class:`InputError` (naming ``where``) if no
    controller has that name."""
    if name in _PLUGINS:
        return _PLUGINS[name]
    if name in BUILTIN_CONTROLLERS:
        return _builtin(name)
    known = [*BUILTIN_CONTROLLERS, *(k for k in _PLUGINS if k not in BUILTIN_CONTROLLERS)]
    prefix = f"{where} " if where else ""
    raise InputError(f"{prefix}unknown controller {name!r}; available: {', '.join(known)}")


def available_controllers() -> dict[str, ControllerInfo]:
    """Every controller by name: the in-tree laws in their order, then the plug-ins."""
    names = [*BUILTIN_CONTROLLERS, *(k for k in _PLUGINS if k not in BUILTIN_CONTROLLERS)]
    return {name: controller_info(name) for name in names}


def make_controller(
    name: str, options: ServoOptions | Mapping[str, Any] | None = None
) -> Controller:
    """Build the controller ``name``.

    ``options``: a :class:`ServoOptions`, or a mapping of shared and own options (``{"gain":
    1.0, "hvs_point": 0}``). :class:`InputError` for an unknown name, or an own option that
    the law's dataclass does not know (the known keys are listed) or refuses.
    """
    info = controller_info(name)
    if options is None:
        opts = ServoOptions()
    elif isinstance(options, ServoOptions):
        opts = options
    else:
        opts = ServoOptions.from_mapping(options)
    law_options(info.options_class, opts.for_law(name), where=f"controller {name!r}:", shared=True)
    return info.factory(opts)
