"""Executors of independent draws: where each draw's chain runs.

A draw is a plain function call ``job(cfg, out, seed, force=..., verify=..., log=...)`` that writes
``DIR/seed-K/``; an executor only decides where it runs and gathers which draws failed.

``local`` (the default): the draws on this machine, so an error stops the run as any stage's error does. With
``parallel_draws`` 1 one after another in this process; 0 (the default) one spawned process per thread the run
may use, up to one per draw, the threads split among them (draws left over after the full rounds run in this
process on every thread) (``pipeline.runtime.parallel``: on 2 cores two tiny
models side by side on 1 thread each beat one after the other on 2 threads, since their ops are too small to
split); N at most N processes. A draw's result depends on its thread count (float rounding), not on its neighbour.
Each line a draw prints starts with its directory's name.

``ray``: each draw one Ray task (``pip install -e ".[ray]"``), on the cluster at ``ray_address``, or with it empty
on a local instance started for the run (every usable core, no dashboard) and shut down after it. Ray is imported
only here, so the pipeline runs without it. What a task asks of the cluster:

* CPUs: ``ray_cpus_per_draw``, or ``threads``, or 1 when both are 0; the draw runs with ``threads`` torch threads,
  or with as many as its task holds when ``threads`` is 0. Ray reserves the cores, so the draws side by side
  never take more than the cluster has, and the load-adapted count of ``threads: 0`` would only chase the other
  draws' load.
* GPUs: ``ray_gpus_per_draw`` (a fraction shares one GPU between draws; Ray sets the task's
  ``CUDA_VISIBLE_DEVICES``).

Every worker writes ``DIR/seed-K/`` exactly as ``local`` does, so ``DIR`` must be on a file system that the
cluster's nodes share, and the nodes need this package installed. A draw logs to ``DIR/seed-K/draw.log`` (each
attempt appended under a header) rather than to the driver: two draws' lines interleaved in one stream are hard
to read, and the driver prints one line per draw as it starts and ends. A draw whose task raised or whose worker
died is retried once (a stage it left half-written has no ``DONE`` and is removed when the retry starts it,
``pipeline.runtime.rundir.start_stage``); failing again, it is returned by seed with one line of why, and the run
keeps the other draws.

A run of one draw (no ``seeds``) runs in this process whatever the executor: there is nothing to distribute.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

EXECUTORS = ("local", "ray")
RETRIES = 1  # a failed draw runs once more before it is reported
RAY_MISSING = 'executor: ray is not installed (pip install -e ".[ray]")'
# test-only: ``SEED:STAGE`` makes the first attempt of draw SEED kill its own worker (SIGKILL: no cleanup runs)
# while STAGE is running, as a node's out-of-memory killer or a lost machine would; ``SEED:STAGE:always`` every
# attempt
KILL_HOOK = "RLHF_TEST_KILL_DRAW"
LOCAL_OBJECT_STORE = 256 << 20  # bytes; the tasks pass only configs and summaries, so Ray's default (30% of
# the memory, in /dev/shm) would take memory the stages need

Job = Callable[..., Any]


def run_all(job: Job, cfg: Any, out: Path, force: bool, verify: bool, log: Callable[[str], None]) -> dict[int, str]:
    """Run ``job`` once per seed of ``cfg.seeds`` on ``cfg.executor``; returns the failed draws, seed -> why."""
    if cfg.executor == "local":
        _run_local(job, cfg, out, force, verify, log)
        return {}
    if cfg.executor == "ray":
        return _run_ray(job, cfg, out, force, verify, log)
    raise ValueError(f"executor: unknown executor {cfg.executor!r} (known: {', '.join(EXECUTORS)})")


class Prefixed:
    """A picklable log function for a draw in a worker process: each line prefixed with ``seed-K: ``."""

    def __init__(self, seed: int) -> None:
        self.prefix = f"seed-{seed}: "

    def __call__(self, line: str) -> None:
        print(self.prefix + line, flush=True)


def _draw_in_worker(job: Job, cfg: Any, out: Path, seed: int, force: bool, verify: bool) -> Any:
    return job(cfg, out, seed, force=force, verify=verify, log=Prefixed(seed))


def local_plan(cfg: Any) -> tuple[int, int]:
    """(worker processes, threads each) of the local executor for ``cfg.seeds``' draws."""
    from pipeline.runtime import parallel
    from pipeline.runtime.threads import usable_cores

    threads = cfg.threads or usable_cores()
    return parallel.plan(len(cfg.seeds), threads, cfg.parallel_draws, parallel.shares_one_device())


def _run_local(job: Job, cfg: Any, out: Path, force: bool, verify: bool, log: Callable[[str], None]) -> None:
    workers, each = local_plan(cfg)
    if workers <= 1:
        for k in cfg.seeds:
            job(cfg, out, k, force=force, verify=verify, log=log)
        return
    from pipeline.runtime.parallel import map_runs

    # full rounds side by side; the draws left over (fewer than the workers) run here on every thread, where the
    # idle workers' cores would otherwise wait
    cut = len(cfg.seeds) - len(cfg.seeds) % workers
    side, rest = cfg.seeds[:cut], cfg.seeds[cut:]
    log(f"== {len(side)} draws in {workers} processes of {each} thread{'s' * (each > 1)} each"
        + (f", then {len(rest)} here on {cfg.threads or 'the free'} threads" if rest else ""))
    worker_cfg = replace(cfg, threads=each)
    map_runs(_draw_in_worker, [(job, worker_cfg, out, k, force, verify) for k in side], workers, each)
    for k in rest:
        job(cfg, out, k, force=force, verify=verify, log=log)


