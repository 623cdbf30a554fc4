"""The report's opening (pipeline.report.answer): one sentence per headline verdict, the per-draw table."""

from __future__ import annotations

from pipeline.report.answer import answer_lines, answer_sentence


def verdict(a, b, diff, lo, hi, outcome, per_seed, inference="seeds-t"):
    return {"a": a, "b": b, "kl_budget": None, "diff": diff, "ci_low": lo, "ci_high": hi, "outcome": outcome,
            "level": 0.95, "margin": 0.05, "family": "headline", "per_seed_diff": per_seed,
            "n_seeds": len(per_seed), "inference": inference, "df": len(per_seed) - 1}


def stats(*vs, share=False):
    return {"verdicts": list(vs), "margin": 0.05,
            "config": {"equivalence_margin": 0.0 if share else 0.05, "equivalence_share": 0.25}}


def test_a_sentence_states_the_difference_interval_draws_and_outcome():
    s = answer_sentence(verdict("ppo", "sft", 0.1, 0.07, 0.13, "a_ahead", [0.09, 0.1, 0.11]))
    assert s == ("**PPO − SFT at any KL**: +0.100 gold, family-wise 95% interval [+0.070, +0.130] over 3 draws "
                 "(t over the per-draw differences, 2 df): ppo ahead.")
    one = answer_sentence(verdict("ppo", "dpo", 0.0, -0.02, 0.02, "equivalent", [0.0], inference="prompts"))
    assert "one draw: conditional on its upstream" in one and one.endswith("equivalent within ±0.050.")


def test_the_answer_comes_with_the_margin_source_and_a_row_per_draw():
    vs = [verdict("ppo", "sft", 0.1, 0.07, 0.13, "a_ahead", [0.09, 0.11]),
          verdict("ppo", "dpo", 0.01, -0.02, 0.04, "equivalent", [0.0, 0.02])]
    summary = {"seeds": [4, 9], "draw_from": "prefs", "shared_stages": ["world", "pretrain", "sft"],
               "failed_draws": {"seed-2": "WorkerCrashedError: gone"}}
    lines = answer_lines(stats(*vs), summary)
    assert lines[0] == "## The answer" and lines[2].startswith("- **PPO − SFT")
    assert "- Equivalence margin ±0.050 gold, fixed in the config before the run." in lines
    assert any("seed-2: WorkerCrashedError: gone" in x for x in lines)
    assert "| 4 | +0.090 | +0.000 |" in lines and "| 9 | +0.110 | +0.020 |" in lines
    assert any("shares `world`, `pretrain`, `sft`" in x for x in lines)
    assert "this run's SFT-to-best gain" in "\n".join(answer_lines(stats(*vs, share=True), summary))


def test_no_headline_no_answer_section():
    v = verdict("ppo", "sft", 0.1, 0.07, 0.13, "a_ahead", [0.1])
    assert answer_lines(stats({**v, "family": "secondary"})) == []
