"""Run a campaign: plan it, then execute its chunks on an engine and write each part.

Engines (:data:`ENGINES`):

* ``local`` with ``workers = 1``: the chunks run in this process, one after the other;
* ``local`` with ``workers > 1``: a :class:`concurrent.futures.ProcessPoolExecutor` of that
  many processes, started with ``spawn`` (no state inherited from the parent);
* ``dask``: the chunks go to an existing ``dask.distributed`` cluster (``scheduler`` its
  address, ``tcp://HOST:PORT``); its workers need vservo installed (``docs/campaign.md``).

Whatever the engine, the chunks, their runs and their inputs are the same (fixed by the
run index, :mod:`vservo.campaign.plan`), so the rows are the same. This process writes every
part (:mod:`vservo.campaign.store`): workers need no shared file system. Progress is
reported through a callback; nothing here prints.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vservo.campaign.plan import (
    CampaignParams,
    Chunk,
    StartDraw,
    StartSampler,
    interleaved,
    make_chunks,
)
from vservo.campaign.rows import ChunkTask, run_chunk
from vservo.campaign.store import open_store, write_part
from vservo.errors import InputError, TaskError
from vservo.scenario import Scenario

ENGINES: tuple[str, ...] = ("local", "dask")


@dataclass(frozen=True)
class Plan:
    """The draws of every start and how many candidates they took."""

    draws: tuple[StartDraw, ...]
    candidates: int

    @property
    def acceptance_rate(self) -> float:
        return len(self.draws) / self.candidates if self.candidates else 1.0

    def info(self) -> dict[str, Any]:
        return {
            "starts": len(self.draws),
            "candidates_drawn": self.candidates,
            "acceptance_rate": self.acceptance_rate,
        }


def plan_campaign(params: CampaignParams, scenario: Scenario) -> Plan:
    """Draw every start (:func:`vservo.campaign.plan.draw_start`)."""
    sampler = StartSampler(params, scenario)
    draws = tuple(sampler.draw(i) for i in range(params.starts))
    return Plan(draws, sum(d.attempts for d in draws))


@dataclass(frozen=True)
class Progress:
    """Where a campaign is: runs done (including those found done on resume) of the total."""

    done: int
    total: int
    skipped: int
    counts: Mapping[str, int]
    elapsed_s: float


@dataclass(frozen=True)
class CampaignOutcome:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    total_runs, ran, skipped:
        Runs of the campaign, run now, found already written (``--resume``).
    counts:
        Status -> runs, of the runs done now.
    failed:
        One message per chunk that raised (its runs are not written).
    acceptance_rate:
        Accepted start draws / candidates drawn.
    wall_time_s:
        Time spent running chunks (s).
    """

    total_runs: int
    ran: int
    skipped: int
    counts: Mapping[str, int]
    failed: tuple[str, ...]
    acceptance_rate: float
    wall_time_s: float
    details: Mapping[str, Any] = field(default_factory=dict)


ProgressFn = Callable[[Progress], None]


def _tasks(
    params: CampaignParams, scenario: Scenario, plan: Plan, chunks: Sequence[Chunk]
) -> list[ChunkTask]:
    return [
        ChunkTask(scenario, c, params.starts, plan.draws[c.start_lo : c.start_hi]) for c in chunks
    ]


def _local_results(tasks: Sequence[ChunkTask], workers: int) -> Iterator[tuple[ChunkTask, Any]]:
    """``(task, rows or exception)`` as chunks finish, on this machine."""
    if workers <= 1:
        for t in tasks:
            try:
                yield t, run_chunk(t)
            except Exception as exc:  # a bug in a law must not lose the other chunks
                yield t, exc
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(run_chunk, t): t for t in tasks}
        try:
            for fut in as_completed(futures):
                error = fut.exception()
                yield futures[fut], error if error is not None else fut.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _dask_client(scheduler: str) -> Any:
    """A ``distributed.Client`` of the cluster at ``scheduler`` (connected before any file)."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError(
            "--engine dask needs dask.distributed: pip install 'vservo[dask]'"
        ) from None
    try:
        return Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise TaskError(f"--scheduler {scheduler}: cannot connect: {exc}") from None


def _dask_results(tasks: Sequence[ChunkTask], client: Any) -> Iterator[tuple[ChunkTask, Any]]:
    """``(task, rows or exception)`` as chunks finish on a dask.distributed cluster."""
    from distributed import as_completed

    try:
        futures = client.map(run_chunk, list(tasks), pure=False)
        task_of = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        for fut in as_completed(futures):
            t = task_of[fut.key]
            try:
                yield t, fut.result()
            except Exception as exc:
                yield t, exc
            fut.release()
    finally:
        client.close()


def run_campaign(
    params: CampaignParams,
    scenario: Scenario,
    out_dir: Path,
    *,
    engine: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    on_progress: ProgressFn | None = None,
) -> CampaignOutcome:
    """Run (or resume) the campaign ``params`` on ``scenario``, writing parts in ``out_dir``.

    ``workers`` (local engine) defaults to the processors this process may use.
    """
    if engine not in ENGINES:
        raise InputError(f"--engine {engine!r}: must be one of {', '.join(ENGINES)}")
    if engine == "dask" and not scheduler:
        raise InputError("--engine dask needs --scheduler tcp://HOST:PORT")
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    plan = plan_campaign(params, scenario)
    client = _dask_client(str(scheduler)) if engine == "dask" else None
    try:
        done_chunks = open_store(out_dir, params, resume=resume, plan_info=plan.info())
    except BaseException:
        if client is not None:
            client.close()
        raise
    chunks = make_chunks(params)
    todo = [c for c in interleaved(chunks) if c.index not in done_chunks]
    total = params.n_runs
    skipped = total - sum(c.start_hi - c.start_lo for c in todo)
    counts: Counter[str] = Counter()
    failed: list[str] = []
    done = skipped
    t0 = time.perf_counter()

    def report() -> None:
        if on_progress is not None:
            on_progress(Progress(done, total, skipped, dict(counts), time.perf_counter() - t0))

    report()
    tasks = _tasks(params, scenario, plan, todo)
    results = (
        _dask_results(tasks, client)
        if client is not None
        else _local_results(tasks, min(workers, max(1, len(tasks))))
    )
    for task, rows in results:
        c = task.chunk
        if isinstance(rows, BaseException):
            failed.append(
                f"chunk {c.index} ({c.controller}, starts {c.start_lo}-{c.start_hi - 1}): "
                f"{type(rows).__name__}: {rows}"
            )
            continue
        write_part(out_dir, c.index, rows)
        counts.update(r["status"] for r in rows)
        done += len(rows)
        report()
    return CampaignOutcome(
        total_runs=total,
        ran=done - skipped,
        skipped=skipped,
        counts=dict(counts),
        failed=tuple(failed),
        acceptance_rate=plan.acceptance_rate,
        wall_time_s=time.perf_counter() - t0,
        details=plan.info(),
    )
