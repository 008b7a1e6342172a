"""Benchmark: one IBVS control step, vservo against machinevision-toolbox-python's ``IBVS``.

The scene is the classic one (Corke, RVC3 §15.2; ``tests/test_servo_classic.py``): a free
camera, four points, the current interaction matrix with exact depth. One *step* is what
the toolbox's ``IBVS.step`` does: project the points, build the interaction matrix, solve
for the camera twist, move the camera, record the history. Both run in this process; each
figure is the best of several repeats (us per step). Then the one-run step on the RV-M1
(``thesis-pose1``), the whole-run time of ``vservo simulate thesis-pose1 --controller ibvs``
in process and as a command, and the run-step of many runs stepped in lockstep
(:func:`vservo.sim.simulate_batch`, the campaign's path), on the free camera and the arm.
Last, the arm kinematics of every step, ``SerialArm.fk_jacobian_batch`` (flange pose and
flange Jacobian) at B = 1 (one run) to 256 (a campaign's lockstep), against
roboticstoolbox-python's ``fkine`` + ``jacobe`` of the same DH model, row by row.

Budgets (issue 11), as ratios against the toolbox's step timed here: one run's IBVS step
>= 20x cheaper on the free camera and >= 8x on the RV-M1; a campaign's IBVS run-step
>= 100x. Run with ``make bench``.
"""

from __future__ import annotations

import contextlib
import io
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPEATS = 5
#: Steps of the long vservo run (the tolerance is unreachable, so it runs until max_time_s).
LONG_RUN_STEPS = 1000
#: Budgets: toolbox step / vservo step.
BUDGET_FREE = 20.0
BUDGET_ARM = 8.0
BUDGET_BATCH = 100.0
#: Batch sizes of the lockstep measurement.
BATCHES = (20, 100, 256)


def _classic_world():  # type: ignore[no-untyped-def]
    from vservo.scenario import parse_scenario
    from vservo.sim import build_world

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_servo_classic import CLASSIC  # the scene, written once

    return build_world(parse_scenario(CLASSIC, source="classic"))


def vservo_step_us() -> float:
    """Best per-step time (us) of the simulator loop over a long IBVS run."""
    from vservo.control import ServoOptions, make_controller
    from vservo.sim import RunSettings, simulate

    world = _classic_world()
    settings = RunSettings(dt_s=1.0, max_time_s=float(LONG_RUN_STEPS), tolerance_px=1e-300)
    best = math.inf
    for _ in range(REPEATS):
        ctrl = make_controller("ibvs", ServoOptions(gain=0.08))
        t0 = time.perf_counter()
        r = simulate(world, ctrl, settings)
        dt = time.perf_counter() - t0
        best = min(best, dt / len(r.t_s))
    return best * 1e6


def vservo_law_us() -> float:
    """Best time (us) of the law alone: update (e, L), solve the twist, integrate the pose."""
    from vservo.control import ControlContext, Observation, ServoOptions, make_controller
    from vservo.linalg import solve_task
    from vservo.sim.executor import exp_step
    from vservo.sim.measure import measure_ideal

    world = _classic_world()
    ctrl = make_controller("ibvs", ServoOptions(gain=0.08))
    ctrl.reset(ControlContext(belief=world.belief, goal=world.goal, dt_s=1.0))
    m = measure_ideal(world, world.T_base_cam_start, np.random.default_rng(0))
    cam = world.belief.camera
    xy = (m.uv_px - [cam.cx, cam.cy]) / [cam.fx, cam.fy]
    obs = Observation(t_s=0.0, uv_px=m.uv_px, xy=xy, Z_m=m.Z_m, q=None, pose_fn=lambda: np.eye(4))
    T = world.T_base_cam_start
    n = 2000
    best = math.inf
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for _ in range(n):
            cmd = ctrl.update(obs)
            x, _ = solve_task(cmd.interaction, cmd.error, 0.0, 1e-9)  # type: ignore[union-attr]
            exp_step(T, -cmd.gain * x)  # type: ignore[union-attr]
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def toolbox_step_us() -> float:
    """Best per-step time (us) of machinevision-toolbox's IBVS.step on the same scene."""
    from machinevisiontoolbox import IBVS, CentralCamera, mkgrid
    from spatialmath import SE3

    cam = CentralCamera.Default(pose=SE3.Trans(1, 1, -3) * SE3.Rz(0.6))
    P = mkgrid(2, side=0.5, pose=SE3.Tz(3))
    p_d = 200 * np.array([[-1, -1, 1, 1], [-1, 1, 1, -1]]) + np.c_[cam.pp]
    ibvs = IBVS(cam, P=P, p_d=p_d, graphics=False, lmbda=0.08)
    best = math.inf
    steps = 84
    for _ in range(REPEATS):
        ibvs.init()
        with contextlib.redirect_stdout(io.StringIO()):
            t0 = time.perf_counter()
            for k in range(steps):
                ibvs.step(k)
            dt = time.perf_counter() - t0
        best = min(best, dt / steps)
    return best * 1e6


