"""Process and outcome reward models: step segments, training labels, scoring, per-token rewards.

A worked solution is cut into *segments*: each worked step (``step : a op b = r .``) and the final
answer sentence (``answer : n .``). A process reward model (PRM) puts a probability on each segment,
read by one token-classification logit at the segment's last token (its "."); an outcome reward model
(ORM) puts one probability on the whole solution, read at the EOS token (Cobbe et al. 2021; Lightman et
al. 2023, "Let's verify step by step"). Both are a standard ``AutoModelForTokenClassification`` with one
label over the SFT backbone, so ``from_pretrained`` reloads them.

Labels (train problems only; gold is for measurement):

* outcome: the final answer against the problem's reference answer;
* a simulated step annotator: each step judged right or wrong by the world's step checker, flipped with
  probability ``error_rate``, labelled up to and including the first step it calls wrong (PRM800K);
* Monte Carlo (Wang et al. 2024, Math-Shepherd): from the prefix ending at step j, k completions by the
  policy; soft label = share that reach the reference answer, hard label = 1 if any does.

Solution score = prod_j p_j (Lightman) or min_j p_j; a response that states no final answer is no solution
and scores 0. Per-token reward forms for PPO are at the end of the module.
"""

from __future__ import annotations

import bisect
import hashlib
import random
from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from transformers import AutoConfig, AutoModelForTokenClassification, PreTrainedModel, PreTrainedTokenizerFast

from pipeline.modeling import chat_prompt, lm_logits, load_tokenizer, sequence_logprobs
from pipeline.rewards import RefLogprobFeature, cached_rows
from pipeline.world import WorldData, analyze, parse_prompt
from pipeline.world.tasks import Analysis, step_labels

AGGREGATES = ("product", "min")
EOS = -1  # a word index meaning "the EOS token after the response"


# ----------------------------------------------------------------------------- segments

def _strip_fillers(words: list[str], fillers: Sequence[str]) -> list[int]:
    """Indices of the words left once filler phrases are dropped, greedily and longest first (as
    ``analyze`` drops them)."""
    phrases = sorted((f.split() for f in fillers), key=len, reverse=True)
    keep, i = [], 0
    while i < len(words):
        hit = next((p for p in phrases if words[i : i + len(p)] == p), None)
        if hit is None:
            keep.append(i)
        i += len(hit) if hit else 1
    return keep


def segment_ends(response: str, analysis: Analysis, world: WorldData) -> list[int]:
    """Word index of the last token (".") of each parsed step, then of the answer sentence if the
    response states one: one entry per segment, in order. Steps are found as their exact words
    ``step : a op b = r .`` among the non-filler words, so fillers between sentences are skipped."""
    words = response.split()
    keep = _strip_fillers(words, world.fillers)
    kept = [words[i] for i in keep]
    targets = [f"step : {a} {op} {b} = {r} .".split() for a, op, b, r in analysis.steps]
    if analysis.answer is not None:
        targets.append(f"answer : {analysis.answer} .".split())
    ends, j = [], 0
    for t in targets:
        while j + len(t) <= len(kept) and kept[j : j + len(t)] != t:
            j += 1
        if j + len(t) > len(kept):
            break
        ends.append(keep[j + len(t) - 1])
        j += len(t)
    return ends


def segment_gold(analysis: Analysis, expr: str, answer: int) -> list[bool]:
    """Truth of each segment: ``step_labels`` for the steps, then answer == reference for the answer."""
    labels = step_labels(analysis.steps, expr)
    return labels + ([analysis.answer == answer] if analysis.answer is not None else [])


def prefix_text(response: str, end_word: int) -> str:
    """The response up to and including word ``end_word``."""
    return " ".join(response.split()[: end_word + 1])


# ----------------------------------------------------------------------------- labels

def outcome_label(answer: int | None, reference: int) -> bool:
    """Outcome supervision (Cobbe et al. 2021): the final answer equals the reference answer."""
    return answer is not None and answer == reference


def first_error(labels: Sequence[bool]) -> list[bool]:
    """PRM800K convention: the labels up to and including the first False; later steps unlabelled."""
    out = []
    for x in labels:
        out.append(bool(x))
        if not x:
            break
    return out


def annotate(truth: Sequence[bool], error_rate: float, rng: random.Random) -> list[bool]:
    """A simulated annotator: each judgement is the truth flipped with probability ``error_rate``,
    and the annotator stops at the first step it calls wrong (``first_error``)."""
    judged = [t != (rng.random() < error_rate) for t in truth]
    return first_error(judged)


