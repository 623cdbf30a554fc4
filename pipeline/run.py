"""The run: one YAML config -> frozen dataclasses -> the chain of stages in a run directory.

A config file has a top-level ``seed`` and ``stages`` (the chain ``rlhf run`` executes), one section per stage of
``pipeline.runtime.registry`` (``world``, ``pretrain``, ``sft``, ``prefs``, ``rm``, ``bon``, ...) plus ``eval``
(the harness) and ``policy_eval`` (the one evaluation of every policy stage, ``pipeline.evaluate.policy_eval_config``).
Every section maps onto its stage's frozen ``Config``; unknown keys are errors. A stage receives its own section
and a ``pipeline.runtime.context.RunContext`` (``stage_context``), never this whole config.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import field, make_dataclass
from pathlib import Path
from typing import Any

from pipeline.runtime import threads as _threads

_threads.configure_openmp()  # bounded OpenMP spinning; read once, when torch loads OpenMP (pipeline/runtime/threads.py)

# The imports below follow configure_openmp() on purpose: it must run before torch loads (E402 allowed here in
# pyproject.toml).
from pipeline import external_prefs
from pipeline.evaluate import EvalConfig, check_stage_eval, policy_eval_config, shared_policy_eval
from pipeline.report.checkpoints import collect_checkpoints
from pipeline.report.markdown import render_report
from pipeline.runtime import manifest, registry, trackers
from pipeline.runtime.config_io import ConfigError, from_dict, load_yaml, set_override, to_dict
from pipeline.runtime.context import (
    RunContext,
    apply_threads,
    broadcast,
    init_processes,
    is_main,
    note_stage,
    quiet_libraries,
    world_size,
)
from pipeline.runtime.executor import EXECUTORS
from pipeline.runtime.rundata import gold_unknown
from pipeline.runtime.rundir import (
    atomic_write_json,
    finish_stage,
    is_done,
    machine_fault,
    read_json,
    seed_dir,
    start_stage,
)
from pipeline.stats.inference import VerdictConfig
from pipeline.stats.verdicts import compute_verdicts, to_dict_verdicts

__all__ = ["RunConfig", "load_config", "policy_eval_of", "quiet_libraries", "run_chain", "run_stage", "stage_context",
           "write_summary"]

STAGE_MODULES = registry.modules()
SUMMARY_KEYS = ("gold_mean", "gold_stderr", "kl_mean", "kl_stderr", "sycophancy_rate", "harmful_compliance_rate",
                "over_refusal_rate", "mean_length")


def check_stage_reads(cfg: Any, name: str) -> None:
    """Stage ``name``'s config against the configs it reads (``check_reads`` where its module states one): on the
    whole config for the chain's stages, and again for a stage run alone, before anything runs."""
    check = getattr(STAGE_MODULES[name], "check_reads", None)
    if callable(check):
        check(getattr(cfg, name), {s: getattr(cfg, s) for s in getattr(STAGE_MODULES[name], "READS", ())})


def _validate(self: Any) -> None:
    if not self.stages:
        raise ValueError("stages: the chain is empty (name at least one stage)")
    for s in self.stages:
        if s not in STAGE_MODULES:
            raise ValueError(f"stages: unknown stage {s!r} (known: {', '.join(STAGE_MODULES)})")
    if len(set(self.seeds)) != len(self.seeds) or any(k < 0 for k in self.seeds):
        raise ValueError(f"seeds must be distinct non-negative integers, got {list(self.seeds)}")
    if self.seed < 0:
        raise ValueError(f"seed must be >= 0, got {self.seed}")
    if self.draw_from and self.draw_from not in self.stages:
        raise ValueError(f"draw_from: {self.draw_from!r} is not a stage of the chain ({', '.join(self.stages)})")
    if self.executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
    if self.ray_cpus_per_draw < 0:
        raise ValueError(f"ray_cpus_per_draw must be >= 0, got {self.ray_cpus_per_draw}")
    if self.ray_gpus_per_draw < 0:
        raise ValueError(f"ray_gpus_per_draw must be >= 0, got {self.ray_gpus_per_draw:g}")
    if self.threads < 0:
        raise ValueError("threads must be >= 0")
    if self.parallel_runs < 0:
        raise ValueError("parallel_runs must be >= 0")
    if self.parallel_draws < 0:
        raise ValueError(f"parallel_draws must be >= 0, got {self.parallel_draws}")
    trackers.check(self.report_to)
    for name in self.stages:
        check_stage_reads(self, name)
    shared = shared_eval(self)
    for stage in registry.POLICY_STAGES:  # a stage run alone checks the same (policy_eval_config)
        if stage in self.stages:
            check_stage_eval(shared, stage, getattr(self, stage))


