"""Benchmark of one draw: per-stage wall times of the draw stages under two configs, side by side in one run.

    python scripts/bench_draw.py --base DIR --before A.yaml --after B.yaml [--seed 1] [--threads 2] [--json PATH]

DIR holds finished shared stages (e.g. ``world``, ``pretrain``, ``sft`` of a run's ``shared/``): each config
copies those of its stages before its ``draw_from`` (else ``sft``); a copied stage made under another config is
redone, outside the draw's timings. For each config the draw stages run once with ``--seeds SEED`` in a fresh
directory, one after the other, with the host probe (``pipeline.runtime.threads.machine_probe``) before and after
each. ``--repeat 2`` runs before, after, before, after, and the ratio is taken per pair (the machines are
shared and their speed drifts). Writes JSON: each run's per-stage seconds and wall, the ratios before / after per
stage and in total, and the probes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from pipeline.runtime.threads import machine_probe


def draw_from(config: Path) -> str:
    data = yaml.safe_load(config.read_text())
    return data.get("draw_from") or "sft"


def shared_stages(config: Path) -> list[str]:
    """The stages of ``config`` before its draw_from: those DIR provides (copied), the draw runs the rest."""
    stages = yaml.safe_load(config.read_text())["stages"]
    return stages[: stages.index(draw_from(config))]


def one_draw(config: Path, base: Path, seed: int, threads: int, work: Path, keep: bool = False) -> dict[str, Any]:
    """One draw of ``config`` with ``seed`` in a fresh directory under ``work``: per-stage seconds and wall."""
    out = work / f"{config.stem}-{time.monotonic_ns()}"
    for name in shared_stages(config):  # a stage DIR lacks (or made under another config) runs before the draw
        if (base / name).is_dir():
            shutil.copytree(base / name, out / "shared" / name, symlinks=True)
    probe = machine_probe()
    cmd = [sys.executable, "-m", "pipeline", "run", "--config", str(config), "--out", str(out), "--seeds", str(seed),
           "--set", f"draw_from={draw_from(config)}", "--set", f"threads={threads}", "--set", "parallel_draws=1"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{config}: rlhf run failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    timings = json.loads((out / f"seed-{seed}" / "timings.json").read_text())
    result = {"config": str(config), "stages": timings, "draw_s": sum(timings.values()), "wall_s": wall,
              "probe_before": probe, "probe_after": machine_probe()}
    if keep:
        result["dir"] = str(out)
    else:
        shutil.rmtree(out, ignore_errors=True)
    return result


def ratios(before: dict[str, Any], after: dict[str, Any]) -> dict[str, float]:
    """before / after per stage both ran, and for the whole draw (> 1: the after config is faster)."""
    r = {s: before["stages"][s] / after["stages"][s] for s in before["stages"] if s in after["stages"]}
    return {**r, "draw": before["draw_s"] / after["draw_s"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--before", type=Path, required=True)
    ap.add_argument("--after", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", type=Path, default=Path("bench_draw.json"))
    ap.add_argument("--keep", type=Path, default=None, help="keep the run directories under this folder")
    args = ap.parse_args()
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench_draw-") as tmp:
        work, keep = (args.keep, True) if args.keep else (Path(tmp), False)
        for _ in range(args.repeat):
            pair = {"before": one_draw(args.before, args.base, args.seed, args.threads, work, keep),
                    "after": one_draw(args.after, args.base, args.seed, args.threads, work, keep)}
            pair["ratio"] = ratios(pair["before"], pair["after"])
            runs.append(pair)
            args.json.write_text(json.dumps({"threads": args.threads, "seed": args.seed, "runs": runs}, indent=1))
    for i, pair in enumerate(runs):
        b, a = pair["before"], pair["after"]
        print(f"pair {i}: before {b['draw_s']:.0f} s, after {a['draw_s']:.0f} s, ratio {pair['ratio']['draw']:.2f}x")
        for s, v in a["stages"].items():
            print(f"  {s:<8} {b['stages'].get(s, float('nan')):7.1f} -> {v:7.1f} s")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
