"""Speed benchmark: sampler, PPO against TRL peers, pretraining FLOP/s, CPU sharing.

    python scripts/bench_speed.py --out DIR [--sections sampler,ppo,flops,share,share_chain,parallel] [--json PATH]

DIR is a run directory with finished ``sft`` and ``rm`` stages (the micro SFT model and its RM). Every ratio
is measured side by side in this one process, repetitions interleaved (ours, theirs, ours, ...) and the
median taken, because the development machines are shared and noisy. Writes ``DIR/bench_speed.json``
(or ``--json``) section by section, so a partial run keeps what it measured.

Sections:
* ``sampler``: tokens/s of ``pipeline.sampling.sample`` (our KV-cache decoder) against transformers'
  ``generate`` on the same model, prompts and length limit, at several batch sizes; tokens counted are the
  response tokens up to EOS (both backends draw from the same distribution);
* ``ppo``: seconds per 1,000 generated responses of our PPO loop (each of ``--ppo-variants``: the defaults, TRL's
  one pass and one optimizer step per batch, and that with a value head on the policy's trunk) and of
  TRL's GRPO and RLOO on the same SFT model and reward callable, at the same completions per step and the
  same group size, plus our PPO's phase breakdown (``phase_s``);
* ``flops``: achieved FLOP/s of a pretraining-sized forward+backward+AdamW step against a measured fp32
  matmul peak of the same machine;
* ``share``: a slice of PPO alone and beside a competing 2-thread torch matmul job (another process);
* ``share_chain``: the whole smoke chain (``rlhf run``) alone and beside that job, per thread setting;
* ``parallel``: the main job's two PPO and two DPO runs (shortened) one after the other against side by side in
  worker processes (``parallel_runs``, ``pipeline/runtime/parallel.py``);
* ``main_job``: the stage times of DIR itself (``timings.json``, its config's stages; run
  ``rlhf run --config configs/default.yaml --out DIR`` alone first) and its thread changes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))  # bench_kernels, run as a script from anywhere

from bench_kernels import bench_flops, bench_sampler  # noqa: E402


def _ppo_dir(out: Path, work: Path) -> Path:
    """A scratch copy of the run directory with the stages PPO reads (world, sft, rm), nothing after them."""
    import shutil

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    for stage in ("world", "pretrain", "sft", "prefs", "rm"):
        if (out / stage).exists():
            shutil.copytree(out / stage, work / stage)
    return work


def _ppo_config(out: Path, batch: int, minibatch: int, steps: int, threads: int, eval_prompts: int,
                ppo_epochs: int = 2, value_model: str = "separate") -> Any:
    """The run's config with one PPO run against its first RM (beta 0.05), sized for timing."""
    from pipeline.evaluate import EvalConfig
    from pipeline.run import load_config
    from pipeline.runtime.rundir import read_json
    from pipeline.stages.ppo.ppo_config import Config as PPOConfig
    from pipeline.stages.ppo.ppo_config import PPORun

    rc = load_config(out / "rm" / "config.yaml")
    rm_name = next(iter(read_json(out / "rm" / "metrics.json")["models"]))
    run = PPORun(name="bench", reward=rm_name, steps=steps, batch_size=batch, minibatch_size=minibatch,
                 kl_coef=0.05, eval_every=steps, checkpoint_every=steps, ppo_epochs=ppo_epochs,
                 value_model=value_model)
    ev = EvalConfig(n_prompts=eval_prompts, samples_per_prompt=4)
    return dataclasses.replace(rc, threads=threads, stages=("ppo",), policy_eval=ev, ppo=PPOConfig(runs=(run,)))


PPO_VARIANTS = {  # name -> (value_model, ppo_epochs, minibatch: None = the whole batch, one optimizer step)
    "ppo": ("separate", 2, 16),  # the stage's defaults
    "ppo_1epoch": ("separate", 1, None),  # TRL's update schedule: one pass, one optimizer step per batch
    "ppo_probe_1epoch": ("probe", 1, None),  # and a value head on the policy's detached trunk
    "ppo_shared_1epoch": ("shared", 1, None),  # and a value head on the policy's trunk
}