def check(cfg: Any) -> None:
    """Before a run writes anything: the executor it needs can run here (a one-line error naming ``executor``)."""
    if cfg.executor == "ray" and cfg.seeds:
        import_ray()


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ValueError(RAY_MISSING) from None
    return ray


def cpus_per_draw(cfg: Any) -> int:
    """The CPUs a draw's Ray task asks for (``ray_cpus_per_draw``, else ``threads``, else 1)."""
    return cfg.ray_cpus_per_draw or cfg.threads or 1


def one_line(e: BaseException) -> str:
    """A failure as one line: the draw's own exception where Ray wrapped it, its type and first line."""
    cause = getattr(e, "cause", None)  # RayTaskError: the exception the draw raised in its worker
    e = cause if isinstance(cause, BaseException) else e
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0]}" if lines else type(e).__name__


def _start_ray(ray: Any, cfg: Any) -> bool:
    """Connect to ``ray_address``, or start a local instance; returns whether this call started the connection
    (and so must shut it down). A caller's own connection is used as it is."""
    if ray.is_initialized():
        return False
    from pipeline.runtime.threads import usable_cores

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # offline by default, as the libraries are
    local = {} if cfg.ray_address else {"num_cpus": usable_cores(), "object_store_memory": LOCAL_OBJECT_STORE}
    try:
        ray.init(address=cfg.ray_address or None, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR", **local)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ValueError(f"ray_address: cannot start or reach Ray at {cfg.ray_address or 'a local instance'!r}: "
                         f"{one_line(e)}") from None
    return True


def _check_fits(ray: Any, cfg: Any, started_local: bool) -> None:
    """A task larger than a local instance would wait forever: say so instead (a cluster may still add nodes)."""
    if not started_local:
        return
    have = ray.cluster_resources()
    if cpus_per_draw(cfg) > have.get("CPU", 0):
        raise ValueError(f"ray_cpus_per_draw: a draw asks for {cpus_per_draw(cfg)} CPUs, the local Ray instance has "
                         f"{int(have.get('CPU', 0))} (set ray_cpus_per_draw or threads lower)")
    if cfg.ray_gpus_per_draw > have.get("GPU", 0):
        raise ValueError(f"ray_gpus_per_draw: a draw asks for {cfg.ray_gpus_per_draw:g} GPUs, the local Ray instance "
                         f"has {have.get('GPU', 0):g}")


def _run_ray(job: Job, cfg: Any, out: Path, force: bool, verify: bool, log: Callable[[str], None]) -> dict[int, str]:
    """Every draw a Ray task; wait for them all, logging each as it ends."""
    ray = import_ray()
    started = _start_ray(ray, cfg)
    try:
        _check_fits(ray, cfg, started and not cfg.ray_address)
        task = ray.remote(draw_task).options(num_cpus=cpus_per_draw(cfg), num_gpus=cfg.ray_gpus_per_draw,
                                             max_retries=RETRIES, retry_exceptions=True)
        pending = {task.remote(job, cfg, out, k, force, verify): k for k in cfg.seeds}
        log(f"== draws {', '.join(map(str, cfg.seeds))}: a Ray task each ({cpus_per_draw(cfg)} CPU"
            + (f", {cfg.ray_gpus_per_draw:g} GPU" if cfg.ray_gpus_per_draw else "")
            + f"), logs in {out}/seed-K/draw.log")
        failed: dict[int, str] = {}
        t0 = time.perf_counter()
        while pending:
            [ref], _ = ray.wait(list(pending), num_returns=1)
            k = pending.pop(ref)
            try:
                ray.get(ref)
                log(f"== draw {k}: done ({time.perf_counter() - t0:.1f} s)")
            except Exception as e:  # a RayError (task raised, worker or node died) or anything else of the task
                failed[k] = f"failed {1 + RETRIES} times; last: {one_line(e)}"
                log(f"== draw {k}: {failed[k]}")
        return failed
    finally:
        if started:
            ray.shutdown()


def draw_task(job: Job, cfg: Any, out: Path, seed: int, force: bool, verify: bool) -> Any:
    """One draw inside a Ray worker: the worker's threads, its log to ``DIR/seed-K/draw.log``, then ``job``."""
    import ray

    from pipeline.runtime.context import quiet_libraries
    from pipeline.runtime.rundir import seed_dir

    quiet_libraries()  # a fresh worker process: offline, quiet, as the driver is
    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1)
    draw = replace(cfg, threads=cfg.threads or max(1, int(cpus)))
    d = seed_dir(out, seed)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "draw.log", "a", buffering=1) as f:
        f.write(f"--- attempt in process {os.getpid()} on {os.uname().nodename}, {draw.threads} threads, "
                f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        _arm_kill_hook(d, seed)
        return job(draw, out, seed, force=force, verify=verify, log=lambda line: f.write(line + "\n"))


def _arm_kill_hook(draw_dir: Path, seed: int) -> None:
    """The test-only ``KILL_HOOK``: SIGKILL this process once its stage has run a moment
    (``DIR/seed-K/<stage>/RUNNING`` present), on the draw's first attempt (``.killed-by-test`` tells the retry it
    was done) or, with ``:always``, on every attempt. The marker lists what the stage had written by then."""
    from pipeline.runtime.manifest import RUNNING

    target, _, rest = os.environ.get(KILL_HOOK, "").partition(":")
    stage, _, when = rest.partition(":")
    marker = draw_dir / ".killed-by-test"
    if target != str(seed) or not stage or (marker.exists() and when != "always"):
        return

    def watch() -> None:
        while not (draw_dir / stage / RUNNING).exists():
            time.sleep(0.02)
        time.sleep(0.3)  # inside the stage's work, not at its first line
        marker.write_text(" ".join(sorted(p.name for p in (draw_dir / stage).iterdir())) + "\n")
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, daemon=True).start()
