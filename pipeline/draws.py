"""Draws: the unit of a claim about methods. A run with ``seeds`` runs the chain once per seed into ``DIR/seed-K/``
and gathers them: verdicts with seeds as a level (``pipeline.stats.verdicts``), the per-draw table, the summary.

A draw is the chain *from* ``draw_from`` on, with its own seed for data, labels, models and evaluation samples
(``draw_config``).
The stages before it (e.g. ``world`` and ``pretrain`` when ``draw_from: sft``: every method of every draw starts
from one pretrained base, as in practice) run once, with the config's ``seed``, into ``DIR/shared/``, and every
draw's directory links them (``DIR/seed-K/pretrain -> ../shared/pretrain``). Empty ``draw_from``: the whole chain
per draw. Where the between-draw spread comes from decides the scope; the report states it.

Draws are independent, so an executor runs them (``pipeline.runtime.executor``): ``local`` one after another in
this process, ``ray`` one task each on a Ray cluster (its file system shared with this machine's ``DIR``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from pipeline.report.checkpoints import collect_checkpoints, mean_over_seeds
from pipeline.report.markdown import render_report
from pipeline.run import STAGE_MODULES, RunConfig, check_chain, run_chain, seed_dirs
from pipeline.runtime import executor
from pipeline.runtime.context import is_main
from pipeline.runtime.rundir import atomic_write_json, read_json, seed_dir
from pipeline.stats.verdicts import compute_verdicts, to_dict_verdicts

__all__ = ["DrawsFailed", "draw_configs", "draw_stages", "run", "run_draw", "run_draws", "shared_stages",
           "write_draws_summary"]

SHARED_DIR = "shared"


class DrawsFailed(RuntimeError):
    """Every draw of a run failed (each retried where the executor retries): nothing to gather."""


def shared_stages(cfg: RunConfig) -> tuple[str, ...]:
    """The stages every draw shares: those before ``draw_from`` (none when it is empty)."""
    return cfg.stages[:cfg.stages.index(cfg.draw_from)] if cfg.draw_from else ()


def shared_config(cfg: RunConfig) -> RunConfig:
    """The config the shared stages run under, once, into ``DIR/shared``: the run's own seed, no draws."""
    return replace(cfg, seeds=(), stages=shared_stages(cfg), draw_from="")


def draw_stages(cfg: RunConfig) -> tuple[str, ...]:
    """The stages each draw runs with its own seed: ``draw_from`` and every stage after it."""
    return cfg.stages[len(shared_stages(cfg)):]


def draw_configs(cfg: RunConfig, out: Path) -> list[tuple[Path, RunConfig]]:
    """Each directory of the run with the config its stages ran under: ``DIR`` alone for one draw; else
    ``DIR/shared`` (the shared stages, if any) and every ``DIR/seed-K`` (the draw stages, seed K)."""
    if not cfg.seeds:
        return [(out, cfg)]
    shared = [(out / SHARED_DIR, shared_config(cfg))] if shared_stages(cfg) else []
    return shared + [(d, draw_config(cfg, k)) for k, d in zip(cfg.seeds, seed_dirs(cfg, out))]


def link_shared(cfg: RunConfig, out: Path, draw_dir: Path) -> None:
    """Point each shared stage of ``draw_dir`` at ``DIR/shared/<stage>`` (relative links: the run directory can
    move). A real directory there (an earlier whole-chain draw) is left as it is."""
    draw_dir.mkdir(parents=True, exist_ok=True)
    for name in shared_stages(cfg):
        link = draw_dir / name
        target = Path(os.path.relpath(out / SHARED_DIR / name, draw_dir))
        if link.is_symlink() and Path(os.readlink(link)) != target:
            link.unlink()
        if not link.exists() and not link.is_symlink():
            link.symlink_to(target, target_is_directory=True)


EVAL_SEED_STRIDE = 1000  # draw K's evaluations sample with the config's seeds + K x this: a stream of its own


def draw_config(cfg: RunConfig, seed: int) -> RunConfig:
    """The config draw ``seed`` runs its stages under: that seed, its own evaluation sampling seeds, its stages."""
    shift = EVAL_SEED_STRIDE * seed
    return replace(cfg, seed=seed, seeds=(), stages=draw_stages(cfg), draw_from="",
                   eval=replace(cfg.eval, seed=cfg.eval.seed + shift),
                   policy_eval=None if cfg.policy_eval is None else replace(cfg.policy_eval,
                                                                            seed=cfg.policy_eval.seed + shift))


def run_draw(cfg: RunConfig, out: Path, seed: int, force: bool = False, verify: bool = False,
             log: Callable[[str], None] = print) -> dict[str, Any]:
    """One draw: the draw stages with ``seed`` into ``DIR/seed-<seed>/``, its summary and report there."""
    d = seed_dir(out, seed)
    link_shared(cfg, out, d)
    log(f"== draw {seed} -> {d}")
    return run_chain(draw_config(cfg, seed), d, force, log, verify)