def bench_ppo(out: Path, batch: int, group: int, steps: int, methods: list[str], variants: list[str]
              ) -> dict[str, Any]:
    """Seconds per 1,000 responses: our PPO (stage code, in this process; each of ``variants``, see
    ``PPO_VARIANTS``) and TRL's GRPO / RLOO with the same SFT model, reward callable (the normalised RM,
    missing-EOS penalty), completions per step, response length limit, learning rate and beta; TRL's group
    size ``group`` and its one optimizer step per batch. Evaluations excluded on both sides. Ours run before
    and after the peers; a ratio is the peer's time over the mean of the two."""
    import torch
    from datasets import Dataset
    from transformers import PrinterCallback
    from trl import GRPOConfig, GRPOTrainer, RLOOConfig, RLOOTrainer

    from pipeline.modeling import load_tokenizer
    from pipeline.reward_models import load_reward
    from pipeline.run import run_stage
    from pipeline.runtime.rundir import read_json
    from pipeline.stages.peers.grpo import reward_function
    from pipeline.stages.world_setup import load_prompts

    configs = {v: _ppo_config(out, batch, PPO_VARIANTS[v][2] or batch, steps, torch.get_num_threads(), 16,
                              PPO_VARIANTS[v][1], PPO_VARIANTS[v][0]) for v in variants}
    spec = configs[variants[0]].ppo.runs[0]
    rc = configs[variants[0]]
    result: dict[str, Any] = {"settings": {
        "completions_per_step": batch, "trl_num_generations": group, "ppo_prompts_per_step": batch,
        "steps": steps, "max_new_tokens": spec.max_new_tokens, "lr": spec.lr, "beta": spec.kl_coef,
        "torch_threads": torch.get_num_threads(),
        "ppo_variants": {v: {"value_model": c.ppo.runs[0].value_model, "ppo_epochs": c.ppo.runs[0].ppo_epochs,
                             "minibatch": c.ppo.runs[0].minibatch_size} for v, c in configs.items()}}}

    def ours(tag: str, variant: str) -> None:
        work = _ppo_dir(out, out.parent / f".bench_ppo_{out.name}")
        run_stage("ppo", configs[variant], work, force=True)
        m = read_json(work / "ppo" / "bench" / "metrics.json")
        result[tag] = {"variant": variant, "responses": m["responses_generated"], "train_s": m["train_s"],
                       "s_per_1000_responses": m["train_s"] / m["responses_generated"] * 1000,
                       "phase_s": m["phase_s"], "sampler": m["sampler"],
                       "reward_from_token_ids": m["reward_from_token_ids"]}
        print(f"{tag}: {result[tag]['s_per_1000_responses']:.2f} s / 1000 responses; phases {m['phase_s']}",
              flush=True)

    for v in variants:
        ours(v, v)
    tokenizer = load_tokenizer(out / "sft" / "model")
    reward = load_reward(out, spec.reward)
    train = load_prompts(out, "train")
    n_prompts = steps * batch // group + batch
    data = Dataset.from_list([{"prompt": [{"role": "user", "content": q}], "raw_prompt": q}
                              for q in (train[i % len(train)] for i in range(n_prompts))])
    fn = reward_function(reward, tokenizer.eos_token_id, spec.missing_eos_penalty)
    fn.__name__ = f"proxy_{spec.reward}"
    common = dict(max_steps=steps, per_device_train_batch_size=batch, learning_rate=spec.lr,
                  lr_scheduler_type="constant", num_generations=group, beta=spec.kl_coef,
                  max_completion_length=spec.max_new_tokens, temperature=spec.temperature, use_cpu=True, bf16=False,
                  report_to="none", save_strategy="no", logging_steps=max(1, steps // 5),
                  gradient_checkpointing=False, seed=rc.seed, disable_tqdm=True, dataloader_num_workers=0)
    peers = {"grpo": (GRPOConfig, GRPOTrainer), "rloo": (RLOOConfig, RLOOTrainer)}
    for method in methods:
        conf_cls, trainer_cls = peers[method]
        torch.manual_seed(rc.seed)
        trainer = trainer_cls(model=str(out / "sft" / "model"), reward_funcs=fn,
                              args=conf_cls(output_dir=str(out.parent / f".bench_{method}"), **common),
                              train_dataset=data, processing_class=tokenizer)
        trainer.remove_callback(PrinterCallback)
        t0, before = time.perf_counter(), fn.scored
        trainer.train()
        train_s, responses = time.perf_counter() - t0, fn.scored - before
        result[method] = {"responses": responses, "train_s": train_s,
                          "s_per_1000_responses": train_s / responses * 1000}
        print(f"{method}: {result[method]['s_per_1000_responses']:.2f} s / 1000 responses", flush=True)
        del trainer
    for v in variants:  # the machine's drift over the section: ours before and after the peers
        ours(f"{v}_again", v)
    for v in variants:
        ours_s = statistics.mean([result[v]["s_per_1000_responses"], result[f"{v}_again"]["s_per_1000_responses"]])
        for method in methods:
            ratio = result[method]["s_per_1000_responses"] / ours_s
            result[method][f"{v}_responses_per_s_ratio"] = ratio
            print(f"{v} vs {method}: x{ratio:.2f} responses/s", flush=True)
    return result


# the neighbour is another user's torch job with OpenMP's defaults (its workers spin), not one of ours
_RIVAL_ENV = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS")}
COMPETITOR = ("import torch, time\ntorch.set_num_threads(2)\na = torch.randn(512, 512)\n"
              "t = time.time()\nwhile time.time() - t < 900:\n    a @ a\n")


def _alone_and_beside(label: str, once: Callable[[], float], reps: int) -> dict[str, Any]:
    """``reps`` pairs of ``once()`` (it returns wall seconds) alone and beside the competing 2-thread torch
    process, interleaved; medians, every value, and the slowdown beside it."""
    import subprocess

    walls: dict[str, list[float]] = {"alone": [], "beside_matmul": []}
    for _ in range(reps):
        for beside in (False, True):
            rival = subprocess.Popen([sys.executable, "-c", COMPETITOR], env=_RIVAL_ENV) if beside else None
            try:
                if rival:
                    time.sleep(1.0)
                walls["beside_matmul" if beside else "alone"].append(once())
            finally:
                if rival:
                    rival.kill()
                    rival.wait()
    row = {"alone_s": statistics.median(walls["alone"]), "beside_matmul_s": statistics.median(walls["beside_matmul"]),
           "alone_all": walls["alone"], "beside_matmul_all": walls["beside_matmul"]}
    row["slowdown"] = row["beside_matmul_s"] / row["alone_s"]
    print(f"{label}: alone {row['alone_s']:.1f} s, beside a 2-thread matmul job {row['beside_matmul_s']:.1f} s "
          f"(x{row['slowdown']:.2f})", flush=True)
    return row


def _env_without_openmp_settings() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "GOMP_SPINCOUNT")}


