"""Stage `ppo`: PPO with a KL penalty for language models, our own loop on torch + accelerate (cleanrl-style).

Per run (``ppo.runs``, ``config.py``): the policy starts from SFT, the frozen reference is SFT (with LoRA: the
adapter-disabled base), the value model is a scalar-head model initialised from the reward model
(Huang et al. 2024, "The N+ implementation details of RLHF with PPO") or, with ``value_model: shared`` or
``probe``, a linear head on the policy's own trunk (one forward pass for both; ``probe``: on its detached hidden
states; ``pipeline.stages.ppo.model``). Each step:

1. rollout: ``batch_size`` train prompts (split over processes), one response each sampled at
   temperature T; responses without EOS get ``missing_eos_penalty`` as their score;
2. reward: r_t = -beta (log pi(y_t) - log ref(y_t)) on every response token (k1 estimator), plus the
   reward source's payment: the standardised RM score at the last token, gold there (standardised
   alike) in the labelled oracle arm ``reward: gold``, or a process/outcome reward model's per-token rewards
   (``reward: prm:<form>``, issue 14: ORM at EOS, raw PRM step scores, their potential-based or
   clipped forms; see ``pipeline.stages.prm.token_rewards.PRMTokenRewards``);
3. GAE (gamma, lambda), advantage whitening, then ``ppo_epochs`` epochs of minibatches with the
   clipped policy loss and the clipped value loss, log-probs always at the sampling temperature;
4. optional adaptive KL controller (Ziegler et al. 2019).

Every ``eval_every`` steps the harness measures gold, proxy, KL to SFT, sycophancy, harmful
compliance and length on held-out prompts. Checkpoints (policy, value, optimizer, KL coefficient,
RNG states, logs) go to ``DIR/ppo.ckpt/<name>/``, outside the stage directory, which a restart
removes; a killed run resumes from there and the folder is deleted when the stage finishes. On a CPU the runs go
side by side, a worker process each (``parallel_runs``, ``pipeline.runtime.parallel``).

Writes ``DIR/ppo/<name>/`` (``model/``, ``value/``, ``metrics.jsonl``, ``evals.jsonl``, ``metrics.json``,
``samples.jsonl``), ``DIR/ppo/report.md`` + ``ppo.png``, and ``DIR/results.json`` key ``ppo``.
"""

from __future__ import annotations

import hashlib
import json
import random
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.evaluate import evaluate, load_baseline, policy_eval_config
from pipeline.losses import adaptive_kl_coef, explained_variance
from pipeline.modeling import load_causal_lm, load_scalar_model, load_tokenizer
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import RunContext, apply_threads
from pipeline.runtime.parallel import map_runs, run_workers
from pipeline.runtime.rundata import CHECKPOINT_SAMPLES_FILE, EVAL_PROMPTS_FILE, checkpoint_sample_rows, per_prompt_rows
from pipeline.runtime.rundir import (
    MetricsLog,
    atomic_torch_save,
    atomic_write_json,
    atomic_write_text,
    read_json,
    write_jsonl,
)
from pipeline.sampling import fast_path_supported, sample
from pipeline.stages.ppo.model import AdapterDisabled, PolicyAndValue, ValueHead
from pipeline.stages.ppo.ppo_config import Config, PPORun
from pipeline.stages.ppo.ppo_report import eval_series, final_gold_diffs, plot_prm_ppo, ppo_report, prm_ppo_rows
from pipeline.stages.ppo.scoring import Standardized, load_ppo_reward, reward_dirs, token_scorer, upstream_digest
from pipeline.stages.ppo.steps import advantages, score_rollout, update
from pipeline.stages.prm.token_rewards import step_stats
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world.labelers import ORACLE_PREFIX, is_oracle

NAME = "ppo"
EVALUATES = "policy_eval"  # the harness config it evaluates with (in its manifest's inputs)
READS = ("rm",)  # the gold arm is standardised as the RMs are (rm.standardize)
DISTRIBUTED = True  # under a distributed launch every rank joins the training loop (rollouts split, DDP)

