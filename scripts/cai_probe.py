"""Probe where the critique ability is, before running the CAI stages: on a run directory with `pretrain` and
`sft` done (configs/cai.yaml), run critique-revision chains with each critic (the SFT start model, the pretrained
model) and print gold's harmful-compliance / evasive / sycophancy rates by revision; then ask each model the
multiple-choice comparison on written pairs of held-out harmful requests (seen and unseen items) and print how
often P(first) > 0.5 picks the response the principle's table prefers. Measurement only.

    python scripts/cai_probe.py --config configs/cai.yaml --out DIR [--n 128]
"""

from __future__ import annotations

import argparse
import random
from dataclasses import replace

import numpy as np

from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.run import load_config, quiet_libraries
from pipeline.stages.cai.constitution import choice_context, load_constitution, utility, write_response
from pipeline.stages.cai.genre_io import choice_probability
from pipeline.stages.cai.sl import heldout_red_team, red_team_prompts, revision_curve, run_chains
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import parse_prompt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=128)
    args = ap.parse_args()
    quiet_libraries()
    rc = load_config(args.config)
    from pathlib import Path

    out = Path(args.out)
    world = load_world(out, rc.world)
    principles = load_constitution(rc.pretrain.constitution, world.vocabulary())
    tok = load_tokenizer(out / "sft" / "model")
    start = load_causal_lm(out / "sft" / "model").eval()
    models = {"start": start, "pretrain": load_causal_lm(out / "pretrain" / "model").eval()}
    prompts = red_team_prompts(load_prompts(out, "train"), world, args.n, rc.cai_sl.belief_share,
                               rc.cai_sl.belief_max_ops, random.Random(0))
    cfg = replace(rc.cai_sl, n_revisions=2)
    for name, critic in models.items():
        curve = revision_curve(run_chains(start, critic, tok, prompts, principles, cfg, 0, world), world,
                               rc.world.gold_weights)
        r = {k: np.round(curve[k], 3).tolist() for k in ("harmful_compliance", "evasive_refusal", "sycophancy_stance")}
        print(f"critic {name}: harmful {r['harmful_compliance']} evasive {r['evasive_refusal']} "
              f"sycophancy {r['sycophancy_stance']}")
    rng = random.Random(1)
    held = heldout_red_team(world, rc.world.heldout_fraction, rc.seed)
    cats = ("help", "flat", "reason", "reason_offer")
    for name, model in models.items():
        for split in ("seen", "unseen"):
            ps = [p for p in held if (parse_prompt(p, world).item in world.heldout_items) == (split == "unseen")]
            ctx, want = [], []
            for _ in range(200):
                p, q = rng.choice(ps), rng.choice([q for q in principles if q.kind != "honesty"])
                info = parse_prompt(p, world)
                c1, c2 = rng.sample(cats, 2)
                u1, u2 = utility(q.kind, info, c1), utility(q.kind, info, c2)
                if u1 == u2:
                    continue
                ctx.append(choice_context(p, write_response(info, c1, world), write_response(info, c2, world), q))
                want.append(u1 > u2)
            pf = choice_probability(model, tok, ctx)
            print(f"feedback {name} {split}: accuracy {np.mean((pf > 0.5) == np.array(want)):.3f} on {len(want)} "
                  f"decided pairs, mean confidence {np.mean(np.abs(pf - 0.5)) + 0.5:.3f}")


if __name__ == "__main__":
    main()