def arm_step_us() -> float:
    """Best per-step time (us) of one IBVS run on the RV-M1 (``thesis-pose1``)."""
    from vservo.scenario import load_scenario
    from vservo.sim import simulate_scenario

    sc = load_scenario("thesis-pose1")
    best = math.inf
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        r = simulate_scenario(sc, "ibvs")
        best = min(best, (time.perf_counter() - t0) / len(r.t_s))
    return best * 1e6


def _batch_scenarios(kind: str, n: int) -> list:  # type: ignore[type-arg]
    """``n`` runs around the classic scene (free camera) or thesis-pose1 with model errors
    (arm): starts moved at random (seeded), each run its own errors' seed."""
    import dataclasses

    from vservo.geometry import se3_exp
    from vservo.scenario import parse_scenario

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from scenes import with_errors
    from test_servo_classic import CLASSIC

    rng = np.random.default_rng(11)
    out = []
    if kind == "free":
        sc = parse_scenario(CLASSIC, source="classic")
        for _ in range(n):
            dT = se3_exp(np.r_[rng.normal(0, 0.05, 3), rng.normal(0, 0.03, 3)])
            out.append(dataclasses.replace(sc, T_base_cam_start=sc.T_base_cam_start @ dT))
        return out
    for k in range(n):
        sc = with_errors("thesis-pose1", k)
        assert sc.q_start is not None
        q = sc.q_start + np.radians(rng.uniform(-2.0, 2.0, sc.q_start.size))
        out.append(dataclasses.replace(sc, q_start=q, T_base_cam_start=sc.T_base_cam(q)))
    return out


def batch_run_step_us(kind: str, n: int) -> tuple[float, float]:
    """IBVS run-step (us) of ``n`` runs in lockstep: ``(loop only, with the worlds built)``."""
    from vservo.control import make_controller
    from vservo.sim import build_world, simulate_batch
    from vservo.sim.lockstep import simulate_lockstep
    from vservo.sim.run import scenario_options, settings_from_scenario

    scs = _batch_scenarios(kind, n)
    t0 = time.perf_counter()
    rs = simulate_batch(scs, "ibvs")
    whole = time.perf_counter() - t0
    steps = sum(len(r.t_s) for r in rs)
    worlds = [build_world(s) for s in scs]
    opts = [scenario_options(s) for s in scs]
    t0 = time.perf_counter()
    simulate_lockstep(
        worlds,
        [make_controller("ibvs", o) for o in opts],
        [settings_from_scenario(s, o) for s, o in zip(scs, opts, strict=True)],
        rngs=[np.random.default_rng(w.seed) for w in worlds],
        controller_names=["ibvs"] * n,
        options=[o.as_dict() for o in opts],
    )
    loop = time.perf_counter() - t0
    return 1e6 * loop / steps, 1e6 * whole / steps


