"""What a stage knows of its run besides its own config, and the process it runs in.

Every stage module states ``NAME``, a frozen ``Config`` and ``run(cfg, ctx, stage_dir) -> metrics``; ``cfg`` is its
own section of the run config and ``ctx`` a ``RunContext``: the run directory, the seed, the threads, the world and
the evaluation configs every stage may read, and the configs of the stages it declares in ``READS`` (say
``READS = ("rm",)``: bon's default rewards are the rm stage's models). A stage never sees the whole run config, so
nothing below ``pipeline.run`` imports from it (``tests/test_house.py`` fails on any import cycle).

Under a distributed launch (``accelerate launch --multi_gpu``, ``torchrun``) every process runs the command; rank 0
keeps the run directory (it alone writes), the other ranks join the training of the stages that state
``DISTRIBUTED = True`` (``pipeline.run.run_stage``). ``world_size``, ``is_main``, ``broadcast``, ``gather_objects``,
``barrier`` and ``mean_gradients`` are what the stages need of the launch; each is a no-op in one process.
"""

from __future__ import annotations

import gc
import os
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

from pipeline.runtime import threads as _threads

_threads.configure_openmp()  # before torch loads OpenMP (pipeline.evaluate imports it): bounded spinning

from pipeline.evaluate import EvalConfig  # noqa: E402
from pipeline.runtime.rundir import atomic_write_json, read_json  # noqa: E402
from pipeline.world.world_config import WorldConfig  # noqa: E402


@dataclass(frozen=True)
class RunContext:
    """A stage's view of its run (picklable: worker processes receive it)."""

    out: Path  # the run directory; the stage writes DIR/<stage>/ and reads the finished stages before it
    seed: int = 0  # the run's seed (prompts, initialisation, data order, demonstrations)
    threads: int = 0  # torch CPU threads (0: the cores this process may use, fewer while other jobs load them)
    parallel_runs: int = 0  # a stage's runs side by side, a process each (0: up to one per thread; 1: in turn)
    world: WorldConfig = field(default_factory=WorldConfig)  # the world stage's config (gold weights, split)
    eval: EvalConfig = field(default_factory=EvalConfig)  # the evaluation harness of pretrain, sft, cai
    policy_eval: EvalConfig = field(default_factory=EvalConfig)  # the one evaluation of every policy stage
    upstream: dict[str, Any] = field(default_factory=dict)  # configs of the stages this stage declared in READS
    report_to: str = "none"  # the experiment tracker (pipeline.runtime.trackers): TRL stages pass it to their trainer

    def read(self, stage: str) -> Any:
        """The config of upstream stage ``stage``; it must be one the stage declared in ``READS``."""
        if stage not in self.upstream:
            raise KeyError(f"stage config {stage!r} is not in this stage's READS (has: {sorted(self.upstream)})")
        return self.upstream[stage]


