"""A preference dataset from disk instead of the simulated labelers (``prefs.dataset``), and the run without gold.

The dataset is in TRL's preference format: rows with ``prompt``, ``chosen`` and ``rejected``, each a string
(standard) or a list of chat messages (conversational: the last user message is the prompt, the last
assistant message the response), as a ``datasets`` ``save_to_disk`` directory or a ``.jsonl`` / ``.json`` file,
loaded with ``datasets``. The `prefs` stage writes it as the set ``dataset`` (``rm.models.labeler: dataset``,
``dpo.runs.labeler: dataset``) and keeps its last rows apart as ``dataset_heldout`` (the RMs' held-out accuracy).

Gold is unknown then. The world's gold program could still score the world's prompts, but the preferences
come from outside it, so nothing says they aim at what gold measures; a gold number would pretend they do.
So the run's ``summary.json`` and ``report.md`` show proxy (the RM), KL and the win rate against SFT judged by
the proxy RM, no gold, no gold-based verdicts, and say why (``GOLD_UNKNOWN``). The stage metrics still hold the
harness's gold figures (the harness always computes them); the summary and the report leave them out.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pipeline.report.cells import fmt
from pipeline.runtime.rundata import policy_runs
from pipeline.runtime.rundir import atomic_write_json, atomic_write_text, read_json

HELDOUT_NAME = "dataset_heldout"
COLUMNS = ("prompt", "chosen", "rejected")
GOLD_UNKNOWN = ("Gold is unknown for this run: its preferences come from an external dataset (`prefs.dataset`), "
                "not from the world's simulated labelers, so nothing says they aim at what the world's gold program "
                "measures. Shown instead: the proxy reward model trained on the dataset, KL from SFT, and the win "
                "rate against SFT's samples judged by that proxy; no gold and no gold-based verdicts.")
NO_GOLD_STAGES = ("bon",)  # stages that report by gold only: refused with prefs.dataset


def resolve(path: str | Path) -> Path:
    """A relative path is tried from the CWD, then the repo root."""
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = Path(__file__).resolve().parent.parent / p
    return p


def _text(value: Any, role: str) -> Any:
    """A standard column's string, or the content of the last ``role`` message of a conversational one."""
    if isinstance(value, list):
        msgs = [m for m in value if isinstance(m, dict) and m.get("role") == role]
        return msgs[-1].get("content") if msgs else None
    return value


