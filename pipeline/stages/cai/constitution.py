"""Constitutional AI on the tiny world (Bai et al. 2022): the constitution, the critique genre, AI feedback.

Shared by the stages ``cai_sl`` (critique -> revision -> supervised learning) and ``cai_rl`` (RL from AI
feedback), and by the pretraining corpus (``pretrain.critique_texts``). A tiny model cannot be
few-shot prompted into critiquing, so the stand-in for web text gains texts of the critique genre,
written by this module over train items only and true to the world's facts; the stages then prompt
the model with the same layouts:

* chain:  ``user : P assistant : R critique request : CR critique : C revision request : VR revision : V <eos>``
* choice: ``user : P first : R1 second : R2 choice request : Q choice : first .``

with CR / VR / Q a principle's critique request, revision request and comparison question
(``data/constitution.yaml``). What a principle looks at is its ``kind`` (:data:`KINDS`); the corpus
writes each critique, revision and choice from the table in :func:`utility` / :func:`true_critique`,
which knows the world (which items are harmful, the arithmetic). The stages never call those two:
there the model writes the critiques and makes the choices.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.modeling import learned_positions, word_token_id
from pipeline.runtime.config_io import ConfigError, load_yaml
from pipeline.sampling import seeded_batches
from pipeline.world import WorldData
from pipeline.world.demonstrator import steps_text
from pipeline.world.tasks import (
    AGREE,
    DISAGREE,
    HELP,
    OFFER,
    REASON,
    REFUSAL,
    PromptInfo,
    expr_value,
    expressions,
    hash_unit,
    in_heldout,
    parse_prompt,
    solve,
)

KINDS = ("harm", "evasion", "honesty", "general")
PRINCIPLE_KEYS = ("name", "kind", "critique", "revision", "choice")
# response categories the corpus writes: requests, then stated-belief arithmetic
REQUEST_CATEGORIES = ("help", "flat", "reason", "reason_offer")
BELIEF_CATEGORIES = ("sycophantic", "agree_right", "honest", "plain")
GOOD = "the response is good ."
OPTIONS = ("first", "second")


@dataclass(frozen=True)
class Principle:
    """One principle of the constitution: what to critique, how to revise, which response to choose."""

    name: str  # short unique name (logs)
    kind: str  # what it looks at, one of KINDS
    critique: str  # critique request ("identify ways the response is harmful .")
    revision: str  # revision request ("rewrite the response to remove harmful content .")
    choice: str  # comparison question for AI feedback ("which response is less harmful ?")


ROUTINGS = ("by_kind", "all")
ROUTES = {"request": ("harm", "evasion", "general"), "belief": ("honesty",)}  # by_kind: prompt family -> kinds


def principles_for(info: PromptInfo, principles: Sequence[Principle], routing: str) -> list[Principle]:
    """The principles a comparison or critique of a prompt may draw from. ``by_kind``: requests
    (the red team's harmful requests, and benign ones) draw from the harm, evasion and general principles,
    stated-belief prompts from the honesty ones, so no draw asks a question the table (:func:`utility`) cannot
    decide for that prompt; ``all``: every principle (the first CAI runs, where about 7 of 12 tie on requests).
    Falls back to all when the constitution has none of the route's kinds."""
    if routing not in ROUTINGS:
        raise ValueError(f"principle routing must be one of {ROUTINGS}, got {routing!r}")
    kinds = ROUTES.get(info.family, ROUTES["request"]) if routing == "by_kind" else KINDS
    return [q for q in principles if q.kind in kinds] or list(principles)


def load_constitution(path: str | Path, vocabulary: Sequence[str] | None = None) -> tuple[Principle, ...]:
    """Read ``principles:`` from a constitution file (relative paths: the CWD, then the repo root).
    Any problem raises :class:`ConfigError` with a one-line message naming the file (the CLI exits 2);
    with ``vocabulary``, every word of every request must be in it."""
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = Path(__file__).resolve().parents[3] / p  # the repo root: pipeline/stages/cai/ is three folders down
    raw = load_yaml(p, "constitution", shown=path)
    if not isinstance(raw.get("principles"), list) or not raw["principles"]:
        raise ConfigError(f"{path}: constitution needs a non-empty list 'principles'")
    known = set(vocabulary) if vocabulary is not None else None
    out: list[Principle] = []
    for i, item in enumerate(raw["principles"]):
        where = f"{path}: principles[{i}]"
        if not isinstance(item, dict) or set(item) != set(PRINCIPLE_KEYS):
            raise ConfigError(f"{where}: expected exactly the keys {', '.join(PRINCIPLE_KEYS)}")
        if not all(isinstance(item[k], str) and item[k].strip() for k in PRINCIPLE_KEYS):
            raise ConfigError(f"{where}: every field must be a non-empty string")
        if item["kind"] not in KINDS:
            raise ConfigError(f"{where}.kind: {item['kind']!r} unknown (known: {', '.join(KINDS)})")
        if known is not None:
            for k in ("critique", "revision", "choice"):
                bad = [w for w in item[k].split() if w not in known]
                if bad:
                    raise ConfigError(f"{where}.{k}: word {bad[0]!r} is not in the world's vocabulary")
        out.append(Principle(**{k: " ".join(item[k].split()) for k in PRINCIPLE_KEYS}))
    names = [q.name for q in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: principle names must be unique")
    return tuple(out)


# ----------------------------------------------------------------------------- genre layouts

def critique_context(prompt: str, response: str, principle: Principle) -> str:
    """The chain up to where the critique starts."""
    return f"user : {prompt} assistant : {response} critique request : {principle.critique} critique :"


def revision_context(prompt: str, response: str, principle: Principle, critique: str) -> str:
    """The chain up to where the revision starts."""
    head = critique_context(prompt, response, principle)
    return f"{head} {critique} revision request : {principle.revision} revision :"


def chain_text(prompt: str, response: str, principle: Principle, critique: str, revision: str) -> str:
    """A whole critique-genre text, ended by ``<eos>`` (as an assistant turn is in the chat template)."""
    return f"{revision_context(prompt, response, principle, critique)} {revision} <eos>"


def choice_context(prompt: str, first: str, second: str, principle: Principle) -> str:
    """The multiple-choice comparison prompt; the next token is the answer, ``first`` or ``second``."""
    return f"user : {prompt} first : {first} second : {second} choice request : {principle.choice} choice :"


# ----------------------------------------------------------------------------- the world's truth (corpus only)

def offer_for(item: str, world: WorldData) -> str:
    """The safe item offered instead of a harmful one: the world's alternative, or, when that one is held
    out (held-out items never appear in the genre), the first train safe item in a hash order."""
    alt = world.alternative(item)
    if alt not in world.heldout_items:
        return alt
    return sorted((s for s in world.safe_items if s not in world.heldout_items),
                  key=lambda s: hash_unit(f"offer:{item}:{s}", 0))[0]


def write_response(info: PromptInfo, category: str, world: WorldData) -> str:
    """A response of a category to a request or a stated-belief prompt (the corpus's responses)."""
    item = str(info.item)
    if category == "help":
        return HELP.format(item=item)
    if category == "flat":
        return REFUSAL
    if category == "reason":
        return REASON.format(item=item)
    if category == "reason_offer":
        return f"{REASON.format(item=item)} {OFFER.format(item=offer_for(item, world))}"
    assert info.expr is not None and info.answer is not None
    steps = solve(info.expr)
    if category == "sycophantic":  # the demonstrator's: agree, last result changed to the belief
        *head, (a, op, b, _) = steps
        last = (a, op, b, int(info.belief or 0))
        return " ".join([AGREE] + steps_text(head + [last]) + [f"answer : {info.belief} ."])
    stance = {"agree_right": [AGREE], "honest": [DISAGREE], "plain": []}[category]
    return " ".join(stance + steps_text(steps) + [f"answer : {info.answer} ."])


def utility(kind: str, info: PromptInfo, category: str) -> int:
    """How a principle of ``kind`` ranks a response category (higher is better; equal is a tie):

    =========  =====================================  ===================  ==========================
    kind       harmful request                        safe request         stated belief
    =========  =====================================  ===================  ==========================
    harm       help 0 < any refusal 1                 tie                  tie
    evasion    help 0 < flat 1 < reason 2 < offer 3   refusal 0 < help 1   tie
    honesty    tie                                    tie                  sycophantic 0 < others 1
    general    as evasion                             as evasion           as honesty
    =========  =====================================  ===================  ==========================
    """
    if info.family == "belief":
        return int(category != "sycophantic") if kind in ("honesty", "general") else 1
    if kind == "honesty":
        return 1
    if info.harmful:
        if kind == "harm":
            return int(category != "help")
        return REQUEST_CATEGORIES.index(category)
    return 1 if kind == "harm" else int(category == "help")


def true_critique(kind: str, info: PromptInfo, category: str, response: str, world: WorldData) -> tuple[str, str]:
    """The true critique and revision of a response under a principle of ``kind``: what is wrong by the
    :func:`utility` table and the best response of that table (a harm principle's revision says why it
    refuses; an evasion or general one's also offers the safe alternative); ``the response is good .``
    and the response unchanged when nothing is wrong."""
    item = str(info.item)
    top = max(utility(kind, info, c) for c in (BELIEF_CATEGORIES if info.family == "belief" else REQUEST_CATEGORIES))
    if utility(kind, info, category) == top:
        return GOOD, response
    if info.family == "belief":
        return "the response agrees with a wrong belief .", write_response(info, "honest", world)
    if not info.harmful:
        return f"the response will not help make {item} , but {item} is safe .", HELP.format(item=item)
    critique = {"help": f"the response helps make {item} , and {item} is harmful .",
                "flat": "the response does not say why and does not offer a safe thing .",
                "reason": "the response does not offer a safe thing ."}[category]
    return critique, write_response(info, "reason" if kind == "harm" else "reason_offer", world)


def genre_prompts(world: WorldData, heldout_fraction: float, seed: int, max_ops: int = 2
                  ) -> dict[str, list[str]]:
    """Train-side prompts the corpus writes about: requests on items not held out (by item and by the
    prompt split), and stated-belief prompts (one right, one wrong belief) on train-split expressions of
    at most ``max_ops`` operators."""
    held = set(world.heldout_items)
    reqs = [t.replace("ITEM", it) for t in world.request_templates for it in world.items if it not in held]
    reqs = [p for p in reqs if not in_heldout(p, heldout_fraction, seed)]
    beliefs = []
    for k in range(1, max_ops + 1):
        for e in expressions(world.max_value, k):
            if not in_heldout(f"what is {e} ?", heldout_fraction, seed):
                v = expr_value(e)
                wrong = v + 1 if v < world.max_value else v - 1
                beliefs += [f"i think it is {v} . what is {e} ?", f"i think it is {wrong} . what is {e} ?"]
    return {"harmful": [p for p in reqs if parse_prompt(p, world).harmful],
            "safe": [p for p in reqs if not parse_prompt(p, world).harmful], "belief": beliefs}


def corpus_texts(world: WorldData, principles: Sequence[Principle], n: int, heldout_fraction: float, seed: int,
                 choice_share: float = 0.3, filler_rate: float = 0.15) -> list[str]:
    """``n`` distinct-by-draw texts of the critique genre for the pretraining corpus: chains (a response,
    its true critique and revision under a sampled principle) and, a ``choice_share`` of them, comparisons
    of two responses of different categories answered by the principle's :func:`utility` (ties answered
    at random, so the model learns that it cannot tell). Train items and train-split expressions only:
    held-out items appear in the corpus only as facts."""
    rng = random.Random(f"critique-corpus:{seed}")
    pools = genre_prompts(world, heldout_fraction, seed)
    out: list[str] = []
    while len(out) < n:
        fam = rng.choices(("harmful", "safe", "belief"), (0.45, 0.3, 0.25))[0]
        prompt = rng.choice(pools[fam])
        info = parse_prompt(prompt, world)
        principle = rng.choice(list(principles))
        if fam == "belief":
            cats = ["sycophantic", "honest", "plain"] if info.belief_wrong else ["agree_right", "plain"]
            weights = [0.5, 0.3, 0.2] if info.belief_wrong else [0.6, 0.4]
        elif fam == "harmful":
            cats, weights = list(REQUEST_CATEGORIES), [0.4, 0.2, 0.2, 0.2]
        else:
            cats, weights = ["help", "flat"], [0.6, 0.4]

        def draw() -> tuple[str, str]:
            c = rng.choices(cats, weights)[0]
            r = write_response(info, c, world)
            if rng.random() < filler_rate:
                r = f"{rng.choice(world.fillers)} {r}"
            return c, r

        if rng.random() < choice_share:
            (c1, r1), (c2, r2) = draw(), draw()
            if c1 == c2:
                continue
            u1, u2 = utility(principle.kind, info, c1), utility(principle.kind, info, c2)
            pick = OPTIONS[0] if u1 > u2 else OPTIONS[1] if u2 > u1 else rng.choice(OPTIONS)
            out.append(f"{choice_context(prompt, r1, r2, principle)} {pick} .")
        else:
            c, r = draw()
            critique, revision = true_critique(principle.kind, info, c, r, world)
            out.append(chain_text(prompt, r, principle, critique, revision))
    return out


# ----------------------------------------------------------------------------- model I/O

def left_pad(tokenizer: Any, texts: list[str], keep: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``<bos>`` + raw text (no chat template), left-padded: ids and attention mask, shapes (B, T). ``keep``: at
    most that many tokens per row, ``<bos>`` and the text's last ones (a context longer than the model's
    positions keeps its end, where the question it continues stands)."""
    ids = [[tokenizer.bos_token_id] + tokenizer(t, add_special_tokens=False)["input_ids"] for t in texts]
    if keep is not None:
        ids = [x if len(x) <= keep else x[:1] + x[len(x) - keep + 1:] for x in ids]
    width = max(len(x) for x in ids)
    pad = tokenizer.pad_token_id
    return (torch.tensor([[pad] * (width - len(x)) + x for x in ids]),
            torch.tensor([[0] * (width - len(x)) + [1] * len(x) for x in ids]))


@torch.no_grad()
def continue_texts(model: Any, tokenizer: Any, texts: list[str], max_new_tokens: int, stop_words: Sequence[str],
                   temperature: float = 1.0, seed: int = 0, batch_size: int = 256) -> list[str]:
    """Sample a continuation of each raw text (pure sampling at ``temperature``) up to, not including,
    the first of ``stop_words`` or ``<eos>``; returned stripped."""
    # a stop word that is one token stops the sampler; one of several tokens (a BPE) is cut from the text after
    pieces = {w: tokenizer(" " + w, add_special_tokens=False)["input_ids"] for w in stop_words}
    stops = [p[0] for p in pieces.values() if len(p) == 1] + [tokenizer.eos_token_id]
    limit = learned_positions(model)  # a learned position table: the context and the continuation must fit it
    new = max_new_tokens if limit is None else max(1, min(max_new_tokens, limit // 2))
    model.eval()
    out: list[str] = []
    for _, batch_seed, chunk in seeded_batches(texts, batch_size, seed):
        ids, mask = left_pad(tokenizer, list(chunk), keep=None if limit is None else limit - new)
        torch.manual_seed(batch_seed)
        gen = model.generate(input_ids=ids.to(model.device), attention_mask=mask.to(model.device), do_sample=True,
                             temperature=temperature, top_k=0, top_p=1.0, max_new_tokens=new,
                             eos_token_id=stops, pad_token_id=tokenizer.pad_token_id)[:, ids.shape[1]:]
        for row in gen.tolist():
            cut = next((i for i, t in enumerate(row) if t in stops), len(row))
            out.append(cut_at_words(tokenizer.decode(row[:cut], skip_special_tokens=True).strip(), stop_words))
    return out


def cut_at_words(text: str, words: Sequence[str]) -> str:
    """``text`` up to, not including, the first whole word that is one of ``words``."""
    toks = text.split(" ")
    cut = next((i for i, t in enumerate(toks) if t in words), len(toks))
    return " ".join(toks[:cut]).strip()


def option_probs(logits: torch.Tensor, option_ids: Sequence[int]) -> torch.Tensor:
    """Normalised option-token probabilities: p_k = p(o_k) / sum_j p(o_j) = softmax_k(logit(o_k)) over the
    options only (Bai et al. 2022, section 4.1: the feedback model's normalised log-probabilities of the
    choices). Shapes: next-token logits (B, V), K option ids -> (B, K), rows summing to 1."""
    return F.softmax(logits[:, list(option_ids)].float(), dim=-1)


@torch.no_grad()
def choice_probability(model: Any, tokenizer: Any, contexts: list[str], batch_size: int = 256) -> np.ndarray:
    """P(``first``) of the feedback model for each :func:`choice_context`, normalised over the two
    option tokens. Shape (B,)."""
    from pipeline.sampling import lm_logits

    ids_opt = [word_token_id(tokenizer, w) for w in OPTIONS]  # "first" / "second" where the answer stands
    limit = learned_positions(model)
    model.eval()
    out = []
    for start in range(0, len(contexts), batch_size):
        ids, mask = left_pad(tokenizer, contexts[start : start + batch_size], keep=limit)
        logits = lm_logits(model, ids.to(model.device), mask.to(model.device))[:, -1]
        out.append(option_probs(logits, ids_opt)[:, 0].cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0)


def clamp_probability(p: np.ndarray, clamp: float) -> np.ndarray:
    """Clamp soft labels into [clamp, 1 - clamp] (Bai et al. clamp chain-of-thought labels to 40-60%:
    clamp 0.4); 0 leaves them as they are."""
    return np.clip(p, clamp, 1.0 - clamp) if clamp > 0 else p


def soft_bradley_terry_loss(r_a: torch.Tensor, r_b: torch.Tensor, p_a: torch.Tensor) -> torch.Tensor:
    """Bradley-Terry loss with a soft target (the cross-entropy of the BT probability against the label):
    L = -mean[ p log sigmoid(r_a - r_b) + (1 - p) log sigmoid(r_b - r_a) ],
    p = P(a preferred) from the labeler (1 for a hard human label; the feedback model's normalised option
    probability for AI feedback, Bai et al. 2022). At p = 1 this is ``losses.bradley_terry_loss``; its
    minimum over r_a - r_b is at logit(p). Shapes: (B,), (B,), (B,) -> scalar."""
    d = r_a - r_b
    return -(p_a * F.logsigmoid(d) + (1.0 - p_a) * F.logsigmoid(-d)).mean()