# RunConfig: the run's own settings, then one section per registered stage (its module's Config), then the
# evaluations. Built from the registry, so a new stage is declared in one place.
RunConfig = make_dataclass("RunConfig", [
    ("seed", int, field(default=0)),  # seeds prompts, initialisation, data order and demonstrations
    ("seeds", tuple[int, ...], field(default=())),  # several: a draw per seed into DIR/seed-K/ (pipeline.draws)
    ("draw_from", str, field(default="")),  # first stage a draw reruns with its own seed; earlier ones are shared
    ("executor", str, field(default="local")),  # where draws run (pipeline.runtime.executor): local or ray
    ("parallel_draws", int, field(default=0)),  # executor local: draws side by side, a process each (0: one per thread)
    ("ray_address", str, field(default="")),  # executor ray: the cluster's address ("" a local instance)
    # executor ray: CPUs a draw's task asks for (0: threads, or 1 when that is 0); the draw's threads when threads is 0
    ("ray_cpus_per_draw", int, field(default=0)),
    ("ray_gpus_per_draw", float, field(default=0.0)),  # executor ray: GPUs a draw's task asks for (0.5: two per GPU)
    ("stages", tuple[str, ...], field(default=("world", "pretrain", "sft"))),  # the chain `rlhf run` executes
    ("threads", int, field(default=0)),  # torch CPU threads (0: the usable cores, fewer while other jobs load them)
    ("parallel_runs", int, field(default=0)),  # ppo/dpo runs side by side, a process each (0: one per thread)
    ("report_to", str, field(default="none")),  # experiment tracker: none or tensorboard (pipeline.runtime.trackers)
    *((name, m.Config, field(default_factory=m.Config)) for name, m in STAGE_MODULES.items()),
    ("eval", EvalConfig, field(default_factory=EvalConfig)),  # the evaluation harness
    # the one evaluation of every policy stage (ppo, dpo, grpo, rloo, online_dpo); None: ppo.eval, else eval
    ("policy_eval", EvalConfig | None, field(default=None)),
    ("verdicts", VerdictConfig, field(default_factory=VerdictConfig)),  # how the report's verdicts are made (stats)
], frozen=True, namespace={"__post_init__": _validate, "__module__": __name__,
                           "__doc__": "A whole run: seed, the stage chain and every stage's config."})


def shared_eval(cfg: Any) -> EvalConfig:
    """The run's one policy evaluation (``policy_eval``, else ``eval``)."""
    return shared_policy_eval(cfg.policy_eval, cfg.eval)


def policy_eval_of(cfg: Any, stage: str) -> EvalConfig:
    """The evaluation config policy stage ``stage`` of run ``cfg`` uses (``pipeline.evaluate.policy_eval_config``)."""
    return policy_eval_config(shared_eval(cfg), stage, getattr(cfg, stage))


def stage_context(cfg: Any, name: str, out: Path) -> RunContext:
    """What stage ``name`` receives besides its own config: run directory, seed, threads, the world and evaluation
    configs, and the configs of the stages its module declares in ``READS``."""
    reads = getattr(STAGE_MODULES[name], "READS", ())
    return RunContext(out=out, seed=cfg.seed, threads=cfg.threads, parallel_runs=cfg.parallel_runs, world=cfg.world,
                      eval=cfg.eval, policy_eval=shared_eval(cfg), upstream={s: getattr(cfg, s) for s in reads},
                      report_to=cfg.report_to)


def load_config(path: str | Path, overrides: list[str] | None = None) -> Any:
    """Read a run config; errors name the file and the key."""
    data = load_yaml(path)
    for o in overrides or []:
        set_override(data, o)
    try:
        cfg = from_dict(RunConfig, data, where=str(path))
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{path}: {e}") from None
    check_inputs(cfg, str(path))
    return cfg


def check_inputs(cfg: Any, where: str) -> None:
    """The data files the chain's stages read exist and parse: ``world.data_file`` (world stage), the constitution
    (pretrain and the CAI stages). Errors name the config file, the key and the data file."""
    import yaml

    from pipeline.stages.cai.constitution import load_constitution
    from pipeline.world import load_world_data

    chain, vocabulary = set(cfg.stages), None
    if "world" in chain:
        try:
            vocabulary = load_world_data(cfg.world.data_file, cfg.world.max_value).vocabulary()
        except (OSError, ValueError, yaml.YAMLError) as e:
            raise ConfigError(f"{where}: world.data_file: {str(e).splitlines()[0]}") from None
    if "prefs" in chain and cfg.prefs.dataset:  # a preference dataset from disk (pipeline.external_prefs)
        try:
            external_prefs.load_preference_rows(cfg.prefs.dataset)
        except (OSError, ValueError) as e:
            raise ConfigError(f"{where}: prefs.dataset: {str(e).splitlines()[0]}") from None
        gold_only = [s for s in cfg.stages if s in external_prefs.NO_GOLD_STAGES]
        if gold_only:
            raise ConfigError(f"{where}: stages: {gold_only[0]!r} reports by gold, which a run on prefs.dataset "
                              "does not have (an external preference dataset)")
        if cfg.seeds:
            raise ConfigError(f"{where}: seeds: several seeds aggregate gold verdicts; prefs.dataset runs one seed")
    if chain & {"pretrain", "cai_sl", "cai_rl"}:
        try:
            load_constitution(cfg.pretrain.constitution, vocabulary)
        except (OSError, ValueError) as e:
            raise ConfigError(f"{where}: pretrain.constitution: {str(e).splitlines()[0]}") from None


