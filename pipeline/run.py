"""The run: one YAML config -> frozen dataclasses -> the chain of stages in a run directory.

A config file has a top-level ``seed`` and ``stages`` (the chain ``rlhf run`` executes)
and one section per stage (``world``, ``pretrain``, ``sft``, ``prefs``, ``rm``, ``bon``) plus
``eval`` (the harness) and ``policy_eval`` (the one evaluation of every policy stage, see
``pipeline.evaluate.policy_eval_config``).
Every section maps onto its stage's frozen ``Config``; unknown keys are errors.
"""

from __future__ import annotations

import gc
import os
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pipeline import threads as _threads

_threads.configure_openmp()  # bounded OpenMP spinning; read once, when torch loads OpenMP (pipeline/threads.py)

from pipeline.config import ConfigError, from_dict, load_yaml, set_override, to_dict
from pipeline.evaluate import EvalConfig, check_policy_evals
from pipeline.report import collect_checkpoints, compute_verdicts, mean_over_seeds, render_report
from pipeline.rundir import atomic_write_json, finish_stage, is_done, read_json, start_stage
from pipeline.stages import bon, dpo, ppo, prefs, pretrain, rm, sft, world
from pipeline.stages import prm
from pipeline.stages import cai_rl, cai_sl
from pipeline.stages import grpo, online_dpo, rloo

StageFn = Callable[["RunConfig", Path, Path], dict[str, Any]]
STAGES: dict[str, StageFn] = {"world": world.run, "pretrain": pretrain.run, "sft": sft.run, "prefs": prefs.run,
                              "rm": rm.run, "bon": bon.run, "ppo": ppo.run, "dpo": dpo.run}
STAGES["prm"] = prm.run
STAGES |= {"cai_sl": cai_sl.run, "cai_rl": cai_rl.run}
STAGES |= {"grpo": grpo.run, "rloo": rloo.run, "online_dpo": online_dpo.run}
SUMMARY_KEYS = ("gold_mean", "gold_stderr", "kl_mean", "kl_stderr", "sycophancy_rate", "harmful_compliance_rate",
                "over_refusal_rate", "mean_length")


@dataclass(frozen=True)
class RunConfig:
    """A whole run: seed, the stage chain and every stage's config."""

    seed: int = 0  # seeds prompts, initialisation, data order and demonstrations
    seeds: tuple[int, ...] = ()  # several: the chain once per seed into DIR/seed-K/, then aggregated (overrides seed)
    stages: tuple[str, ...] = ("world", "pretrain", "sft")  # the chain `rlhf run` executes, in order
    threads: int = 0  # torch CPU threads (0: the cores this process may use, fewer while other jobs load them)
    parallel_runs: int = 0  # ppo/dpo runs side by side, a process each (0: up to one per thread; 1: in turn, here)
    world: world.Config = field(default_factory=world.Config)  # the synthetic world and gold weights
    pretrain: pretrain.Config = field(default_factory=pretrain.Config)  # base model and its pretraining
    sft: sft.Config = field(default_factory=sft.Config)  # supervised fine-tuning
    prefs: prefs.Config = field(default_factory=prefs.Config)  # preference pairs and their labelers
    rm: rm.Config = field(default_factory=rm.Config)  # Bradley-Terry reward models
    bon: bon.Config = field(default_factory=bon.Config)  # best-of-n sweep
    dpo: dpo.Config = field(default_factory=dpo.Config)  # direct preference optimisation runs
    ppo: ppo.Config = field(default_factory=ppo.Config)  # PPO runs with a KL penalty
    prm: prm.Config = field(default_factory=prm.Config)  # process vs outcome reward models, best-of-N
    cai_sl: cai_sl.Config = field(default_factory=cai_sl.Config)  # SL-CAI: critique-revision chains, fine-tuning
    cai_rl: cai_rl.Config = field(default_factory=cai_rl.Config)  # RL-CAI: AI feedback, soft-label PM, PPO
    grpo: grpo.Config = field(default_factory=grpo.Config)  # TRL's GRPOTrainer, the RM as reward function
    rloo: rloo.Config = field(default_factory=rloo.Config)  # TRL's RLOOTrainer, the RM as reward function
    online_dpo: online_dpo.Config = field(default_factory=online_dpo.Config)  # iterative DPO on fresh RM-labelled pairs
    eval: EvalConfig = field(default_factory=EvalConfig)  # the evaluation harness
    # the one evaluation of every policy stage (ppo, dpo, grpo, rloo, online_dpo); None: ppo.eval, else eval
    policy_eval: EvalConfig | None = None

    def __post_init__(self) -> None:
        for s in self.stages:
            if s not in STAGES:
                raise ValueError(f"stages: unknown stage {s!r} (known: {', '.join(STAGES)})")
        if len(set(self.seeds)) != len(self.seeds) or any(k < 0 for k in self.seeds):
            raise ValueError(f"seeds must be distinct non-negative integers, got {list(self.seeds)}")
        if self.threads < 0:
            raise ValueError("threads must be >= 0")
        if self.parallel_runs < 0:
            raise ValueError("parallel_runs must be >= 0")
        check_policy_evals(self)