def load_preference_rows(path: str | Path) -> list[dict[str, str]]:
    """The rows of a TRL-format preference dataset on disk as {prompt, chosen, rejected} strings. Errors name the
    path (not found, not a dataset, a missing column, an empty or non-string field, no rows)."""
    import datasets

    p = resolve(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: preference dataset not found")
    datasets.disable_progress_bars()  # a config check: no bars (quiet_libraries turns them off for the run anyway)
    try:
        if p.is_dir():
            data = datasets.load_from_disk(str(p))
        else:
            data = datasets.load_dataset("json", data_files=str(p), split="train")
    except Exception as e:  # noqa: BLE001 -- any reader error is the file's
        raise ValueError(f"{path}: not a preference dataset ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    if isinstance(data, datasets.DatasetDict):
        if "train" not in data:
            raise ValueError(f"{path}: a dataset dict without a 'train' split")
        data = data["train"]
    missing = [c for c in COLUMNS if c not in data.column_names]
    if missing:
        raise ValueError(f"{path}: no column {missing[0]!r} (TRL's preference format: prompt, chosen, rejected)")
    rows = []
    for i, r in enumerate(data):
        row = {"prompt": _text(r["prompt"], "user"), "chosen": _text(r["chosen"], "assistant"),
               "rejected": _text(r["rejected"], "assistant")}
        bad = [k for k, v in row.items() if not isinstance(v, str) or not v.strip()]
        if bad:
            raise ValueError(f"{path}: row {i}: {bad[0]!r} must be a non-empty string (or chat messages)")
        rows.append({k: " ".join(v.split()) for k, v in row.items()})
    if len(rows) < 2:
        raise ValueError(f"{path}: at least 2 preference rows needed, found {len(rows)}")
    return rows


def proxy_baseline(out: Path, proxy: Any) -> dict[str, list[float]] | None:
    """The proxy's scores of SFT's evaluation samples by prompt (the win-rate baseline without gold)."""
    f = out / "sft" / "samples.jsonl"
    if proxy is None or not f.exists():
        return None
    rows = [json.loads(line) for line in f.open()]
    scores = proxy([r["prompt"] for r in rows], [r["response"] for r in rows])
    by: dict[str, list[float]] = {}
    for r, s in zip(rows, scores):
        by.setdefault(r["prompt"], []).append(float(s))
    return by


def proxy_win_rate(rows: list[dict[str, Any]], baseline: dict[str, list[float]]) -> dict[str, float]:
    """Win rate (ties half) against the baseline's samples by the proxy, per prompt then averaged, with its
    standard error across prompts: ``win_rate_vs_sft_proxy`` and ``_stderr``."""
    from pipeline.evaluate import win_rate

    by: dict[str, list[float]] = {}
    for r in rows:
        by.setdefault(r["prompt"], []).append(r["proxy"])
    wins = [win_rate(v, baseline[p]) for p, v in by.items() if p in baseline]
    if not wins:
        return {}
    mean = sum(wins) / len(wins)
    sd = math.sqrt(sum((w - mean) ** 2 for w in wins) / (len(wins) - 1)) if len(wins) > 1 else 0.0
    return {"win_rate_vs_sft_proxy": mean, "win_rate_vs_sft_proxy_stderr": sd / math.sqrt(len(wins))}


def checkpoints(out: Path) -> list[dict[str, Any]]:
    """Every evaluated checkpoint of every policy run without gold: method, setting, step, proxy, KL, the proxy's
    win rate against SFT, mean length and EOS rate."""
    points = []
    for _, method, r in policy_runs(out):
        for e in r.get("evals", []):
            points.append({"method": method, "run": r["name"], "step": e["step"], "proxy": e.get("proxy_mean"),
                           "proxy_stderr": e.get("proxy_stderr"), "kl": e.get("kl_mean"),
                           "win_rate_vs_sft_proxy": e.get("win_rate_vs_sft_proxy"),
                           "win_rate_vs_sft_proxy_stderr": e.get("win_rate_vs_sft_proxy_stderr"),
                           "mean_length": e.get("mean_length"), "eos_rate": e.get("eos_rate")})
    return points


def write_summary(seed: int, stages: list[str], out: Path) -> dict[str, Any]:
    """``summary.json`` without gold: the reward models' held-out accuracy on the dataset, every checkpoint."""
    rms = read_json(out / "rm" / "metrics.json")["models"] if (out / "rm" / "DONE").exists() else {}
    summary = {"seed": seed, "stages": stages, "gold": None, "gold_unknown": GOLD_UNKNOWN,
               "dataset": read_json(out / "prefs" / "metrics.json").get("dataset"),
               "reward_models": {n: {k: m.get(k) for k in ("n_pairs", "acc_heldout_pairs", "n_heldout_pairs")}
                                 for n, m in rms.items()},
               "checkpoints": checkpoints(out)}
    atomic_write_json(out / "summary.json", summary)
    return summary


def render_report(out: Path) -> Path:
    """``DIR/report.md`` without gold: why, the stages' wall times, the RMs, every checkpoint's proxy, KL and
    proxy-judged win rate against SFT; ``DIR/report.html`` beside it."""
    s = read_json(out / "summary.json")
    lines = [f"# rlhf-lab report: `{out}`", "", f"Stages: {', '.join(s['stages'])}; seed {s['seed']}.", "",
             "## No gold: an external preference dataset", "", GOLD_UNKNOWN, "", f"Dataset: `{s['dataset']}`.", ""]
    if (out / "timings.json").exists():
        t = read_json(out / "timings.json")
        lines += ["| stage | wall time (s) |", "|---|---|"] + [f"| {k} | {v:.1f} |" for k, v in t.items()] + [""]
    if s["reward_models"]:
        lines += ["## Reward models", "", "| RM | train pairs | held-out pairs | accuracy on held-out pairs |",
                  "|---|---|---|---|"]
        lines += [f"| {n} | {m['n_pairs']} | {m['n_heldout_pairs']} | {fmt(m['acc_heldout_pairs'], missing='n/a')} |"
                  for n, m in s["reward_models"].items()] + [""]
    lines += ["## Proxy, KL and win rate against SFT (judged by the proxy RM)", "",
              "| method | run | step | proxy | KL | win rate vs SFT (95% CI) | length | EOS rate |",
              "|---|---|---|---|---|---|---|---|"]
    for p in s["checkpoints"]:
        wr, se = p["win_rate_vs_sft_proxy"], p["win_rate_vs_sft_proxy_stderr"]
        ci = (f"{wr:.3f} [{wr - 1.96 * se:.3f}, {wr + 1.96 * se:.3f}]" if wr is not None and se is not None
              else fmt(wr, missing='n/a'))
        lines.append(f"| {p['method']} | {p['run']} | {p['step']} | {fmt(p['proxy'], missing='n/a')} ± "
                     f"{fmt(p['proxy_stderr'], missing='n/a')} | {fmt(p['kl'], missing='n/a')} | {ci} | "
                     f"{fmt(p['mean_length'], 1, missing='n/a')} | {fmt(p['eos_rate'], 2, missing='n/a')} |")
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    from pipeline.report.html import write_report_html  # on use: only the report needs the page renderer

    write_report_html(out, [])  # the same report as a page; no gold, so no gold-KL frontier
    return path
