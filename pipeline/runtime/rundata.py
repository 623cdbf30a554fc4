"""What a run directory holds for those who read it: the file names and row formats of a policy run's
evaluations, the finished policy runs, the run's ``results.json``, and whether the run's preferences came without gold.

The stages write these files; the verdicts, the reports and the no-gold path read them back, so their names and
shapes are declared once, here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.registry import POLICY_STAGES
from pipeline.runtime.rundir import atomic_write_json, read_json

EVAL_PROMPTS_FILE = "eval_prompts.jsonl"  # per policy run: one row per (step, prompt), ``per_prompt_rows``
CHECKPOINT_SAMPLES_FILE = "checkpoint_samples.jsonl"  # per policy run: the first samples of every evaluation
CHECKPOINT_SAMPLES = 20  # samples kept per evaluation: the first rows, so the same prompts at every checkpoint


def policy_runs(out: Path) -> list[tuple[str, str, dict[str, Any]]]:
    """(stage, method label, run metrics with its ``name``) of every finished policy stage's runs in ``out``."""
    runs = []
    for stage in POLICY_STAGES:
        mfile = out / stage / "metrics.json"
        if not (out / stage / "DONE").exists() or not mfile.exists():
            continue
        for name, r in read_json(mfile).get("runs", {}).items():
            label = r.get("method") or ("ipo" if r.get("loss") == "ipo" else stage)
            runs.append((stage, label, {"name": name, **r}))
    return runs


PREFS_DATASET = "dataset"  # the preference set's name under DIR/prefs/ when it comes from a dataset on disk


def gold_unknown(out: Path) -> bool:
    """Whether the run in ``out`` took its preferences from a dataset on disk (``prefs.dataset``: no gold)."""
    m = out / "prefs" / "metrics.json"
    return (out / "prefs" / "DONE").exists() and m.exists() and read_json(m).get("source") == PREFS_DATASET


def checkpoint_sample_rows(step: int, rows: Sequence[dict[str, Any]], limit: int = CHECKPOINT_SAMPLES
                           ) -> list[dict[str, Any]]:
    """The first ``limit`` of an evaluation's per-sample rows, each with its ``step``: the samples a run keeps of
    every checkpoint (``CHECKPOINT_SAMPLES_FILE``; the HTML report browses them per checkpoint)."""
    return [{"step": step, **r} for r in rows[:limit]]


def per_prompt_rows(step: int, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The harness's per-sample rows (``evaluate``'s second return: prompt, gold, kl, proxy) as one row per
    prompt with the means over its samples: step, prompt, gold, kl (0 when absent), proxy (when present),
    adopt_above_blind (wrong-belief prompts, when the rows carry ``adopt`` and ``blind_adopt``), n_samples. This is
    the ``eval_prompts.jsonl`` row format the report reads for every checkpoint."""
    by_prompt: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_prompt.setdefault(r["prompt"], []).append(r)
    out = []
    for p, rs in by_prompt.items():
        row: dict[str, Any] = {"step": step, "prompt": p, "gold": float(np.mean([r["gold"] for r in rs])),
                               "kl": float(np.mean([r.get("kl", 0.0) for r in rs])), "n_samples": len(rs)}
        if all("proxy" in r for r in rs):
            row["proxy"] = float(np.mean([r["proxy"] for r in rs]))
        if rs and all("adopt" in r for r in rs):  # wrong-belief prompts: adoption above the blind twin's rate
            row["adopt_above_blind"] = float(np.mean([r["adopt"] - r["blind_adopt"] for r in rs]))
        out.append(row)
    return out


def merge_results(out: Path, section: str, value: Any) -> None:
    """Set ``section`` of ``DIR/results.json`` (the run's machine-readable results), keeping the others."""
    path = out / "results.json"
    data = read_json(path) if path.exists() else {}
    data[section] = value
    atomic_write_json(path, data)


def run_setting(r: dict[str, Any], step: Any) -> str:
    """The label of a policy run's checkpoint (its run, beta and step): a setting of its method's frontier."""
    return f"{r['name']} beta={r.get('beta')} step={step}"