def whole_run_s() -> tuple[float, float, int]:
    """``simulate thesis-pose1 --controller ibvs``: in-process run time (s), command time (s)."""
    from vservo.scenario import load_scenario
    from vservo.sim import simulate_scenario

    sc = load_scenario("thesis-pose1")
    simulate_scenario(sc, "ibvs")  # warm up (imports)
    best = math.inf
    steps = 0
    for _ in range(5):
        t0 = time.perf_counter()
        r = simulate_scenario(sc, "ibvs")
        best = min(best, time.perf_counter() - t0)
        steps = len(r.t_s)
    exe = Path(sys.executable).with_name("vservo")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "vservo.cli"]
    t0 = time.perf_counter()
    subprocess.run(
        [*cmd, "simulate", "thesis-pose1", "--controller", "ibvs"], check=True, capture_output=True
    )
    return best, time.perf_counter() - t0, steps


def fk_jacobian_us(B: int) -> tuple[float, float]:
    """Best time (us) of the RV-M1's ``fk_jacobian_batch`` on B rows, and of roboticstoolbox's
    ``fkine`` + ``jacobe`` on one row."""
    import timeit

    import roboticstoolbox as rtb

    from vservo.robots import SerialArm, load_robot

    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    ref = rtb.DHRobot([rtb.RevoluteDH(a=a, alpha=al, d=d, offset=o) for a, al, d, o in arm.dh])
    Q = np.random.default_rng(5).uniform(arm.q_min, arm.q_max, size=(B, arm.dof))
    n = max(50, 5000 // B)
    ours = min(timeit.repeat(lambda: arm.fk_jacobian_batch(Q), number=n, repeat=REPEATS)) / n
    peer = min(
        timeit.repeat(lambda: (ref.fkine(Q[0]), ref.jacobe(Q[0])), number=50, repeat=REPEATS)
    )
    return ours * 1e6, peer / 50 * 1e6


def main() -> int:
    # Interleave the measurements so that a busy machine slows both alike; keep the best.
    ours = law = peer = arm = math.inf
    for _ in range(3):
        ours = min(ours, vservo_step_us())
        law = min(law, vservo_law_us())
        arm = min(arm, arm_step_us())
        peer = min(peer, toolbox_step_us())
    print(
        "IBVS control step, classic scene (4 points, current L, free camera), best of", 3 * REPEATS
    )
    print(f"  vservo simulator loop     {ours:8.1f} us/step")
    print(f"  vservo law only           {law:8.1f} us/step  (update + solve + integrate)")
    print(f"  machinevision-toolbox     {peer:8.1f} us/step  (IBVS.step)")
    print(f"  ratio toolbox / vservo    {peer / ours:8.2f} x  (budget >= {BUDGET_FREE:g} x)")
    print("IBVS control step, one run on the RV-M1 (thesis-pose1)")
    print(f"  vservo simulator loop     {arm:8.1f} us/step")
    print(f"  ratio toolbox / vservo    {peer / arm:8.2f} x  (budget >= {BUDGET_ARM:g} x)")
    run_s, cmd_s, samples = whole_run_s()
    print("vservo simulate thesis-pose1 --controller ibvs")
    print(f"  in process                {run_s * 1e3:8.1f} ms  ({samples} samples, RV-M1 arm)")
    print(
        f"  as a command              {cmd_s * 1e3:8.1f} ms  (with interpreter start and imports)"
    )
    print("IBVS run-step, runs in lockstep (simulate_batch; loop only / with the worlds built)")
    for kind, label in (("free", "free camera, classic scene"), ("arm", "RV-M1, model errors")):
        for n in BATCHES:
            loop_us, whole_us = batch_run_step_us(kind, n)
            peer = min(peer, toolbox_step_us())
            print(
                f"  {label:27s} B = {n:3d}  {loop_us:6.1f} / {whole_us:6.1f} us"
                f"  ratio toolbox / vservo {peer / loop_us:6.1f} / {peer / whole_us:6.1f} x"
                f"  (budget >= {BUDGET_BATCH:g} x)"
            )
    print("RV-M1 flange pose + flange Jacobian (SerialArm.fk_jacobian_batch), best of", REPEATS)
    for n in (1, *BATCHES):
        ours, peer = fk_jacobian_us(n)
        print(
            f"  B = {n:3d}  {ours:7.1f} us/call  {ours / n:6.2f} us/row"
            f"  ratio roboticstoolbox fkine+jacobe / vservo {peer * n / ours:7.1f} x per row"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