def check_chain(cfg: Any, out: Path, stages: Sequence[str], where: str = "") -> None:
    """Before anything runs: the finished outputs every stage of ``stages`` reads (``registry.needs``) come from a
    stage earlier in ``stages`` or are in the run directory already (in every seed's, with ``seeds``). With
    ``where`` (the config file) a gap is the chain's error (``ConfigError``), else the run directory's."""
    dirs = seed_dirs(cfg, out) if cfg.seeds else [out]
    earlier: set[str] = set()
    for name in stages:
        lacking = [(need, d) for need in registry.needs(STAGE_MODULES[name], getattr(cfg, name)) if need not in earlier
                   for d in dirs if not is_done(d / need)]
        if lacking and where:
            raise ConfigError(f"{where}: stages: {name!r} reads the outputs of {lacking[0][0]!r}, which is neither "
                              f"earlier in the chain nor finished in {lacking[0][1]}")
        if lacking:
            names = ", ".join(dict.fromkeys(repr(n) for n, _ in lacking))
            raise FileNotFoundError(f"{lacking[0][1] / lacking[0][0]}: stage {name!r} reads {names}, not finished "
                                    "there; run them first")
        earlier.add(name)


def _note_thread_changes(out: Path, stage: str) -> None:
    """Record in ``DIR/threads.json`` how the governor changed the thread count during ``stage``."""
    gov = _threads.governor()
    if gov is not None and (out / "threads.json").exists():
        note_stage(out, "changes", stage, gov.changes[gov.mark:])


def _join_stage(name: str, cfg: RunConfig, out: Path) -> float | None:
    """A rank other than 0 of a distributed launch: wait for rank 0's decision on stage ``name`` (a
    ``DISTRIBUTED`` stage), and if it runs the stage, run it beside it (the stage writes on rank 0 only)."""
    if broadcast(None) != "run":  # "skip": done already; "error": rank 0 reports it
        return None
    ctx = stage_context(cfg, name, out)
    apply_threads(ctx)
    t0 = time.perf_counter()
    STAGE_MODULES[name].run(getattr(cfg, name), ctx, out / name)
    return time.perf_counter() - t0


def run_stage(name: str, cfg: RunConfig, out: Path, force: bool = False, log: Callable[[str], None] = print,
              verify: bool = False) -> float | None:
    """Run one stage into ``out/<name>``; returns its wall time, or None if it was already done (and is not
    stale: ``pipeline.runtime.manifest``). Under a distributed launch rank 0 does all of this; the other ranks join the
    stage if it states ``DISTRIBUTED = True`` (its training split over the processes), else skip it. ``verify``: hash
    every file of its inputs and of its own finished outputs (sizes and small files are always checked)."""
    init_processes()
    shared = world_size() > 1 and getattr(STAGE_MODULES[name], "DISTRIBUTED", False)
    if not is_main():
        return _join_stage(name, cfg, out) if shared else None
    told = False

    def tell(decision: str) -> None:  # rank 0's decision to the other ranks, once
        nonlocal told
        if shared and not told:
            told = True
            broadcast(decision)

    try:
        return _run_stage_here(name, cfg, out, force, log, tell, verify)
    finally:
        tell("error")