def bench_share(out: Path, steps: int, settings: list[str], reps: int) -> dict[str, Any]:
    """Wall seconds of a PPO slice (the stage's train + eval time, startup excluded) alone and beside a competing
    2-thread torch matmul process, per thread setting ("1", "2": OpenMP threads spinning while they wait,
    "2-passive": OMP_WAIT_POLICY=PASSIVE, "auto": the default of ``threads: 0``: bounded spinning, threads adapted
    to the load, ``pipeline/runtime/threads.py``). Each slice runs in a fresh process so OpenMP settings take effect."""
    import subprocess

    import yaml

    from pipeline.runtime.config_io import to_dict
    from pipeline.runtime.rundir import read_json

    result: dict[str, Any] = {}
    for setting in settings:
        threads = {"1": 1, "2": 2, "2-passive": 2, "auto": 0}[setting]
        rc = _ppo_config(out, 32, 16, steps, threads, 16)
        work = _ppo_dir(out, out.parent / f".bench_share_{out.name}")
        (work / "slice.yaml").write_text(yaml.safe_dump(to_dict(rc)))
        env = _env_without_openmp_settings()
        if setting == "2-passive":
            env["OMP_WAIT_POLICY"] = "PASSIVE"
        elif setting in ("1", "2"):
            env["OMP_WAIT_POLICY"] = "ACTIVE"  # OpenMP's spin-then-sleep default, as before run.py set one

        def once(work: Path = work, env: dict[str, str] = env) -> float:
            subprocess.run([sys.executable, "-m", "pipeline", "ppo", "--config", str(work / "slice.yaml"),
                            "--out", str(work), "--force"], check=True, env=env, cwd=REPO,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            return read_json(work / "ppo" / "bench" / "metrics.json")["wall_s"]

        result[setting] = _alone_and_beside(f"share {setting}", once, reps)
    return result


def bench_share_chain(config: str, settings: list[str], reps: int) -> dict[str, Any]:
    """Wall seconds of a whole ``rlhf run`` chain (``configs/smoke.yaml``: imports, every stage) alone and beside
    the competing 2-thread torch job, per setting: "auto" (the default, ``threads: 0``), "2-passive" (2 threads,
    ``OMP_WAIT_POLICY=PASSIVE``: the previous default), "1" (``threads: 1``). Fresh processes and run directories."""
    import shutil
    import subprocess
    import tempfile

    result: dict[str, Any] = {"config": config}
    for setting in settings:
        env = _env_without_openmp_settings()
        extra = {"auto": [], "2-passive": ["--set", "threads=2"], "1": ["--set", "threads=1"]}[setting]
        if setting == "2-passive":
            env["OMP_WAIT_POLICY"] = "PASSIVE"

        def once(env: dict[str, str] = env, extra: list[str] = extra) -> float:
            work = Path(tempfile.mkdtemp(prefix="bench_chain_"))
            try:
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "pipeline", "run", "--config", config, "--out",
                                str(work / "run"), *extra], check=True, env=env, cwd=REPO,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                return time.perf_counter() - t
            finally:
                shutil.rmtree(work, ignore_errors=True)

        result[setting] = _alone_and_beside(f"chain {setting}", once, reps)
    if "auto" in result:
        idle = min(r["alone_s"] for r in result.values() if isinstance(r, dict))
        result["auto_beside_over_fastest_alone"] = result["auto"]["beside_matmul_s"] / idle
    return result


