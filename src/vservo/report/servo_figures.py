"""Figures of simulated runs, like the thesis's chapter 5 (matplotlib, Agg, files only).

:func:`plot_run` writes one set per run:

* ``<prefix>_image.png``: image-plane trajectories of the points, start (o) and desired (*)
  positions, the image border;
* ``<prefix>_camera3d.png``: the camera's path in the base frame with the object's points;
* ``<prefix>_error.png``: the pixel error (2-norm of the stacked error) against time, with the
  tolerance;
* ``<prefix>_joints.png`` (arms): joint angles with their limits, and the joint angle error
  ``q - q_goal``, against time;
* ``<prefix>_velocity.png``: camera twist (linear, angular) against time.

:func:`plot_convergence_times` draws the bar chart of ``compare``. Figures are made with
:class:`matplotlib.figure.Figure` (no pyplot, no display); matplotlib is imported when a
function is called, not when this module is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from vservo.sim.result import RunResult

#: Figure size (inches) and resolution (dots per inch).
FIGSIZE = (6.4, 4.8)
DPI = 110
#: Colours of the points when the target's colour names are unknown to matplotlib.
_POINT_COLORS = ("red", "green", "blue", "gold", "magenta", "cyan", "black", "orange")


def _figure(figsize: tuple[float, float] = FIGSIZE) -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, dpi=DPI, layout="constrained")


def _color(colors: Sequence[str] | None, i: int) -> str:
    if colors and i < len(colors):
        c = colors[i]
        return "gold" if c == "yellow" else c
    return _POINT_COLORS[i % len(_POINT_COLORS)]


def plot_image_plane(result: RunResult, path: Path, *, colors: Sequence[str] | None = None) -> Path:
    """Image-plane trajectories (u, v) px of every point, with start, desired and the border."""
    fig = _figure()
    ax = fig.add_subplot()
    w, h = result.image_size_px
    ax.plot(
        [0, w - 1, w - 1, 0, 0], [0, 0, h - 1, h - 1, 0], color="0.3", lw=1.0, label="image border"
    )
    F = result.features_px
    for i in range(F.shape[1]):
        c = _color(colors, i)
        ax.plot(F[:, i, 0], F[:, i, 1], color=c, lw=1.2)
        ax.plot(
            F[0, i, 0], F[0, i, 1], "o", mfc="none", mec=c, ms=8, label="start" if i == 0 else None
        )
        ax.plot(
            result.goal_uv_px[i, 0],
            result.goal_uv_px[i, 1],
            "*",
            color=c,
            ms=11,
            mec="k",
            label="desired" if i == 0 else None,
        )
    ax.set_xlim(-0.05 * w, 1.05 * w)
    ax.set_ylim(1.05 * h, -0.05 * h)  # v grows downwards, as in the image
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(f"{result.controller}: image-plane trajectories ({result.scenario})")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.savefig(path)
    return path


def plot_camera_path(result: RunResult, path: Path) -> Path:
    """Camera path in the base (world) frame (m), the object's points, start and goal."""
    fig = _figure()
    ax = fig.add_subplot(projection="3d")
    p = result.T_base_cam[:, :3, 3]
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=1.5, label="camera path")
    ax.scatter(*p[0], color="tab:blue", marker="o", s=30, label="start")
    g = result.T_base_cam_goal[:3, 3]
    ax.scatter(*g, color="tab:green", marker="*", s=80, label="goal")
    P = result.points_obj_m @ result.T_base_object[:3, :3].T + result.T_base_object[:3, 3]
    ax.scatter(P[:, 0], P[:, 1], P[:, 2], color="tab:red", s=20, label="object points")
    # Optical axes at the start and the end.
    span = float(max(np.ptp(np.vstack([p, P]), axis=0).max(), 1e-3))
    for T, c in ((result.T_base_cam[0], "tab:blue"), (result.T_base_cam[-1], "k")):
        z = T[:3, 2] * 0.15 * span
        ax.quiver(*T[:3, 3], *z, color=c, lw=1.0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{result.controller}: camera trajectory")
    ax.legend(loc="upper left", fontsize="small")
    fig.savefig(path)
    return path


def plot_pixel_error(result: RunResult, path: Path) -> Path:
    """Pixel error (px, log scale) against time (s), with the tolerance."""
    fig = _figure()
    ax = fig.add_subplot()
    e = np.where(np.isfinite(result.error_px), result.error_px, np.nan)
    ax.semilogy(result.t_s, np.maximum(e, 1e-6), color="tab:blue", label="||s - s*||")
    ax.axhline(result.tolerance_px, color="tab:red", ls="--", lw=1.0, label="tolerance")
    if result.convergence_time_s is not None:
        ax.axvline(result.convergence_time_s, color="tab:green", ls=":", label="converged")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pixel error (px)")
    ax.set_title(f"{result.controller}: pixel error ({result.status.value})")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, which="both", alpha=0.3)
    fig.savefig(path)
    return path


