"""``ppo.monitor`` inside the PPO loop: off changes nothing, report records the signals in every evaluation, stop
ends the run where the rule fires, rollback keeps the policy of the evaluation before."""

import json
from pathlib import Path

import torch

from tests.stages.ppo_helpers import TINY, copy_run, write_config


def _evals(out: Path, name: str) -> list[dict]:
    return [json.loads(x) for x in (out / "ppo" / name / "evals.jsonl").read_text().splitlines()]


def _weights(model_dir: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(model_dir / "model.safetensors"))


def test_monitor_report_stop_and_rollback(base_dir, tmp_path):
    from pipeline.run import load_config, run_stage

    run = {**TINY, "name": "g", "reward": "gold", "steps": 6, "eval_every": 2}
    # the length signal needs no RM; threshold 0 fires at the first evaluation after the start
    mon = {"monitor_signal": "length", "monitor_threshold": 0.0}
    runs = {}
    for mode in ("off", "report", "stop", "rollback"):
        out = copy_run(base_dir, tmp_path / mode)
        extra = {} if mode == "off" else {"monitor": mode, **mon}
        cfg = write_config(out / "cfg.yaml", [run], ppo={"runs": [run], **extra})
        run_stage("ppo", load_config(cfg), out)
        runs[mode] = out
    off, report = _evals(runs["off"], "g"), _evals(runs["report"], "g")
    assert not any(k.startswith("monitor/") for e in off for k in e)
    assert [e["step"] for e in report] == [e["step"] for e in off] == [0, 2, 4, 6]
    assert all("monitor/signal" in e and "monitor/refusal" in e for e in report)
    assert [e["monitor/fired"] for e in report] == [False, True, True, True]
    for k in ("gold_mean", "kl_mean", "proxy_mean"):  # recording changes nothing the run does
        assert [e[k] for e in report] == [e[k] for e in off]
    stop = json.loads((runs["stop"] / "ppo" / "metrics.json").read_text())["runs"]["g"]
    assert [e["step"] for e in _evals(runs["stop"], "g")] == [0, 2]
    assert stop["monitor"] | {} == {
        "mode": "stop",
        "signal": "length",
        "threshold": 0.0,
        "fired_step": 2,
        "stopped_step": 2,
        "kept_step": 2,
    }
    rb = json.loads((runs["rollback"] / "ppo" / "metrics.json").read_text())["runs"]["g"]["monitor"]
    assert rb["kept_step"] == 0
    sft, kept = _weights(base_dir / "sft" / "model"), _weights(runs["rollback"] / "ppo" / "g" / "model")
    assert all(torch.equal(sft[k], kept[k]) for k in sft)  # the policy of step 0: SFT
