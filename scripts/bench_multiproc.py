"""Every trainer stage in one process against two processes of a distributed launch, side by side.

    python scripts/bench_multiproc.py [--config configs/smoke_compare.yaml] [--out runs/bench_multiproc]
        [--stages sft,rm,dpo,ppo,grpo,rloo,online_dpo] [--seeds 0,1,2,3] [--two-process-seeds 0] [--processes 2]
        [--json FILE]

Builds the upstream once in one process (world, pretrain, sft, prefs, rm of the config), then per trainer stage, in
turn: the stage on a copy of it in one process (`python -m pipeline STAGE --force --set seed=K`) for every seed K of
``--seeds``, and for every seed of ``--two-process-seeds`` under `accelerate launch --config_file
configs/accelerate/cpu_2proc.yaml` with ``--processes`` processes, each a fresh command (imports included); the
first seed's two commands run back to back. Writes ``DIR/bench_multiproc.json``: per stage
the wall time of each command and the stage's own time (its ``timings.json``), its key metrics (``KEY_METRICS``), the
one-process seed-to-seed mean and standard deviation of each, the two-process first seed's distance to the
one-process first seed's value in those standard deviations, and (several two-process seeds) the difference of the
two means with its standard error; the host probe (``pipeline.runtime.threads.machine_probe``) before and
after, and the hypervisor's steal share. The seed spread is what ``tests/runtime/test_multiproc.py`` takes its noise
bands from. On a 2-core machine two processes are not expected to be faster: they split the same two cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TRAINERS = ("sft", "rm", "dpo", "ppo", "grpo", "rloo", "online_dpo")
UPSTREAM = ("world", "pretrain", "sft", "prefs", "rm")
LAUNCH_CONFIG = REPO / "configs" / "accelerate" / "cpu_2proc.yaml"


def _first_run(m: dict[str, Any]) -> dict[str, Any]:
    return next(iter(m["runs"].values()))


def key_metrics(stage: str, stage_dir: Path) -> dict[str, float]:
    """The figures a stage's run is judged by, from its ``metrics.json``: the training loss where the trainer's
    data order is the same in any number of processes (sft, rm, dpo: the same computation up to float rounding),
    and the final evaluation's gold and KL (every trainer; the only figures where sampling differs)."""
    m = json.loads((stage_dir / "metrics.json").read_text())
    if stage == "sft":
        return {"train_loss": m["train_loss"], "gold_mean": m["eval"]["gold_mean"]}
    if stage == "rm":
        first = next(iter(m["models"].values()))
        return {"final_loss": first["final_loss"], "acc_vs_labeler": first["acc_vs_labeler"]}
    run = _first_run(m)
    out = {"gold_mean": run["evals"][-1]["gold_mean"], "kl_mean": run["evals"][-1]["kl_mean"]}
    if stage == "dpo":
        out["train_loss_end"] = run["train_loss_end"]
    return out


def _env() -> dict[str, str]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false"}
    env.pop("WORLD_SIZE", None)
    env.pop("RANK", None)
    return env


def run_command(cmd: list[str], timeout: float) -> tuple[float, str]:
    """Run ``cmd`` from the repository root; (wall seconds, stderr tail). Raises on a non-zero exit."""
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
    return wall, proc.stderr[-500:]


def seed_overrides(stage: str, config: Path, seed: int) -> list[str]:
    """``--set`` values that seed a stage's run with ``seed``: the run's ``seed``, and the per-run seeds of the rm
    and ppo stages (their reward models' and runs' own ``seed``, which the run's does not reach)."""
    import yaml

    sets = [f"seed={seed}"]
    key = {"rm": "models", "ppo": "runs"}.get(stage)
    items = (yaml.safe_load(config.read_text()).get(stage) or {}).get(key, []) if key else []
    if items:
        sets.append(f"{stage}.{key}={json.dumps([{**item, 'seed': seed} for item in items])}")
    return sets


def stage_command(stage: str, config: Path, out: Path, seed: int, processes: int) -> list[str]:
    """The command that runs ``stage`` into ``out`` (forced, at ``seed``), in one process or under a launch."""
    args = ["-m", "pipeline", stage, "--config", str(config), "--out", str(out), "--force"]
    for value in seed_overrides(stage, config, seed):
        args += ["--set", value]
    if processes == 1:
        return [sys.executable, *args]
    accelerate = str(Path(sys.executable).with_name("accelerate"))
    return [accelerate, "launch", "--config_file", str(LAUNCH_CONFIG), "--num_processes", str(processes), *args]


def one(stage: str, config: Path, base: Path, work: Path, seed: int, processes: int, timeout: float
        ) -> dict[str, Any]:
    """``stage`` on a fresh copy of ``base``: wall time, the stage's own time, its key metrics, and the copy."""
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(base, work)
    wall, _ = run_command(stage_command(stage, config, work, seed, processes), timeout)
    timings = json.loads((work / "timings.json").read_text())
    return {"wall_s": round(wall, 2), "stage_s": timings.get(stage), "metrics": key_metrics(stage, work / stage)}


