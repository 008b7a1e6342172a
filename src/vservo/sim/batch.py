"""Many runs at once: :func:`simulate_batch`, the API a campaign calls.

``simulate_batch(scenarios, controller, options=..., seeds=...)`` returns, in order, the
:class:`~vservo.sim.result.RunResult` of each scenario, each equal to the run of that
scenario alone::

    simulate_scenario(scenario, controller, scenario_options(scenario, options),
                      rng=None if seeds is None else np.random.default_rng(seeds[i]))

(status, steps, convergence time, final errors and every time series, bit for bit: a run's
numbers never depend on the other runs of the batch, their number or their order). With
``series="last"`` (a campaign's call) each result's time series is the last sample of that
run's series.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vservo.control.base import Controller, make_controller
from vservo.errors import InputError
from vservo.robots import SerialArm
from vservo.scenario import Scenario
from vservo.sim.lockstep import SERIES, simulate_lockstep, supports_lockstep
from vservo.sim.measure import get_measure
from vservo.sim.record import last_sample
from vservo.sim.result import RunResult
from vservo.sim.run import (
    RunSettings,
    scenario_options,
    settings_from_scenario,
    simulate,
)
from vservo.sim.world import World, build_worlds

#: Most runs stepped together (a larger group is cut in pieces of this size).
MAX_LOCKSTEP = 256


def simulate_batch(
    scenarios: Sequence[Scenario],
    controller: str,
    *,
    options: Mapping[str, Any] | None = None,
    seeds: Sequence[int] | None = None,
    series: str = "all",
) -> list[RunResult]:
    """Run ``controller`` on every scenario; results in the order of ``scenarios``.

    Runs of a law with a batched form (``ibvs``, ``pbvs``, ``hvs``) on the ideal
    measurement are grouped (same robot model, number of points, control period and options
    but for the gain) and stepped in lockstep (:mod:`vservo.sim.lockstep`); the others
    (``nmt``, ``fast``, rendered vision, lens distortion) run one by one. Either way each
    result is that of the scenario alone (module docstring).

    Parameters
    ----------
    scenarios:
        The runs' scenarios (each with its own start, ``[errors]``, ``[sim]`` and
        ``[controller]`` table).
    controller:
        A registered controller name (``ibvs``, ``pbvs``, ``hvs``, ``nmt``, ``fast``, ...).
    options:
        Controller options applied on top of each scenario's ``[controller]`` table
        (non-None entries win, as on the command line); None: the scenarios' own.
    seeds:
        One noise seed per scenario, used as if it were the scenario's ``seed`` (the run's
        generator is ``numpy.random.default_rng(seeds[i])``); None: the scenarios' seeds.
    series:
        ``"all"``: every result holds its whole time series; ``"last"``: its last sample only
        (status, steps, times, messages, final errors and extras as with ``"all"``; what a
        campaign keeps of a run: the lockstep loop then records nothing else).
    """
    if seeds is not None and len(seeds) != len(scenarios):
        raise InputError(f"seeds: {len(seeds)} given for {len(scenarios)} scenarios")
    if series not in SERIES:
        raise InputError(f"series: {series!r}: must be one of {', '.join(SERIES)}")
    out: list[RunResult | None] = [None] * len(scenarios)
    groups: dict[tuple[Any, ...], list[tuple[int, _Run]]] = {}
    all_opts = [scenario_options(sc, options) for sc in scenarios]
    worlds = build_worlds(scenarios)  # the desired views of all the runs refined together
    for i, (sc, opts, world) in enumerate(zip(scenarios, all_opts, worlds, strict=True)):
        ctrl = make_controller(controller, opts)
        settings = settings_from_scenario(sc, opts)
        measure = get_measure(sc.sim.vision)
        rng = np.random.default_rng(world.seed if seeds is None else int(seeds[i]))
        run = _Run(world, ctrl, settings, rng, opts.as_dict())
        if supports_lockstep(world, ctrl, measure):
            groups.setdefault(_group_key(run), []).append((i, run))
        else:
            result = simulate(
                world,
                ctrl,
                settings,
                measure=measure,
                rng=rng,
                controller_name=controller,
                options=run.options,
            )
            out[i] = last_sample(result) if series == "last" else result
    for members in groups.values():
        for lo in range(0, len(members), MAX_LOCKSTEP):
            part = members[lo : lo + MAX_LOCKSTEP]
            results = simulate_lockstep(
                [r.world for _, r in part],
                [r.controller for _, r in part],
                [r.settings for _, r in part],
                rngs=[r.rng for _, r in part],
                controller_names=[controller] * len(part),
                options=[r.options for _, r in part],
                series=series,
            )
            for (i, _), res in zip(part, results, strict=True):
                out[i] = res
    assert all(r is not None for r in out)
    return [r for r in out if r is not None]


@dataclass(frozen=True)
class _Run:
    world: World
    controller: Controller
    settings: RunSettings
    rng: np.random.Generator
    options: dict[str, Any]


def _group_key(run: _Run) -> tuple[Any, ...]:
    """Runs with equal keys can be stepped together: law and options (but the gain), robot
    model, number of points, control period, solver settings."""
    opts = {k: v for k, v in run.options.items() if k != "gain"}
    robot = run.world.robot
    if isinstance(robot, SerialArm):
        rkey: tuple[Any, ...] = (
            robot.name,
            robot.dh.tobytes(),
            robot.q_min.tobytes(),
            robot.q_max.tobytes(),
            robot.qd_max.tobytes(),
        )
    else:
        rkey = ("free-camera",)
    s = run.settings
    return (
        type(run.controller),
        json.dumps(opts, sort_keys=True, default=repr),
        rkey,
        len(run.world.points_obj_m),
        s.dt_s,
        s.damping,
        s.singular_rcond,
    )
