"""Benchmark: near-minimum-time look-then-move on the RV-M1 (plain script, ``make bench``).

1. **Trajectories.** 1000 seeded random rest-to-rest moves, start and goal uniform within the
   joint limits: ruckig's synchronised duration against our analytic minimum-time bound
   (ratio, which should be 1), and the time to plan each (ruckig) against the time to
   evaluate the bound.
2. **Look-then-move.** 1000 seeded random moves around the thesis view (goal within
   +-6 deg of thesis-pose1's goal per joint, start within +-15 deg of it, the target visible
   at both): planning time of one look-then-move (PnP of both views, IK, trajectory), and the
   trajectory duration against the analytic bound.
3. **Peer.** What a user of Corke's Robotics Toolbox would write: ``rtb.jtraj`` (a quintic
   polynomial, all joints together) with the *shortest* duration that respects the same
   limits (peak velocity ``15/8 D/T``, peak acceleration ``10/sqrt(3) D/T^2``), sampled at
   the 0.04 s control period. Printed: how much longer that motion takes than ours, and its
   planning time against ours, both measured here in the same process.

Figures are medians (and percentiles) of per-move wall-clock times on this machine.
"""

from __future__ import annotations

import math
import time

import numpy as np

N_MOVES = 1000
SEED = 20261213
DT_S = 0.04
#: Peak |qd| and |qdd| of the quintic rest-to-rest polynomial of duration T over distance D.
QUINTIC_V = 15.0 / 8.0  # * D / T
QUINTIC_A = 10.0 / math.sqrt(3.0)  # * D / T^2


def _pct(x: list[float], scale: float = 1.0) -> str:
    a = np.asarray(x) * scale
    return (
        f"median {np.median(a):.3f}, p5 {np.percentile(a, 5):.3f}, p95 {np.percentile(a, 95):.3f}"
    )


def trajectories() -> None:
    from vservo.robots import SerialArm, load_robot
    from vservo.trajectory import JointLimits, minimum_time, plan_time_optimal

    arm = load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    lim = JointLimits.from_robot(arm)
    rng = np.random.default_rng(SEED)
    ratios, t_plan, t_bound = [], [], []
    for _ in range(N_MOVES):
        qs = rng.uniform(arm.q_min, arm.q_max)
        qg = rng.uniform(arm.q_min, arm.q_max)
        t0 = time.perf_counter()
        traj = plan_time_optimal(qs, qg, lim)
        t1 = time.perf_counter()
        b = minimum_time(qs, qg, lim)
        t2 = time.perf_counter()
        ratios.append(traj.duration_s / b.duration_s)
        t_plan.append(t1 - t0)
        t_bound.append(t2 - t1)
    print(f"1. {N_MOVES} random RV-M1 moves (uniform in the joint limits, no jerk limit)")
    print(f"   ruckig duration / analytic bound: min {min(ratios):.9f}, max {max(ratios):.9f}")
    print(f"   ruckig plan (ms): {_pct(t_plan, 1e3)}")
    print(f"   analytic bound (ms): {_pct(t_bound, 1e3)}")
    print(f"   ratio plan / bound time: {np.median(t_plan) / np.median(t_bound):.1f}x")


