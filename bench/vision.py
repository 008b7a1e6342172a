"""Benchmark: circle detection + pose per 640x480 frame, against plain ``cv2.HoughCircles``.

Frames are rendered (``vservo.vision.render``) at seeded random views of the thesis target
(4 circles of 8 mm radius, 15-45 cm away, tilted up to 35 deg), noise-free and with noise
(3 grey levels), blur (0.8 px) and a brightness change. For each frame:

* **vservo**: ``detect_circles`` (chroma blobs, the default; and the Hough variant) then
  ``estimate_pose`` (IPPE + LM), timed together, one thread;
* **peer**: ``cv2.HoughCircles(HOUGH_GRADIENT)`` on the grey image, the usual recipe (thesis
  Appendix E), its circles matched to the true centres by distance (< 10 px), no pose.

Accuracy is the distance of each reported centre to the true one: the centre of the
projected ellipse (``projected_ellipse_centres``). Times are medians over the frames of the
best of REPEATS runs, as CPU time of this process (what one core spends, the figure the goal
is about; a shared machine inflates wall time) and as wall time.
Goal: at most 3 ms per frame (detection + pose) on one core, centre errors under 0.1 px
noise-free and under 0.3 px with noise. Run with ``make bench``.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from vservo.camera import Camera, project_points
from vservo.geometry import pose_from_xyz_rpy
from vservo.scenario import load_scenario
from vservo.vision.detect import DetectOptions, detect_circles
from vservo.vision.pose import estimate_pose
from vservo.vision.render import RenderOptions, projected_ellipse_centres, render_target

FRAMES = 60
REPEATS = 5
GOAL_MS = 3.0
GOAL_CLEAN_PX = 0.1
GOAL_NOISY_PX = 0.3
MATCH_PX = 10.0


def views(rng: np.random.Generator, camera: Camera, target, n: int) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    theta = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    out: list[np.ndarray] = []
    while len(out) < n:
        rpy = np.radians([rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-180, 180)])
        z = rng.uniform(0.15, 0.45)
        u, v = rng.uniform(200, 440), rng.uniform(150, 330)
        t = z * np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
        T = pose_from_xyz_rpy(t, rpy)
        ok = True
        for p in target.points_m:
            ring = np.stack(
                [p[0] + 0.009 * np.cos(theta), p[1] + 0.009 * np.sin(theta), 0 * theta], axis=1
            )
            uv, vis, _ = project_points(camera, T, ring)
            ok &= bool(
                vis.all() and (uv >= 10).all() and (uv[:, 0] < 630).all() and (uv[:, 1] < 470).all()
            )
        if ok:
            out.append(T)
    return out


def time_ms(fn, frames) -> tuple[float, float, list]:  # type: ignore[no-untyped-def]
    """Median over frames of the best of REPEATS runs: CPU time of this process (ms, what one
    core spends; insensitive to other processes on a shared machine) and wall time (ms); and
    the last outputs."""
    cpu, wall, outputs = [], [], []
    for img in frames:
        best_cpu = best_wall = math.inf
        out = None
        for _ in range(REPEATS):
            c0, t0 = time.process_time(), time.perf_counter()
            out = fn(img)
            best_wall = min(best_wall, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        cpu.append(best_cpu)
        wall.append(best_wall)
        outputs.append(out)
    return 1e3 * float(np.median(cpu)), 1e3 * float(np.median(wall)), outputs


def ours(camera: Camera, target, method: str):  # type: ignore[no-untyped-def]
    opts = DetectOptions(method=method)

    def run(img: np.ndarray):  # type: ignore[no-untyped-def]
        try:
            det = detect_circles(img, target.colors, options=opts)
        except Exception:
            return None
        uv = det.uv(target.colors)
        estimate_pose(camera, uv, target.points_m)
        return uv

    return run


def peer(img: np.ndarray) -> np.ndarray | None:
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    circles = cv2.HoughCircles(
        grey,
        cv2.HOUGH_GRADIENT,
        dp=1,
        minDist=20,
        param1=100,
        param2=20,
        minRadius=5,
        maxRadius=150,
    )
    return None if circles is None else circles.reshape(-1, 3)[:, :2]


def errors(outputs: list, truth: list[np.ndarray], *, matched: bool) -> tuple[np.ndarray, float]:
    """Centre errors (px) of the circles found, and the fraction of circles found."""
    errs, found, total = [], 0, 0
    for out, ref in zip(outputs, truth, strict=True):
        total += len(ref)
        if out is None:
            continue
        if matched:
            for r in ref:
                d = np.linalg.norm(out - r, axis=1)
                if d.size and d.min() < MATCH_PX:
                    errs.append(float(d.min()))
                    found += 1
        else:
            e = np.linalg.norm(out - ref, axis=1)
            errs.extend(e.tolist())
            found += len(ref)
    return np.array(errs), found / total


def main() -> None:
    cv2.setNumThreads(1)
    sc = load_scenario("thesis-pose1")
    camera, target = sc.camera, sc.target
    rng = np.random.default_rng(2024)
    poses = views(rng, camera, target, FRAMES)
    truth = [projected_ellipse_centres(camera, T, target) for T in poses]
    settings = {
        "noise-free": RenderOptions(),
        "noisy": RenderOptions(noise_sigma=3.0, blur_sigma_px=0.8, brightness_gain=0.85),
    }
    print(f"{FRAMES} frames 640x480 per setting, OpenCV {cv2.__version__}, 1 thread")
    print(
        f"{'setting':11s} {'method':22s} {'cpu ms':>7s} {'wall ms':>8s} {'found':>6s} {'median px':>10s} "
        f"{'p95 px':>8s} {'max px':>8s}"
    )
    summary = {}
    for label, opts in settings.items():
        frames = [render_target(camera, T, target, options=opts, rng=rng) for T in poses]
        rows = {}
        for name, fn, matched in (
            ("vservo blobs + pose", ours(camera, target, "blobs"), False),
            ("vservo hough + pose", ours(camera, target, "hough"), False),
            ("cv2.HoughCircles grey", peer, True),
        ):
            ms, wall_ms, outs = time_ms(fn, frames)
            e, found = errors(outs, truth, matched=matched)
            med = float(np.median(e)) if e.size else math.nan
            p95 = float(np.percentile(e, 95)) if e.size else math.nan
            mx = float(e.max()) if e.size else math.nan
            rows[name] = (ms, found, med, p95, mx)
            print(
                f"{label:11s} {name:22s} {ms:7.2f} {wall_ms:8.2f} {100 * found:5.0f}% {med:10.3f} "
                f"{p95:8.3f} {mx:8.3f}"
            )
        summary[label] = rows
        o, p = rows["vservo blobs + pose"], rows["cv2.HoughCircles grey"]
        print(
            f"{'':11s} ratios vservo/peer: time {o[0] / p[0]:.2f}x, median error "
            f"{o[2] / p[2]:.3f}x, circles found {o[1] / max(p[1], 1e-9):.2f}x"
        )
    clean = summary["noise-free"]["vservo blobs + pose"]
    noisy = summary["noisy"]["vservo blobs + pose"]
    worst_ms = max(clean[0], noisy[0])
    print(
        f"goal: <= {GOAL_MS} ms/frame (CPU): {worst_ms:.2f} ms "
        f"{'PASS' if worst_ms <= GOAL_MS else 'MISS'}; "
        f"max error noise-free {clean[4]:.3f} px (< {GOAL_CLEAN_PX}) "
        f"{'PASS' if clean[4] < GOAL_CLEAN_PX and clean[1] == 1.0 else 'MISS'}; "
        f"max error noisy {noisy[4]:.3f} px (< {GOAL_NOISY_PX}) "
        f"{'PASS' if noisy[4] < GOAL_NOISY_PX and noisy[1] == 1.0 else 'MISS'}"
    )


if __name__ == "__main__":
    main()
