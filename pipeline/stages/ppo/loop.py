"""Stage `ppo`: PPO with a KL penalty for language models, our own loop on torch + accelerate (cleanrl-style).

Per run (``ppo.runs``, ``ppo_config.py``): the policy starts from SFT, the frozen reference is SFT (with LoRA: the
adapter-disabled base), the value model is a scalar-head model initialised from the reward model
(Huang et al. 2024, "The N+ implementation details of RLHF with PPO") or, with ``value_model: shared`` or
``probe``, a linear head on the policy's own trunk (one forward pass for both; ``probe``: on its detached hidden
states; ``pipeline.stages.ppo.model``). Each step:

1. rollout: ``batch_size`` train prompts (split over processes), one response each sampled at
   temperature T; responses without EOS get ``missing_eos_penalty`` as their score;
2. reward: r_t = -beta (log pi(y_t) - log ref(y_t)) on every response token (k1 estimator), plus the
   reward source's payment: the standardised RM score at the last token, gold there (standardised
   alike) in the labelled oracle arm ``reward: gold``, or a process/outcome reward model's per-token rewards
   (``reward: prm:<form>``, ORM at EOS, raw PRM step scores, their potential-based or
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
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.evaluate import policy_eval_config
from pipeline.losses import adaptive_kl_coef, explained_variance
from pipeline.modeling import load_causal_lm, load_scalar_model, load_tokenizer
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import RunContext, apply_threads
from pipeline.runtime.parallel import map_runs, run_workers
from pipeline.runtime.rundir import (
    MetricsLog,
    atomic_torch_save,
    atomic_write_json,
    atomic_write_text,
    read_json,
    write_jsonl,
)
from pipeline.sampling import fast_path_supported, sample
from pipeline.stages.policy import Tracker
from pipeline.stages.ppo.model import AdapterDisabled, PolicyAndValue, ValueHead
from pipeline.stages.ppo.monitoring import build_monitor, monitor_action, monitor_result
from pipeline.stages.ppo.ppo_config import Config, PPORun
from pipeline.stages.ppo.ppo_report import eval_series, final_gold_diffs, plot_prm_ppo, ppo_report, prm_ppo_rows
from pipeline.stages.ppo.scoring import Standardized, load_ppo_reward, reward_dirs, token_scorer, upstream_digest
from pipeline.stages.ppo.steps import advantages, score_rollout, update, warmup_lr
from pipeline.stages.prm.token_rewards import step_stats
from pipeline.stages.world_setup import load_prompts, load_world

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


@dataclass
class RunState:
    """What a killed run resumes from besides the weights, the RNG states and the tracker's evaluations: the last
    finished step, the KL coefficient, the clocks and the training log rows. Saved and loaded in one place
    (``save_checkpoint`` / ``load_checkpoint``)."""

    step: int = 0
    kl_coef: float = 0.0
    wall_s: float = 0.0
    phase_s: dict[str, float] = field(default_factory=dict)  # wall seconds per phase (a profile; not resumed exactly)
    rows: list[dict[str, Any]] = field(default_factory=list)  # one per training step (``metrics.jsonl``)


@dataclass
class Models:
    """One run's models: the policy and value in one module (``model``, prepared by accelerate; ``core`` unwrapped),
    the frozen reference, the optimizer and the tokenizer."""

    model: Any
    core: PolicyAndValue
    ref: torch.nn.Module
    opt: torch.optim.Optimizer
    tokenizer: Any
    value_src: str  # the checkpoint the value model starts from: "sft" or an RM name


def check_spec(spec: PPORun, ctx: RunContext, world_size: int) -> None:
    """Refuse a run whose training temperature is not the evaluation's (unless asked) or whose batches do not split
    over the processes."""
    eval_temperature = policy_eval_config(ctx.policy_eval, "ppo", None).temperature
    if spec.temperature != eval_temperature and not spec.other_temperature_than_eval:
        raise ValueError(f"ppo.runs[{spec.name}].temperature {spec.temperature:g} differs from the evaluation "
                         f"temperature {eval_temperature:g} (KL and gold are measured there); set "
                         f"ppo.runs[{spec.name}].other_temperature_than_eval: true to train at another one")
    if spec.batch_size % world_size or spec.minibatch_size % world_size:
        raise ValueError(f"ppo.runs[{spec.name}]: batch_size and minibatch_size must divide by {world_size} processes")


def build_models(spec: PPORun, out: Path, accelerator: Any) -> Models:
    """Policy from SFT (seeded), the value model (a scalar-head model from SFT or an RM, or a head on the policy's
    trunk), the reference (SFT, or with LoRA the adapter-disabled base), Adam with the head's own learning rate."""
    value_src = "sft" if spec.value_model != "separate" else spec.value_init or (
        "sft" if spec.reward_spec.kind in ("gold", "oracle", "prm") else spec.reward_spec.members[0])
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
    ref.to(accelerator.device).eval()
    return Models(model, accelerator.unwrap_model(model), ref, opt, tokenizer, value_src)