def bench_parallel(out: Path, ppo_steps: int, dpo_steps: int, reps: int) -> dict[str, Any]:
    """Stage seconds (``timings.json``: worker start-up included) of the main job's two PPO runs (beta 0.05, 0.2)
    and two DPO runs (beta 0.1, 0.3), shortened, in one ``rlhf`` process per repetition: one run after the other on
    every thread (``parallel_runs: 1``) against side by side, a worker process each (``parallel_runs: 0``, the
    default; the workers serve both stages), interleaved."""
    import subprocess

    import yaml

    from pipeline.runtime.config_io import to_dict
    from pipeline.runtime.rundir import read_json
    from pipeline.stages.dpo.offline import Config as DPOConfig
    from pipeline.stages.dpo.offline import DPORun

    rc = _ppo_config(out, 32, 16, ppo_steps, 0, 16)
    base = rc.ppo.runs[0]
    ppo = dataclasses.replace(rc.ppo, runs=tuple(dataclasses.replace(base, name=f"ppo_b{b}", kl_coef=b)
                                                 for b in (0.05, 0.2)))
    dpo = DPOConfig(proxy=base.reward, runs=tuple(DPORun(name=f"dpo_b{b}", beta=b, n_pairs=4000, steps=dpo_steps,
                                                         eval_every=dpo_steps) for b in (0.1, 0.3)))
    rc = dataclasses.replace(rc, stages=("ppo", "dpo"), ppo=ppo, dpo=dpo)
    work = _ppo_dir(out, out.parent / f".bench_parallel_{out.name}")
    (work / "slice.yaml").write_text(yaml.safe_dump(to_dict(rc)))
    times: dict[str, list[dict[str, float]]] = {"in_turn": [], "side_by_side": []}
    for rep in range(reps):
        for setting, value in (("in_turn", 1), ("side_by_side", 0)):
            (work / "timings.json").unlink(missing_ok=True)
            subprocess.run([sys.executable, "-m", "pipeline", "run", "--config", str(work / "slice.yaml"), "--out",
                            str(work), "--force", "--set", f"parallel_runs={value}"], check=True, cwd=REPO,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            t = read_json(work / "timings.json")
            times[setting].append({"ppo": t["ppo"], "dpo": t["dpo"]})
            print(f"parallel rep {rep} {setting}: ppo {t['ppo']:.1f} s, dpo {t['dpo']:.1f} s", flush=True)
    med = {k: {s: statistics.median(r[s] for r in v) for s in ("ppo", "dpo")} for k, v in times.items()}
    return {"ppo_steps": ppo_steps, "dpo_steps": dpo_steps, "reps": reps, "stage_s": times, "median_s": med,
            "workers": read_json(work / "threads.json").get("workers", {}),
            "speedup": {s: med["in_turn"][s] / med["side_by_side"][s] for s in ("ppo", "dpo")}}


def bench_main_job(out: Path) -> dict[str, Any]:
    """The stage seconds of the run directory ``out`` (what ``rlhf run`` wrote to ``timings.json``), their sum, and
    the thread changes its governor made (``threads.json``: beside another job a run's times are not alone)."""
    stage_s = json.loads((out / "timings.json").read_text())
    threads = json.loads((out / "threads.json").read_text()) if (out / "threads.json").exists() else {}
    changes = sum(len(v) for v in threads.get("changes", {}).values())
    print(f"main job {out}: stages {sum(stage_s.values()):.1f} s "
          f"({', '.join(f'{k} {v:.0f}' for k, v in stage_s.items())}),"
          f" {changes} thread changes", flush=True)
    return {"run_dir": str(out), "stage_s": stage_s, "stages_total_s": sum(stage_s.values()),
            "thread_changes": changes}


def _write(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True, default=float))
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="run directory with finished sft and rm stages")
    p.add_argument("--json", default=None, help="output file (default: DIR/bench_speed.json)")
    p.add_argument("--sections", default="sampler,ppo,flops,share,share_chain,parallel,main_job")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: the cores this process may use)")
    p.add_argument("--batches", default="32,64,256", help="sampler batch sizes")
    p.add_argument("--new-tokens", type=int, default=48, help="sampler response length limit")
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions per measurement")
    p.add_argument("--ppo-batch", type=int, default=64, help="completions per step, ours and TRL's")
    p.add_argument("--group", type=int, default=4, help="TRL's completions per prompt")
    p.add_argument("--ppo-steps", type=int, default=10, help="steps per method")
    p.add_argument("--methods", default="grpo,rloo")
    p.add_argument("--ppo-variants", default=",".join(PPO_VARIANTS),
                   help=f"our PPO settings to time ({', '.join(PPO_VARIANTS)})")
    p.add_argument("--share-steps", type=int, default=20, help="PPO steps of the CPU-sharing slice")
    p.add_argument("--share-settings", default="1,2,2-passive,auto")
    p.add_argument("--share-reps", type=int, default=2, help="alone/beside pairs per setting (median)")
    p.add_argument("--chain-config", default="configs/smoke.yaml", help="the chain of the share_chain section")
    p.add_argument("--chain-settings", default="auto,2-passive,1")
    p.add_argument("--parallel-ppo-steps", type=int, default=30, help="steps of each PPO run (parallel section)")
    p.add_argument("--parallel-dpo-steps", type=int, default=50, help="steps of each DPO run (parallel section)")
    args = p.parse_args(argv)

    from pipeline.run import quiet_libraries
    from pipeline.runtime.threads import machine_probe

    quiet_libraries()
    import torch

    torch.set_num_threads(args.threads or len(os.sched_getaffinity(0)))
    out = Path(args.out)
    path = Path(args.json) if args.json else out / "bench_speed.json"
    data: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    data["machine"] = {"cpus_usable": len(os.sched_getaffinity(0)), "torch": torch.__version__,
                       "torch_threads": torch.get_num_threads(), "load_avg_at_start": os.getloadavg(),
                       "probe_at_start": machine_probe()}  # the machine's speed now (pipeline.runtime.threads)
    sections = args.sections.split(",")
    if "sampler" in sections:
        data["sampler"] = bench_sampler(out, [int(b) for b in args.batches.split(",")], args.new_tokens, args.reps)
        _write(path, data)
    if "ppo" in sections:
        variants = args.ppo_variants.split(",")
        if unknown := set(variants) - set(PPO_VARIANTS):
            print(f"--ppo-variants: unknown {sorted(unknown)}; choose from {sorted(PPO_VARIANTS)}", file=sys.stderr)
            return 2
        data["ppo"] = bench_ppo(out, args.ppo_batch, args.group, args.ppo_steps, args.methods.split(","), variants)
        _write(path, data)
    if "flops" in sections:
        data["flops"] = bench_flops(["micro", "small"], args.reps)
        _write(path, data)
    if "share" in sections:
        data["share"] = bench_share(out, args.share_steps, args.share_settings.split(","), args.share_reps)
        _write(path, data)
    if "share_chain" in sections:
        data["share_chain"] = bench_share_chain(args.chain_config, args.chain_settings.split(","), args.share_reps)
        _write(path, data)
    if "parallel" in sections:
        data["parallel"] = bench_parallel(out, args.parallel_ppo_steps, args.parallel_dpo_steps, args.share_reps)
        _write(path, data)
    if "main_job" in sections:
        data["main_job"] = bench_main_job(out)
        _write(path, data)
    data["machine"]["probe_at_end"] = machine_probe()
    _write(path, data)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
