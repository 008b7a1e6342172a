"""Benchmark: RV-M1 kinematics against roboticstoolbox-python in the same process.

Times forward kinematics, the base Jacobian and inverse kinematics per call (median of
repeated batches) for vservo and for roboticstoolbox-python's DHRobot built from the same DH
table, and prints the ratio vservo / peer (below 1: vservo is faster). For IK the peer is
rtb's numerical ``ikine_LM`` (rtb has no closed form for this arm), so the ratio also says
what the closed form buys.

Run: python bench/kinematics.py
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
import roboticstoolbox as rtb

import vservo
from vservo.robots import SerialArm

REPEATS = 7
N_CALLS = 2000


def per_call_us(fn: Callable[[np.ndarray], object], qs: np.ndarray, n: int = N_CALLS) -> float:
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for i in range(n):
            fn(qs[i % len(qs)])
        times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)


def main() -> None:
    arm = vservo.load_robot("rv-m1")
    assert isinstance(arm, SerialArm)
    peer = rtb.DHRobot(
        [
            rtb.RevoluteDH(a=a, alpha=al, d=d, offset=off, qlim=[lo, hi])
            for (a, al, d, off), lo, hi in zip(arm.dh, arm.q_min, arm.q_max, strict=True)
        ]
    )
    rng = np.random.default_rng(0)
    qs = rng.uniform(arm.q_min, arm.q_max, size=(256, 5))
    Ts = [arm.fk(q) for q in qs]

    rows = [
        ("fk", per_call_us(arm.fk, qs), per_call_us(lambda q: peer.fkine(q).A, qs)),
        (
            "jacobian (base)",
            per_call_us(arm.jacobian, qs),
            per_call_us(peer.jacob0, qs),
        ),
    ]
    idx = iter(range(10**9))
    ik_ours = per_call_us(lambda q: arm.ik(Ts[next(idx) % len(Ts)], q_near=q), qs, n=500)
    idx2 = iter(range(10**9))
    # rtb's LM solves a 6-DOF pose task; give it a 5-DOF mask (drop rotation about z of the
    # base frame is not exact for this arm, so weight orientation lightly as rvm1.md S8 does)
    mask = [1, 1, 1, 0.1, 0.1, 0.1]
    ik_peer = per_call_us(
        lambda q: peer.ikine_LM(Ts[next(idx2) % len(Ts)], q0=q, mask=mask), qs, n=100
    )
    rows.append(("ik (closed form vs LM)", ik_ours, ik_peer))

    print(f"RV-M1 kinematics, us per call (median of {REPEATS} batches)")
    print(f"{'operation':<24} {'vservo':>10} {'rtb':>10} {'ratio':>8}")
    for name, ours, theirs in rows:
        print(f"{name:<24} {ours:10.1f} {theirs:10.1f} {ours / theirs:8.2f}")


if __name__ == "__main__":
    main()
