"""The kernel-sized sections of ``scripts/bench_speed.py``: the sampler's tokens/s against transformers'
``generate``, and a pretraining step's achieved FLOP/s against the machine's matmul peak (see that script's
docstring; it runs these as its ``sampler`` and ``flops`` sections)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any


def _median_rate(fn: Any, reps: int) -> tuple[float, list[float]]:
    """Median of ``reps`` calls of ``fn`` (each returns work units and seconds): units per second."""
    rates = []
    for _ in range(reps):
        units, seconds = fn()
        rates.append(units / seconds)
    return statistics.median(rates), rates


def bench_sampler(out: Path, batches: list[int], new_tokens: int, reps: int) -> dict[str, Any]:
    """Tokens/s, ours vs ``generate``, on the run's micro SFT model and on a fresh ``small`` model."""
    import torch

    from pipeline.modeling import build_model, load_causal_lm, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.world_setup import load_prompts

    tokenizer = load_tokenizer(out / "sft" / "model")
    prompts = load_prompts(out, "heldout")
    models = {"micro_sft": load_causal_lm(out / "sft" / "model").eval(),
              "small_random_init": build_model("small", tokenizer, seed=0).eval()}
    result: dict[str, Any] = {"max_new_tokens": new_tokens, "torch_threads": torch.get_num_threads(), "models": {}}
    for name, model in models.items():
        rows = {}
        for b in batches:
            batch = [prompts[i % len(prompts)] for i in range(b)]
            sample(model, tokenizer, batch, new_tokens, backend="fast")  # warm-up
            sample(model, tokenizer, batch, new_tokens, backend="generate")
            rates: dict[str, list[float]] = {"fast": [], "generate": []}
            for r in range(reps):
                for backend in ("fast", "generate"):
                    t = time.perf_counter()
                    s = sample(model, tokenizer, batch, new_tokens, generator_seed=r, backend=backend)
                    dt = time.perf_counter() - t
                    rates[backend].append(float(s.response_mask.sum()) / dt)
            fast, gen = statistics.median(rates["fast"]), statistics.median(rates["generate"])
            paired = sorted(a / g for a, g in zip(rates["fast"], rates["generate"]))  # each rep's own ratio
            rows[str(b)] = {"ours_tokens_per_s": fast, "generate_tokens_per_s": gen, "speedup": fast / gen,
                            "speedup_paired_median": statistics.median(paired),
                            "speedup_paired_range": [paired[0], paired[-1]],
                            "ours_all": rates["fast"], "generate_all": rates["generate"]}
            print(f"sampler {name} batch {b}: ours {fast:,.0f} tok/s, generate {gen:,.0f} tok/s, x{fast / gen:.2f}"
                  f" (per-pair ratios: median x{statistics.median(paired):.2f}, {paired[0]:.2f}-{paired[-1]:.2f})",
                  flush=True)
        result["models"][name] = rows
    return result


def bench_flops(sizes: list[str], reps: int) -> dict[str, Any]:
    """Achieved FLOP/s of a pretraining step (forward + backward + AdamW, batch 64 x 64 tokens, fp32) against the
    fp32 matmul peak (512 x 512) measured in the same process, interleaved."""
    import torch

    from pipeline.modeling import build_model, build_tokenizer, n_parameters
    from pipeline.world import load_world_data

    tokenizer = build_tokenizer(load_world_data().vocabulary())
    a, b = torch.randn(512, 512), torch.randn(512, 512)

    def matmul() -> tuple[float, float]:
        t = time.perf_counter()
        for _ in range(50):
            a @ b
        return 50 * 2 * 512**3, time.perf_counter() - t

    result: dict[str, Any] = {}
    for size in sizes:
        model = build_model(size, tokenizer).train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
        ids = torch.randint(4, len(tokenizer), (64, 64))
        cfg = model.config
        n = n_parameters(model)  # the tied embedding counted once: as the LM head's matmul
        attn = 2 * 2 * cfg.num_hidden_layers * 64 * cfg.hidden_size  # QK^T and AV per token (causal: full length)
        flops_per_step = 3 * (2 * n + attn) * ids.numel()

        def step() -> tuple[float, float]:
            t = time.perf_counter()
            loss = model(input_ids=ids, labels=ids).loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return flops_per_step, time.perf_counter() - t

        step()
        peaks, achieved = [], []
        for _ in range(reps):
            peaks.append(_median_rate(matmul, 1)[0])
            achieved.append(_median_rate(step, 3)[0])
        peak, got = statistics.median(peaks), statistics.median(achieved)
        result[size] = {"parameters": n, "flops_per_step": flops_per_step, "achieved_flops": got,
                        "matmul_peak_flops": peak, "fraction_of_peak": got / peak}
        print(f"pretrain {size}: {got / 1e9:.1f} GFLOP/s of a {peak / 1e9:.1f} GFLOP/s matmul peak "
              f"({got / peak:.0%})", flush=True)
    return result