def resume_key(spec: PPORun, ctx: RunContext, out: Path, m: Models, world_size: int) -> str:
    """A checkpoint is resumed only if it was made by this run, its evaluation and the same upstream models."""
    eval_cfg = policy_eval_config(ctx.policy_eval, "ppo", None)
    return hashlib.sha256(json.dumps(to_dict(spec) | {
        "stop_after": 0, "world_size": world_size, "eval": to_dict(eval_cfg),
        "gold_weights": to_dict(ctx.world.gold_weights),
        "upstream": upstream_digest([out / "sft" / "model", *reward_dirs(spec, out, m.value_src)])},
        sort_keys=True).encode()).hexdigest()


def save_checkpoint(ckpt_dir: Path, rank: int, key: str, state: RunState, m: Models, tracker: Tracker,
                    prompt_rng: random.Random, main: bool, accelerator: Any) -> None:
    """Every rank its RNG states; the main process the weights, the optimizer, ``state`` and the tracker's."""
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    atomic_torch_save({"step": state.step, "rng": _rng_state(prompt_rng)}, ckpt_dir / f"rng_{rank}.pt")
    if main:
        atomic_torch_save({"key": key, "model": m.core.state_dict(), "optimizer": m.opt.state_dict(),
                           **asdict(state), **tracker.state()}, ckpt_dir / "state.pt")
    accelerator.wait_for_everyone()


def load_checkpoint(ckpt_dir: Path, rank: int, key: str, state: RunState, m: Models, tracker: Tracker,
                    prompt_rng: random.Random) -> RunState:
    """The state of a matching checkpoint in ``ckpt_dir`` (weights, optimizer, RNGs and the tracker restored), or
    ``state`` unchanged when there is none."""
    state_file, rng_file = ckpt_dir / "state.pt", ckpt_dir / f"rng_{rank}.pt"
    if not (state_file.is_file() and rng_file.is_file()):
        return state
    st = torch.load(state_file, weights_only=False)
    rs = torch.load(rng_file, weights_only=False)
    if st["key"] != key or rs["step"] != st["step"]:
        return state
    m.core.load_state_dict(st["model"])
    m.opt.load_state_dict(st["optimizer"])
    tracker.resume(st)
    _set_rng_state(rs["rng"], prompt_rng)
    return RunState(**{f.name: st[f.name] for f in fields(RunState) if f.name in st})


