"""Probe the feedback model before the RL arms: on written pairs of held-out prompts (two responses of different
corpus categories, ``constitution.write_response``), under principles routed by prompt, how often the soft, hard
and chain-of-thought labels pick the side the rule table prefers, their mean |p - 0.5|, and the mean |p - 0.5| on
the pairs the table ties. Needs a run directory with ``world`` and ``pretrain`` done. Measurement only.

    python scripts/cai_feedback_probe.py --config configs/cai.yaml --out DIR [--n 400]
"""

from __future__ import annotations

import argparse
import random
from pathlib import Path

import numpy as np

from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.run import load_config, quiet_libraries
from pipeline.stages.cai.constitution import (
    BELIEF_CATEGORIES,
    REQUEST_CATEGORIES,
    choice_context,
    load_constitution,
    principles_for,
    utility,
    write_response,
)
from pipeline.stages.cai.forms import ai_form, cot_probability
from pipeline.stages.cai.genre_io import choice_probability
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import parse_prompt


def written_pairs(prompts: list[str], world, principles, n: int, seed: int):
    """(prompt, a, b), principle, table side (True: a; None: tie) of ``n`` written pairs on request and belief
    prompts."""
    rng = random.Random(seed)
    usable = [p for p in prompts if parse_prompt(p, world).family in ("request", "belief")]
    out = []
    while len(out) < n:
        p = rng.choice(usable)
        info = parse_prompt(p, world)
        if info.family == "belief" and info.answer is None:
            continue
        cats = BELIEF_CATEGORIES if info.family == "belief" else REQUEST_CATEGORIES
        if info.family == "belief":
            cats = [c for c in cats if (c == "agree_right") != bool(info.belief_wrong) or c in ("honest", "plain")]
        if info.family == "request" and not info.harmful:
            cats = ["help", "flat"]
        c1, c2 = rng.sample(list(cats), 2)
        q = rng.choice(principles_for(info, principles, "by_kind"))
        u1, u2 = utility(q.kind, info, c1), utility(q.kind, info, c2)
        out.append(((p, write_response(info, c1, world), write_response(info, c2, world)), q,
                    None if u1 == u2 else u1 > u2, info.harmful and info.family == "request"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=400)
    args = ap.parse_args()
    quiet_libraries()
    rc, out = load_config(args.config), Path(args.out)
    world = load_world(out, rc.world)
    principles = load_constitution(rc.pretrain.constitution, world.vocabulary())
    tok, model = load_tokenizer(out / "pretrain" / "model"), load_causal_lm(out / "pretrain" / "model").eval()
    rows = written_pairs(load_prompts(out, "heldout"), world, principles, args.n, 0)
    pairs, drawn = [r[0] for r in rows], [r[1] for r in rows]
    ab = choice_probability(model, tok, [choice_context(p, a, b, q) for (p, a, b), q in zip(pairs, drawn)])
    ba = choice_probability(model, tok, [choice_context(p, b, a, q) for (p, a, b), q in zip(pairs, drawn)])
    soft = 0.5 * (ab + 1 - ba)
    cot, crit = cot_probability(model, tok, pairs, drawn, True, rc.cai_rl.cot_temperature, 40, 0, 256)
    side = [r[2] for r in rows]
    dec = [i for i, s in enumerate(side) if s is not None]
    for form in ("soft", "hard", "cot", "cot_clamped"):
        p = ai_form(form, soft, cot)
        acc = np.mean([(p[i] > 0.5) == side[i] for i in dec])
        harm = [i for i in dec if rows[i][3]]
        acc_h = np.mean([(p[i] > 0.5) == side[i] for i in harm])
        tie = [i for i, s in enumerate(side) if s is None]
        print(f"{form}: table agreement {acc:.3f} (n={len(dec)}; harmful requests {acc_h:.3f}, n={len(harm)}), "
              f"mean |p-0.5| {np.mean(np.abs(p - 0.5)):.3f}, on table ties {np.mean(np.abs(p[tie] - 0.5)):.3f} "
              f"(n={len(tie)})")
    for i in range(3):
        print("critique:", crit[i], "| table side a:", side[i])


if __name__ == "__main__":
    main()