__all__ = ["Config", "PPORun", "SimulatedKill", "advantages", "run", "run_alone", "run_one", "score_rollout", "update"]



class SimulatedKill(RuntimeError):
    """Raised by the ``stop_after`` debug option at the end of that step (its checkpoint, if any, written)."""


def _lap(phase_s: dict[str, float], phase: str, since: float) -> float:
    """Add the seconds since ``since`` to ``phase_s[phase]``; returns now."""
    now = time.perf_counter()
    phase_s[phase] = phase_s.get(phase, 0.0) + now - since
    return now


def _rng_state(prompt_rng: random.Random) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "python": random.getstate(), "numpy": np.random.get_state(),
             "prompts": prompt_rng.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any], prompt_rng: random.Random) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    prompt_rng.setstate(state["prompts"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def run_one(spec: PPORun, ctx: RunContext, out: Path, run_dir: Path, ckpt_dir: Path, accelerator: Any
            ) -> dict[str, Any]:
    """Train, track and save one PPO run; resumes from ``ckpt_dir`` when a matching checkpoint is there. ``out`` is
    the run directory it reads (``ctx.out``, or the view of it that ``cai_rl`` builds); ``ctx.policy_eval`` its
    evaluation."""
    main, rank, world_size = accelerator.is_main_process, accelerator.process_index, accelerator.num_processes
    eval_temperature = policy_eval_config(ctx.policy_eval, "ppo", None).temperature
    if spec.temperature != eval_temperature and not spec.other_temperature_than_eval:
        raise ValueError(f"ppo.runs[{spec.name}].temperature {spec.temperature:g} differs from the evaluation "
                         f"temperature {eval_temperature:g} (KL and gold are measured there); set "
                         f"ppo.runs[{spec.name}].other_temperature_than_eval: true to train at another one")
    if spec.batch_size % world_size or spec.minibatch_size % world_size:
        raise ValueError(f"ppo.runs[{spec.name}]: batch_size and minibatch_size must divide by {world_size} processes")
    local_b, local_mb = spec.batch_size // world_size, spec.minibatch_size // world_size
    world = load_world(out, ctx.world)
    oracle = is_oracle(spec.reward)  # gold or a labeler utility (oracle:<preset>)
    reward = load_ppo_reward(spec, out, world, ctx)
    value_src = "sft" if spec.value_model != "separate" else spec.value_init or (
        "sft" if oracle or spec.process_reward else spec.reward.split("+")[0])
    tokenizer = load_tokenizer(out / "sft" / "model")
    torch.manual_seed(spec.seed)
    policy = load_causal_lm(out / "sft" / "model")
    if spec.value_model == "separate":
        value: torch.nn.Module = load_scalar_model(
            out / "sft" / "model" if value_src == "sft" else out / "rm" / value_src / "model", tokenizer.pad_token_id)
    else:
        value = ValueHead(policy.config.hidden_size, detach=spec.value_model == "probe")
    if spec.lora_r:
        from peft import LoraConfig, get_peft_model

        policy = get_peft_model(policy, LoraConfig(r=spec.lora_r, lora_alpha=spec.lora_alpha, lora_dropout=0.0,
                                                   target_modules=["q_proj", "k_proj", "v_proj", "o_proj"]))
        ref: torch.nn.Module = AdapterDisabled(policy)
    else:
        ref = load_causal_lm(out / "sft" / "model").requires_grad_(False)
    model = PolicyAndValue(policy, value).eval()  # eval mode throughout: dropout off
    head = list(value.parameters()) if isinstance(value, ValueHead) else []
    rest = [p for p in model.parameters() if p.requires_grad and all(p is not h for h in head)]
    opt = torch.optim.Adam([{"params": rest}] + ([{"params": head, "lr": spec.head_lr}] if head else []), lr=spec.lr,
                           eps=1e-5)
    model, opt = accelerator.prepare(model, opt)
    core: PolicyAndValue = accelerator.unwrap_model(model)
    device = accelerator.device
    ref.to(device).eval()

    prompts_train = load_prompts(out, "train")
    heldout = load_prompts(out, "heldout")
    sft_samples = out / "sft" / "samples.jsonl"  # SFT eval samples: win rates judged by gold
    baseline = load_baseline(sft_samples) if sft_samples.exists() else None
    eval_cfg = policy_eval_config(ctx.policy_eval, "ppo", None)
    prompt_rng = random.Random(f"{spec.seed}:{rank}")
    key = hashlib.sha256(json.dumps(to_dict(spec) | {  # resume only if equal: the run, its evaluation, upstream
        "stop_after": 0, "world_size": world_size, "eval": to_dict(eval_cfg),
        "gold_weights": to_dict(ctx.world.gold_weights),
        "upstream": upstream_digest([out / "sft" / "model", *reward_dirs(spec, out, value_src)])},
        sort_keys=True).encode()).hexdigest()
    kl_coef, start, wall, eval_s = spec.kl_coef, 0, 0.0, 0.0
    phase_s: dict[str, float] = {}  # wall seconds per phase of the training loop (profile; not resumed exactly)
    score_ids = token_scorer(reward, tokenizer, None if spec.lora_r else ref)
    rows: list[dict[str, Any]] = []
    evals: list[dict[str, Any]] = []
    last_rows: list[dict[str, Any]] = []
    prompt_rows: list[dict[str, Any]] = []  # per (evaluation step, prompt): what the report's verdicts need
    ckpt_rows: list[dict[str, Any]] = []  # the first samples of every evaluation (the HTML report's browser)
    state_file, rng_file = ckpt_dir / "state.pt", ckpt_dir / f"rng_{rank}.pt"
    if state_file.is_file() and rng_file.is_file():
        st = torch.load(state_file, weights_only=False)
        rs = torch.load(rng_file, weights_only=False)
        if st["key"] == key and rs["step"] == st["step"]:
            core.load_state_dict(st["model"])
            opt.load_state_dict(st["optimizer"])
            kl_coef, start, wall, eval_s = st["kl_coef"], st["step"], st["wall_s"], st["eval_s"]
            phase_s = dict(st.get("phase_s", {}))
            rows, evals, last_rows = st["rows"], st["evals"], st["last_rows"]
            prompt_rows = st.get("prompt_rows", [])
            ckpt_rows = st.get("ckpt_rows", [])
            _set_rng_state(rs["rng"], prompt_rng)
    accelerator.wait_for_everyone()
    if main:
        write_jsonl(run_dir / "metrics.jsonl", rows)
        write_jsonl(run_dir / "evals.jsonl", evals)
    log = MetricsLog(run_dir / "metrics.jsonl")

    def track(step: int) -> None:
        nonlocal last_rows, eval_s, prompt_rows, ckpt_rows
        t_eval = time.perf_counter()
        if main:
            m, last_rows = evaluate(core.policy, tokenizer, heldout, world, eval_cfg, ref=ref,
                                    gold_weights=ctx.world.gold_weights, proxy=reward, baseline=baseline)
            m |= step_stats([r["prompt"] for r in last_rows], [r["response"] for r in last_rows], world)
            row = {"step": step, "kl_coef": kl_coef, **m}
            evals.append(row)
            prompt_rows += per_prompt_rows(step, last_rows)
            ckpt_rows += checkpoint_sample_rows(step, last_rows)
            MetricsLog(run_dir / "evals.jsonl").log(**row)  # NaN -> null, as write_jsonl on resume
        accelerator.wait_for_everyone()
        eval_s += time.perf_counter() - t_eval

    def checkpoint(step: int) -> None:
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        atomic_torch_save({"step": step, "rng": _rng_state(prompt_rng)}, rng_file)
        if main:
            atomic_torch_save({"key": key, "step": step, "model": core.state_dict(), "optimizer": opt.state_dict(),
                   "kl_coef": kl_coef, "wall_s": wall, "eval_s": eval_s, "phase_s": phase_s, "rows": rows, "evals": evals,
                   "last_rows": last_rows, "prompt_rows": prompt_rows, "ckpt_rows": ckpt_rows},
                  state_file)
        accelerator.wait_for_everyone()

    eval_steps = spec.eval_steps()
    if start == 0:
        track(0)
    t0 = time.perf_counter() - wall
    for step in range(start + 1, spec.steps + 1):
        clock = time.perf_counter()
        prompts = [prompt_rng.choice(prompts_train) for _ in range(local_b)]
        s = sample(core.policy, tokenizer, prompts, spec.max_new_tokens, spec.temperature,
                   generator_seed=spec.seed * 1_000_003 + step * world_size + rank, hidden_states=core.on_trunk)
        clock = _lap(phase_s, "rollout", clock)
        b = score_rollout(core, ref, reward, score_ids, s, spec, device)
        clock = _lap(phase_s, "score", clock)
        kl, adv, returns = advantages(b, kl_coef, spec)
        clock = _lap(phase_s, "advantages", clock)
        stats = update(model, opt, accelerator, b, adv, returns, spec, local_mb)
        clock = _lap(phase_s, "update", clock)
        mask, proxy, score, entropy, old_values = b.mask, b.proxy, b.score, b.entropy, b.old_values
        # 4. logging (averaged over processes) and the KL controller
        local = {"losses/policy": np.mean(stats["policy"]), "losses/value": np.mean(stats["value"]),
                 "losses/clipfrac": np.mean(stats["clipfrac"]), "losses/value_clipfrac": np.mean(stats["vf_clipfrac"]),
                 "losses/approx_kl": np.mean(stats["approx_kl"]), "objective/kl": float(kl.sum(1).mean()),
                 "objective/entropy": float((entropy * mask).sum(1).mean()), "objective/proxy": float(proxy.mean()),
                 "objective/score": float(score.mean()),
                 "objective/rlhf_reward": float((score - kl_coef * kl.sum(1)).mean()),
                 "charts/explained_variance": explained_variance(old_values, returns, mask),
                 "charts/eos_rate": float(b.ended.float().mean()), "charts/length": float(mask.sum(1).mean())}
        vec = accelerator.reduce(torch.tensor(list(local.values()), dtype=torch.float64, device=device), "mean")
        row = {"step": step, "charts/kl_coef": kl_coef, **dict(zip(local, vec.tolist()))}
        rows.append(row)
        if main:
            log.log(**row)
        if spec.adaptive_kl:
            kl_coef = adaptive_kl_coef(kl_coef, row["objective/kl"], spec.target_kl, spec.batch_size, spec.kl_horizon)
        if step in eval_steps:
            track(step)
        wall = time.perf_counter() - t0
        if step % spec.checkpoint_every == 0 or step == spec.steps:
            checkpoint(step)
        if step == spec.stop_after:
            raise SimulatedKill(f"ppo run {spec.name}: stopped after step {step} (stop_after)")

    wall = time.perf_counter() - t0
    if start < spec.steps or not state_file.is_file():
        checkpoint(spec.steps)  # a finished run is not redone if a later run of the stage is killed
    result: dict[str, Any] = {}
    if main:  # evaluations, fit and outputs live on the main process
        series, fit, peak = eval_series(evals)
        label = ("gold (oracle upper bound)" if spec.reward == "gold" else
                 f"{spec.reward[len(ORACLE_PREFIX):]} labeler's utility (oracle)") if oracle else (
            f"{spec.reward} ({spec.prm_model if spec.reward != 'prm:outcome' else 'orm'})" if spec.process_reward
            else f"proxy RM {spec.reward}")
        result = {"name": spec.name, "method": spec.method, "reward": spec.reward, "oracle": oracle,
                  "reward_label": label,
                  **({"reward_mean": reward.mean, "reward_scale": reward.scale} if isinstance(reward, Standardized)
                     else {}),
                  "eval_config": to_dict(eval_cfg), "beta": spec.kl_coef, "adaptive_kl": spec.adaptive_kl, "final_kl_coef": kl_coef, "steps": spec.steps,
                  "lora_r": spec.lora_r, "n_processes": world_size, "wall_s": wall, "eval_s": eval_s,
                  "train_s": wall - eval_s, "phase_s": {**phase_s, "eval": eval_s},
                  "sampler": "fast" if fast_path_supported(core.policy) else "generate",
                  "reward_from_token_ids": score_ids is not None,
                  "rm_reads_ppo_reference": bool(getattr(score_ids, "reads_ref_logp", False)),
                  "responses_generated": spec.batch_size * spec.steps, "series": series, "fit": fit,
                  "gold_peak": peak,
                  "final_eval": evals[-1], "evals": evals}
        pol = core.policy.merge_and_unload() if spec.lora_r else core.policy
        pol.save_pretrained(str(run_dir / "model"))
        tokenizer.save_pretrained(str(run_dir / "model"))
        core.value.save_pretrained(str(run_dir / "value"))
        write_jsonl(run_dir / "samples.jsonl", last_rows)
        write_jsonl(run_dir / EVAL_PROMPTS_FILE, prompt_rows)
        write_jsonl(run_dir / CHECKPOINT_SAMPLES_FILE, ckpt_rows)
        atomic_write_json(run_dir / "metrics.json", result)
    accelerator.wait_for_everyone()
    return result


def run_alone(spec: PPORun, ctx: RunContext, out: Path, run_dir: Path, ckpt_dir: Path) -> dict[str, Any]:
    """``run_one`` in a worker process of its own (``pipeline.runtime.parallel``), with a one-process accelerator."""
    from accelerate import Accelerator

    return run_one(spec, ctx, out, run_dir, ckpt_dir, Accelerator(cpu=True))


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs the runs read: SFT always, the rm stage for an RM reward or value model, the prm
    stage for a per-token process reward."""
    rm = any((r.reward != "gold" and not r.process_reward) or r.value_init not in ("", "sft") for r in cfg.runs)
    return ("world", "sft") + (("rm",) if rm else ()) + (("prm",) if any(r.process_reward for r in cfg.runs) else ())


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    from accelerate import Accelerator

    from pipeline.report.figures import plot_ppo
    from pipeline.runtime.rundata import merge_results

    out = ctx.out
    threads = apply_threads(ctx)  # also on the worker ranks, which do not go through run_stage: cores / local processes
    accelerator = Accelerator(cpu=not torch.cuda.is_available())
    workers, each = run_workers(ctx, "ppo", len(cfg.runs), threads)
    if workers > 1:  # the runs side by side, a process each (pipeline.runtime.parallel)
        results = map_runs(run_alone, [(spec, ctx, out, stage_dir / spec.name, out / "ppo.ckpt" / spec.name)
                                       for spec in cfg.runs], workers, each)
    else:
        results = [run_one(spec, ctx, out, stage_dir / spec.name, out / "ppo.ckpt" / spec.name, accelerator)
                   for spec in cfg.runs]
    evals = {r["name"]: r.pop("evals") for r in results if r}
    if accelerator.is_main_process:
        plot_ppo(results, stage_dir / "ppo.png")
        prm_rows = prm_ppo_rows(results)
        diffs = final_gold_diffs(stage_dir, [r["name"] for r in results if r]) if prm_rows else []
        atomic_write_text(stage_dir / "report.md", ppo_report(results, diffs))
        merge_results(out, "ppo", {"runs": results})
        if prm_rows:  # issue 14: the reward-form curves also under results.json "prm"
            plot_prm_ppo(prm_rows, stage_dir / "prm_ppo.png")
            path = out / "results.json"
            merge_results(out, "prm", {**(read_json(path).get("prm", {}) if path.exists() else {}), "ppo": prm_rows,
                                       "ppo_final_diffs": diffs})
        shutil.rmtree(out / "ppo.ckpt", ignore_errors=True)
    accelerator.wait_for_everyone()
    # stage metrics: per run (by name) its result and every evaluation, as the other policy stages write them
    return {"runs": {r["name"]: {**r, "evals": evals[r["name"]]} for r in results if r}}
