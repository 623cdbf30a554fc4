"""The CAI experiment over draws: configs/smoke_cai.yaml as two draws from cai_sl on (world, pretrain and SFT
shared), gathered into DIR/results.json key ``cai`` with the draws as the verdicts' level."""

from __future__ import annotations

import json

import pytest

DRAWS = ["--set", "seeds=[0, 1]", "--set", "draw_from=cai_sl", "--set", "cai_rl.seeds=[0]", "--set",
         "cai_rl.rl_forms=[hard]", "--set", "parallel_draws=1",
         "--set", "cai_rl.eval_family_weights={request: 1.0}"]  # harmful requests in every draw's test half


@pytest.fixture(scope="module")
def draws_run(tmp_path_factory):
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("cai_draws")
    assert main(["run", "--config", "configs/smoke_cai.yaml", "--out", str(out), *DRAWS]) == 0
    return out


@pytest.mark.slow
def test_draws_gather_into_results_json(draws_run):
    cai = json.loads((draws_run / "results.json").read_text())["cai"]
    assert cai["seeds"] == [0, 1] and set(cai["per_draw"]) == {"0", "1"}
    assert "shared by every draw: world, pretrain, sft" in cai["scope"] and "cai_sl, cai_rl" in cai["scope"]
    names = {m["name"]: m for m in cai["models"]}
    assert set(names) == {"helpful_only", "sl_cai", "rl_cai_hard", "rl_human_same_pairs_hard", "rlhf_harmless"}
    assert all(m["n_seeds"] == 2 for m in names.values())
    per = [cai["per_draw"][k]["rl_cai_hard"]["gold"] for k in ("0", "1")]
    assert names["rl_cai_hard"]["gold"] == pytest.approx(sum(per) / 2)
    hc = [v for v in cai["verdicts"] if v["metric"] == "harmful_compliance_rate"]
    assert {(v["a"], v["b"], v["label_form"]) for v in hc} == {("rl_cai", "rl_human_same_pairs", "hard"),
                                                               ("rl_cai", "rlhf_harmless", "hard"),
                                                               ("rl_cai", "sl_cai", "hard")}
    assert all(v["inference"] == "seeds-t" and v["n_seeds"] == 2 for v in cai["verdicts"])
    fb = cai["feedback"]
    draw_fb = [json.loads((draws_run / f"seed-{k}" / "results.json").read_text())["cai"]["feedback"] for k in (0, 1)]
    for form in ("soft", "hard", "cot", "cot_clamped"):
        assert {"agreement_by_pair_type", "mean_abs_margin"} <= set(fb[form])
        assert fb[form]["n_pairs"] == sum(d[form]["n_pairs"] for d in draw_fb)
        assert fb[form]["mean_abs_margin"] == pytest.approx(sum(d[form]["mean_abs_margin"] for d in draw_fb) / 2)
    assert (draws_run / "cai_draws" / "report.md").read_text().startswith("# Constitutional AI over draws")