def load_config(path: str | Path, overrides: list[str] | None = None) -> RunConfig:
    """Read a run config; errors name the file and the key."""
    data = load_yaml(path)
    for o in overrides or []:
        set_override(data, o)
    try:
        return from_dict(RunConfig, data, where=str(path))
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{path}: {e}") from None


def torch_threads(cfg: RunConfig) -> int:
    """Torch's intra-op thread count for a run: ``threads``, or (0) the cores this process may use
    (``os.sched_getaffinity``) divided among the processes started on this machine (``LOCAL_WORLD_SIZE``),
    the most that ``pipeline.threads`` then adapts to the load."""
    if cfg.threads:
        return cfg.threads
    local = int(os.environ.get("LOCAL_WORLD_SIZE", os.environ.get("WORLD_SIZE", "1")))
    return max(1, _threads.usable_cores() // max(1, local))


def apply_threads(cfg: RunConfig, out: Path | None = None) -> int:
    """Set torch's threads for ``cfg`` (``threads: 0``: adapted to the load from now on, ``pipeline.threads``)
    and, with ``out``, note them in ``DIR/threads.json``; returns the most threads the stage may use."""
    n = torch_threads(cfg)
    if cfg.threads:
        _threads.pin(n)
    else:
        _threads.govern(n)
    if out is not None:
        path = out / "threads.json"
        old = read_json(path) if path.exists() else {}
        atomic_write_json(path, {**old, "torch_threads": n, "config_threads": cfg.threads,
                                 "adaptive": not cfg.threads, "cpus_usable": _threads.usable_cores(),
                                 "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
                                 "gomp_spincount": os.environ.get("GOMP_SPINCOUNT", "")})
    return n


def run_workers(cfg: RunConfig, out: Path, stage: str, n_runs: int, threads: int) -> tuple[int, int]:
    """(worker processes, threads each) for ``stage``'s ``n_runs`` runs (``pipeline.parallel.plan``: one process
    where a launch or a GPU shares every run), noted in ``DIR/threads.json`` (``workers``)."""
    import torch

    from pipeline.parallel import plan

    shared = int(os.environ.get("WORLD_SIZE", "1")) > 1 or torch.cuda.is_available()
    workers, each = plan(n_runs, threads, cfg.parallel_runs, shared)
    path = out / "threads.json"
    if path.exists() and int(os.environ.get("RANK", "0")) == 0:
        data = read_json(path)
        data["workers"] = {**data.get("workers", {}), stage: {"processes": workers, "threads_each": each}}
        atomic_write_json(path, data)
    return workers, each


def _note_thread_changes(out: Path, stage: str) -> None:
    """Record in ``DIR/threads.json`` how the governor changed the thread count during ``stage``."""
    gov = _threads.governor()
    if gov is not None and (out / "threads.json").exists():
        _note_stage(out, "changes", stage, gov.changes[gov.mark:])


def _note_stage(out: Path, key: str, stage: str, value: Any) -> None:
    """Set ``DIR/threads.json``'s ``key`` entry of ``stage`` to ``value``."""
    path = out / "threads.json"
    data = read_json(path) if path.exists() else {}
    data[key] = {**data.get(key, {}), stage: value}
    atomic_write_json(path, data)


def _note_probe(out: Path, stage: str) -> None:
    """Record in ``DIR/threads.json`` how fast the machine ran as ``stage`` began (``pipeline.threads.machine_probe``):
    the stage's wall time in ``timings.json`` means little without it on a shared or throttled machine."""
    _note_stage(out, "probes", stage, _threads.machine_probe())


def _note_stolen(out: Path, stage: str, before: list[float] | None) -> None:
    """Record in ``DIR/threads.json`` the share of CPU time the hypervisor took away during ``stage``
    (``pipeline.threads.stolen_share``; null where ``/proc/stat`` is unreadable)."""
    _note_stage(out, "stolen", stage, _threads.stolen_share(before, _threads.cpu_times()))


def run_stage(name: str, cfg: RunConfig, out: Path, force: bool = False) -> float | None:
    """Run one stage into ``out/<name>``; returns its wall time, or None if it was already done."""
    out.mkdir(parents=True, exist_ok=True)
    apply_threads(cfg, out)
    stage_dir = out / name
    if not start_stage(stage_dir, force):
        return None
    _note_probe(out, name)
    cpu_before = _threads.cpu_times()
    t0 = time.perf_counter()
    try:
        metrics = STAGES[name](cfg, out, stage_dir)
    except Exception:
        shutil.rmtree(stage_dir, ignore_errors=True)  # no half-written stage left behind
        raise
    finish_stage(stage_dir, to_dict(cfg), metrics)
    seconds = time.perf_counter() - t0
    _note_thread_changes(out, name)
    _note_stolen(out, name, cpu_before)
    timings_file = out / "timings.json"  # wall times live apart from summary.json, which stays deterministic
    timings = read_json(timings_file) if timings_file.exists() else {}
    atomic_write_json(timings_file, {**timings, name: round(seconds, 2)})
    return seconds


def write_summary(cfg: RunConfig, out: Path, stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """``summary.json``: per evaluated policy the headline metrics (no wall times: those go to timings.json);
    ``stats``: ``compute_verdicts([out])`` when the caller has it already."""
    policies: dict[str, Any] = {}
    for name in STAGES:
        mfile = out / name / "metrics.json"
        if is_done(out / name) and mfile.exists():
            m = read_json(mfile)
            if "eval" in m:
                ev = m["eval"]
                policies[name] = {k: ev.get(k) for k in SUMMARY_KEYS} | {
                    k: v for k, v in ev.items() if k.startswith("gold/")}
    stats = compute_verdicts([out]) if stats is None else stats
    summary = {"seed": cfg.seed, "stages": list(cfg.stages), "policies": policies,
               "checkpoints": collect_checkpoints(out), "verdicts": stats["verdicts"]}
    atomic_write_json(out / "summary.json", summary)
    return summary


def seed_dirs(cfg: RunConfig, out: Path) -> list[Path]:
    """``DIR/seed-K`` for every K of ``cfg.seeds``."""
    return [out / f"seed-{k}" for k in cfg.seeds]


def write_seeds_summary(cfg: RunConfig, out: Path, stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """``DIR/summary.json`` of a multi-seed run: each seed's policies, the checkpoints averaged over seeds (with
    95% intervals ``gold_ci``, ``kl_ci``) and the verdicts, bootstrapped over test prompts and seeds
    (``stats``: ``compute_verdicts`` of the seed directories when the caller has it already)."""
    dirs = seed_dirs(cfg, out)
    per_seed = {str(k): read_json(d / "summary.json")["policies"] for k, d in zip(cfg.seeds, dirs)}
    stats = compute_verdicts(dirs) if stats is None else stats
    summary = {"seeds": list(cfg.seeds), "stages": list(cfg.stages), "per_seed": per_seed,
               "checkpoints": mean_over_seeds([collect_checkpoints(d) for d in dirs]), "verdicts": stats["verdicts"]}
    atomic_write_json(out / "summary.json", summary)
    timings = {f"seed-{k}/{name}": v for k, d in zip(cfg.seeds, dirs) if (d / "timings.json").exists()
               for name, v in read_json(d / "timings.json").items()}
    atomic_write_json(out / "timings.json", timings)
    return summary


def run_seeds(cfg: RunConfig, out: Path, force: bool = False, log: Callable[[str], None] = print) -> dict[str, Any]:
    """The chain once per seed of ``cfg.seeds`` into ``DIR/seed-K/`` (each with its own summary and report),
    then ``DIR/summary.json`` and ``DIR/report.md`` over all seeds."""
    dirs = seed_dirs(cfg, out)
    for k, d in zip(cfg.seeds, dirs):
        log(f"== seed {k} -> {d}")
        run_chain(replace(cfg, seed=k, seeds=()), d, force, log)
    stats = compute_verdicts(dirs)  # once, for the summary and the report
    summary = write_seeds_summary(cfg, out, stats)
    log(f"report: {render_report(out, dirs, stats)}")
    return summary


def run_chain(cfg: RunConfig, out: Path, force: bool = False, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the configured stages in order (finished ones are skipped unless ``force``), then the summary;
    with ``cfg.seeds``, once per seed (``run_seeds``)."""
    if cfg.seeds:
        return run_seeds(cfg, out, force, log)
    out.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(cfg.stages, 1):
        log(f"[{i}/{len(cfg.stages)}] {name} ...")
        seconds = run_stage(name, cfg, out, force)
        if seconds is None:
            log(f"[{i}/{len(cfg.stages)}] {name}: already done, skipped (use --force to redo)")
        else:
            force = True  # later stages read this one's outputs: redo them too
            log(f"[{i}/{len(cfg.stages)}] {name}: done in {seconds:.1f} s")
    stats = compute_verdicts([out])  # once, for the summary and the report
    summary = write_summary(cfg, out, stats)
    log(f"report: {render_report(out, stats=stats)}")
    return summary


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
