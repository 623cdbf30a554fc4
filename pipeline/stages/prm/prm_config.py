"""The prm stage's config, and a parsed solution (what its evaluation reads)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.stages.prm.labels import AGGREGATES

PPO_FORMS = ("success", "success+shaped_prm", "success+clipped_prm", "prm_product", "orm")  # prm.ppo_forms


@dataclass(frozen=True)
class Config:
    """Process vs outcome reward models, best-of-N selection over seeds, label budgets and PPO reward forms."""

    families: tuple[str, ...] = ("arith",)  # prompt families whose problems are used (worked solutions)
    min_ops: int = 1  # only problems with at least this many operators (5: the long chains)
    n_train_problems: int = 200  # distinct train problems whose SFT solutions get labels
    samples_per_problem: int = 4  # SFT solutions per train problem
    label_budget_steps: int = 0  # annotator budget of the main PRM in labelled steps (0: every solution)
    annotator_error_rate: float = 0.05  # chance the simulated annotator misjudges a step (ORM labels: the answer)
    mc_rollouts: int = 4  # k completions per step prefix for Monte Carlo labels (0: no MC-label PRM)
    mc_solutions: int = 400  # train solutions that get Monte Carlo labels (the first ones; rollouts are costly)
    mc_label: str = "soft"  # Monte Carlo label: "soft" (share reaching the answer) or "hard" (any)
    budget_solutions: tuple[int, ...] = ()  # label-budget curve: labelled solutions per point (PRM, PRM-MC, ORM)
    budget_problems: int = 64  # held-out problems the label-budget points are evaluated on (the pool's first)
    budget_n: int = 16  # the N of best-of-N at which label-budget points are read
    aggregate: str = "product"  # solution score of the exported PRM: "product" (Lightman) or "min"
    init: str = "sft"  # backbone: "sft", "pretrain" or a local causal-LM directory
    orm_targets: str = "every_step"  # where the ORM's outcome label is put: "every_step" (each segment end and EOS,
    # Cobbe et al. 2021 / Uesato et al. 2022) or "eos"; the extras add the ORM the other way (orm_eos / orm_every_step)
    ref_logprob: bool = False  # the main PRM and ORM add a learned weight on the init LM's log-likelihood per segment
    ablate_likelihood: bool = True  # also train the PRM and ORM the other way (with / without that feature)
    extras_all_seeds: bool = False  # the extras (likelihood ablation, other-target ORM, PRM-MC) on every seed
    clean_steps: int = 0  # capacity check: a PRM on noise-free labels of every train solution, no likelihood
    # feature, trained this many steps on the first seed; step AUC only (0: none)
    budget_nolik: bool = False  # the label-budget models without the likelihood feature (else as ref_logprob)
    budget_all_seeds: bool = False  # the label-budget curve on every replicate seed (else the first)
    ppo_all_seeds: bool = False  # the PPO reward forms with every replicate seed's verifiers (else the first's)
    val_problems: int = 0  # the last this many train problems' solutions are a validation split, never trained on:
    # each verifier's held-out loss curve against the base rate, and the steps kept (lowest held-out loss)
    eval_every: int = 50  # held-out loss interval (optimizer steps)
    lr_grid: tuple[float, ...] = ()  # learning rates tried for the no-feature PRM on the first seed (lowest held-out
    # loss wins; every no-feature verifier then trains at it); empty: lr
    nolik_steps: int = 0  # optimizer steps of the no-feature verifiers (0: steps)
    orm_other_targets: bool = True  # an extra: the ORM under the other target convention (orm_eos / orm_every_step)
    inject_problems: int = 0  # held-out problems whose canonical derivation gets one injected error of each kind
    # (error_kinds.INJECTIONS), read by every verifier for step AUC off the generator's distribution (0: none)
    steps: int = 200  # optimizer steps per model
    batch_size: int = 32  # solutions per step
    lr: float = 3e-4  # peak learning rate (warmup, then linear decay)
    n_bon_problems: int = 32  # held-out problems, spread evenly over step counts
    pool_size: int = 64  # SFT samples per held-out problem (one pool, shared by the seeds)
    subpool_size: int = 0  # the first this many samples of each problem's pool: what the ablations, the MC and
    # clean PRMs and the label-budget models are read on (best-of-N up to it) and step AUC is measured on (0: all)
    ns: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64)  # the N of best-of-N
    verdict_n: int = 0  # the N of the verdicts prm_min - orm and prm_min - majority (0: the largest N <= pool / 4)
    seed_inference: str = "two_stage"  # verdicts over seeds: "two_stage" (problems and verifier seeds resampled
    # together, conditional on the one generator pool) or "t" (t over seeds; drops the problems' variance)
    equivalence_margin: float = 0.03  # verdicts: equivalent when the family-wise interval lies within +- this
    auc_solutions: int = 4000  # sub-pool solutions (spread evenly over it) on which step AUC is measured
    majority_subsets: int = 32  # random N-subsets per problem for majority vote
    seeds: tuple[int, ...] = ()  # verifier replicates (labels, noise, heads, batch order); empty: (seed,)
    ppo_forms: tuple[str, ...] = ()  # PPO reward forms run from SFT with the first seed's models (PPO_FORMS)
    ppo_steps: int = 60  # PPO steps per form
    ppo_batch_size: int = 32  # responses per PPO step
    ppo_kl_coef: float = 0.05  # beta of PPO's KL penalty
    ppo_eval_every: int = 30  # PPO evaluation interval (steps)
    clip_threshold: float = 0.5  # success+clipped_prm: per-step reward min(p_j - threshold, 0) (Gao et al. 2024)
    shift_temperature: float = 0.5  # temperature of the "stronger policy" for the shift evaluation
    shift_samples: int = 0  # its samples per held-out problem (0: no shift evaluation)
    max_new_tokens: int = 48  # response length limit
    temperature: float = 1.0  # SFT sampling temperature (pools and rollouts)
    gen_batch_size: int = 512  # generation batch
    seed: int = 0  # seeds sampling, annotation, heads and batch order

    def __post_init__(self) -> None:
        if self.mc_rollouts < 0 or self.seed < 0 or self.shift_samples < 0 or self.mc_solutions < 0:
            raise ValueError("prm.mc_rollouts, prm.mc_solutions, prm.shift_samples and prm.seed must be >= 0")
        if self.val_problems < 0 or self.nolik_steps < 0 or self.inject_problems < 0 or self.eval_every < 1:
            raise ValueError("prm.val_problems, prm.nolik_steps and prm.inject_problems must be >= 0, "
                             "prm.eval_every >= 1")
        if any(x <= 0 for x in self.lr_grid) or (self.lr_grid and not self.val_problems):
            raise ValueError("prm.lr_grid must hold rates > 0, and needs prm.val_problems > 0 (it is chosen there)")
        if self.val_problems >= self.n_train_problems:
            raise ValueError("prm.val_problems must be fewer than prm.n_train_problems")
        for name in ("n_train_problems", "samples_per_problem", "steps", "batch_size", "n_bon_problems",
                     "pool_size", "majority_subsets", "max_new_tokens", "gen_batch_size", "min_ops",
                     "budget_problems", "budget_n", "auc_solutions", "ppo_steps", "ppo_batch_size", "ppo_eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"prm.{name} must be >= 1")
        if not self.families:
            raise ValueError("prm.families must name at least one family")
        if not 0.0 <= self.annotator_error_rate <= 1.0:
            raise ValueError("prm.annotator_error_rate must be in [0, 1]")
        if self.seed_inference not in ("two_stage", "t"):
            raise ValueError(f"prm.seed_inference must be 'two_stage' or 't', got {self.seed_inference!r}")
        if self.mc_label not in ("soft", "hard"):
            raise ValueError(f"prm.mc_label must be 'soft' or 'hard', got {self.mc_label!r}")
        if self.orm_targets not in ("every_step", "eos"):
            raise ValueError(f"prm.orm_targets must be 'every_step' or 'eos', got {self.orm_targets!r}")
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"prm.aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        if self.label_budget_steps < 0:
            raise ValueError("prm.label_budget_steps must be >= 0")
        if any(b < 1 for b in self.budget_solutions) or len(set(self.budget_solutions)) != len(self.budget_solutions):
            raise ValueError("prm.budget_solutions must be distinct numbers >= 1")
        if not self.ns or min(self.ns) < 1 or max(self.ns) > self.pool_size:
            raise ValueError(f"prm.ns must lie in [1, prm.pool_size={self.pool_size}]")
        if self.budget_solutions and (self.budget_n not in self.ns or self.budget_n > self.sub_size):
            raise ValueError(f"prm.budget_n {self.budget_n} must be one of prm.ns and <= prm.subpool_size")
        if not 0 <= self.subpool_size <= self.pool_size or self.clean_steps < 0:
            raise ValueError(f"prm.subpool_size must lie in [0, prm.pool_size={self.pool_size}], "
                             "prm.clean_steps must be >= 0")
        if self.verdict_n and self.verdict_n not in self.ns:
            raise ValueError(f"prm.verdict_n {self.verdict_n} must be one of prm.ns (or 0)")
        if self.lr <= 0 or self.temperature <= 0 or self.shift_temperature <= 0:
            raise ValueError("prm.lr, prm.temperature and prm.shift_temperature must be > 0")
        if self.equivalence_margin < 0 or not 0.0 <= self.clip_threshold <= 1.0 or self.ppo_kl_coef < 0:
            raise ValueError("prm.equivalence_margin and prm.ppo_kl_coef must be >= 0, prm.clip_threshold in [0, 1]")
        if len(set(self.seeds)) != len(self.seeds) or any(s < 0 for s in self.seeds):
            raise ValueError("prm.seeds must be distinct numbers >= 0")
        bad = [f for f in self.ppo_forms if f not in PPO_FORMS]
        if bad:
            raise ValueError(f"prm.ppo_forms: unknown form {bad[0]!r} (known: {', '.join(PPO_FORMS)})")
        if self.ppo_batch_size % 8:
            raise ValueError("prm.ppo_batch_size must be a multiple of 8 (minibatches of a quarter)")

    @property
    def replicate_seeds(self) -> tuple[int, ...]:
        """The verifier replicates: ``seeds``, or the one ``seed``."""
        return self.seeds or (self.seed,)

    @property
    def sub_size(self) -> int:
        """Samples per problem of the sub-pool: ``subpool_size``, or the whole pool."""
        return self.subpool_size or self.pool_size

    @property
    def n_verdict(self) -> int:
        """The N of the verdicts: ``verdict_n``, else the largest N with the pool at least 4N (else the smallest N)."""
        if self.verdict_n:
            return self.verdict_n
        ok = [n for n in self.ns if 4 * n <= self.pool_size]
        return max(ok) if ok else min(self.ns)


@dataclass
class Solution:
    """One sampled response to a problem, parsed: segment end words, their truth, answer and reference."""

    prompt: str
    response: str
    n_steps: int  # steps of the problem's reference solution
    reference: int
    answer: int | None
    ends: list[int]  # word index of each segment's last token (steps, then the answer)
    truth: list[bool]  # the world's checker per segment (annotator's truth; measurement)
    answer_seg: bool  # the last segment is the answer sentence
    correct: float = 0.0  # gold correctness (measurement only)
    process: float = 0.0  # gold process correctness (measurement only)
    loglik: float = 0.0  # the SFT policy's log-likelihood of the response (the untrained likelihood selector)
    kinds: list[str] = field(default_factory=list)  # per segment "right" or its error kind (error_kinds; measurement)
    n_written: int = 0  # worked steps the response writes