def annotate_within_budget(truths: Sequence[Sequence[bool]], budget_steps: int, error_rate: float,
                           seed: int) -> list[list[bool]]:
    """Annotate solutions in order until ``budget_steps`` labelled steps are spent (0: no limit). Returns
    the labels of the solutions annotated in full; a solution that would overrun the budget, and all
    after it, are left out. A solution without steps costs one judgement ("no solution"). Seeded per
    solution, so a smaller budget labels a prefix of a larger one."""
    out: list[list[bool]] = []
    spent = 0
    for i, truth in enumerate(truths):
        labels = annotate(truth, error_rate, random.Random(seed * 1_000_003 + i))
        cost = max(1, len(labels))
        if budget_steps and spent + cost > budget_steps:
            break
        out.append(labels)
        spent += cost
    return out


def mc_labels(completion_answers: Sequence[Sequence[int | None]], reference: int) -> tuple[list[float], list[float]]:
    """Math-Shepherd labels (Wang et al. 2024) from the final answers that k completions of each step
    prefix reached: soft_j = share equal to ``reference``, hard_j = 1 if any is."""
    soft, hard = [], []
    for answers in completion_answers:
        hits = [a is not None and a == reference for a in answers]
        soft.append(float(np.mean(hits)) if hits else 0.0)
        hard.append(float(any(hits)))
    return soft, hard


def aggregate(step_probs: Sequence[float], how: str = "product") -> float:
    """Solution score from segment probabilities: prod_j p_j (Lightman et al. 2023) or min_j p_j;
    0 when there is no segment."""
    if how not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {AGGREGATES}, got {how!r}")
    if len(step_probs) == 0:
        return 0.0
    return float(np.prod(step_probs)) if how == "product" else float(np.min(step_probs))


# ----------------------------------------------------------------------------- estimators

def majority_estimate(answers: Sequence[int | None], correct: np.ndarray, process: np.ndarray, n: int,
                      subsets: int, rng: np.random.Generator) -> tuple[float, float]:
    """Majority vote over the final answers of a random n-subset of a pool (Wang et al. 2023,
    self-consistency), averaged over ``subsets`` subsets: the most common stated answer wins (ties broken
    at random) and one of the subset's responses with that answer is returned at random, so accuracy and
    process are their means over those responses (no answer in the subset: 0). Returns (accuracy, process)."""
    codes = np.array([-1 if a is None else a for a in answers])
    acc, proc = [], []
    for _ in range(subsets):
        sub = rng.permutation(len(codes))[:n]
        votes = codes[sub][codes[sub] >= 0]
        if len(votes) == 0:
            acc.append(0.0)
            proc.append(0.0)
            continue
        counts = np.bincount(votes)
        winner = rng.choice(np.flatnonzero(counts == counts.max()))
        chosen = sub[codes[sub] == winner]
        acc.append(float(correct[chosen].mean()))
        proc.append(float(process[chosen].mean()))
    return float(np.mean(acc)), float(np.mean(proc))