def look_then_move() -> None:
    import roboticstoolbox as rtb

    from vservo.camera import project_points
    from vservo.control.nmt import plan_look_then_move
    from vservo.geometry import invert
    from vservo.scenario import load_scenario
    from vservo.trajectory import JointLimits, minimum_time, plan_time_optimal

    sc = load_scenario("thesis-pose1")
    arm = sc.arm
    assert sc.q_goal is not None
    lim = JointLimits.from_robot(arm)
    rng = np.random.default_rng(SEED + 1)

    def view(q: np.ndarray) -> tuple[np.ndarray, bool]:
        T = invert(arm.fk(q) @ sc.T_flange_cam) @ sc.T_base_object
        uv, vis, _ = project_points(sc.camera, T, sc.target.points_m)
        return uv, bool(np.all(vis))

    t_plan, ratios, t_jtraj, t_ours_traj, slower = [], [], [], [], []
    worst_use = 0.0
    done = tries = 0
    while done < N_MOVES:
        tries += 1
        qg = np.clip(sc.q_goal + np.radians(rng.uniform(-6, 6, 5)), arm.q_min, arm.q_max)
        qs = np.clip(qg + np.radians(rng.uniform(-15, 15, 5)), arm.q_min, arm.q_max)
        uv0, ok0 = view(qs)
        uvd, okd = view(qg)
        if not (ok0 and okd):
            continue
        t0 = time.perf_counter()
        plan = plan_look_then_move(
            arm, sc.camera, sc.T_flange_cam, sc.target.points_m, uv0, uvd, qs
        )
        t_plan.append(time.perf_counter() - t0)
        bound = minimum_time(qs, plan.q_goal, lim).duration_s
        ratios.append(plan.duration_s / bound if bound > 0 else 1.0)
        # Our trajectory alone, planned and sampled at the control period.
        t0 = time.perf_counter()
        plan_time_optimal(qs, plan.q_goal, lim).sample_uniform(DT_S)
        t_ours_traj.append(time.perf_counter() - t0)
        # The peer: the shortest quintic (jtraj) within the same limits, sampled the same way.
        D = np.abs(plan.q_goal - qs)
        T_q = float(
            np.max(np.maximum(QUINTIC_V * D / lim.qd_max, np.sqrt(QUINTIC_A * D / lim.qdd_max)))
        )
        t0 = time.perf_counter()
        n = max(2, math.ceil(T_q / DT_S) + 1)
        tr = rtb.jtraj(qs, plan.q_goal, np.linspace(0.0, T_q, n))
        t_jtraj.append(time.perf_counter() - t0)
        worst_use = max(
            worst_use,
            float(np.max(np.abs(tr.qd) / lim.qd_max)),
            float(np.max(np.abs(tr.qdd) / lim.qdd_max)),
        )
        slower.append(T_q / plan.duration_s if plan.duration_s > 0 else 1.0)
        done += 1
    print(
        f"2. {N_MOVES} look-then-move plans around the thesis view ({tries} draws for visibility)"
    )
    print(f"   planning time, PnP x2 + IK + trajectory (ms): {_pct(t_plan, 1e3)}")
    print(f"   trajectory duration / analytic bound: min {min(ratios):.9f}, max {max(ratios):.9f}")
    print("3. peer: rtb.jtraj quintic at its shortest duration within the same limits")
    print(f"   its limit usage (max of |qd|/qd_max, |qdd|/qdd_max): {worst_use:.4f}")
    print(f"   its duration / ours (time-optimal): {_pct(slower)}")
    print(f"   jtraj sampled at {DT_S} s (ms): {_pct(t_jtraj, 1e3)}")
    print(f"   ours, plan_time_optimal + sample_uniform (ms): {_pct(t_ours_traj, 1e3)}")
    print(
        f"   ratio our trajectory time / jtraj's: {np.median(t_ours_traj) / np.median(t_jtraj):.2f}x"
    )


#: Section 4: the model errors of the goals (3 % focal length, 5 mm and 2 deg hand-eye,
#: 0.5 px noise), one seed per run.
ERRORS_TOML = """
[errors]
intrinsics_scale = 1.03
flange_to_camera_error = {{ xyz_m = [0.003, 0.004, 0.0], rpy_deg = [2.0, 0.0, 0.0] }}
pixel_noise_px = 0.5
seed = {seed}
"""
N_SEEDS = 20


def fast_vs_nmt() -> None:
    from importlib import resources

    from vservo.scenario import parse_scenario
    from vservo.sim import simulate_scenario

    print(f"4. fast vs NMT with model errors, {N_SEEDS} noise seeds per scenario")
    for name in ("thesis-pose1", "thesis-pose2"):
        text = resources.files("vservo.scenarios").joinpath(f"{name}.toml").read_text()
        ratios, nmt_err, fast_err, fast_t, nmt_t = [], [], [], [], []
        converged = 0
        for seed in range(1, N_SEEDS + 1):
            sc = parse_scenario(text + ERRORS_TOML.format(seed=seed), source=name)
            nmt = simulate_scenario(sc, "nmt")
            t_nmt = nmt.extra["vision_latency_s"] + nmt.extra["trajectory_duration_s"]
            fast = simulate_scenario(sc, "fast")
            nmt_err.append(nmt.final_pixel_error_px)
            nmt_t.append(t_nmt)
            if fast.converged and fast.convergence_time_s is not None:
                converged += 1
                ratios.append(fast.convergence_time_s / t_nmt)
                fast_t.append(fast.convergence_time_s)
                fast_err.append(fast.final_pixel_error_px)
        within = sum(r <= 1.3 for r in ratios)
        print(f"   {name}: NMT {_pct(nmt_t)} s, ends {_pct(nmt_err)} px off")
        print(
            f"   {name}: fast converged {converged}/{N_SEEDS}, time {_pct(fast_t)} s, final {_pct(fast_err)} px"
        )
        print(
            f"   {name}: fast / NMT time {_pct(ratios)}, max {max(ratios):.3f}; "
            f"within 1.3x: {within}/{N_SEEDS}"
        )


def main() -> None:
    trajectories()
    look_then_move()
    fast_vs_nmt()


if __name__ == "__main__":
    main()
