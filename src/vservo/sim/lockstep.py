"""The loop for many runs at once: B runs stepped in lockstep, vectorised over a run axis.

:func:`simulate_lockstep` runs the same loop as :func:`vservo.sim.run.simulate` (measure,
record, stop rules, law, realisation; module docstring there) for B runs of one law that
has a batched form (``type(controller).batch_law``: ``ibvs``, ``pbvs``, ``hvs``), on the
ideal measurement, with one control period for all: every step is a handful of numpy
operations on arrays with a leading run axis, whatever B, and a run that ends is dropped
from the arrays (finished runs are masked out). A single run of these laws is a batch of
one, so there is one implementation of the loop and of each law.

Each run's numbers depend on that run alone (its world, settings, options, noise
generator): the operations are row by row, the noise comes from each run's own generator
(drawn :data:`NOISE_BLOCK` images at a time, the same numbers in the same order as one
draw per image), so a run gives the same result, bit for bit, in any batch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vservo.control.base import ControlContext, Controller
from vservo.errors import VisionError
from vservo.robots import FreeCamera, SerialArm
from vservo.sim.executor import BatchExecutor
from vservo.sim.measure import lost_point_sentence, pixel_error_batch, project_batch
from vservo.sim.record import Series, run_result
from vservo.sim.result import RunResult, Status
from vservo.sim.stop import STATUS_CODES, BatchStopMonitor
from vservo.sim.world import World, estimate_T_cam_obj, refine_T_cam_obj_batch

if TYPE_CHECKING:
    from vservo.sim.run import RunSettings

Array = NDArray[np.float64]

#: What a result keeps of its time series: all of it, or the last sample.
SERIES: tuple[str, ...] = ("all", "last")

#: Images of noise drawn at once from each run's generator.
NOISE_BLOCK = 64


class BatchLaw(Protocol):
    """What the lockstep loop needs of a law's batched form (``Law.batch_law(controllers)``
    for controllers already reset): the task of B runs and a subset of the runs."""

    needs_pose: bool

    def task(self, xy: Array, Z: Array, T_cam_obj: Array | None) -> tuple[Array, Array, Array]:
        """``(e (B, m), L_e (B, m, 6), gain (B,))`` from normalised points ``xy`` (B, N, 2),
        depths ``Z`` (B, N) and, when ``needs_pose``, estimated poses (B, 4, 4)."""

    def take(self, rows: Any) -> BatchLaw:
        """The law of the runs ``rows`` only."""


def supports_lockstep(world: World, controller: Controller, measure: Any) -> bool:
    """True when the run can go through :func:`simulate_lockstep`: a law with a batched
    form, the ideal measurement, cameras without lens distortion."""
    from vservo.sim.measure import measure_ideal

    return (
        getattr(type(controller), "batch_law", None) is not None
        and measure is measure_ideal
        and not world.camera.has_distortion
        and not world.belief.camera.has_distortion
        and isinstance(world.robot, SerialArm | FreeCamera)
    )


class _Noise:
    """Each run's measurement noise, drawn from its own generator in blocks of images and
    scaled when drawn (``0 + sigma z``: numpy's ``normal(0, sigma)``, the same numbers)."""

    def __init__(self, worlds: Sequence[World], rngs: Sequence[np.random.Generator]) -> None:
        self.n = n = len(worlds[0].points_obj_m)
        self.rngs = list(rngs)
        self.px = np.array([w.pixel_noise_px for w in worlds])
        self.z = np.array([w.depth_noise_m for w in worlds])
        self.any = bool((self.px > 0).any() or (self.z > 0).any())
        #: (B, NOISE_BLOCK, 3 N) standard normal draws: N x 2 pixel ones, then N depth ones.
        self.g = np.zeros((len(worlds), NOISE_BLOCK, 3 * n))
        #: (NOISE_BLOCK, B, N, 2) and (NOISE_BLOCK, B, N): the scaled noise of the block.
        self.uv: Array = np.zeros((NOISE_BLOCK, len(worlds), n, 2))
        self.Z: Array = np.zeros((NOISE_BLOCK, len(worlds), n))

    def take(self, rows: NDArray[np.intp]) -> None:
        self.rngs = [self.rngs[i] for i in rows.tolist()]
        self.px, self.z, self.g = self.px[rows], self.z[rows], self.g[rows]
        self.uv, self.Z = self.uv[:, rows], self.Z[:, rows]

    def _draw(self) -> None:
        """The next NOISE_BLOCK images of every run: one draw per run, as image by image
        (a run without depth noise draws the pixels' only, as :func:`measure_ideal`)."""
        n, n2 = self.n, 2 * self.n
        g = self.g
        rows = zip(self.rngs, self.px.tolist(), self.z.tolist(), strict=True)
        for b, (rng, px, z) in enumerate(rows):
            if px > 0 and z > 0:
                g[b] = rng.standard_normal((NOISE_BLOCK, 3 * n))
            elif px > 0:
                g[b, :, :n2] = rng.standard_normal((NOISE_BLOCK, n2))
            elif z > 0:
                g[b, :, n2:] = rng.standard_normal((NOISE_BLOCK, n))
        B = g.shape[0]
        # Image-major (NOISE_BLOCK, B, ...): each image's noise one contiguous block.
        uv = (0.0 + self.px[:, None, None] * g[:, :, :n2]).transpose(1, 0, 2)
        self.uv = np.ascontiguousarray(uv).reshape(NOISE_BLOCK, B, n, 2)
        self.Z = np.ascontiguousarray(
            (0.0 + self.z[:, None, None] * g[:, :, n2:]).transpose(1, 0, 2)
        )

    def add(self, k: int, uv: Array, Z: Array) -> tuple[Array, Array]:
        """Measured pixels and depths of image ``k``: ``uv + noise``, ``Z + noise``."""
        if not self.any:
            return uv, Z
        j = k % NOISE_BLOCK
        if j == 0:
            self._draw()
        return uv + self.uv[j], Z + self.Z[j]


class _Constants:
    """Per-run constants of the measurement (true camera) and the observation (belief)."""

    def __init__(self, worlds: Sequence[World]) -> None:
        self.P_base = np.array([w.points_base_m for w in worlds])
        N = self.P_base.shape[1]
        #: (B, N, 2) true focal lengths, principal points and last pixels, per point.
        self.f = np.array([w.projection_constants[0] for w in worlds])
        self.c = np.array([w.projection_constants[1] for w in worlds])
        self.hi = np.array([w.projection_constants[2] for w in worlds])
        self.goal = np.array([w.goal_uv_px for w in worlds])
        #: (B, N, 2) principal points and reciprocal focal lengths of the believed cameras.
        cams = [w.belief.camera for w in worlds]
        self.c_b = np.repeat(np.array([[[c.cx, c.cy]] for c in cams]), N, axis=1)
        self.inv_f_b = 1.0 / np.repeat(np.array([[[c.fx, c.fy]] for c in cams]), N, axis=1)
        self.P_obj = np.array([w.belief.points_obj_m for w in worlds])

    def take(self, rows: NDArray[np.intp]) -> _Constants:
        out = object.__new__(_Constants)
        out.__dict__.update({k: v[rows] for k, v in self.__dict__.items()})
        return out


class _Recording:
    """The time series of B runs, kept as the loop makes them: per step, the arrays of the
    runs active then (no copies in the loop), cut into each run's series at the end.

    ``images``: per image, ``(active, T, uv, err, q)``; ``motions``: per step, ``(active,
    twist, qd)``; ``active`` is the array of the runs' indices, a new object whenever the
    set of active runs changes.
    """

    def __init__(self, dof: int | None, keep: str = "all") -> None:
        if keep not in SERIES:
            raise ValueError(f"series must be one of {', '.join(SERIES)}, got {keep!r}")
        self.dof = dof
        self.keep_all = keep == "all"
        self.t: list[float] = []
        self.images: list[tuple[Any, ...]] = []
        self.motions: list[tuple[Any, ...]] = []
        self._image: tuple[Any, ...] = ()
        self._last: dict[int, tuple[Any, ...]] = {}

    def image(self, t: float, active: Any, T: Array, uv: Array, err: Array, q: Any) -> None:
        """The sample of every active run at time ``t``."""
        if self.keep_all:
            self.t.append(t)
            self.images.append((active, T, uv, err, q))
        else:
            self._image = (t, active, T, uv, err, q)

    def motion(self, active: Any, twist: Array, qd: Any) -> None:
        """The motion every active run applied after the last image."""
        if self.keep_all:
            self.motions.append((active, twist, qd))

    def ended(self, runs: list[int]) -> None:
        """Runs ``runs`` (indices in the batch) ended at the last image: keep their sample
        (``keep = "last"``)."""
        if self.keep_all:
            return
        t, active, T, uv, err, q = self._image
        for b, p in zip(runs, np.searchsorted(active, runs).tolist(), strict=True):
            self._last[b] = (
                t,
                T[p].copy(),
                uv[p].copy(),
                float(err[p]),
                None if q is None else q[p].copy(),
            )

    @staticmethod
    def _by_run(steps: list[tuple[Any, ...]], B: int) -> list[Array | None]:
        """Each field as one array (B, steps, ...) (rows of a run not active: zero), filled
        one stretch of steps with the same active runs at a time."""
        out: list[Array | None] = []
        for f in range(1, len(steps[0])):
            if steps[0][f] is None:
                out.append(None)
                continue
            full = np.zeros((B, len(steps), *np.shape(steps[0][f])[1:]))
            i = 0
            while i < len(steps):
                active = steps[i][0]
                j = i + 1
                while j < len(steps) and steps[j][0] is active:
                    j += 1
                full[active, i:j] = np.stack([steps[k][f] for k in range(i, j)], axis=1)
                i = j
            out.append(full)
        return out

    def series(self, images: Sequence[int]) -> list[Series]:
        """Every run's arrays over its ``images[b]`` images (zero motion after the last);
        with ``keep = "last"``, over its last image only."""
        B = len(images)
        if not self.keep_all:
            return [self._last_series(b) for b in range(B)]
        T, uv, err, q = self._by_run(self.images, B)
        assert T is not None and uv is not None and err is not None
        twist, qd = self._by_run(self.motions, B) if self.motions else (None, None)
        t = np.array(self.t)
        out = []
        for b, m in enumerate(images):
            tw = np.zeros((m, 6))
            qd_b = None if self.dof is None else np.zeros((m, self.dof))
            if twist is not None and m > 1:
                tw[: m - 1] = twist[b, : m - 1]
                if qd_b is not None and qd is not None:
                    qd_b[: m - 1] = qd[b, : m - 1]
            out.append(
                Series(
                    t_s=t[:m].copy(),
                    q=None if q is None else q[b, :m].copy(),
                    qd=qd_b,
                    T_base_cam=T[b, :m].copy(),
                    features_px=uv[b, :m].copy(),
                    error_px=err[b, :m].copy(),
                    twist_cam=tw,
                )
            )
        return out

    def _last_series(self, b: int) -> Series:
        t, T, uv, err, q = self._last[b]
        return Series(
            t_s=np.array([t]),
            q=None if q is None else q[None],
            qd=None if self.dof is None else np.zeros((1, self.dof)),
            T_base_cam=T[None],
            features_px=uv[None],
            error_px=np.array([err]),
            twist_cam=np.zeros((1, 6)),
        )


def simulate_lockstep(
    worlds: Sequence[World],
    controllers: Sequence[Controller],
    settings: Sequence[RunSettings],
    *,
    rngs: Sequence[np.random.Generator],
    controller_names: Sequence[str],
    options: Sequence[Mapping[str, Any]],
    series: str = "all",
) -> list[RunResult]:
    """Run ``controllers[b]`` on ``worlds[b]`` for every b, in lockstep (module docstring).

    ``series = "last"``: the results' time series hold the last image only (status, steps,
    times, messages and final errors as with ``"all"``): what a campaign keeps of a run.

    All runs share the law (one class, options equal but for the constant gain), the
    robot model, the number of points, the control period, ``damping`` and
    ``singular_rcond`` (:func:`vservo.sim.batch.simulate_batch` groups runs so); each has
    its own :class:`~vservo.sim.run.RunSettings` (tolerance, settle window, max time...),
    noise generator and names recorded in its result.
    """
    B = len(worlds)
    dt = settings[0].dt_s
    for w, ctrl in zip(worlds, controllers, strict=True):
        q0 = None if w.q_start is None else w.q_start.astype(float).copy()
        ctrl.reset(ControlContext(belief=w.belief, goal=w.goal, dt_s=dt, q_start=q0))
    law: BatchLaw = type(controllers[0]).batch_law(controllers)  # type: ignore[attr-defined]
    ex = BatchExecutor(
        worlds, damping=settings[0].damping, singular_rcond=settings[0].singular_rcond
    )
    monitor = BatchStopMonitor([s.stop_rules for s in settings])
    noise = _Noise(worlds, rngs)
    arm = ex.arm
    rec = _Recording(None if arm is None else arm.dof, series)
    K = _Constants(worlds)

    T = np.array([w.T_base_cam_start for w in worlds])
    q = None
    if arm is not None:
        q = np.array([w.q_start for w in worlds], dtype=float)
        ex.camera_pose(q)  # the Jacobian at the start (the first image uses T_base_cam_start)
    T_est: Array | None = None  # last pose estimates (warm starts)

    active = np.arange(B)
    status: list[Status] = [Status.TIMEOUT] * B
    message = [""] * B
    images = [0] * B
    updates = [0] * B
    conv: list[float | None] = [None] * B

    def end(local: list[int], st: list[Status], msgs: list[str], k: int) -> None:
        rec.ended([int(active[i]) for i in local])
        for i, s, msg in zip(local, st, msgs, strict=True):
            b = int(active[i])
            status[b], message[b], images[b], updates[b] = s, msg, k + 1, k
            if s is Status.CONVERGED:
                conv[b] = float(monitor.first_below_s[i])
                updates[b] = int(monitor.steps_at_first_below[i])

    t = 0.0
    k = 0
    while active.size:
        uv, Z_true, seen_pts = project_batch(K.P_base, T, K.f, K.c, K.hi)
        uv_m, Z_m = noise.add(k, uv, Z_true)
        all_seen = seen_pts is None or bool(seen_pts.all())
        err = pixel_error_batch(uv, K.goal, None if all_seen else seen_pts)
        rec.image(t, active, T, uv_m, err, q)

        codes = monitor.observe(t, err, k)
        if codes is not None or not all_seen:
            ending: list[int] = []
            st: list[Status] = []
            msgs: list[str] = []
            visible = np.ones(Z_true.shape, dtype=bool) if seen_pts is None else seen_pts
            seen = np.asarray(visible.all(axis=1), dtype=bool)
            for i in range(active.size):
                if not seen[i]:
                    sentence = lost_point_sentence(
                        worlds[int(active[i])], visible[i], Z_true[i], uv[i], t
                    )
                    ending.append(i)
                    st.append(Status.FEATURES_LOST)
                    msgs.append(sentence or "")
                elif codes is not None and codes[i]:
                    code = int(codes[i])
                    status_i = STATUS_CODES[code]
                    assert status_i is not None
                    ending.append(i)
                    st.append(status_i)
                    msgs.append(monitor.message(i, code, t, float(err[i])))
            if ending:
                end(ending, st, msgs, k)
                keep = _without(active.size, ending)
                if not keep.size:
                    break
                active, T, uv_m, Z_m = active[keep], T[keep], uv_m[keep], Z_m[keep]
                q = None if q is None else q[keep]
                T_est = None if T_est is None else T_est[keep]
                K, law, ex = K.take(keep), law.take(keep), ex.take(keep)
                monitor = monitor.take(keep)
                noise.take(keep)

        xy = (uv_m - K.c_b) * K.inv_f_b
        T_cam_obj = None
        failed: dict[int, VisionError] = {}
        if law.needs_pose:
            T_cam_obj, failed = _estimate_poses(worlds, active, uv_m, K, T_est)
            T_est = T_cam_obj
        e, L, gain = law.task(xy, Z_m, T_cam_obj)
        mo = ex.task_step(L, e, gain, t, dt, T, q)
        rec.motion(active, mo.twist_cam, mo.qd)
        T, q = mo.T_base_cam, mo.q
        if failed or mo.stops:
            stops = [
                (i, Status.FEATURES_LOST, f"vision failed at t = {t:.3f} s: {exc}")
                for i, exc in failed.items()
            ]
            stops += [s for s in mo.stops if s[0] not in failed]
            stops.sort()
            idx = [s[0] for s in stops]
            end(idx, [s[1] for s in stops], [s[2] for s in stops], k)
            keep = _without(active.size, idx)
            active, T = active[keep], T[keep]
            q = None if q is None else q[keep]
            T_est = None if T_est is None else T_est[keep]
            K, law, ex, monitor = K.take(keep), law.take(keep), ex.take(keep), monitor.take(keep)
            noise.take(keep)
        t = round(t + dt, 12)
        k += 1

    out = []
    for b, run_series in enumerate(rec.series(images)):
        out.append(
            run_result(
                worlds[b],
                controller_names[b],
                status[b],
                message[b],
                conv[b],
                updates[b],
                settings[b],
                run_series,
                options[b],
                controllers[b],
            )
        )
    return out


def _without(n: int, rows: list[int]) -> NDArray[np.intp]:
    """Indices ``0..n-1`` but ``rows``."""
    keep = np.ones(n, dtype=bool)
    keep[rows] = False
    return np.flatnonzero(keep)


def _estimate_poses(
    worlds: Sequence[World],
    active: NDArray[np.intp],
    uv: Array,
    K: _Constants,
    T_prev: Array | None,
) -> tuple[Array, dict[int, VisionError]]:
    """Pose estimates (B, 4, 4) from the measured pixels with the believed cameras: refined
    from the previous ones (PnP for the first image and where refining fails), as
    :func:`vservo.sim.world.estimate_T_cam_obj` does for one run."""
    B = uv.shape[0]
    failed: dict[int, VisionError] = {}
    if T_prev is None:
        T = np.empty((B, 4, 4))
        redo = np.arange(B)
    else:
        xy = (uv - K.c_b) * K.inv_f_b
        T, ok = refine_T_cam_obj_batch(xy, K.P_obj, T_prev)
        redo = np.flatnonzero(~ok)
    for i in redo.tolist():
        try:
            T[i] = estimate_T_cam_obj(worlds[int(active[i])].belief, uv[i])
        except VisionError as exc:
            failed[i] = exc
            T[i] = np.eye(4)
    return T, failed
