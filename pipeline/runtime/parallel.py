"""A stage's independent runs side by side, each in a process of its own, on the CPU.

Torch's intra-op threads buy the tiny models little: on the 2-core development machine, one 20-step PPO run of the
main job took 23.4 s on 2 threads, and 30.3-31.6 s on 1 thread with a second run beside it (30.8-31.5 s alone).
``scripts/bench_speed.py --sections parallel`` (two PPO and two DPO runs, worker start-up included): side by side
on 1 thread each, medians 1.28x (PPO) and 1.75x (DPO) faster than in turn on 2 threads. ``parallel_runs: 0``
therefore gives the runs of ``ppo`` and ``dpo`` a process each, up to one per thread the stage may use, and
splits the threads among them; ``parallel_runs: 1`` runs them one after the other in this process.
A run's result depends on its thread count (float rounding), not on its neighbour: a run in a worker with one
thread equals the same run alone on one thread.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from typing import Any

from pipeline.runtime.context import RunContext, note_stage


def plan(n_runs: int, threads: int, parallel_runs: int, single_process_only: bool) -> tuple[int, int]:
    """(worker processes, torch threads each) for ``n_runs`` runs of a stage that may use ``threads`` threads.

    ``parallel_runs`` 0: one worker per run, at most one per thread; N: at most N workers. 1 worker means the runs
    go one after the other in this process with all ``threads``. ``single_process_only`` (a distributed launch,
    where every rank takes part in every run, or a GPU, which the runs would contend for): 1 worker."""
    if single_process_only or n_runs <= 1:
        return 1, threads
    workers = min(n_runs, max(1, threads)) if parallel_runs == 0 else min(n_runs, parallel_runs)
    return (1, threads) if workers <= 1 else (workers, max(1, threads // workers))


def shares_one_device() -> bool:
    """A distributed launch (every rank takes part in every run) or a GPU (the runs would contend for it): one
    process runs them all."""
    import torch

    return int(os.environ.get("WORLD_SIZE", "1")) > 1 or torch.cuda.is_available()


def run_workers(ctx: RunContext, stage: str, n_runs: int, threads: int) -> tuple[int, int]:
    """(worker processes, threads each) for ``stage``'s ``n_runs`` runs (``plan``: one process where a launch or a
    GPU shares every run), noted in ``DIR/threads.json`` (``workers``)."""
    workers, each = plan(n_runs, threads, ctx.parallel_runs, shares_one_device())
    if (ctx.out / "threads.json").exists() and int(os.environ.get("RANK", "0")) == 0:
        note_stage(ctx.out, "workers", stage, {"processes": workers, "threads_each": each})
    return workers, each


def die_with_parent(parent: int) -> bool:
    """Ask the kernel (Linux) to send this process SIGTERM when its parent dies: a parent killed mid-run runs no
    ``atexit`` and cannot end its workers, which would otherwise compute on, holding cores, until their task is
    done. The signal follows the death of the parent's spawning thread, so pools are created from a thread that
    lives as long as they do (every ``map_runs`` caller is a process's main thread). Exits at once when ``parent``
    is already gone. False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import signal

    try:
        if ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0) != 0:  # 1: PR_SET_PDEATHSIG
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent:
        os._exit(1)
    return True


def _init_worker(threads: int, parent: int) -> None:
    """A worker's start: it dies with its parent, the libraries are quiet, as in ``rlhf``, and its share of the
    threads is pinned: the load a worker's neighbours put on the cores is mostly its sibling workers', which its
    share already leaves room for."""
    from pipeline.runtime import threads as _threads
    from pipeline.runtime.context import quiet_libraries

    die_with_parent(parent)
    _threads.configure_openmp()
    quiet_libraries()
    _threads.pin(threads)


_pool: tuple[tuple[int, int], ProcessPoolExecutor] | None = None  # earlier stages' workers, and their key


def _workers(workers: int, threads: int) -> ProcessPoolExecutor:
    """The pool of ``workers`` processes of ``threads`` threads each, kept from stage to stage: a spawned worker
    spends ~11 s importing torch and transformers' modeling stack on the development machine, once per pool."""
    global _pool
    key = (workers, threads)
    if _pool is not None and _pool[0] != key:
        close()
    if _pool is None:
        # spawn, not fork: a forked child inherits this process's OpenMP thread pool, which it cannot use
        _pool = (key, ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), _init_worker,
                                          (threads, os.getpid())))
    return _pool[1]


def close(terminate: bool = False) -> None:
    """End the worker processes (at exit, if no one did before); ``terminate``: now, mid-run."""
    global _pool
    if _pool is None:
        return
    pool, _pool = _pool[1], None
    if terminate:
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
    else:
        pool.shutdown()


atexit.register(close)


def map_runs(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], workers: int, threads: int) -> list[Any]:
    """``[fn(*c) for c in calls]``, in ``workers`` spawned processes of ``threads`` torch threads each; with 1
    worker, here and now. ``fn`` must be importable (a module-level function) and its arguments and result
    picklable. The first run that fails stops
    the others; its exception (or ``BrokenProcessPool``, when a worker died) is raised here."""
    if workers <= 1:
        return [fn(*c) for c in calls]
    pool = _workers(workers, threads)
    try:
        futures = [pool.submit(fn, *c) for c in calls]
        wait(futures, return_when=FIRST_EXCEPTION)
        return [f.result() for f in futures]
    except BaseException:
        close(terminate=True)
        raise