def plot_joints(result: RunResult, path: Path) -> Path | None:
    """Joint angles (deg) with limits and joint angle error (deg) against time; None if no arm."""
    if result.q is None or result.q_min is None or result.q_max is None:
        return None
    fig = _figure((6.4, 6.4))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = result.t_s
    q = np.degrees(result.q)
    for j in range(q.shape[1]):
        (line,) = ax1.plot(t, q[:, j], label=f"q{j + 1}")
        for lim in (result.q_min[j], result.q_max[j]):
            ax1.axhline(math.degrees(lim), color=line.get_color(), ls=":", lw=0.8)
        if result.q_goal is not None:
            ax2.plot(
                t,
                q[:, j] - math.degrees(result.q_goal[j]),
                color=line.get_color(),
                label=f"q{j + 1}",
            )
    ax1.set_ylabel("joint angle (deg)")
    ax1.set_title(f"{result.controller}: joint angles (dotted: limits)")
    ax1.legend(loc="best", fontsize="small", ncol=q.shape[1])
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("q - q_goal (deg)")
    ax2.set_title("joint angle error")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.savefig(path)
    return path


def plot_velocity(result: RunResult, path: Path) -> Path:
    """Camera twist against time: linear (m/s) and angular (deg/s), camera frame."""
    fig = _figure((6.4, 6.4))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = result.t_s
    V = result.twist_cam
    for k, name in enumerate(("vx", "vy", "vz")):
        ax1.step(t, V[:, k], where="post", label=name)
    for k, name in enumerate(("wx", "wy", "wz")):
        ax2.step(t, np.degrees(V[:, 3 + k]), where="post", label=name)
    ax1.set_ylabel("linear velocity (m/s)")
    ax2.set_ylabel("angular velocity (deg/s)")
    ax2.set_xlabel("time (s)")
    ax1.set_title(f"{result.controller}: camera velocity (camera frame)")
    for ax in (ax1, ax2):
        ax.legend(loc="best", fontsize="small", ncol=3)
        ax.grid(True, alpha=0.3)
    fig.savefig(path)
    return path


def plot_run(
    result: RunResult,
    out_dir: str | Path,
    *,
    prefix: str | None = None,
    colors: Sequence[str] | None = None,
) -> list[Path]:
    """Write the set of figures of one run into ``out_dir``; return the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = prefix or f"{result.scenario}_{result.controller}"
    paths = [
        plot_image_plane(result, out / f"{stem}_image.png", colors=colors),
        plot_camera_path(result, out / f"{stem}_camera3d.png"),
        plot_pixel_error(result, out / f"{stem}_error.png"),
    ]
    j = plot_joints(result, out / f"{stem}_joints.png")
    if j is not None:
        paths.append(j)
    paths.append(plot_velocity(result, out / f"{stem}_velocity.png"))
    return paths


def plot_convergence_times(
    results: Sequence[RunResult],
    path: str | Path,
    *,
    thesis_s: dict[str, float | None] | None = None,
) -> Path:
    """Bar chart of convergence times (s) per controller, with the thesis's where known.

    Runs that did not converge get a hatched bar at their duration, labelled with the status.
    """
    fig = _figure()
    ax = fig.add_subplot()
    names = [r.controller for r in results]
    x = np.arange(len(results))
    width = 0.38
    ours = [r.convergence_time_s if r.converged else float(r.t_s[-1]) for r in results]
    bars = ax.bar(x - width / 2, ours, width, color="tab:blue", label="vservo (simulated)")
    for b, r in zip(bars, results, strict=True):
        if not r.converged:
            b.set_hatch("//")
            b.set_facecolor("0.8")
        label = f"{b.get_height():.2f}" if r.converged else r.status.value
        ax.annotate(
            label,
            (b.get_x() + b.get_width() / 2, b.get_height()),
            ha="center",
            va="bottom",
            fontsize="small",
        )
    thesis = [(thesis_s or {}).get(n) for n in names]
    if any(v is not None for v in thesis):
        tb = ax.bar(
            x + width / 2,
            [v if v is not None else 0.0 for v in thesis],
            width,
            color="tab:orange",
            label="thesis",
        )
        for b, v in zip(tb, thesis, strict=True):
            if v is not None:
                ax.annotate(
                    f"{v:.2f}",
                    (b.get_x() + b.get_width() / 2, v),
                    ha="center",
                    va="bottom",
                    fontsize="small",
                )
    ax.set_xticks(x, names)
    ax.set_ylabel("convergence time (s)")
    ax.set_xlabel("controller")
    ax.set_title(f"convergence time ({results[0].scenario if results else ''})")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, axis="y", alpha=0.3)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    return p