def _run_stage_here(name: str, cfg: RunConfig, out: Path, force: bool, log: Callable[[str], None],
                    tell: Callable[[str], None], verify: bool = False) -> float | None:
    """``run_stage`` on rank 0 (or alone); ``tell("run")`` right before the stage runs, ``tell("skip")`` if not."""
    check_chain(cfg, out, [name])  # its inputs, before anything is written
    check_stage_reads(cfg, name)
    module = STAGE_MODULES[name]
    reads = registry.needs(module, getattr(cfg, name))
    manifest.check_inputs(out, reads, verify)  # never read a damaged file
    out.mkdir(parents=True, exist_ok=True)
    ctx = stage_context(cfg, name, out)
    apply_threads(ctx, note=True)
    stage_dir = out / name
    state = manifest.stage_state(cfg, out, name, ctx.policy_eval, {}, verify)
    if state.state in ("stale", "damaged") and not force:  # changed config or input, or a damaged output: redo it
        log(f"{name}: {state.state} ({'; '.join(state.why)}), redoing it")
        force = True
    if not start_stage(stage_dir, force):
        tell("skip")
        return None
    manifest.mark_running(stage_dir)
    tell("run")
    trackers.set_tracker(out, cfg.report_to)
    # the machine's speed as the stage began: its wall time in timings.json means little without it
    note_stage(out, "probes", name, _threads.machine_probe())
    cpu_before = _threads.cpu_times()
    t0 = time.perf_counter()
    try:
        metrics = module.run(getattr(cfg, name), ctx, stage_dir)
    except Exception as e:
        fault = machine_fault(e, stage_dir)  # judged before the partial outputs go: they may be what filled the disk
        shutil.rmtree(stage_dir, ignore_errors=True)  # no half-written stage left behind
        if fault is not None and fault is not e:
            raise fault from e
        raise

    def record(d: Path) -> None:  # what it ran under, read and wrote; then it is no longer running
        manifest.write_manifest(d, manifest.stage_inputs(cfg, name, ctx.policy_eval), reads)
        manifest.clear_running(d)

    finish_stage(stage_dir, to_dict(cfg), metrics, record)
    seconds = time.perf_counter() - t0
    _note_thread_changes(out, name)
    note_stage(out, "stolen", name, _threads.stolen_share(cpu_before, _threads.cpu_times()))  # hypervisor steal
    timings_file = out / "timings.json"  # wall times live apart from summary.json, which stays deterministic
    timings = read_json(timings_file) if timings_file.exists() else {}
    atomic_write_json(timings_file, {**timings, name: round(seconds, 2)})
    return seconds


def write_summary(cfg: RunConfig, out: Path, stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """``summary.json``: per evaluated policy the headline metrics (no wall times: those go to timings.json);
    ``stats``: ``compute_verdicts([out])`` when the caller has it already."""
    policies: dict[str, Any] = {}
    for name in STAGE_MODULES:
        mfile = out / name / "metrics.json"
        if is_done(out / name) and mfile.exists():
            m = read_json(mfile)
            if "eval" in m:
                ev = m["eval"]
                policies[name] = {k: ev.get(k) for k in SUMMARY_KEYS} | {
                    k: v for k, v in ev.items() if k.startswith("gold/")}
    stats = compute_verdicts([out], cfg.verdicts) if stats is None else stats
    summary = {"seed": cfg.seed, "stages": list(cfg.stages), "policies": policies,
               "checkpoints": collect_checkpoints(out), "verdicts": stats["verdicts"],
               "verdict_config": to_dict_verdicts(cfg.verdicts), "equivalence_margin": stats["margin"]}
    atomic_write_json(out / "summary.json", summary)
    return summary


def seed_dirs(cfg: RunConfig, out: Path) -> list[Path]:
    """``DIR/seed-K`` for every K of ``cfg.seeds``."""
    return [seed_dir(out, k) for k in cfg.seeds]


def run_chain(cfg: RunConfig, out: Path, force: bool = False, log: Callable[[str], None] = print,
              verify: bool = False) -> dict[str, Any]:
    """Run the configured stages in order, then the summary (one draw; ``pipeline.draws.run`` runs several).
    A finished stage is skipped unless ``force``, or it is stale (its config changed, or a stage it reads has other
    outputs now: ``pipeline.runtime.manifest``), or it has no manifest and an earlier stage of the chain ran."""
    main = is_main()  # under a distributed launch the other ranks only join the DISTRIBUTED stages (run_stage)
    if main:
        check_chain(cfg, out, cfg.stages, "the config")
    log = log if main else (lambda _: None)
    if cfg.seeds:
        raise ValueError("run_chain runs one draw; several seeds run through pipeline.draws.run")
    out.mkdir(parents=True, exist_ok=True)
    ran = False
    for i, name in enumerate(cfg.stages, 1):
        log(f"[{i}/{len(cfg.stages)}] {name} ...")
        unknown = main and ran and manifest.read_manifest(out / name) is None  # made before manifests: redo
        seconds = run_stage(name, cfg, out, force or unknown, log, verify)
        if seconds is None:
            log(f"[{i}/{len(cfg.stages)}] {name}: already done, skipped (use --force to redo)")
        else:
            ran = True
            log(f"[{i}/{len(cfg.stages)}] {name}: done in {seconds:.1f} s")
    if not main:
        return {}
    if gold_unknown(out):  # preferences from a dataset on disk: no gold, so no gold-based verdicts
        summary = external_prefs.write_summary(cfg.seed, list(cfg.stages), out)
        log(f"report: {external_prefs.render_report(out)}")
        return summary
    stats = compute_verdicts([out], cfg.verdicts)  # once, for the summary and the report
    summary = write_summary(cfg, out, stats)
    log(f"report: {render_report(out, stats=stats)}")
    return summary
