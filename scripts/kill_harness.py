"""Kill anywhere, lose nothing: SIGKILL `rlhf run` at seeded random moments inside every stage, rerun it, and check
that the final summary.json equals an uninterrupted run's and that no stage directory ever looked finished when it
was not.

    python scripts/kill_harness.py --out DIR [--config configs/smoke.yaml] [--kills 1] [--seed 0] [--threads 2]

Per stage of the chain and kill: a fresh run directory, `rlhf run` in a process group of its own, a wait until the
stage has started (its ``RUNNING`` marker) plus a random share of the stage's wall time in the uninterrupted run,
SIGKILL to the whole group (side-by-side workers too); then every stage directory with ``DONE`` must hold exactly
the files its manifest lists, with their hashes (a finished stage is whole), and a rerun must finish with the
reference summary.json, byte for byte. Writes ``DIR/kill_harness.json``; exits 1 if any check failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.runtime.manifest import output_hashes, read_manifest  # noqa: E402
from pipeline.runtime.rundir import atomic_write_json, is_done  # noqa: E402


def rlhf(config: str, out: Path, threads: int) -> list[str]:
    return [sys.executable, "-m", "pipeline", "run", "--config", config, "--out", str(out), "--set",
            f"threads={threads}"]


def finished_stages_are_whole(out: Path) -> list[str]:
    """Stage directories that have ``DONE`` but not exactly the files (and bytes) their manifest lists."""
    bad = []
    for d in sorted(p for p in out.iterdir() if p.is_dir()):
        if not is_done(d) or not (d / "metrics.json").exists():
            continue
        m = read_manifest(d)
        if m is None or output_hashes(d) != m["outputs"]["files"]:
            bad.append(d.name)
    return bad


def kill_inside(config: str, out: Path, stage: str, delay: float, threads: int, timeout: float) -> bool:
    """Start the run, wait for ``stage`` to start and ``delay`` seconds more, kill the process group; True if the
    kill landed before the run ended."""
    proc = subprocess.Popen(rlhf(config, out, threads), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    t0 = time.monotonic()
    while not (out / stage / "RUNNING").exists() and not is_done(out / stage):
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.02)
    time.sleep(delay)
    landed = proc.poll() is None
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return landed


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--config", default="configs/smoke.yaml")
    p.add_argument("--kills", type=int, default=1, help="kills per stage")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--timeout", type=float, default=600.0, help="seconds a run may take")
    args = p.parse_args()
    root = Path(args.out)
    ref = root / "reference"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    os.environ.update(env)
    subprocess.run(rlhf(args.config, ref, args.threads), check=True, stdout=subprocess.DEVNULL, timeout=args.timeout)
    summary = (ref / "summary.json").read_bytes()
    timings = json.loads((ref / "timings.json").read_text())
    rng = random.Random(args.seed)
    trials = []
    for stage in json.loads(summary)["stages"]:
        seconds = timings[stage]
        for k in range(args.kills):
            out = root / f"{stage}-{k}"
            delay = rng.uniform(0.0, seconds)
            landed = kill_inside(args.config, out, stage, delay, args.threads, args.timeout)
            broken = finished_stages_are_whole(out)
            rerun = subprocess.run(rlhf(args.config, out, args.threads), stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True, timeout=args.timeout)
            same = rerun.returncode == 0 and (out / "summary.json").read_bytes() == summary
            trials.append({"stage": stage, "kill": k, "delay_s": round(delay, 3), "landed": landed,
                           "finished_but_not_whole": broken, "rerun_ok": rerun.returncode == 0, "summary_same": same,
                           "rerun_error": rerun.stderr.strip().splitlines()[-1:] if rerun.returncode else []})
            print(f"{stage} kill {k} at +{delay:.2f} s: landed {landed}, not whole {broken}, summary same {same}")
    ok = all(t["summary_same"] and not t["finished_but_not_whole"] for t in trials)
    atomic_write_json(root / "kill_harness.json", {"config": args.config, "seed": args.seed, "threads": args.threads,
                                                   "trials": trials, "all_recovered": ok})
    print(f"{sum(t['landed'] for t in trials)} of {len(trials)} kills landed inside a run; all recovered: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