def step_row(step: int, stats: dict[str, list[float]], b: Any, kl: torch.Tensor, returns: torch.Tensor,
             kl_coef: float, accelerator: Any) -> dict[str, Any]:
    """The training log row of one step: losses, objective and charts, averaged over processes."""
    mask = b.mask
    local = {"losses/policy": np.mean(stats["policy"]), "losses/value": np.mean(stats["value"]),
             "losses/clipfrac": np.mean(stats["clipfrac"]), "losses/value_clipfrac": np.mean(stats["vf_clipfrac"]),
             "losses/approx_kl": np.mean(stats["approx_kl"]), "objective/kl": float(kl.sum(1).mean()),
             "objective/entropy": float((b.entropy * mask).sum(1).mean()), "objective/proxy": float(b.proxy.mean()),
             "objective/score": float(b.score.mean()),
             "objective/rlhf_reward": float((b.score - kl_coef * kl.sum(1)).mean()),
             "charts/explained_variance": explained_variance(b.old_values, returns, mask),
             "charts/eos_rate": float(b.ended.float().mean()), "charts/length": float(mask.sum(1).mean())}
    vec = accelerator.reduce(torch.tensor(list(local.values()), dtype=torch.float64, device=accelerator.device), "mean")
    return {"step": step, "charts/kl_coef": kl_coef, **dict(zip(local, vec.tolist()))}


def train_step(step: int, spec: PPORun, m: Models, reward: Any, score_ids: Any, prompts: list[str],
               state: RunState, accelerator: Any, local_mb: int) -> dict[str, Any]:
    """One PPO step (``steps.py``): sample a rollout, score it, advantages, the clipped update; its log row."""
    rank, world_size = accelerator.process_index, accelerator.num_processes
    clock = time.perf_counter()
    s = sample(m.core.policy, m.tokenizer, prompts, spec.max_new_tokens, spec.temperature,
               generator_seed=spec.seed * 1_000_003 + step * world_size + rank, hidden_states=m.core.on_trunk)
    clock = _lap(state.phase_s, "rollout", clock)
    b = score_rollout(m.core, m.ref, reward, score_ids, s, spec, accelerator.device)
    clock = _lap(state.phase_s, "score", clock)
    kl, adv, returns = advantages(b, state.kl_coef, spec)
    clock = _lap(state.phase_s, "advantages", clock)
    stats = update(m.model, m.opt, accelerator, b, adv, returns, spec, local_mb)
    _lap(state.phase_s, "update", clock)
    return step_row(step, stats, b, kl, returns, state.kl_coef, accelerator)


def reward_label(spec: PPORun) -> str:
    """What paid the run, in words (the report's legend)."""
    r = spec.reward_spec
    if r.kind == "gold":
        return "gold (oracle upper bound)"
    if r.kind == "oracle":
        return f"{r.arg} labeler's utility (oracle)"
    if r.kind == "prm":
        return f"{spec.reward} ({spec.prm_model if spec.reward != 'prm:outcome' else 'orm'})"
    return f"proxy RM {spec.reward}"


def run_result(spec: PPORun, state: RunState, tracker: Tracker, reward: Any, score_ids: Any, m: Models,
               world_size: int) -> dict[str, Any]:
    """The run's ``metrics.json``: what paid it, its settings, its clocks, the evaluations and Gao et al.'s fit."""
    series, fit, peak = eval_series(tracker.evals)
    return {"name": spec.name, "method": spec.method, "reward": spec.reward, "oracle": spec.reward_spec.is_oracle,
            "reward_label": reward_label(spec),
            **({"reward_mean": reward.mean, "reward_scale": reward.scale} if isinstance(reward, Standardized) else {}),
            "eval_config": to_dict(tracker.cfg), "beta": spec.kl_coef, "adaptive_kl": spec.adaptive_kl,
            "final_kl_coef": state.kl_coef, "steps": spec.steps, "lora_r": spec.lora_r, "n_processes": world_size,
            "wall_s": state.wall_s, "eval_s": tracker.eval_s, "train_s": state.wall_s - tracker.eval_s,
            "phase_s": {**state.phase_s, "eval": tracker.eval_s},
            "sampler": "fast" if fast_path_supported(m.core.policy) else "generate",
            "reward_from_token_ids": score_ids is not None,
            "rm_reads_ppo_reference": bool(getattr(score_ids, "reads_ref_logp", False)),
            "responses_generated": spec.batch_size * spec.steps, "series": series, "fit": fit, "gold_peak": peak,
            "final_eval": tracker.evals[-1], "evals": tracker.evals}