def spread(one_process: dict[int, dict[str, Any]], two_process: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """Per key metric: the one-process seeds' mean and standard deviation; the two-process first seed's distance to
    the one-process first seed's value, raw and in that standard deviation; the two-process seeds' values, and with
    several, the difference of the means and its standard error (Welch)."""
    out = {}
    first, first_two = next(iter(one_process)), next(iter(two_process))
    for key in two_process[first_two]["metrics"]:
        values = [r["metrics"][key] for r in one_process.values()]
        twos = [r["metrics"][key] for r in two_process.values()]
        sd = statistics.stdev(values) if len(values) > 1 else float("nan")
        diff = twos[0] - one_process[first]["metrics"][key]
        row = {"one_process_values": values, "mean": statistics.fmean(values), "sd": sd,
               "two_process_values": twos, "two_process": twos[0], "diff_to_seed0": diff,
               "diff_in_sd": diff / sd if sd and sd == sd else None}
        if len(twos) > 1 and len(values) > 1:
            se = (statistics.variance(values) / len(values) + statistics.variance(twos) / len(twos)) ** 0.5
            row |= {"two_process_mean": statistics.fmean(twos), "two_process_sd": statistics.stdev(twos),
                    "mean_diff": statistics.fmean(twos) - row["mean"], "mean_diff_se": se}
        out[key] = row
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/smoke_compare.yaml", help="the run config (every trainer stage)")
    p.add_argument("--out", default="runs/bench_multiproc", help="working directory")
    p.add_argument("--stages", default=",".join(TRAINERS))
    p.add_argument("--seeds", default="0,1,2,3", help="one-process seeds (the noise the two-process run is judged by)")
    p.add_argument("--two-process-seeds", default="0", help="seeds of the runs under the launch")
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--timeout", type=float, default=600.0, help="seconds per command")
    p.add_argument("--json", default=None, help="output file (default DIR/bench_multiproc.json)")
    args = p.parse_args(argv)

    from pipeline.runtime import threads as _threads

    config, out = (REPO / args.config).resolve(), Path(args.out).resolve()
    seeds = [int(s) for s in args.seeds.split(",")]
    two_seeds = [int(s) for s in args.two_process_seeds.split(",")]
    stages = [s for s in args.stages.split(",") if s]
    probe_before, cpu_before, t0 = _threads.machine_probe(), _threads.cpu_times(), time.perf_counter()
    base = out / "base"
    shutil.rmtree(base, ignore_errors=True)
    up_wall, _ = run_command([sys.executable, "-m", "pipeline", "run", "--config", str(config), "--out", str(base),
                              "--set", f"stages=[{','.join(UPSTREAM)}]"], args.timeout)
    results: dict[str, Any] = {}
    for stage in stages:
        one_process = {seeds[0]: one(stage, config, base, out / f"{stage}-1p-s{seeds[0]}", seeds[0], 1, args.timeout)}
        two_process = {k: one(stage, config, base, out / f"{stage}-{args.processes}p-s{k}", k, args.processes,
                              args.timeout) for k in two_seeds[:1]}
        for k in seeds[1:]:
            one_process[k] = one(stage, config, base, out / f"{stage}-1p-s{k}", k, 1, args.timeout)
        for k in two_seeds[1:]:
            two_process[k] = one(stage, config, base, out / f"{stage}-{args.processes}p-s{k}", k, args.processes,
                                 args.timeout)
        two = two_process[two_seeds[0]]
        results[stage] = {"one_process": {str(k): v for k, v in one_process.items()},
                          "two_process": {str(k): v for k, v in two_process.items()},
                          "wall_ratio_two_to_one": round(two["wall_s"] / one_process[seeds[0]]["wall_s"], 3),
                          "stage_ratio_two_to_one": (round(two["stage_s"] / one_process[seeds[0]]["stage_s"], 3)
                                                     if two["stage_s"] and one_process[seeds[0]]["stage_s"] else None),
                          "spread": spread(one_process, two_process)}
        print(f"{stage}: 1 process {one_process[seeds[0]]['wall_s']:.1f} s (stage "
              f"{one_process[seeds[0]]['stage_s']} s), {args.processes} processes {two['wall_s']:.1f} s (stage "
              f"{two['stage_s']} s)", flush=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    report = {"config": args.config, "seeds": seeds, "two_process_seeds": two_seeds, "processes": args.processes,
              "commit": commit,
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "upstream_wall_s": round(up_wall, 2),
              "total_wall_s": round(time.perf_counter() - t0, 1), "probe_before": probe_before,
              "probe_after": _threads.machine_probe(),
              "stolen_share": _threads.stolen_share(cpu_before, _threads.cpu_times()),
              "cpus_usable": _threads.usable_cores(), "launch_config": str(LAUNCH_CONFIG.relative_to(REPO)),
              "stages": results}
    path = Path(args.json) if args.json else out / "bench_multiproc.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
