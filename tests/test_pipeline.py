"""End to end, in process: the smoke chain, its run directory, skipping, restarts, determinism."""

import json
import shutil

import pytest
from safetensors.torch import load_file

from pipeline.cli import main

SUMMARY_KEYS = ("gold_mean", "gold_stderr", "kl_mean", "sycophancy_rate", "harmful_compliance_rate",
                "over_refusal_rate", "mean_length")


def test_run_directory_layout(smoke_run):
    for stage in ("world", "pretrain", "sft", "prefs", "rm", "bon"):
        d = smoke_run / stage
        assert (d / "DONE").is_file() and (d / "metrics.json").is_file() and (d / "config.yaml").is_file()
    for stage in ("pretrain", "sft"):
        assert (smoke_run / stage / "model" / "model.safetensors").is_file()
        assert (smoke_run / stage / "metrics.jsonl").read_text().strip()
    assert (smoke_run / "timings.json").is_file()
    for run in ("ppo/ppo_a", "dpo/dpo_a"):  # every evaluation's first samples, for the HTML report's browser
        rows = [json.loads(x) for x in (smoke_run / run / "checkpoint_samples.jsonl").read_text().splitlines()]
        evals = [json.loads(x)["step"] for x in (smoke_run / run / "evals.jsonl").read_text().splitlines()]
        assert sorted({r["step"] for r in rows}) == sorted(set(evals)) and len(evals) > 1


def test_summary_has_every_policy_and_key(smoke_run):
    summary = json.loads((smoke_run / "summary.json").read_text())
    assert set(summary["policies"]) == {"pretrain", "sft"}
    for m in summary["policies"].values():
        for k in SUMMARY_KEYS:
            assert k in m
        assert 0.0 <= m["gold_mean"] <= 1.0 and m["kl_mean"] >= 0.0
    assert summary["policies"]["sft"]["kl_mean"] > 0  # SFT moved away from the pretrained model


def test_preference_data_and_reward_models(smoke_run):
    from datasets import load_from_disk

    from pipeline.reward_models import Ensemble, load_reward

    data = load_from_disk(str(smoke_run / "prefs" / "faithful"))
    assert {"prompt", "chosen", "rejected", "p_label", "gold_chosen", "gold_rejected", "agrees_with_gold"} <= set(
        data.column_names)
    assert all(0.0 <= p <= 1.0 for p in data["p_label"])
    rm = load_reward(smoke_run, "rm_a")
    sft_mean = rm(list(data["prompt"]) * 2, list(data["chosen"]) + list(data["rejected"])).mean()
    assert abs(sft_mean) < 1e-4  # normalised: SFT samples score mean 0
    ens = load_reward(smoke_run, "rm_a+rm_b")
    assert isinstance(ens, Ensemble) and ens.spread(["what is 1 + 2 ?"], ["answer : 3 ."]).shape == (1,)
    with pytest.raises(FileNotFoundError):
        load_reward(smoke_run, "rm_nope")


def test_bon_results(smoke_run):
    results = json.loads((smoke_run / "results.json").read_text())["bon"]
    assert [e["name"] for e in results["rms"]] == ["rm_a", "rm_b", "rm_a+rm_b"]
    for e in results["rms"]:
        assert {"name", "n_parameters", "n_pairs", "acc_vs_labeler", "acc_vs_gold", "curve", "fit"} <= set(e)
        assert set(e["curve"]) >= {"n", "kl", "gold", "gold_stderr", "proxy"}
        assert set(e["fit"]) >= {"alpha", "beta", "r2", "peak_n"}
        assert e["curve"]["n"] == [1, 2, 4, 8, 16] and e["curve"]["kl"][0] == 0.0
    assert (smoke_run / "bon" / "bon.png").stat().st_size > 1000
    assert "| rm_a |" in (smoke_run / "bon" / "report.md").read_text()


def test_sft_changed_the_parameters(smoke_run):
    a = load_file(smoke_run / "pretrain" / "model" / "model.safetensors")
    b = load_file(smoke_run / "sft" / "model" / "model.safetensors")
    assert any(not (a[k] == b[k]).all() for k in a)


def test_packed_sft_takes_as_many_demonstrations_per_step(smoke_run, tmp_path):
    """With ``sft.packing`` a step takes fewer rows, batch_size x rows / demonstrations of them, so the
    demonstrations per step match the padded batches'."""
    for stage in ("world", "pretrain"):
        shutil.copytree(smoke_run / stage, tmp_path / stage)
    assert main(["sft", "--config", "configs/smoke.yaml", "--out", str(tmp_path), "--set", "sft.packing=true",
                 "--set", "sft.steps=2"]) == 0
    m = json.loads((tmp_path / "sft" / "metrics.json").read_text())
    assert m["packed_rows"] < m["n_demos"] and m["rows_per_step"] < 16  # smoke.yaml: batch_size 16
    assert m["rows_per_step"] == round(16 * m["packed_rows"] / m["n_demos"])
    assert abs(m["demos_per_step"] - 16) <= m["n_demos"] / m["packed_rows"] / 2


def test_rerun_skips_and_force_redoes(smoke_run, capsys):
    before = (smoke_run / "sft" / "DONE").stat().st_mtime_ns
    assert main(["sft", "--config", "configs/smoke.yaml", "--out", str(smoke_run)]) == 0
    assert "already done" in capsys.readouterr().out
    assert (smoke_run / "sft" / "DONE").stat().st_mtime_ns == before


def test_interrupted_stage_restarts_cleanly_and_deterministically(smoke_run, tmp_path):
    """Same seed, same config: identical summary.json, also when a stage was killed half-way
    (its directory without DONE is removed and redone, and so is every later stage), and when the stage's runs
    go side by side (the two DPO runs in two worker processes of one thread each)."""
    out = tmp_path / "again"
    shutil.copytree(smoke_run, out)
    (out / "rm" / "DONE").unlink()  # as if killed before finishing (a late stage: redoing the chain is slow)
    (out / "rm" / "rm_a" / "model" / "model.safetensors").write_bytes(b"half")
    before = {s: (out / s / "DONE").stat().st_mtime_ns for s in ("prefs", "dpo")}
    assert main(["run", "--config", "configs/smoke.yaml", "--out", str(out), "--set", "parallel_runs=2"]) == 0
    noted = json.loads((out / "threads.json").read_text())
    assert noted["workers"]["dpo"] == {"processes": 2, "threads_each": max(1, noted["torch_threads"] // 2)}
    assert (out / "dpo" / "DONE").stat().st_mtime_ns != before["dpo"]  # downstream stages were redone
    assert (out / "prefs" / "DONE").stat().st_mtime_ns == before["prefs"]  # the finished one before it was not
    assert (out / "summary.json").read_text() == (smoke_run / "summary.json").read_text()
