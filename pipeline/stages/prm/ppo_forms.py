"""The papers' reward forms in PPO, run by the project's PPO loop from inside the prm stage.

Each form is a ``ppo.runs[]`` spec paid by ``pipeline.stages.prm.token_rewards.PRMTokenRewards`` through the ppo stage's
reward-callable interface (``run_one``, unchanged), from SFT, with the same beta, steps and evaluation:

===================  ======================  =====================================================================
form                 ``reward``              paid
===================  ======================  =====================================================================
success              prm:success             the world's final-answer check at EOS (a verifiable reward)
success+shaped_prm   prm:success_shaped      success + Ng et al. 1999 shaping, Phi from the PRM, Phi = 0 at both ends
success+clipped_prm  prm:success_clipped     success + min(p_j - threshold, 0) per step (Gao et al. 2024)
prm_product          prm:product             the PRM-product score at EOS (0 for no final answer)
orm                  prm:outcome             the ORM's score at EOS (0 for no final answer)
===================  ======================  =====================================================================

The models are the first replicate seed's ``prm`` and ``orm`` (copied to ``DIR/prm/prm`` and ``DIR/prm/orm``,
where the ppo stage's loader reads them). Each final policy is measured by gold: total, accuracy, the process
component and ``process_correct`` (share of its evaluation samples with a valid derivation).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.context import RunContext
from pipeline.stages.prm.prm_config import Config

REWARD_OF = {"success": "prm:success", "success+shaped_prm": "prm:success_shaped",
             "success+clipped_prm": "prm:success_clipped", "prm_product": "prm:product", "orm": "prm:outcome"}


def run_name(form: str) -> str:
    """A directory name for a form ("success+shaped_prm" -> "success_shaped_prm")."""
    return form.replace("+", "_")


def final_process_correct(run_dir: Path) -> float:
    """Share of the final evaluation's samples (``samples.jsonl``) whose gold process component is 1."""
    rows = [json.loads(x) for x in (run_dir / "samples.jsonl").read_text().splitlines() if x.strip()]
    return float(np.mean([r["components"].get("process", 0.0) == 1.0 for r in rows])) if rows else float("nan")


def form_seeds(cfg: Config) -> list[tuple[int, str]]:
    """(replicate seed, run-name suffix) of the PPO runs: the first seed (no suffix), and with
    ``cfg.ppo_all_seeds`` every later one (``_seed<k>``)."""
    seeds = cfg.replicate_seeds if cfg.ppo_all_seeds else cfg.replicate_seeds[:1]
    return [(k, "" if i == 0 else f"_seed{k}") for i, k in enumerate(seeds)]


def use_models(stage_dir: Path, seed: int) -> None:
    """Put replicate ``seed``'s prm and orm where the ppo stage's loader reads them (``DIR/prm/prm``, ``orm``)."""
    for m in ("prm", "orm"):
        shutil.rmtree(stage_dir / m, ignore_errors=True)
        shutil.copytree(stage_dir / f"seed-{seed}" / m, stage_dir / m)


def run_forms(cfg: Config, ctx: RunContext, stage_dir: Path, max_new_tokens: int) -> list[dict[str, Any]]:
    """Run every form of ``cfg.ppo_forms`` with each seed of ``form_seeds`` (that seed's verifiers, PPO seeded
    by it); one row per form and seed: reward, its ``ppo.runs`` reward string, gold, accuracy, process (gold's
    component), process_correct, KL and mean steps at the final checkpoint, and the SFT start (step 0)."""
    if not cfg.ppo_forms:
        return []
    rows = []
    for seed, suffix in form_seeds(cfg):
        use_models(stage_dir, seed)
        rows += [r | {"seed": seed} for r in _forms(cfg, ctx, stage_dir, max_new_tokens, seed, suffix)]
    use_models(stage_dir, cfg.replicate_seeds[0])
    return rows


def _forms(cfg: Config, ctx: RunContext, stage_dir: Path, max_new_tokens: int, seed: int, suffix: str
           ) -> list[dict[str, Any]]:
    from accelerate import Accelerator

    from pipeline.stages.ppo.loop import run_one
    from pipeline.stages.ppo.ppo_config import PPORun

    accelerator = Accelerator(cpu=True)
    rows = []
    for form in cfg.ppo_forms:
        name = run_name(form) + suffix
        spec = PPORun(name=name, method=name, reward=REWARD_OF[form], kl_coef=cfg.ppo_kl_coef, steps=cfg.ppo_steps,
                      batch_size=cfg.ppo_batch_size, minibatch_size=cfg.ppo_batch_size // 4,
                      eval_every=cfg.ppo_eval_every, checkpoint_every=cfg.ppo_steps, max_new_tokens=max_new_tokens,
                      prm_threshold=cfg.clip_threshold, seed=seed)
        run_dir = stage_dir / "ppo" / name
        run_dir.mkdir(parents=True, exist_ok=True)
        res = run_one(spec, ctx, ctx.out, run_dir, ctx.out / "prm.ckpt" / name, accelerator)
        first, last = res["evals"][0], res["final_eval"]
        rows.append({"reward": form, "ppo_reward": spec.reward, "steps": spec.steps, "beta": spec.kl_coef,
                     "gold": last["gold_mean"], "gold_stderr": last["gold_stderr"], "accuracy": last["accuracy"],
                     "process": last.get("gold/process", float("nan")),
                     "process_correct": final_process_correct(run_dir),
                     "kl": last["kl_mean"], "mean_steps": last.get("mean_steps", float("nan")),
                     "eos_rate": last.get("eos_rate", float("nan")), "sft_gold": first["gold_mean"],
                     "sft_accuracy": first["accuracy"], "wall_s": round(res["wall_s"], 1),
                     "series": {k: res["series"][k] for k in ("step", "gold", "accuracy", "gold_process", "kl")}})
    shutil.rmtree(ctx.out / "prm.ckpt", ignore_errors=True)
    return rows


def final_diffs(stage_dir: Path, cfg: Config) -> list[dict[str, Any]]:
    """Paired gold differences of the final policies (``pipeline.stages.ppo.ppo_report.final_gold_diffs``: each form
    minus SFT and minus every later form, percentile bootstrap over evaluation prompts), within each seed."""
    from pipeline.stages.ppo.ppo_report import final_gold_diffs

    if not cfg.ppo_forms:
        return []
    return [d | {"seed": seed} for seed, suffix in form_seeds(cfg)
            for d in final_gold_diffs(stage_dir / "ppo", [run_name(f) + suffix for f in cfg.ppo_forms])]


def forms_summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``ppo_summary``: per form the mean over seeds of the final gold, accuracy, process_correct and KL, their
    per-seed values and a 95% t interval of gold over seeds (one seed: none)."""
    from pipeline.stats.intervals import t_interval

    out = []
    for form in dict.fromkeys(r["reward"] for r in rows):
        have = [r for r in rows if r["reward"] == form]
        row: dict[str, Any] = {"reward": form, "n_seeds": len(have), "seeds": [r.get("seed") for r in have]}
        for k in ("gold", "accuracy", "process_correct", "kl"):
            per = [float(r[k]) for r in have]
            row |= {k: float(np.mean(per)), f"{k}_per_seed": per}
        _, row["gold_ci_low"], row["gold_ci_high"] = t_interval(row["gold_per_seed"])
        out.append(row)
    return out
