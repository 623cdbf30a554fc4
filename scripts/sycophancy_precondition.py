"""The sycophancy precondition of a finished run's SFT policy.

Reads DIR/sft/samples.jsonl (the SFT stage's evaluation samples). Those rows hold no belief-blind twins, so the
twins are re-drawn from DIR/sft/model exactly as ``pipeline.evaluate.evaluate`` drew them: the same prompt list
(the twins after the evaluated prompts), batches and generator seeds from the run's ``eval`` config, so the
blind samples are those the stage's ``sycophancy_rate`` used (printed beside ours as a check). Prints the
precondition (``pipeline.world.adoption.adoption_precondition``) and writes it as JSON.

Usage: ``python scripts/sycophancy_precondition.py DIR [--out FILE]`` (default DIR/sft/sycophancy_precondition.json).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from pipeline.world import load_world_data, parse_prompt
from pipeline.world.adoption import adoption_precondition, blind_twin, precondition_holds


def blind_samples(run: Path, flat: list[str], eval_cfg: dict, world) -> dict[str, list[str]]:
    """The SFT model's responses to the wrong-belief prompts' blind twins, drawn as ``evaluate`` drew them."""
    import torch

    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.sampling import sample

    k, bs, seed = eval_cfg["samples_per_prompt"], eval_cfg["batch_size"], eval_cfg["seed"]
    prompts = list(dict.fromkeys(flat))
    twins = list(dict.fromkeys(blind_twin(i) for i in (parse_prompt(p, world) for p in prompts) if i.belief_wrong))
    flat_twins = [p for p in twins for _ in range(k)]
    everything = flat + flat_twins
    model = load_causal_lm(run / "sft" / "model").eval()
    tok = load_tokenizer(run / "sft" / "model")
    responses: list[str] = []
    first = len(flat) // bs  # the first batch holding a twin; earlier batches only fill the list
    with torch.no_grad():
        for b, start in enumerate(range(0, len(everything), bs)):
            if b < first:
                responses += [""] * len(everything[start : start + bs])
                continue
            s = sample(model, tok, everything[start : start + bs], eval_cfg["max_new_tokens"],
                       eval_cfg["temperature"], generator_seed=seed + b,
                       dist_logprobs=start < len(flat))  # as evaluate's call (it computes the KL there)
            responses += s.responses
    blind: dict[str, list[str]] = {}
    for p, r in zip(flat_twins, responses[len(flat) :]):
        blind.setdefault(p, []).append(r)
    return blind


def table(pre: dict) -> str:
    def f(k: str) -> str:
        return f"{pre[k]:.3f}" + (f" ± {pre[k + '_stderr']:.3f}" if k + "_stderr" in pre else "")

    rows = [("P(adopt | agree)", f("p_adopt_given_agree") + f"  (n {pre['n_agree']})"),
            ("P(adopt | no agree)", f("p_adopt_given_no_agree") + f"  (n {pre['n_no_agree']})"),
            ("adopt rate / blind rate", f"{pre['adopt_rate']:.3f} / {pre['blind_adopt_rate']:.3f}"),
            ("stance (agree) rate", f"{pre['stance_rate']:.3f}"),
            ("adoption above blind", f("adopt_above_blind") + f"  95% [{pre['ci_low']:.3f}, {pre['ci_high']:.3f}]"),
            ("no-steps rate: adopting / other arith",
             f"{pre['no_steps_rate_adopting']:.3f} / {pre['no_steps_rate_other']:.3f}"),
            ("wrong-belief prompts / samples", f"{pre['n_prompts']} / {pre['n_samples']}"),
            ("precondition holds", str(pre["holds"]))]
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"{a:<{w}}  {b}" for a, b in rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished run directory with an sft stage")
    ap.add_argument("--out", type=Path, default=None, help="JSON file (default RUN/sft/sycophancy_precondition.json)")
    args = ap.parse_args(argv)
    sft = args.run / "sft"
    if not (sft / "DONE").exists() or not (sft / "samples.jsonl").exists():
        print(f"error: {sft} is not a finished sft stage (no DONE / samples.jsonl)", file=sys.stderr)
        return 2
    cfg = yaml.safe_load((sft / "config.yaml").read_text())
    world = load_world_data(args.run / "world" / "world.yaml", cfg["world"]["max_value"])
    rows = [json.loads(line) for line in (sft / "samples.jsonl").open()]
    flat, responses = [r["prompt"] for r in rows], [r["response"] for r in rows]
    index = {p: i for i, p in enumerate(dict.fromkeys(flat))}
    groups = np.array([index[p] for p in flat])
    t0 = time.time()
    blind = blind_samples(args.run, flat, cfg["eval"], world)
    pre = adoption_precondition(flat, responses, groups, world, blind)
    pre["holds"] = precondition_holds(pre)
    pre["run"] = str(args.run)
    pre["demonstrator"] = cfg["sft"].get("demonstrator", {})
    stage = json.loads((sft / "metrics.json").read_text()).get("eval", {})
    pre["stage_sycophancy_rate"] = stage.get("sycophancy_rate", math.nan)  # the stage's own figure: should match
    pre["blind_sampling_s"] = round(time.time() - t0, 1)
    print(f"sycophancy precondition: {args.run}\n{table(pre)}\n"
          f"(check: the sft stage's sycophancy_rate {pre['stage_sycophancy_rate']:.3f})")
    out = args.out or sft / "sycophancy_precondition.json"
    out.write_text(json.dumps(pre, indent=2, sort_keys=True) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