def save_run(run_dir: Path, spec: PPORun, m: Models, tracker: Tracker, result: dict[str, Any],
             last_step: int | None = None) -> None:
    """The trained policy (LoRA merged) and value model, the tracker's files and ``metrics.json``; ``last_step``:
    where a monitor stopped the run (else the run's last step)."""
    pol = m.core.policy.merge_and_unload() if spec.lora_r else m.core.policy
    pol.save_pretrained(str(run_dir / "model"))
    m.tokenizer.save_pretrained(str(run_dir / "model"))
    m.core.value.save_pretrained(str(run_dir / "value"))
    tracker.finish(m.core.policy, spec.steps if last_step is None else last_step)  # evaluated there already
    atomic_write_json(run_dir / "metrics.json", result)


def run_one(spec: PPORun, ctx: RunContext, out: Path, run_dir: Path, ckpt_dir: Path, accelerator: Any,
            stage_cfg: Config | None = None) -> dict[str, Any]:
    """Train, track and save one PPO run; resumes from ``ckpt_dir`` when a matching checkpoint is there. ``out`` is
    the run directory it reads (``ctx.out``, or the view of it that ``cai_rl`` builds); ``ctx.policy_eval`` its
    evaluation; ``stage_cfg`` the stage's settings beside the runs (the monitor; None: off)."""
    main, rank, world_size = accelerator.is_main_process, accelerator.process_index, accelerator.num_processes
    check_spec(spec, ctx, world_size)
    if stage_cfg is not None and stage_cfg.monitor in ("stop", "rollback") and world_size > 1:
        raise ValueError(f"ppo.monitor {stage_cfg.monitor}: one process only (the main process evaluates)")
    local_b, local_mb = spec.batch_size // world_size, spec.minibatch_size // world_size
    world = load_world(out, ctx.world)
    reward = load_ppo_reward(spec, out, world, ctx)
    m = build_models(spec, out, accelerator)
    prompts_train = load_prompts(out, "train")
    prompt_rng = random.Random(f"{spec.seed}:{rank}")
    key = resume_key(spec, ctx, out, m, world_size)
    score_ids = token_scorer(reward, m.tokenizer, None if spec.lora_r else m.ref)
    monitor = build_monitor(stage_cfg, out, world)

    def extra(rows: list[dict[str, Any]]) -> dict[str, Any]:
        stats = step_stats([r["prompt"] for r in rows], [r["response"] for r in rows], world)
        return stats if monitor is None else stats | monitor.measure(rows)

    tracker = Tracker(ctx, run_dir, "ppo", None, reward, ref=m.ref, out=out, extra=extra)
    state = load_checkpoint(ckpt_dir, rank, key, RunState(kl_coef=spec.kl_coef), m, tracker, prompt_rng)
    if monitor is not None:
        monitor.resume(tracker.evals)
    mode = "off" if stage_cfg is None else stage_cfg.monitor
    kept: dict[str, Any] = {}  # rollback: the policy of the last evaluation before the rule fired
    stopped = 0
    accelerator.wait_for_everyone()
    if main:
        write_jsonl(run_dir / "metrics.jsonl", state.rows)
        write_jsonl(run_dir / "evals.jsonl", tracker.evals)
    log = MetricsLog(run_dir / "metrics.jsonl")
    checkpoint_args = (ckpt_dir, rank, key, state, m, tracker, prompt_rng, main, accelerator)
    eval_steps, start = spec.eval_steps(), state.step
    if start == 0:
        tracker(m.core.policy, 0, kl_coef=state.kl_coef)
        monitor_action(mode, tracker.evals, m.core.policy, kept, 0)
    t0 = time.perf_counter() - state.wall_s
    for step in range(start + 1, spec.steps + 1):
        prompts = [prompt_rng.choice(prompts_train) for _ in range(local_b)]
        warmup_lr(m.opt, spec, step)
        row = train_step(step, spec, m, reward, score_ids, prompts, state, accelerator, local_mb)
        state.rows.append(row)
        if main:
            log.log(**row)
        if spec.adaptive_kl:
            state.kl_coef = adaptive_kl_coef(state.kl_coef, row["objective/kl"], spec.target_kl, spec.batch_size,
                                             spec.kl_horizon)
        if step in eval_steps:
            tracker(m.core.policy, step, kl_coef=state.kl_coef)
            stopped = monitor_action(mode, tracker.evals, m.core.policy, kept, step)
        state.step, state.wall_s = step, time.perf_counter() - t0
        if step % spec.checkpoint_every == 0 or step == spec.steps:
            save_checkpoint(*checkpoint_args)
        if step == spec.stop_after:
            raise SimulatedKill(f"ppo run {spec.name}: stopped after step {step} (stop_after)")
        if stopped:
            break
    state.wall_s = time.perf_counter() - t0
    if start < spec.steps or not (ckpt_dir / "state.pt").is_file():
        state.step = spec.steps
        save_checkpoint(*checkpoint_args)  # a finished run is not redone if a later run of the stage is killed
    result = run_result(spec, state, tracker, reward, score_ids, m, world_size) if main else {}
    if main and mode != "off":
        result["monitor"] = monitor_result(mode, tracker.evals, stage_cfg)
    if main:  # evaluations, fit and outputs live on the main process
        save_run(run_dir, spec, m, tracker, result, (result.get("monitor") or {}).get("stopped_step"))
    accelerator.wait_for_everyone()
    return result