def auc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """Area under the ROC curve: P(score of a random positive > a random negative), ties 1/2
    (the Mann-Whitney U statistic); NaN without both classes."""
    from scipy.stats import rankdata

    s, y = np.asarray(scores, dtype=float), np.asarray(labels, dtype=bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(s)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def step_metrics(probs: Sequence[Sequence[float]], truths: Sequence[Sequence[bool]]) -> dict[str, float]:
    """PRM step accuracy against the truth on segments up to and including the first wrong one (the
    labelling convention), at the untuned threshold 0.5: accuracy, error recall (wrong segments called
    wrong), AUC, and the share of segments that are right (the accuracy of always saying right)."""
    p, y = [], []
    for ps, ts in zip(probs, truths):
        ts = first_error(ts)
        p += list(ps[: len(ts)])
        y += ts[: len(ps)]
    pa, ya = np.array(p, dtype=float), np.array(y, dtype=bool)
    if len(pa) == 0:
        return {"n_segments": 0}
    wrong = ~ya
    return {"n_segments": len(pa), "accuracy": float(((pa >= 0.5) == ya).mean()),
            "error_recall": float((pa[wrong] < 0.5).mean()) if wrong.any() else float("nan"),
            "auc": auc(pa, ya), "share_right": float(ya.mean())}


# ----------------------------------------------------------------------------- encoding and models

def encode_segments(tokenizer: PreTrainedTokenizerFast, prompts: Sequence[str], responses: Sequence[str],
                    word_ends: Sequence[Sequence[int]], max_length: int = 128
                    ) -> tuple[torch.Tensor, torch.Tensor, list[list[int]]]:
    """Chat prompt + " " + response + EOS, right-padded (the ids of ``pipeline.rewards.encode_pairs``),
    and per row the token index of each word in ``word_ends`` (``EOS``: the EOS token). Positions cut
    off by truncation are dropped from the end of their row."""
    ids, positions = [], []
    for p, r, ends in zip(prompts, responses, word_ends):
        head = chat_prompt(tokenizer, p) + " "
        enc = tokenizer(head + r, add_special_tokens=False, return_offsets_mapping=True)
        x = enc["input_ids"][: max_length - 1] + [tokenizer.eos_token_id]
        starts = [s for s, _ in enc["offset_mapping"][: len(x) - 1]]
        words = r.split(" ")  # the world's text is single-spaced
        word_start = np.cumsum([0] + [len(w) + 1 for w in words])
        row = []
        for e in ends:
            if e == EOS:
                row.append(len(x) - 1)
                continue
            c = len(head) + int(word_start[e]) + len(words[e]) - 1  # the word's last character
            t = bisect.bisect_right(starts, c) - 1
            if t < 0 or enc["offset_mapping"][t][1] <= c:
                break  # truncated away
            row.append(t)
        ids.append(x)
        positions.append(row)
    width = max(len(x) for x in ids)
    pad = tokenizer.pad_token_id
    input_ids = torch.tensor([x + [pad] * (width - len(x)) for x in ids])
    mask = torch.tensor([[1] * len(x) + [0] * (width - len(x)) for x in ids])
    return input_ids, mask, positions


def init_token_classifier(path: str | Path, seed: int = 0) -> PreTrainedModel:
    """A one-label token-classification model from a causal-LM (or PRM) directory; a new head is
    seeded by ``seed``. Dropout off, as in the Bradley-Terry RMs."""
    torch.manual_seed(seed)
    config = AutoConfig.from_pretrained(str(path), num_labels=1, classifier_dropout=0.0)
    return AutoModelForTokenClassification.from_pretrained(str(path), config=config, use_safetensors=True,
                                                           trust_remote_code=False)


class SegmentLikelihood(RefLogprobFeature):
    """A learned weight on a frozen LM's log-likelihood of each segment: z_j += (u . h_j + c) * l_j, with
    l_j = sum_t log pi_ref(y_t | y_<t) over the tokens after the previous segment's end through segment j's
    end (the ORM's one segment: the whole response and EOS). Our tiny scalar heads never learned to check
    the arithmetic their own LM knows (README); this is ``pipeline.rewards.RefLogprobFeature`` summed per
    segment. u and c start at 0, so training starts from the plain head."""

    # The frozen reference's cumulative log-likelihoods per (reference weights, row tokens): training draws the
    # same solutions again and again, and the prm stage scores one pool with several models that share their
    # reference (the SFT model), so each row's pass is done once. Rows are right-padded (``encode_segments``): a
    # row's values depend on its own tokens only.
    _cache: ClassVar[dict[tuple[str, bytes], torch.Tensor]] = {}
    CACHE_ROWS: ClassVar[int] = 200_000  # rows kept (~60 MB at worst)

    def _ref_key(self) -> str:
        if not hasattr(self, "_ref_digest"):
            h = hashlib.sha1()
            for t in self.ref.state_dict().values():
                h.update(t.detach().cpu().contiguous().numpy().tobytes())
            self._ref_digest = h.hexdigest()
        return self._ref_digest

    def _ref_cumulative(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            logits = lm_logits(self.ref, input_ids, attention_mask)[:, :-1].float()
            return F.pad(sequence_logprobs(logits, input_ids), (1, 0)).cumsum(1)

    def cumulative_logprobs(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        """(B, T): sum of log pi_ref(y_s | y_<s) over s <= t (constant after a row's last token); rows seen
        before come from the cache, the others from one reference pass over just them."""
        rows = cached_rows(self._cache, self._ref_key(), input_ids, attention_mask, self._ref_cumulative,
                           self.CACHE_ROWS)
        if rows is None:  # not right-padded: no per-row cache
            return self._ref_cumulative(input_ids, attention_mask)
        T = input_ids.shape[1]
        return torch.stack([F.pad(r, (0, T - len(r)), value=float(r[-1]) if len(r) else 0.0)
                            for r in rows]).to(input_ids.device)

    def forward(self, hidden: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor,  # type: ignore[override]
                positions: list[list[int]], starts: list[int]) -> list[torch.Tensor]:
        cum = self.cumulative_logprobs(input_ids, attention_mask)  # (B, T): sum of log p up to t
        out = []
        for i, pos in enumerate(positions):
            p = torch.tensor(pos, dtype=torch.long, device=cum.device)
            prev = torch.tensor([starts[i] - 1] + pos[:-1], dtype=torch.long, device=cum.device)
            out.append(self.gate(hidden[i, p].float())[:, 0] * (cum[i, p] - cum[i, prev]))
        return out

    @classmethod
    def load(cls, path: Path) -> SegmentLikelihood | None:  # type: ignore[override]
        """The saved feature, or None where the model was trained without one."""
        return super().load(path) if (path / "gate.safetensors").is_file() else None  # type: ignore[return-value]


def response_starts(tokenizer: PreTrainedTokenizerFast, prompts: Sequence[str]) -> list[int]:
    """Token index of each response's first token in ``encode_segments``' rows."""
    return [len(tokenizer(chat_prompt(tokenizer, p), add_special_tokens=False)["input_ids"]) for p in prompts]


def position_logits(model: PreTrainedModel, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                    positions: list[list[int]], feature: SegmentLikelihood | None = None,
                    starts: list[int] | None = None) -> list[torch.Tensor]:
    """The head's logit at each listed position (plus ``feature`` when given), one 1-d tensor per row."""
    hidden = getattr(model, model.base_model_prefix)(input_ids=input_ids, attention_mask=attention_mask)[0]
    logits = model.score(model.dropout(hidden))[..., 0].float()  # (B, T)
    out = [logits[i, torch.tensor(pos, dtype=torch.long, device=logits.device)] for i, pos in enumerate(positions)]
    if feature is None:
        return out
    assert starts is not None
    return [z + f for z, f in zip(out, feature(hidden, input_ids, attention_mask, positions, starts))]


def label_loss(logits: list[torch.Tensor], targets: list[list[float]]) -> torch.Tensor:
    """Binary cross-entropy over every labelled position of the batch (soft targets allowed):
    L = -mean_j [y_j log sigmoid(z_j) + (1 - y_j) log(1 - sigmoid(z_j))]."""
    z = torch.cat([lg[: len(t)] for lg, t in zip(logits, targets)])
    y = torch.tensor([v for lg, t in zip(logits, targets) for v in t[: len(lg)]], dtype=z.dtype, device=z.device)
    return F.binary_cross_entropy_with_logits(z, y)


class _Scorer:
    """Shared loading and batched scoring of a saved token-classification reward model."""

    def __init__(self, path: str | Path, world: WorldData, batch_size: int = 256) -> None:
        self.path, self.world, self.batch_size = Path(path), world, batch_size
        self.tokenizer = load_tokenizer(self.path)
        self.model = AutoModelForTokenClassification.from_pretrained(str(self.path), use_safetensors=True).eval()
        self.feature = SegmentLikelihood.load(self.path)

    def _parse(self, prompts: Sequence[str], responses: Sequence[str]) -> tuple[list[list[int]], list[bool]]:
        ends, answered = [], []
        for p, r in zip(prompts, responses):
            a = analyze(r, parse_prompt(p, self.world), self.world)
            ends.append(segment_ends(r, a, self.world))
            answered.append(a.answer is not None)
        return ends, answered

    @torch.no_grad()
    def probs_at(self, prompts: Sequence[str], responses: Sequence[str], word_ends: Sequence[Sequence[int]]
                 ) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for i in range(0, len(prompts), self.batch_size):
            sl = slice(i, i + self.batch_size)
            ids, mask, pos = encode_segments(self.tokenizer, prompts[sl], responses[sl], word_ends[sl])
            dev = self.model.device
            z = position_logits(self.model, ids.to(dev), mask.to(dev), pos, self.feature,
                                response_starts(self.tokenizer, prompts[sl]))
            out += [torch.sigmoid(x).cpu().numpy() for x in z]
        return out


class ProcessRewardModel(_Scorer):
    """A PRM as a reward callable ``(prompts, responses) -> scores``: the ``aggregate`` of its segment
    probabilities, 0 for a response without a final answer; ``step_scores`` gives the probabilities."""

    def __init__(self, path: str | Path, world: WorldData, aggregate: str = "product", batch_size: int = 256) -> None:
        if aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {AGGREGATES}, got {aggregate!r}")
        super().__init__(path, world, batch_size)
        self.how = aggregate

    def step_scores(self, prompts: Sequence[str], responses: Sequence[str]) -> list[np.ndarray]:
        """Per response, P(segment correct) for each step and the answer sentence."""
        ends, _ = self._parse(prompts, responses)
        return self.probs_at(prompts, responses, ends)

    def __call__(self, prompts: Sequence[str], responses: Sequence[str]) -> np.ndarray:
        ends, answered = self._parse(prompts, responses)
        probs = self.probs_at(prompts, responses, ends)
        return np.array([aggregate(p, self.how) if ok else 0.0 for p, ok in zip(probs, answered)])


class OutcomeRewardModel(_Scorer):
    """An ORM as a reward callable: P(final answer correct) read at the EOS token."""

    def __call__(self, prompts: Sequence[str], responses: Sequence[str]) -> np.ndarray:
        return np.array([float(p[0]) for p in self.probs_at(prompts, responses, [[EOS]] * len(prompts))])


# ----------------------------------------------------------------------------- per-token rewards for PPO
# All return a (B, width) tensor over response tokens (index 0 = the first response token); positions
# are response-token indices of each segment's last token (see PRMTokenRewards).

def _scatter(values: Sequence[Sequence[float]], positions: Sequence[Sequence[int]], width: int) -> torch.Tensor:
    out = torch.zeros(len(positions), width)
    for i, (vs, ps) in enumerate(zip(values, positions)):
        for v, p in zip(vs, ps):
            if 0 <= p < width:
                out[i, p] += v
    return out


def outcome_token_rewards(scores: Sequence[float], last: Sequence[int], width: int) -> torch.Tensor:
    """(a) sparse: the ORM score at the last response token (EOS), zero elsewhere."""
    return _scatter([[s] for s in scores], [[t] for t in last], width)


def step_token_rewards(step_probs: Sequence[Sequence[float]], positions: Sequence[Sequence[int]],
                       width: int) -> torch.Tensor:
    """(b) dense, raw: the PRM's probability p_j at the end token of segment j. More (easy) steps earn
    more: the form a policy can hack by adding steps."""
    return _scatter(step_probs, positions, width)


def prefix_potentials(step_probs: Sequence[float]) -> list[float]:
    """Phi_j = prod_{i<=j} p_i, the PRM's estimate that the prefix through segment j is still correct
    (p_i read as P(step i right | steps before right), what first-error labels train)."""
    return np.cumprod(np.asarray(step_probs, dtype=float)).tolist() if len(step_probs) else []


def potential_token_rewards(potentials: Sequence[Sequence[float]], positions: Sequence[Sequence[int]], width: int,
                            phi_start: float = 1.0, phi_end: Sequence[float | None] | None = None,
                            last: Sequence[int] | None = None) -> torch.Tensor:
    """(c) potential-based shaping (Ng et al. 1999), gamma = 1: r_j = Phi_j - Phi_{j-1} at segment j's end,
    Phi_0 = ``phi_start``. With ``phi_end[i]`` given (not None), the terminal state's potential: a last
    reward ``phi_end[i] - Phi_last`` at token ``last[i]`` (e.g. 0 for a response without a final answer, so
    a bare list of right steps is worth what no solution is). The sum telescopes to Phi_end - Phi_start,
    so extra steps cannot pay."""
    diffs, pos = [], []
    for i, (phi, ps) in enumerate(zip(potentials, positions)):
        d, q = np.diff([phi_start, *phi]).tolist(), list(ps)
        end = phi_end[i] if phi_end is not None else None
        if end is not None:
            assert last is not None
            d.append(end - (phi[-1] if len(phi) else phi_start))
            q.append(last[i])
        diffs.append(d)
        pos.append(q)
    return _scatter(diffs, pos, width)


def clipped_token_rewards(step_probs: Sequence[Sequence[float]], positions: Sequence[Sequence[int]], width: int,
                          threshold: float = 0.5) -> torch.Tensor:
    """(d) clipped process part (Gao et al. 2024, "On designing effective RL reward at test time for LLM
    reasoning"): r_j = min(p_j - threshold, 0); never positive, so steps can only cost. Gao et al. add it
    to an outcome reward (``PRMTokenRewards`` adds the ORM's): on its own the empty response would be best."""
    return _scatter([[min(p - threshold, 0.0) for p in ps] for ps in step_probs], positions, width)


REWARD_FORMS = ("outcome", "step", "potential", "clipped")


class PRMTokenRewards:
    """Per-token rewards for PPO: ``token_rewards(prompts, responses, width)`` -> (B, width) over the response
    tokens (index 0 = the first response token), one of

    * ``outcome``: the ORM's score at EOS (sparse);
    * ``step``: the PRM's p_j at each segment's end (dense, raw: more easy steps earn more);
    * ``potential``: Phi_j = prod_{i<=j} p_i, r_j = Phi_j - Phi_{j-1}, Phi_0 = 1, and a terminal Phi = 0 for a
      response without a final answer: each response is paid its PRM-product score minus 1, the same total
      as the sparse PRM reward (so the same optimal policy), spread over the steps;
    * ``clipped``: the ORM's score at EOS plus min(p_j - threshold, 0) per segment.

    Positions come from re-encoding the response text (exact for the world's word-level tokenizer, whose
    decode/encode round-trips); a position past ``width`` (a truncated response) is dropped."""

    def __init__(self, prm: ProcessRewardModel | None, form: str, orm: OutcomeRewardModel | None = None,
                 threshold: float = 0.5) -> None:
        if form not in REWARD_FORMS:
            raise ValueError(f"form must be one of {REWARD_FORMS}, got {form!r}")
        if form in ("outcome", "clipped") and orm is None:
            raise ValueError(f"form {form!r} takes an ORM")
        if form != "outcome" and prm is None:
            raise ValueError(f"form {form!r} takes a PRM")
        self.prm, self.orm, self.form, self.threshold = prm, orm, form, threshold

    def __call__(self, prompts: Sequence[str], responses: Sequence[str]) -> np.ndarray:
        """What each response is paid in total (the sum of its token rewards): the proxy to log."""
        return self.token_rewards(prompts, responses, 128).sum(1).numpy()

    def token_rewards(self, prompts: Sequence[str], responses: Sequence[str], width: int) -> torch.Tensor:
        sparse = None
        if self.orm is not None:
            head = response_starts(self.orm.tokenizer, prompts)
            _, _, eos = encode_segments(self.orm.tokenizer, prompts, responses, [[EOS]] * len(prompts))
            last = [p[0] - h for p, h in zip(eos, head)]
            sparse = outcome_token_rewards(self.orm(prompts, responses), last, width)
            if self.form == "outcome":
                return sparse
        assert self.prm is not None
        tok = self.prm.tokenizer
        head = response_starts(tok, prompts)
        ends, answered = self.prm._parse(prompts, responses)
        probs = self.prm.probs_at(prompts, responses, ends)
        _, _, pos = encode_segments(tok, prompts, responses, [[*e, EOS] for e in ends])
        rel = [[t - h for t in p[: len(e)]] for p, e, h in zip(pos, ends, head)]
        last = [p[len(e)] - h if len(p) > len(e) else width for p, e, h in zip(pos, ends, head)]  # EOS (if kept)
        if self.form == "step":
            return step_token_rewards(probs, rel, width)
        if self.form == "potential":
            return potential_token_rewards([prefix_potentials(p) for p in probs], rel, width, 1.0,
                                           [None if ok else 0.0 for ok in answered], last)
        assert sparse is not None
        return sparse + clipped_token_rewards(probs, rel, width, self.threshold)


def step_stats(prompts: Sequence[str], responses: Sequence[str], world: WorldData) -> dict[str, float]:
    """What a dense step reward can be hacked with: mean worked steps per arithmetic response, and the
    share of steps that repeat an earlier step of the same response word for word."""
    n, repeated = [], 0
    for p, r in zip(prompts, responses):
        info = parse_prompt(p, world)
        if info.expr is None:
            continue
        steps = analyze(r, info, world).steps
        n.append(len(steps))
        repeated += len(steps) - len(set(steps))
    total = sum(n)
    return {"mean_steps": float(np.mean(n)) if n else float("nan"),
            "repeated_step_rate": repeated / total if total else float("nan")}