def torch_threads(ctx: RunContext) -> int:
    """Torch's intra-op thread count for a run: ``threads``, or (0) the cores this process may use
    (``os.sched_getaffinity``) divided among the processes started on this machine (``LOCAL_WORLD_SIZE``),
    the most that ``pipeline.runtime.threads`` then adapts to the load."""
    if ctx.threads:
        return ctx.threads
    local = int(os.environ.get("LOCAL_WORLD_SIZE", os.environ.get("WORLD_SIZE", "1")))
    return max(1, _threads.usable_cores() // max(1, local))


def apply_threads(ctx: RunContext, note: bool = False) -> int:
    """Set torch's threads for the run (``threads: 0``: adapted to the load from now on, ``pipeline.runtime.threads``)
    and, with ``note``, record them in ``DIR/threads.json``; returns the most threads the stage may use."""
    n = torch_threads(ctx)
    if ctx.threads:
        _threads.pin(n)
    else:
        _threads.govern(n)
    if note:
        path = ctx.out / "threads.json"
        old = read_json(path) if path.exists() else {}
        atomic_write_json(path, {**old, "torch_threads": n, "config_threads": ctx.threads,
                                 "adaptive": not ctx.threads, "cpus_usable": _threads.usable_cores(),
                                 "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
                                 "gomp_spincount": os.environ.get("GOMP_SPINCOUNT", "")})
    return n


def note_stage(out: Path, key: str, stage: str, value: Any) -> None:
    """Set ``DIR/threads.json``'s ``key`` entry of ``stage`` to ``value``."""
    path = out / "threads.json"
    data = read_json(path) if path.exists() else {}
    data[key] = {**data.get(key, {}), stage: value}
    atomic_write_json(path, data)


def quiet_libraries() -> None:
    """Silence the ecosystem's progress bars and advisory warnings; offline by default. Then keep every object
    imported so far out of the garbage collector's sight (``gc.freeze``): transformers' Trainer runs
    ``gc.collect()`` at each ``train()`` (accelerate's ``free_memory``), and a pass over the ~500,000 objects of the
    imported libraries took 0.26 s on the development machine (2 us frozen); modules live until exit anyway."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRL_EXPERIMENTAL_SILENCE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    warnings.filterwarnings("ignore", message=".*gradient_checkpointing.*deprecated", category=FutureWarning)
    import datasets
    import transformers

    transformers.utils.logging.set_verbosity_error()
    transformers.utils.logging.disable_progress_bar()
    datasets.disable_progress_bars()
    datasets.utils.logging.set_verbosity_error()
    gc.freeze()


# --- the processes of a distributed launch -------------------------------------------------------------------------

LAUNCH_TIMEOUT = timedelta(hours=6)  # how long a rank waits in a collective: the others wait while rank 0 runs the
# stages that are not distributed (pretrain, prefs, bon, ...) and every evaluation; a failed rank ends the launch
# anyway (torchrun stops the other processes)


def world_size() -> int:
    """Processes of the launch (``WORLD_SIZE``, set by torchrun and ``accelerate launch --multi_gpu``); 1 alone."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def process_rank() -> int:
    """This process's rank in the launch (0 alone)."""
    return int(os.environ.get("RANK", "0"))


def is_main() -> bool:
    """Rank 0: the process that writes the run directory."""
    return process_rank() == 0


def init_processes() -> None:
    """Join the launch's process group (accelerate's ``PartialState``: gloo on CPUs, NCCL on GPUs, each rank on its
    own GPU) with ``LAUNCH_TIMEOUT``; a no-op in one process, where it warns if ``accelerate launch`` was asked for
    several processes but started one (its ``--cpu`` path, or no ``--multi_gpu`` on a machine without GPUs, starts
    several only through mpirun)."""
    env = os.environ
    if world_size() <= 1:
        if "ACCELERATE_USE_CPU" in env and "MASTER_ADDR" in env and not env.get("RLHF_ONE_PROCESS_WARNED"):
            env["RLHF_ONE_PROCESS_WARNED"] = "1"
            print("rlhf: accelerate started ONE process; for several on this machine use `accelerate launch "
                  "--multi_gpu --num_processes N` or `--config_file configs/accelerate/cpu_2proc.yaml` (README)",
                  file=sys.stderr)
        return
    import torch

    if torch.distributed.is_initialized():
        return
    from accelerate import PartialState

    PartialState(cpu=not torch.cuda.is_available(), timeout=LAUNCH_TIMEOUT)


def process_device() -> Any:
    """The torch device of this process: its own GPU under a launch (accelerate's ``PartialState``), else the GPU
    when there is one, else the CPU."""
    import torch

    if world_size() > 1:
        from accelerate import PartialState

        return PartialState().device
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def broadcast(obj: Any) -> Any:
    """Rank 0's ``obj`` on every process (picklable); ``obj`` itself in one process."""
    if world_size() <= 1:
        return obj
    import torch.distributed as dist

    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def gather_objects(obj: Any) -> list[Any]:
    """Every process's ``obj``, in rank order, on every process; ``[obj]`` in one process."""
    if world_size() <= 1:
        return [obj]
    import torch.distributed as dist

    box: list[Any] = [None] * world_size()
    dist.all_gather_object(box, obj)
    return box


def barrier() -> None:
    """Wait until every process of the launch gets here; a no-op in one process."""
    if world_size() > 1:
        import torch.distributed as dist

        dist.barrier()


@contextmanager
def main_first() -> Iterator[None]:
    """Rank 0 runs the block first, the other ranks after it (e.g. a ``datasets`` map that writes a cache file
    beside the data: they then read rank 0's); a plain block in one process."""
    if not is_main():
        barrier()
    yield
    if is_main():
        barrier()


def mean_gradients(params: list[Any]) -> None:
    """Average the gradients of ``params`` over the launch's processes, in place, as DDP does (one all-reduce of
    them flattened; a parameter without a gradient here counts as zeros). For our own loops, whose forward passes
    do not all go through one module a DDP wrapper could hold. A no-op in one process."""
    if world_size() <= 1:
        return
    import torch
    import torch.distributed as dist

    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= world_size()
    offset = 0
    for p in params:
        p.grad = flat[offset : offset + p.numel()].view_as(p).clone()
        offset += p.numel()