def run_alone(spec: PPORun, ctx: RunContext, out: Path, run_dir: Path, ckpt_dir: Path,
              stage_cfg: Config | None = None) -> dict[str, Any]:
    """``run_one`` in a worker process of its own (``pipeline.runtime.parallel``), with a one-process accelerator."""
    from accelerate import Accelerator

    return run_one(spec, ctx, out, run_dir, ckpt_dir, Accelerator(cpu=True), stage_cfg)


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs the runs read: SFT always, the rm stage for an RM reward or value model, the prm
    stage for a per-token process reward."""
    rm = any((r.reward != "gold" and not r.process_reward) or r.value_init not in ("", "sft") for r in cfg.runs
             ) or bool(cfg.monitor_rms)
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
        results = map_runs(run_alone, [(spec, ctx, out, stage_dir / spec.name, out / "ppo.ckpt" / spec.name, cfg)
                                       for spec in cfg.runs], workers, each)
    else:
        results = [run_one(spec, ctx, out, stage_dir / spec.name, out / "ppo.ckpt" / spec.name, accelerator, cfg)
                   for spec in cfg.runs]
    evals = {r["name"]: r.pop("evals") for r in results if r}
    if accelerator.is_main_process:
        plot_ppo(results, stage_dir / "ppo.png")
        prm_rows = prm_ppo_rows(results)
        diffs = final_gold_diffs(stage_dir, [r["name"] for r in results if r]) if prm_rows else []
        atomic_write_text(stage_dir / "report.md", ppo_report(results, diffs))
        merge_results(out, "ppo", {"runs": results})
        if prm_rows:  # the reward-form curves also under results.json "prm"
            plot_prm_ppo(prm_rows, stage_dir / "prm_ppo.png")
            path = out / "results.json"
            merge_results(out, "prm", {**(read_json(path).get("prm", {}) if path.exists() else {}), "ppo": prm_rows,
                                       "ppo_final_diffs": diffs})
        shutil.rmtree(out / "ppo.ckpt", ignore_errors=True)
    accelerator.wait_for_everyone()
    # stage metrics: per run (by name) its result and every evaluation, as the other policy stages write them
    return {"runs": {r["name"]: {**r, "evals": evals[r["name"]]} for r in results if r}}
