"""What a campaign runs: its parameters, the error model, and the inputs of every run.

A campaign runs ``controllers`` x ``starts`` simulations of one scenario. Run ``k`` has
``controller = controllers[k // starts]`` and ``start_index = k % starts``; every controller
meets the same start, the same drawn model errors and the same noise seed at a given
``start_index``, so their times can be compared run by run. The inputs of a start are drawn
from generators seeded by ``(seed, start_index)`` alone (:func:`draw_start`), so a run gives
the same result on any engine, with any number of workers, in any order.

Starts: the scenario's start with joint offsets uniform in ``+-spread_deg`` (arms), or its
camera pose with position offsets uniform in ``+-spread_m`` per axis and roll / pitch / yaw
offsets uniform in ``+-spread_deg`` (free camera); a draw is kept when the joints are inside
their limits and every feature is visible to the believed and to the true camera, else drawn
again (the acceptance rate is reported).

Errors (:class:`ErrorModel`): each quantity has a magnitude drawn from a distribution
(:class:`Distribution`) and a uniformly random direction: a sign for the focal scale, a unit
vector of the image plane for the principal point, of space for the hand-eye translation and
rotation axis. ``realistic`` (:func:`realistic_errors`) uses fixed magnitudes: those of
``docs/nmt.md`` (3 % focal length, 5 mm and 2 deg hand-eye, 0.5 px noise) and 2 px of
principal point (about what calibrating 12 views gives, ``docs/vision.md``). A file of
distributions is read by :func:`load_error_model` (``docs/campaign.md``).
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vservo.camera import Camera, project_points
from vservo.errors import InputError
from vservo.geometry import (
    R_to_rpy,
    invert,
    pose_from_xyz_rpy,
    thetau_to_R,
    xyz_rpy_from_pose,
)
from vservo.robots import SerialArm
from vservo.scenario import ModelErrors, Scenario
from vservo.sim.batch import MAX_LOCKSTEP
from vservo.sim.world import true_camera_of

Array = NDArray[np.float64]

#: Candidates drawn for one start before the campaign gives up (the spread is then too wide
#: for the image or the limits).
MAX_START_ATTEMPTS = 10_000
#: Starts per chunk: a chunk is one controller's runs for this many consecutive starts, one
#: lockstep batch; the default is the largest batch (the cheapest run-step: docs/campaign.md).
DEFAULT_CHUNK_STARTS = MAX_LOCKSTEP

DISTRIBUTIONS: tuple[str, ...] = ("fixed", "uniform", "normal")


# --------------------------------------------------------------------------- error model
@dataclass(frozen=True)
class Distribution:
    """The distribution of one error magnitude (in the unit of its quantity's name).

    ``fixed``: always ``value``; ``uniform``: uniform in ``[low, high]``; ``normal``:
    ``|N(mean, std)|`` (half-normal when ``mean`` is 0).
    """

    kind: str = "fixed"
    value: float = 0.0
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    std: float = 0.0

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "fixed":
            return self.value
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        return abs(float(rng.normal(self.mean, self.std)))

    def as_dict(self) -> dict[str, Any]:
        keys = {"fixed": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std")}
        return {"distribution": self.kind, **{k: getattr(self, k) for k in keys[self.kind]}}


#: The quantities of an error model, in the order they are drawn (file keys, units in names).
ERROR_QUANTITIES: tuple[str, ...] = (
    "focal_scale",
    "principal_point_px",
    "hand_eye_translation_m",
    "hand_eye_rotation_deg",
    "pixel_noise_px",
    "object_depth_error_m",
)


@dataclass(frozen=True)
class ErrorModel:
    """Distributions of the error magnitudes of a campaign (see the module docstring).

    Attributes
    ----------
    name:
        ``none``, ``realistic`` or the file it was read from.
    magnitudes:
        Quantity name (:data:`ERROR_QUANTITIES`) -> :class:`Distribution`. ``focal_scale`` is
        ``|true f / believed f - 1|``; ``pixel_noise_px`` the noise standard deviation;
        ``object_depth_error_m`` gets a random sign. Missing quantities are not drawn (zero;
        the pixel noise then is the scenario's ``[sim] pixel_noise_px``).
    """

    name: str
    magnitudes: Mapping[str, Distribution] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {k: self.magnitudes[k].as_dict() for k in ERROR_QUANTITIES if k in self.magnitudes}


def realistic_errors() -> ErrorModel:
    """The magnitudes of ``docs/nmt.md`` (and 2 px of principal point), in random directions."""
    fixed = {
        "focal_scale": 0.03,
        "principal_point_px": 2.0,
        "hand_eye_translation_m": 0.005,
        "hand_eye_rotation_deg": 2.0,
        "pixel_noise_px": 0.5,
    }
    return ErrorModel("realistic", {k: Distribution("fixed", value=v) for k, v in fixed.items()})


def _number(where: str, key: str, v: Any, *, min_: float = 0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InputError(f"{where}: {key} = {v!r}: expected a finite number")
    if v < min_:
        raise InputError(f"{where}: {key} = {v!r}: must be >= {min_:g}")
    return float(v)


def parse_error_model(data: Mapping[str, Any], *, source: str) -> ErrorModel:
    """An :class:`ErrorModel` from the tables of an errors file (``docs/campaign.md``)."""
    mags: dict[str, Distribution] = {}
    for key, table in data.items():
        where = f"--errors {source}: [{key}]"
        if key not in ERROR_QUANTITIES:
            raise InputError(
                f"--errors {source}: unknown table [{key}]; known: {', '.join(ERROR_QUANTITIES)}"
            )
        if not isinstance(table, dict):
            raise InputError(f"{where}: expected a table with distribution = ...")
        kind = table.get("distribution", "fixed")
        if kind not in DISTRIBUTIONS:
            raise InputError(
                f"{where}: distribution = {kind!r}: must be one of {', '.join(DISTRIBUTIONS)}"
            )
        allowed = {"fixed": {"value"}, "uniform": {"low", "high"}, "normal": {"mean", "std"}}[kind]
        extra = set(table) - allowed - {"distribution"}
        if extra:
            raise InputError(
                f"{where}: unknown key(s) {sorted(extra)} for a {kind} distribution; "
                f"use {', '.join(sorted(allowed))}"
            )
        missing = allowed - set(table) - ({"mean"} if kind == "normal" else set())
        if missing:
            raise InputError(f"{where}: missing key(s) {sorted(missing)}")
        vals = {k: _number(where, k, table[k]) for k in allowed if k in table}
        if kind == "uniform" and vals["high"] < vals["low"]:
            raise InputError(f"{where}: high = {vals['high']:g} is below low = {vals['low']:g}")
        mags[key] = Distribution(kind, **vals)
    return ErrorModel(source, mags)


def load_error_model(spec: str) -> ErrorModel:
    """``none``, ``realistic`` or the path of an errors TOML file (``docs/campaign.md``)."""
    if spec == "none":
        return ErrorModel("none")
    if spec == "realistic":
        return realistic_errors()
    path = Path(spec)
    if not path.is_file():
        raise InputError(f"--errors {spec!r}: not 'none', 'realistic' or an existing file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"--errors {spec}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"--errors {spec}: cannot read: {exc}") from None
    return parse_error_model(data, source=spec)


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class CampaignParams:
    """Everything that fixes a campaign's runs (what the manifest records and compares).

    Attributes
    ----------
    scenario_ref:
        The scenario as given (built-in name or path).
    scenario_text:
        The text of its TOML file (exports are written from it).
    controllers:
        Controller names, in run order.
    starts:
        Number of start draws (runs per controller).
    spread_deg:
        Joint offsets (arms) or RPY offsets (free camera) uniform within +- this (deg).
    spread_m:
        Free camera: position offsets uniform within +- this per axis (m).
    errors:
        The error model.
    seed:
        The campaign seed.
    chunk_starts:
        Starts per chunk (one chunk is one batch of one controller).
    scenario_base_dir:
        Directory of the scenario file (relative robot files resolve from it); None for a
        built-in. Not part of :meth:`identity`.
    """

    scenario_ref: str
    scenario_text: str
    controllers: tuple[str, ...]
    starts: int
    spread_deg: float
    spread_m: float
    errors: ErrorModel
    seed: int
    chunk_starts: int = DEFAULT_CHUNK_STARTS
    scenario_base_dir: str | None = None

    @property
    def n_runs(self) -> int:
        return self.starts * len(self.controllers)

    def identity(self) -> dict[str, Any]:
        """The fields a resumed campaign must match (JSON types)."""
        return {
            "scenario": self.scenario_ref,
            "scenario_sha256": hashlib.sha256(self.scenario_text.encode()).hexdigest(),
            "controllers": list(self.controllers),
            "starts": self.starts,
            "start_spread_deg": self.spread_deg,
            "start_spread_m": self.spread_m,
            "errors": {"name": self.errors.name, "magnitudes": self.errors.as_dict()},
            "seed": self.seed,
            "chunk_starts": self.chunk_starts,
        }


# --------------------------------------------------------------------------- one start
@dataclass(frozen=True)
class StartDraw:
    """The inputs shared by every controller's run at one ``start_index``.

    Values are kept in the units of scenario files (degrees for angles) so that an exported
    scenario file reproduces the run bit for bit; the radian forms are properties.

    Attributes
    ----------
    start_index:
        Which start.
    q_start_deg:
        (n,) joint angles (deg) for arms; None for the free camera.
    camera_start_xyz_m, camera_start_rpy_deg:
        Free camera: the start pose (m, deg); for arms None.
    intrinsics_scale, principal_point_offset_px, hand_eye_xyz_m, hand_eye_rpy_deg,
    object_depth_error_m, pixel_noise_px:
        The drawn ``[errors]`` (pixel noise None: the scenario's ``[sim]`` value).
    seed:
        Seed of the run's measurement noise.
    attempts:
        Candidates drawn until this one was accepted.
    """

    start_index: int
    q_start_deg: tuple[float, ...] | None
    camera_start_xyz_m: tuple[float, ...] | None
    camera_start_rpy_deg: tuple[float, ...] | None
    intrinsics_scale: float
    principal_point_offset_px: tuple[float, float]
    hand_eye_xyz_m: tuple[float, float, float]
    hand_eye_rpy_deg: tuple[float, float, float]
    object_depth_error_m: float
    pixel_noise_px: float | None
    seed: int
    attempts: int

    def model_errors(self) -> ModelErrors:
        """The ``[errors]`` of the run, built as ``vservo.scenario`` builds them from a file."""
        return ModelErrors(
            intrinsics_scale=self.intrinsics_scale,
            principal_point_offset_px=np.array(self.principal_point_offset_px, dtype=float),
            T_flange_cam_error=pose_from_xyz_rpy(
                np.array(self.hand_eye_xyz_m, dtype=float),
                np.radians(np.array(self.hand_eye_rpy_deg, dtype=float)),
            ),
            object_depth_error_m=self.object_depth_error_m,
            pixel_noise_px=self.pixel_noise_px,
            seed=self.seed,
        )


def _unit(rng: np.random.Generator, n: int) -> Array:
    while True:
        v = rng.normal(size=n)
        norm = math.sqrt(float(v @ v))  # numpy.linalg.norm's arithmetic, without its overhead
        if norm > 1e-12:
            return v / norm


def _draw_errors(model: ErrorModel, rng: np.random.Generator) -> dict[str, Any]:
    """The drawn errors, in the order of :data:`ERROR_QUANTITIES` (always the same draws)."""
    m = model.magnitudes
    out: dict[str, Any] = {
        "intrinsics_scale": 1.0,
        "principal_point_offset_px": (0.0, 0.0),
        "hand_eye_xyz_m": (0.0, 0.0, 0.0),
        "hand_eye_rpy_deg": (0.0, 0.0, 0.0),
        "object_depth_error_m": 0.0,
        "pixel_noise_px": None,
    }
    if "focal_scale" in m:
        sign = 1.0 if rng.random() < 0.5 else -1.0
        out["intrinsics_scale"] = 1.0 + sign * m["focal_scale"].draw(rng)
    if "principal_point_px" in m:
        d = m["principal_point_px"].draw(rng) * _unit(rng, 2)
        out["principal_point_offset_px"] = (float(d[0]), float(d[1]))
    if "hand_eye_translation_m" in m:
        d = m["hand_eye_translation_m"].draw(rng) * _unit(rng, 3)
        out["hand_eye_xyz_m"] = tuple(d.tolist())
    if "hand_eye_rotation_deg" in m:
        angle = math.radians(m["hand_eye_rotation_deg"].draw(rng))
        rpy = np.degrees(R_to_rpy(thetau_to_R(angle * _unit(rng, 3))))
        out["hand_eye_rpy_deg"] = tuple(rpy.tolist())
    if "pixel_noise_px" in m:
        out["pixel_noise_px"] = m["pixel_noise_px"].draw(rng)
    if "object_depth_error_m" in m:
        sign = 1.0 if rng.random() < 0.5 else -1.0
        out["object_depth_error_m"] = sign * m["object_depth_error_m"].draw(rng)
    return out


class _View:
    """Whether every target point is in view of one camera: ``project_points(...)[1].all()``
    with the same arithmetic, so the same answer (numpy's transform of the points, then per
    point the IEEE divisions, products and sums ``project`` makes, on Python floats: a
    handful of points costs less than the numpy calls)."""

    def __init__(self, cam: Camera, points_obj_m: Array) -> None:
        self.cam = cam
        self.P = points_obj_m
        self.distorted = cam.has_distortion
        self.fx, self.fy, self.cx, self.cy = cam.fx, cam.fy, cam.cx, cam.cy
        self.u_max, self.v_max = cam.width_px - 1, cam.height_px - 1

    def sees_all(self, T_cam_obj: Array) -> bool:
        if self.distorted:
            return bool(project_points(self.cam, T_cam_obj, self.P)[1].all())
        P = self.P @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        fx, fy, cx, cy, u_max, v_max = self.fx, self.fy, self.cx, self.cy, self.u_max, self.v_max
        for x, y, z in P.tolist():
            if not z > 1e-9:
                return False
            u = fx * (x / z) + cx
            v = fy * (y / z) + cy
            if not (0.0 <= u <= u_max and 0.0 <= v <= v_max):
                return False
        return True


def draw_start(params: CampaignParams, scenario: Scenario, start_index: int) -> StartDraw:
    """The start, errors and noise seed of ``start_index`` (module docstring).

    Three independent generators, seeded ``[seed, start_index, 0]`` (errors),
    ``[seed, start_index, 1]`` (start candidates) and ``[seed, start_index, 2]`` (the noise
    seed of the run): the draws of one start never depend on another's.
    Raises :class:`InputError` when no candidate is accepted in :data:`MAX_START_ATTEMPTS`.
    """
    return StartSampler(params, scenario).draw(start_index)


class StartSampler:
    """:func:`draw_start` for many starts of one campaign (what does not depend on the start
    is computed once): ``StartSampler(params, scenario).draw(i) == draw_start(params,
    scenario, i)``."""

    def __init__(self, params: CampaignParams, scenario: Scenario) -> None:
        self.params = params
        self.scenario = scenario
        robot = scenario.robot
        self.arm = robot if isinstance(robot, SerialArm) else None
        self.believed = _View(scenario.camera, scenario.target.points_m)
        if self.arm is not None:
            assert scenario.q_start is not None
            self.q0_deg = np.degrees(scenario.q_start)
        else:
            xyz0, rpy0 = xyz_rpy_from_pose(scenario.T_base_cam_start)
            self.xyz0, self.rpy0_deg = xyz0, np.degrees(rpy0)

    def draw(self, start_index: int) -> StartDraw:
        params, scenario, arm = self.params, self.scenario, self.arm
        rng_err = np.random.default_rng([params.seed, start_index, 0])
        rng_start = np.random.default_rng([params.seed, start_index, 1])
        noise_seed = int(np.random.SeedSequence([params.seed, start_index, 2]).generate_state(1)[0])
        errs = _draw_errors(params.errors, rng_err)
        model = ModelErrors(
            intrinsics_scale=errs["intrinsics_scale"],
            principal_point_offset_px=np.array(errs["principal_point_offset_px"]),
        )
        true_view = _View(true_camera_of(scenario.camera, model), scenario.target.points_m)
        believed, T_obj = self.believed, scenario.T_base_object
        T_fc_err = pose_from_xyz_rpy(
            np.array(errs["hand_eye_xyz_m"]), np.radians(np.array(errs["hand_eye_rpy_deg"]))
        )
        D = params.spread_deg
        for attempt in range(1, MAX_START_ATTEMPTS + 1):
            if arm is not None:
                q_deg = self.q0_deg + rng_start.uniform(-D, D, arm.dof)
                q = np.radians(q_deg)
                if ((q < arm.q_min) | (q > arm.q_max)).any():
                    continue
                T_b = arm.fk(q) @ scenario.T_flange_cam
                T_t = T_b @ T_fc_err
            else:
                xyz = self.xyz0 + rng_start.uniform(-params.spread_m, params.spread_m, 3)
                rpy_deg = self.rpy0_deg + rng_start.uniform(-D, D, 3)
                T_b = T_t = pose_from_xyz_rpy(xyz, np.radians(rpy_deg))
            if believed.sees_all(invert(T_b) @ T_obj) and true_view.sees_all(invert(T_t) @ T_obj):
                if arm is not None:
                    q_out: tuple[float, ...] | None = tuple(q_deg.tolist())
                    xyz_cam = rpy_cam = None
                else:
                    q_out = None
                    xyz_cam, rpy_cam = tuple(xyz.tolist()), tuple(rpy_deg.tolist())
                return StartDraw(
                    start_index=start_index,
                    q_start_deg=q_out,
                    camera_start_xyz_m=xyz_cam,
                    camera_start_rpy_deg=rpy_cam,
                    seed=noise_seed,
                    attempts=attempt,
                    **errs,
                )
        raise InputError(
            f"--start-spread-deg {D:g}: no start accepted in {MAX_START_ATTEMPTS} draws for "
            f"start {start_index} (every feature visible, joints inside their limits); use a "
            "smaller spread"
        )


def run_scenario(scenario: Scenario, draw: StartDraw) -> Scenario:
    """The scenario of one run: ``scenario`` with the start and ``[errors]`` of ``draw``.

    Built with the same arithmetic as :func:`vservo.scenario.parse_scenario` applies to the
    exported file (:mod:`vservo.campaign.export`), so both give identical runs. An arm's goal
    is pinned to ``radians(degrees(q_goal))`` (what the export writes as ``q_goal_deg``).
    """
    return run_scenarios(scenario, [draw])[0]


def run_scenarios(scenario: Scenario, draws: Sequence[StartDraw]) -> list[Scenario]:
    """:func:`run_scenario` of each draw (the goal, shared by all, is computed once)."""
    if isinstance(scenario.robot, SerialArm):
        arm = scenario.robot
        assert scenario.q_goal is not None
        q_goal = np.radians(np.array(pinned_goal_deg(scenario), dtype=float))
        T_goal = arm.fk(q_goal) @ scenario.T_flange_cam
        out = []
        for draw in draws:
            assert draw.q_start_deg is not None
            q = np.radians(np.array(draw.q_start_deg, dtype=float))
            out.append(
                replace(
                    scenario,
                    q_start=q,
                    q_goal=q_goal.copy(),  # each run its own arrays, as if built alone
                    T_base_cam_start=arm.fk(q) @ scenario.T_flange_cam,
                    T_base_cam_goal=T_goal.copy(),
                    errors=draw.model_errors(),
                )
            )
        return out
    out = []
    for draw in draws:
        assert draw.camera_start_xyz_m is not None and draw.camera_start_rpy_deg is not None
        T = pose_from_xyz_rpy(
            np.array(draw.camera_start_xyz_m, dtype=float),
            np.radians(np.array(draw.camera_start_rpy_deg, dtype=float)),
        )
        out.append(replace(scenario, T_base_cam_start=T, errors=draw.model_errors()))
    return out


def pinned_goal_deg(scenario: Scenario) -> list[float]:
    """An arm scenario's goal joints (deg) as the campaign and its exports use them."""
    assert scenario.q_goal is not None
    return [float(x) for x in np.degrees(scenario.q_goal)]


# --------------------------------------------------------------------------- runs, chunks
@dataclass(frozen=True)
class Chunk:
    """One batch: one controller's runs for the starts ``start_lo .. start_hi - 1``.

    ``index`` numbers chunks in run-index order (run indices ``controller_index * starts +
    start_lo`` up to ``... + start_hi - 1``); results of chunk ``index`` are written to one
    Parquet part named after it.
    """

    index: int
    controller: str
    controller_index: int
    start_lo: int
    start_hi: int

    def run_indices(self, starts: int) -> range:
        base = self.controller_index * starts
        return range(base + self.start_lo, base + self.start_hi)


def make_chunks(params: CampaignParams) -> list[Chunk]:
    """The chunks of a campaign, fixed by the run index (never by the worker count)."""
    out: list[Chunk] = []
    k = params.chunk_starts
    for ci, name in enumerate(params.controllers):
        for lo in range(0, params.starts, k):
            out.append(Chunk(len(out), name, ci, lo, min(lo + k, params.starts)))
    return out


def interleaved(chunks: Sequence[Chunk]) -> list[Chunk]:
    """Chunks in the order to run them: all controllers of the first starts first."""
    return sorted(chunks, key=lambda c: (c.start_lo, c.controller_index))


def load_campaign_scenario(ref: str) -> tuple[Scenario, str, str | None]:
    """``(scenario, its TOML text, its directory)`` of a built-in name or a file path.

    The scenario is parsed from the text (as exports and resumed campaigns parse the
    manifest's copy); errors are :class:`~vservo.errors.ScenarioError` (exit code 2).
    """
    from importlib import resources

    from vservo.scenario import BUILTIN_SCENARIOS, load_scenario, parse_scenario

    if ref in BUILTIN_SCENARIOS:
        text = resources.files("vservo.scenarios").joinpath(f"{ref}.toml").read_text()
        return parse_scenario(text, source=ref, base_dir=None), text, None
    load_scenario(ref)  # the precise messages for a missing or malformed file
    path = Path(ref)
    base = str(path.parent.resolve())
    return parse_scenario(path.read_text(), source=ref, base_dir=Path(base)), path.read_text(), base
