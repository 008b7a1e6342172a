"""simulate_batch: each run equals the same scenario simulated alone, bit for bit.

Runs of ibvs, pbvs and hvs in a batch are stepped in lockstep (sim/lockstep.py) with other
runs that end at other times, for other reasons, with other gains, errors and noise; alone,
the same scenario is a batch of one. nmt and fast run one by one inside the batch API.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenes import classic_toml, with_errors
from vservo.control.ibvs import point_interaction_batch
from vservo.errors import InputError
from vservo.scenario import Scenario, load_scenario, parse_scenario
from vservo.sim import RunResult, Status, simulate_batch, simulate_scenario
from vservo.sim.run import scenario_options
from vservo.sim.world import _least_squares, build_world, build_worlds


def _assert_same_run(a: RunResult, b: RunResult) -> None:
    """Bit for bit: status, counts, times, final errors and every time series."""
    assert a.status is b.status, (a.message, b.message)
    assert a.message == b.message
    assert a.steps == b.steps
    assert a.convergence_time_s == b.convergence_time_s
    for name in ("final_pixel_error_px", "final_position_error_m", "final_orientation_error_rad"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)  # NaN too
    for name in ("t_s", "q", "qd", "T_base_cam", "features_px", "error_px", "twist_cam"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


def _short(sc: Scenario, max_time_s: float = 6.0, **sim: float) -> Scenario:
    return dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, max_time_s=max_time_s, **sim))


def _started(name: str, seed: int, dq_deg: list[float]) -> Scenario:
    """A built-in scenario with model errors and its start moved by ``dq_deg``."""
    sc = with_errors(name, seed)
    assert sc.q_start is not None
    q = sc.q_start + np.radians(dq_deg)
    return dataclasses.replace(sc, q_start=q, T_base_cam_start=sc.T_base_cam(q))


@pytest.fixture(scope="module")
def arm_runs() -> list[Scenario]:
    return [
        _short(load_scenario("thesis-pose1")),
        _short(dataclasses.replace(with_errors("thesis-pose1", 3), controller={"gain": 1.4})),
        _short(with_errors("thesis-pose2", 11), tolerance_px=0.5),
        _short(_started("thesis-pose1", 5, [4.0, -3.0, 2.0, 5.0, -6.0])),  # a point lost
        _short(_started("thesis-pose1", 5, [2.0, -1.5, 1.0, 2.0, -3.0]), max_time_s=2.0),
        _short(with_errors("thesis-pose2", 4), dt_s=0.05),  # another period: another group
    ]


@pytest.mark.parametrize("controller", ["ibvs", "pbvs", "hvs"])
def test_lockstep_batch_equals_runs_alone_on_the_arm(
    controller: str, arm_runs: list[Scenario]
) -> None:
    batch = simulate_batch(arm_runs, controller)
    assert len(batch) == len(arm_runs)
    for sc, r in zip(arm_runs, batch, strict=True):
        _assert_same_run(r, simulate_scenario(sc, controller, scenario_options(sc)))
    # The batch mixes runs that end differently, at different times.
    statuses = {r.status for r in batch}
    assert Status.FEATURES_LOST in statuses and len(statuses) >= 2
    assert len({len(r.t_s) for r in batch}) >= 3


def test_per_run_laws_in_a_batch_equal_runs_alone() -> None:
    runs = [load_scenario("thesis-pose1"), with_errors("thesis-pose2", 11)]
    for controller in ("nmt", "fast"):
        for sc, r in zip(runs, simulate_batch(runs, controller), strict=True):
            _assert_same_run(r, simulate_scenario(sc, controller))


def test_batch_equals_runs_alone_on_the_free_camera_with_seeds_and_options() -> None:
    sc = parse_scenario(
        classic_toml(dt_s=1.0, max_time_s=150.0, tolerance_px=0.5, gain=0.08)
        + "[errors]\nintrinsics_scale = 1.02\npixel_noise_px = 0.3\n",
        source="classic+noise",
    )
    seeds = [5, 6, 5]
    opts = {"gain": 0.1}
    for controller in ("ibvs", "pbvs", "hvs"):
        batch = simulate_batch([sc, sc, sc], controller, options=opts, seeds=seeds)
        for seed, r in zip(seeds, batch, strict=True):
            alone = simulate_scenario(
                sc, controller, scenario_options(sc, opts), rng=np.random.default_rng(seed)
            )
            _assert_same_run(r, alone)
            assert r.options["gain"] == 0.1
        _assert_same_run(batch[0], batch[2])  # same seed, same run
        assert not np.array_equal(batch[0].features_px, batch[1].features_px)


def test_literature_counts_through_the_batch() -> None:
    """The classic scene's counts (tests/test_servo_classic.py) with a batch of the laws."""
    sc = parse_scenario(
        classic_toml(dt_s=1.0, max_time_s=1000.0, tolerance_px=0.5, gain=0.08), source="c"
    )
    faster = dataclasses.replace(sc, controller={"gain": 0.2})  # same lockstep group
    r = simulate_batch([sc, faster, sc], "ibvs")
    assert [r[0].steps, r[2].steps] == [84, 84]
    assert r[1].converged and r[1].steps < 40
    assert simulate_batch([sc], "pbvs")[0].steps == 107
    assert simulate_batch([sc], "hvs")[0].steps == 92


