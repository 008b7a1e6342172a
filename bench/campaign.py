"""Benchmark: the campaign of docs/campaign.md, against the per-run loop and the toolbox.

1. The campaign: ``--starts`` starts (default 1000) x ibvs, pbvs, hvs, nmt, fast on
   thesis-pose1 within 15 deg, realistic errors, seed 0, on the local engine with every
   core: wall time, run-steps per second (a run-step is one control period simulated,
   ``simulated_time_s / dt_s`` summed over the runs), and the summary table.
2. IBVS alone, in this process: the same starts (at most one chunk of the default size) as
   one campaign (``workers = 1``, the batches of ``vservo.campaign.rows.simulate_runs``; best
   of a few repeats), of which the lockstep loop alone (``simulate_lockstep`` on the built
   worlds) and the rest (drawing the starts, building the runs' scenarios and worlds, rows,
   Parquet parts), and as the per-run loop (``simulate_scenario`` called run by run), us per
   run-step, and machinevision-toolbox's ``IBVS.step`` timed in this process
   (``bench/servo_step.py``'s scene): the ratios toolbox step / campaign run-step and per-run
   loop / campaign run-step.

Run with ``make bench`` (the whole campaign: under a minute on the 2-core development
machine, chunks of 256 starts stepped in lockstep) or smaller: ``python bench/campaign.py
--starts 20``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

CONTROLLERS = ("ibvs", "pbvs", "hvs", "nmt", "fast")
SCENARIO = "thesis-pose1"
SPREAD_DEG = 15.0
SEED = 0
#: Repeats of section 2's campaign and loop (the best is kept).
REPEATS = 3


def _params(starts: int, controllers: tuple[str, ...]):  # type: ignore[no-untyped-def]
    from vservo.campaign.plan import CampaignParams, load_campaign_scenario, realistic_errors

    scenario, text, base = load_campaign_scenario(SCENARIO)
    params = CampaignParams(
        scenario_ref=SCENARIO,
        scenario_text=text,
        controllers=controllers,
        starts=starts,
        spread_deg=SPREAD_DEG,
        spread_m=0.0,
        errors=realistic_errors(),
        seed=SEED,
        scenario_base_dir=base,
    )
    return params, scenario


def _run_steps(rows: list[dict], dt_s: float) -> int:  # type: ignore[type-arg]
    return sum(round(r["simulated_time_s"] / dt_s) for r in rows)


def _progress(p) -> None:  # type: ignore[no-untyped-def]
    if p.done == p.total or p.done % 25 == 0:
        print(f"   {p.done}/{p.total} runs, {p.elapsed_s:.0f} s", file=sys.stderr, flush=True)


def whole_campaign(starts: int, workers: int | None) -> None:
    from vservo.campaign.runner import run_campaign
    from vservo.campaign.store import read_manifest, read_results
    from vservo.campaign.summary import format_summary, summarize

    params, scenario = _params(starts, CONTROLLERS)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "campaign"
        t0 = time.perf_counter()
        outcome = run_campaign(params, scenario, out, workers=workers, on_progress=_progress)
        wall = time.perf_counter() - t0
        rows = read_results(out).to_pylist()
        acc = read_manifest(out)["plan"]["acceptance_rate"]
    steps = _run_steps(rows, scenario.sim.dt_s)
    print(
        f"1. campaign: {starts} starts x {', '.join(CONTROLLERS)} on {SCENARIO} "
        f"(+-{SPREAD_DEG:g} deg, realistic errors, seed {SEED}); starts accepted "
        f"{100 * acc:.1f} % of draws"
    )
    print(
        f"   {outcome.ran} runs in {wall:.1f} s wall ({outcome.ran / wall:.2f} runs/s), "
        f"{steps} run-steps, {steps / wall:,.0f} run-steps/s"
    )
    print(format_summary(summarize(rows, CONTROLLERS, total_runs=params.n_runs)))


def _loop_only_s(scenarios: list) -> float:  # type: ignore[type-arg]
    """Time (s) of the lockstep loop alone on ``scenarios`` (worlds built beforehand)."""
    import numpy as np

    from vservo.control import make_controller
    from vservo.sim.lockstep import simulate_lockstep
    from vservo.sim.run import scenario_options, settings_from_scenario
    from vservo.sim.world import build_worlds

    worlds = build_worlds(scenarios)
    opts = [scenario_options(s) for s in scenarios]
    controllers = [make_controller("ibvs", o) for o in opts]
    settings = [settings_from_scenario(s, o) for s, o in zip(scenarios, opts, strict=True)]
    t0 = time.perf_counter()
    simulate_lockstep(
        worlds,
        controllers,
        settings,
        rngs=[np.random.default_rng(w.seed) for w in worlds],
        controller_names=["ibvs"] * len(worlds),
        options=[o.as_dict() for o in opts],
        series="last",  # as a campaign's batches
    )
    return time.perf_counter() - t0


def ibvs_ratios(starts: int) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from servo_step import toolbox_step_us
    from vservo.campaign.plan import DEFAULT_CHUNK_STARTS, run_scenarios
    from vservo.campaign.runner import plan_campaign, run_campaign
    from vservo.campaign.store import read_results
    from vservo.sim import simulate_scenario

    n = min(starts, DEFAULT_CHUNK_STARTS)
    params, scenario = _params(n, ("ibvs",))
    simulate_scenario(scenario, "ibvs")  # warm up imports and caches
    t_campaign = t_lockstep = float("inf")
    for _ in range(REPEATS):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "ibvs"
            t0 = time.perf_counter()
            run_campaign(params, scenario, out, workers=1)
            t_campaign = min(t_campaign, time.perf_counter() - t0)
            rows = read_results(out).to_pylist()
    steps = _run_steps(rows, scenario.sim.dt_s)
    scenarios = run_scenarios(scenario, plan_campaign(params, scenario).draws)
    for _ in range(REPEATS):
        t_lockstep = min(t_lockstep, _loop_only_s(scenarios))
    t0 = time.perf_counter()
    for s in scenarios:
        simulate_scenario(s, "ibvs")
    t_loop = time.perf_counter() - t0
    peer_us = toolbox_step_us()
    ours_us = 1e6 * t_campaign / steps
    lockstep_us = 1e6 * t_lockstep / steps
    loop_us = 1e6 * t_loop / steps
    print(f"2. IBVS, {n} starts of the campaign (one chunk), {steps} run-steps, one process")
    print(f"   campaign (workers = 1)        {ours_us:8.1f} us per run-step, of which")
    print(f"     the lockstep loop           {lockstep_us:8.1f} us")
    print(f"     the rest (set-up, rows)     {ours_us - lockstep_us:8.1f} us")
    print(f"   per-run loop                  {loop_us:8.1f} us per run-step")
    print(f"   machinevision-toolbox         {peer_us:8.1f} us per IBVS.step (free camera)")
    print(f"   ratio toolbox / campaign      {peer_us / ours_us:8.2f} x  (budget >= 100 x)")
    print(f"   ratio per-run loop / campaign {loop_us / ours_us:8.2f} x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=1000, help="starts (default 1000)")
    ap.add_argument("--workers", type=int, help="local worker processes (default: every core)")
    args = ap.parse_args()
    whole_campaign(args.starts, args.workers)
    ibvs_ratios(args.starts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
