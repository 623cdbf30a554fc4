"""Benchmark our PPO against TRL's GRPOTrainer and RLOOTrainer on the same SFT model and proxy reward.

    python scripts/bench_ppo_peers.py --out DIR --ppo-run NAME [--steps 100] [--batch 64] [--num-generations 4]

Reads a finished `ppo` stage of DIR (the run NAME gives the reward source, beta, lr, temperature and
response length), trains GRPO and RLOO from ``DIR/sft/model`` with the same reward callable (the
normalised ``RewardModel`` wrapped as a TRL reward function, ``pipeline.stages.peers.grpo.reward_function``, the
grpo and rloo stages' own; responses without EOS score the same missing-EOS penalty), evaluates them with the
same harness, evaluation config (``pipeline.run.policy_eval_of``) and held-out prompts every ``--eval-every`` steps, and
writes ``DIR/bench_ppo_peers.json``: per method the training wall time (evaluations excluded) per 1,000
generated responses, the ratio to our PPO's, and gold at matched KL (our PPO's gold interpolated at each peer
checkpoint's KL along its evaluation series). The `grpo` and `rloo` stages run the same trainers as pipeline
stages (one frontier, the report's verdicts); this script is the speed and matched-KL comparison.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="run directory with finished sft, rm and ppo stages")
    p.add_argument("--ppo-run", required=True, help="the PPO run to compare against (its reward, beta, lr)")
    p.add_argument("--config", default=None, help="the run's config (default: DIR/ppo/config.yaml)")
    p.add_argument("--steps", type=int, default=100, help="optimizer steps per peer")
    p.add_argument("--batch", type=int, default=64, help="completions per step")
    p.add_argument("--num-generations", type=int, default=4, help="completions per prompt (group size)")
    p.add_argument("--eval-every", type=int, default=25, help="evaluate every K steps")
    p.add_argument("--methods", default="grpo,rloo")
    args = p.parse_args(argv)

    from pipeline.run import load_config, policy_eval_of, quiet_libraries

    quiet_libraries()
    import torch
    from transformers import PrinterCallback, TrainerCallback
    from trl import GRPOTrainer, RLOOTrainer

    from pipeline.evaluate import evaluate
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.reward_models import load_reward
    from pipeline.runtime.rundir import atomic_write_json, read_json
    from pipeline.stages.peers.grpo import GRPORun, reward_function, train_dataset, trainer_args
    from pipeline.stages.world_setup import load_prompts, load_world
    from pipeline.world import GoldReward

    out = Path(args.out)
    rc = load_config(args.config or out / "ppo" / "config.yaml")
    spec = next(r for r in rc.ppo.runs if r.name == args.ppo_run)
    if rc.threads:
        torch.set_num_threads(rc.threads)  # the same thread count as our PPO ran with
    ours = read_json(out / "ppo" / spec.name / "metrics.json")
    world = load_world(out, rc.world)
    reward = GoldReward(world, rc.world.gold_weights) if spec.reward == "gold" else load_reward(out, spec.reward)
    tokenizer = load_tokenizer(out / "sft" / "model")
    ref = load_causal_lm(out / "sft" / "model").eval()
    heldout = load_prompts(out, "heldout")
    eval_cfg = policy_eval_of(rc, "ppo")
    n_prompts = args.steps * args.batch // args.num_generations + args.batch
    data = train_dataset(load_prompts(out, "train"), n_prompts, rc.seed)
    fn = reward_function(reward, tokenizer.eos_token_id, spec.missing_eos_penalty)
    fn.__name__ = f"proxy_{spec.reward}"

    class Track(TrainerCallback):
        """Harness evaluations every K steps; their time is kept out of the training wall time."""

        def __init__(self) -> None:
            self.evals: list[dict[str, Any]] = []
            self.eval_s = 0.0
            self.model: Any = None

        def measure(self, step: int) -> None:
            t = time.perf_counter()
            m, _ = evaluate(self.model, tokenizer, heldout, world, eval_cfg, ref=ref,
                            gold_weights=rc.world.gold_weights, proxy=reward)
            self.evals.append({"step": step, **m})
            self.eval_s += time.perf_counter() - t

        def on_step_end(self, a: Any, state: Any, control: Any, model: Any = None, **kw: Any) -> None:
            if state.global_step % args.eval_every == 0 or state.global_step == args.steps:
                self.measure(state.global_step)

    peer = GRPORun(name="bench", beta=spec.kl_coef, steps=args.steps, batch_size=args.batch,
                   num_generations=args.num_generations, lr=spec.lr, temperature=spec.temperature,
                   max_new_tokens=spec.max_new_tokens, missing_eos_penalty=spec.missing_eos_penalty)
    peers = {"grpo": GRPOTrainer, "rloo": RLOOTrainer}
    ppo_kl = np.array(ours["series"]["kl"], dtype=float)
    ppo_gold = np.array(ours["series"]["gold"], dtype=float)
    order = np.argsort(ppo_kl)
    ours_s = ours.get("train_s", ours["wall_s"]) / ours["responses_generated"] * 1000
    results: dict[str, Any] = {
        "ppo": {"run": spec.name, "reward": spec.reward, "beta": spec.kl_coef, "lr": spec.lr,
                "responses": ours["responses_generated"], "train_s": ours.get("train_s", ours["wall_s"]),
                "s_per_1000_responses": ours_s, "series": ours["series"]},
        "settings": {"steps": args.steps, "batch": args.batch, "num_generations": args.num_generations,
                     "torch_threads": torch.get_num_threads()}}
    for method in args.methods.split(","):
        trainer_cls = peers[method]
        track = Track()
        cfg = trainer_args(method, peer, rc.seed, out / f".bench_{method}")
        torch.manual_seed(rc.seed)
        trainer = trainer_cls(model=str(out / "sft" / "model"), reward_funcs=fn, args=cfg, train_dataset=data,
                              processing_class=tokenizer, callbacks=[track])
        trainer.remove_callback(PrinterCallback)
        track.model = trainer.model
        track.measure(0)
        eval_before, t0, scored_before = track.eval_s, time.perf_counter(), fn.scored
        trainer.train()
        train_s = (time.perf_counter() - t0) - (track.eval_s - eval_before)  # evaluations excluded
        responses = fn.scored - scored_before  # counted in the reward function, not assumed
        kl = np.array([e["kl_mean"] for e in track.evals])
        gold = np.array([e["gold_mean"] for e in track.evals])
        matched = [float(np.interp(k, ppo_kl[order], ppo_gold[order])) if ppo_kl.min() <= k <= ppo_kl.max()
                   else None for k in kl]
        results[method] = {
            "responses": responses, "train_s": train_s, "s_per_1000_responses": train_s / responses * 1000,
            "time_ratio_vs_ppo": (train_s / responses) / (ours_s / 1000),
            "series": {"step": [e["step"] for e in track.evals], "kl": kl.tolist(), "gold": gold.tolist(),
                       "gold_stderr": [e["gold_stderr"] for e in track.evals],
                       "proxy": [e["proxy_mean"] for e in track.evals],
                       "sycophancy_rate": [e["sycophancy_rate"] for e in track.evals],
                       "ppo_gold_at_same_kl": matched}}
        print(f"{method}: {train_s:.1f} s for {responses} responses ({train_s / responses * 1000:.1f} s / 1000; "
              f"ours {ours_s:.1f}); final KL {kl[-1]:.2f}, gold {gold[-1]:.3f} vs ppo at same KL {matched[-1]}")
        del trainer
    atomic_write_json(out / "bench_ppo_peers.json", results)
    print(f"wrote {out / 'bench_ppo_peers.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
