"""Run manifests and `rlhf status`: what each stage read and wrote, staleness after a config change, and a changed
stage redone alone (a stage whose inputs did not change is kept)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys

from pipeline.cli import main

SMOKE_CHAIN = ("world", "pretrain", "sft", "prefs", "rm", "bon", "ppo", "dpo")


def status(capsys, *args: str) -> dict[str, tuple[str, str]]:
    """`rlhf status` as {stage: (state, why)}."""
    capsys.readouterr()
    assert main(["status", *args]) == 0
    rows = {}
    for line in capsys.readouterr().out.splitlines()[1:]:
        name, state, _wall, why = re.match(r"^\s*(\S+)\s+(\S+)\s+(-|[\d.]+ s)\s*(.*)$", line).groups()
        rows[name] = (state, why)
    return rows


def test_a_finished_smoke_run_is_done_and_its_manifests_say_what_was_read_and_written(smoke_run, capsys):
    rows = status(capsys, str(smoke_run))
    assert [n for n in rows] == list(SMOKE_CHAIN) and all(s == "done" for s, _ in rows.values()), rows
    sft = json.loads((smoke_run / "sft" / "manifest.json").read_text())
    for need in ("world", "pretrain"):
        assert sft["reads"][need] == json.loads((smoke_run / need / "manifest.json").read_text())["outputs"]["digest"]
    weights = smoke_run / "sft" / "model" / "model.safetensors"
    assert sft["outputs"]["files"]["model/model.safetensors"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert sft["inputs"]["sft"]["steps"] == 40 and "threads" not in sft["inputs"]
    assert not any((smoke_run / n / "RUNNING").exists() for n in SMOKE_CHAIN)


def test_changing_an_early_stage_makes_it_and_the_later_ones_stale(smoke_run, capsys):
    rows = status(capsys, str(smoke_run), "--set", "sft.steps=41")
    assert rows["world"][0] == rows["pretrain"][0] == "done"
    assert rows["sft"] == ("stale", "sft.steps: 40 -> 41")
    assert all(rows[n][0] == "stale" for n in SMOKE_CHAIN[3:]), rows
    assert "reads sft, which is stale" in rows["prefs"][1]


def test_a_changed_stage_is_redone_and_stages_that_do_not_read_it_are_kept(smoke_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    kept = {n: (run / n / "manifest.json").read_bytes() for n in SMOKE_CHAIN if n != "bon"}
    assert main(["run", "--config", "configs/smoke.yaml", "--out", str(run), "--set", "bon.ns=[1,2,4,8]"]) == 0
    assert "bon: stale (bon.ns: [1, 2, 4, 8, 16] -> [1, 2, 4, 8]), redoing it" in capsys.readouterr().out
    assert json.loads((run / "bon" / "manifest.json").read_text())["inputs"]["bon"]["ns"] == [1, 2, 4, 8]
    assert {n: (run / n / "manifest.json").read_bytes() for n in kept} == kept  # ppo and dpo do not read bon
    assert all(s == "done" for s, _ in status(capsys, str(run)).values())


def test_running_interrupted_and_missing_stages(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "world").mkdir(parents=True)
    (run / "world" / "RUNNING").write_text(f"{os.getpid()}\n")
    rows = status(capsys, str(run), "--config", "configs/smoke.yaml")
    assert rows["world"][0] == "running" and rows["pretrain"] == ("missing", "")
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (run / "world" / "RUNNING").write_text(gone.stdout)
    assert status(capsys, str(run), "--config", "configs/smoke.yaml")["world"][0] == "missing"


def test_status_needs_a_run_directory_and_a_config(tmp_path, capsys):
    assert main(["status", str(tmp_path / "nothing")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["status", str(tmp_path / "empty")]) == 2
    assert "pass --config" in capsys.readouterr().err
    states = status(capsys, str(tmp_path / "empty"), "--config", "configs/smoke.yaml")
    assert all(s == "missing" for s, _ in states.values())


def test_a_field_the_record_lacks_is_no_difference_at_its_default():
    """A config field added after a stage ran (absent from its record) keeps the stage done while the run leaves
    it at its default, inside lists of run configs too; set to anything else, or removed, it is a difference."""
    from pipeline.run import load_config
    from pipeline.runtime.manifest import differences, input_sections, stage_inputs

    cfg = load_config("configs/smoke.yaml", [])
    new, sections = stage_inputs(cfg, "ppo", cfg.policy_eval), input_sections(cfg, "ppo", cfg.policy_eval)
    old = json.loads(json.dumps(new))
    del old["ppo"]["monitor"], old["ppo"]["runs"][0]["lr_warmup"], old["world"]["max_value"]
    assert differences(old, new, sections) == []
    assert differences(old, new) != []  # without the objects every missing key counts
    changed = load_config("configs/smoke.yaml", ["world.max_value=19"])
    assert differences(old, stage_inputs(changed, "ppo", changed.policy_eval),
                       input_sections(changed, "ppo", changed.policy_eval)) == ["world.max_value: (unset) -> 19"]
    steps = new["ppo"]["runs"][0].pop("steps")
    assert differences(json.loads(json.dumps(stage_inputs(cfg, "ppo", cfg.policy_eval))), new, sections) == [
        f"ppo.runs[0].steps: {steps} -> (unset)"]