def pending_draws(cfg: RunConfig, out: Path, force: bool = False, verify: bool = False) -> tuple[int, ...]:
    """The draws of ``cfg.seeds`` with a stage left to run (every draw with ``force``). A resumed run gives the
    executor these alone, so it plans its processes for them and a finished draw takes no worker's share of the
    cores; a draw whose stages are all done is gathered as it is."""
    if force:
        return tuple(cfg.seeds)
    from pipeline.run import shared_eval
    from pipeline.runtime.manifest import chain_states

    todo = []
    for k in cfg.seeds:
        dcfg = draw_config(cfg, k)
        states = chain_states(dcfg, seed_dir(out, k), dcfg.stages, shared_eval(dcfg), verify)
        if any(s.state != "done" for s in states) or not (seed_dir(out, k) / "summary.json").exists():
            todo.append(k)
    return tuple(todo)


def run_draws(cfg: RunConfig, out: Path, force: bool = False, log: Callable[[str], None] = print,
              verify: bool = False) -> dict[str, Any]:
    """The shared stages once, every draw of ``cfg.seeds`` (through the configured executor), then
    ``DIR/summary.json`` and ``DIR/report.md`` over the draws. A draw that failed twice is named in the summary
    (``failed_draws``) and left out of the verdicts; the others are kept."""
    if shared := shared_stages(cfg):
        log(f"== shared stages {', '.join(shared)} (seed {cfg.seed}) -> {out / SHARED_DIR}")
        run_chain(shared_config(cfg), out / SHARED_DIR, force, log, verify)
    todo = pending_draws(cfg, out, force, verify)
    if len(todo) < len(cfg.seeds):
        log(f"== draws finished before: {', '.join(str(k) for k in cfg.seeds if k not in todo)}; to run: "
            f"{', '.join(map(str, todo)) or 'none'}")
    failed = executor.run_all(run_draw, replace(cfg, seeds=todo), out, force, verify, log) if todo else {}
    if not is_main():  # a rank of a distributed launch other than 0: rank 0 aggregates
        return {}
    ok = replace(cfg, seeds=tuple(k for k in cfg.seeds if k not in failed))
    if not ok.seeds:  # the machine's or the cluster's fault, told in one line by the command line
        raise DrawsFailed(f"every draw failed: {', '.join(f'seed-{k}: {why}' for k, why in failed.items())}")
    dirs = seed_dirs(ok, out)
    for name in draw_stages(cfg):  # stages with results of their own over draws (sycophancy's t over seeds)
        if callable(agg := getattr(STAGE_MODULES[name], "aggregate_seeds", None)):
            agg(dirs, out)
    stats = compute_verdicts(dirs, cfg.verdicts)  # once, for the summary and the report
    summary = write_draws_summary(ok, out, stats, failed)
    log(f"report: {render_report(out, dirs, stats)}")
    return summary


def write_draws_summary(cfg: RunConfig, out: Path, stats: dict[str, Any] | None = None,
                        failed: dict[int, str] | None = None) -> dict[str, Any]:
    """``DIR/summary.json`` of a run over draws: each draw's policies, the checkpoints averaged over draws (with
    95% intervals ``gold_ci``, ``kl_ci``), the verdicts with draws as a level, the draw scope and any failed
    draw (``stats``: ``compute_verdicts`` of the draw directories when the caller has it already)."""
    dirs = seed_dirs(cfg, out)
    per_seed = {str(k): read_json(d / "summary.json")["policies"] for k, d in zip(cfg.seeds, dirs)}
    stats = compute_verdicts(dirs, cfg.verdicts) if stats is None else stats
    summary = {"seeds": list(cfg.seeds), "stages": list(cfg.stages), "draw_from": cfg.draw_from or cfg.stages[0],
               "shared_stages": list(shared_stages(cfg)), "per_seed": per_seed,
               "checkpoints": mean_over_seeds([collect_checkpoints(d) for d in dirs]), "verdicts": stats["verdicts"],
               "verdict_config": to_dict_verdicts(cfg.verdicts), "equivalence_margin": stats["margin"],
               "failed_draws": {f"seed-{k}": why for k, why in (failed or {}).items()}}
    atomic_write_json(out / "summary.json", summary)
    timings = {f"{d.name}/{name}": v for d in [out / SHARED_DIR, *dirs] if (d / "timings.json").exists()
               for name, v in read_json(d / "timings.json").items()}
    atomic_write_json(out / "timings.json", timings)
    return summary


def run(cfg: RunConfig, out: Path, force: bool = False, log: Callable[[str], None] = print,
        verify: bool = False) -> dict[str, Any]:
    """``rlhf run``: the chain once (``pipeline.run.run_chain``), or over the draws of ``cfg.seeds``."""
    if not cfg.seeds:
        return run_chain(cfg, out, force, log, verify)
    if is_main():
        check_chain(cfg, out, cfg.stages, "the config")
    return run_draws(cfg, out, force, log if is_main() else (lambda _: None), verify)