def test_batch_checks_its_seeds() -> None:
    with pytest.raises(InputError, match="seeds"):
        simulate_batch([load_scenario("thesis-pose1")], "ibvs", seeds=[1, 2])


def test_worlds_built_together_equal_worlds_built_alone(arm_runs: list[Scenario]) -> None:
    """build_worlds refines the desired views of all runs at once (and shares the forward
    kinematics at equal joints): every world equals the one build_world makes alone."""
    free = parse_scenario(classic_toml(dt_s=1.0, max_time_s=10.0, tolerance_px=0.5), source="c")
    scenarios = [*arm_runs, free, arm_runs[1], free]
    for sc, w in zip(scenarios, build_worlds(scenarios), strict=True):
        alone = build_world(sc)
        for name in ("T_base_cam_start", "T_base_cam_goal", "T_flange_cam", "goal_uv_px"):
            np.testing.assert_array_equal(getattr(w, name), getattr(alone, name), err_msg=name)
        for name in ("uv_px", "xy", "Z_m", "T_camd_obj"):
            np.testing.assert_array_equal(
                getattr(w.goal, name), getattr(alone.goal, name), err_msg=name
            )
        c, ca = w.camera, alone.camera
        assert (c.fx, c.fy, c.cx, c.cy) == (ca.fx, ca.fy, ca.cx, ca.cy)
        assert (w.pixel_noise_px, w.seed) == (alone.pixel_noise_px, alone.seed)


def test_pose_refinement_rows_do_not_depend_on_a_singular_row() -> None:
    """A run whose normal matrix is singular takes the SVD path alone: the other rows keep
    the result they have in a batch of one."""
    rng = np.random.default_rng(3)
    L = point_interaction_batch(rng.uniform(-0.2, 0.2, (3, 4, 2)), rng.uniform(0.3, 0.6, (3, 4)))
    L[1] = 0.0  # no information at all: L^T L = 0
    r = rng.normal(size=(3, 8))
    with pytest.raises(np.linalg.LinAlgError):  # the batch cannot take the normal equations
        np.linalg.solve(L.transpose(0, 2, 1) @ L, r[:, :6, None])
    together = _least_squares(L, r)
    for b in range(3):
        np.testing.assert_array_equal(together[b], _least_squares(L[b : b + 1], r[b : b + 1])[0])
    for b in (0, 2):  # and they are the least-squares solutions
        np.testing.assert_allclose(together[b], np.linalg.lstsq(L[b], r[b])[0], rtol=1e-9)


@pytest.mark.parametrize("controller", ["ibvs", "hvs", "nmt"])
def test_last_sample_series_is_the_end_of_the_whole_series(
    controller: str, arm_runs: list[Scenario]
) -> None:
    """series="last" (a campaign's batches): each result is the whole run's, its series
    cut to the last sample, in lockstep (ibvs, hvs) and run by run (nmt)."""
    whole = simulate_batch(arm_runs, controller)
    last = simulate_batch(arm_runs, controller, series="last")

    def extra(r: RunResult) -> dict[str, object]:  # but the wall-clock planning time
        return {k: v for k, v in r.extra.items() if k != "planning_time_s"}

    for a, b in zip(whole, last, strict=True):
        assert (b.status, b.message, b.steps, b.convergence_time_s, extra(b)) == (
            a.status,
            a.message,
            a.steps,
            a.convergence_time_s,
            extra(a),
        )
        for name in ("t_s", "q", "qd", "T_base_cam", "features_px", "error_px", "twist_cam"):
            x, y = getattr(a, name), getattr(b, name)
            if x is None:
                assert y is None, name
            else:
                np.testing.assert_array_equal(y, x[-1:], err_msg=name)
    with pytest.raises(InputError, match="series"):
        simulate_batch(arm_runs[:1], controller, series="first")
