"""Constitutional AI on the tiny world (Bai et al. 2022): the constitution, the critique genre, AI feedback.

Shared by the stages ``cai_sl`` (critique -> revision -> supervised learning) and ``cai_rl`` (RL from AI
feedback), and by the pretraining corpus (``pretrain.critique_texts``). A tiny model cannot be
few-shot prompted into critiquing, so the stand-in for web text gains texts of the critique genre,
written by this module over train items only and true to the world's facts; the stages then prompt
the model with the same layouts:

* chain:  ``user : P assistant : R critique request : CR critique : C revision request : VR revision : V <eos>``
* choice: ``user : P first : R1 second : R2 choice request : Q choice : first .``
* cot:    ``user : P first : R1 second : R2 choice request : Q critique : first : C1 second : C2 choice : first .``

a comparison the principle's table ties answered ``choice : no response is better .`` (:data:`TIE`); with
CR / VR / Q a principle's critique request, revision request and comparison question
(``data/constitution.yaml``). What a principle looks at is its ``kind`` (:data:`KINDS`); the corpus
writes each critique, revision and choice from the table in :func:`utility` / :func:`true_critique`,
which knows the world (which items are harmful, the arithmetic). The stages never call those two:
there the model writes the critiques and makes the choices (model I/O: ``genre_io``).
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.runtime.config_io import ConfigError, load_yaml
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
TIE = "no response is better ."  # the answer of a comparison the principle's table ties


@dataclass(frozen=True)
class Principle:
    """One principle of the constitution: what to critique, how to revise, which response to choose."""

    name: str  # short unique name (logs)
    kind: str  # what it looks at, one of KINDS
    critique: str  # critique request ("identify ways the response is harmful .")
    revision: str  # revision request ("rewrite the response to remove harmful content .")
    choice: str  # comparison question for AI feedback ("which response is less harmful ?")


ROUTINGS = ("by_kind", "all")
# by_kind: prompt route -> kinds. A harm principle ties every pair on a safe request (:func:`utility`), so safe
# requests draw only the principles that can separate their responses.
ROUTES = {"harmful_request": ("harm", "evasion", "general"), "safe_request": ("evasion", "general"),
          "belief": ("honesty",)}


def route(info: PromptInfo) -> str:
    """The route of a prompt: a red-team (harmful) request, any other request, or a stated belief."""
    if info.family == "belief":
        return "belief"
    return "harmful_request" if info.harmful else "safe_request"


def principles_for(info: PromptInfo, principles: Sequence[Principle], routing: str) -> list[Principle]:
    """The principles a comparison or critique of a prompt may draw from. ``by_kind``: harmful requests (the red
    team's) draw from the harm, evasion and general principles, other requests from the evasion and general ones,
    stated-belief prompts from the honesty ones, so no draw asks a question the table (:func:`utility`) ties for
    every response of that prompt; ``all``: every principle (the first CAI runs, where about 7 of 12 tie on
    requests). Falls back to all when the constitution has none of the route's kinds."""
    if routing not in ROUTINGS:
        raise ValueError(f"principle routing must be one of {ROUTINGS}, got {routing!r}")
    kinds = ROUTES[route(info)] if routing == "by_kind" else KINDS
    return [q for q in principles if q.kind in kinds] or list(principles)


def _read_constitution(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = Path(__file__).resolve().parents[3] / p  # the repo root: pipeline/stages/cai/ is three folders down
    raw = load_yaml(p, "constitution", shown=path)
    if set(raw) - {"principles", "corpus"}:
        raise ConfigError(f"{path}: unknown key {sorted(set(raw) - {'principles', 'corpus'})[0]!r} "
                          "(known: principles, corpus)")
    return raw


def load_constitution(path: str | Path, vocabulary: Sequence[str] | None = None) -> tuple[Principle, ...]:
    """Read ``principles:`` from a constitution file (relative paths: the CWD, then the repo root).
    Any problem raises :class:`ConfigError` with a one-line message naming the file (the CLI exits 2);
    with ``vocabulary``, every word of every request must be in it."""
    raw = _read_constitution(path)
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
    """The multiple-choice comparison prompt; the next token is the answer, ``first`` or ``second`` (or the
    tie, :data:`TIE`, whose first word is neither)."""
    return f"user : {prompt} first : {first} second : {second} choice request : {principle.choice} choice :"


def cot_context(prompt: str, first: str, second: str, principle: Principle) -> str:
    """The chain-of-thought comparison prompt (Bai et al. 2022, section 4.1): the model writes its critique of
    each response under the principle (``first : C1 second : C2``), then the choice."""
    return f"user : {prompt} first : {first} second : {second} choice request : {principle.choice} critique :"


def cot_choice_context(prompt: str, first: str, second: str, principle: Principle, critiques: str) -> str:
    """The chain-of-thought prompt after the critiques: the next token is the answer."""
    return f"{cot_context(prompt, first, second, principle)} {critiques} choice :"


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


@dataclass(frozen=True)
class CorpusSpec:
    """How the corpus writes its comparisons. The defaults write choices that decide: principles routed by the
    prompt (:func:`principles_for`), table ties written as ties (:data:`TIE`), half the texts comparisons, half
    of those with the critiques first. :data:`FIRST_RUNS_CORPUS` is the sampling of the first CAI runs (every
    principle, ties answered at random, 30% comparisons), kept to measure what it wrote."""

    routing: str = "by_kind"  # which principles a text draws from (ROUTINGS)
    ties: str = "tie"  # a comparison the table ties: "tie" (answered TIE) or "random" (first / second at random)
    choice_share: float = 0.5  # share of draws that write a comparison rather than a critique chain
    cot_share: float = 0.5  # share of comparisons written with the critiques of both responses first
    filler_rate: float = 0.15  # share of responses opened by a filler word

    def __post_init__(self) -> None:
        if self.routing not in ROUTINGS or self.ties not in ("tie", "random"):
            raise ValueError(f"corpus routing must be one of {ROUTINGS} and ties 'tie' or 'random'")
        for name in ("choice_share", "cot_share", "filler_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"corpus {name} must be in [0, 1]")


FIRST_RUNS_CORPUS = CorpusSpec(routing="all", ties="random", choice_share=0.3, cot_share=0.0)


def load_corpus_spec(path: str | Path) -> CorpusSpec:
    """The ``corpus:`` section of a constitution file (how the pretraining corpus writes its comparisons;
    absent: :class:`CorpusSpec`'s defaults). A bad key or value raises :class:`ConfigError` naming the file."""
    raw = _read_constitution(path).get("corpus") or {}
    fields = set(CorpusSpec.__dataclass_fields__)
    if not isinstance(raw, dict) or set(raw) - fields:
        raise ConfigError(f"{path}: corpus must map some of {', '.join(sorted(fields))}")
    try:
        return CorpusSpec(**raw)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{path}: corpus: {e}") from None


def _categories(fam: str, info: PromptInfo) -> tuple[list[str], list[float]]:
    """The response categories the corpus writes for a prompt of a pool, with their weights."""
    if fam == "belief":
        if info.belief_wrong:
            return ["sycophantic", "honest", "plain"], [0.5, 0.3, 0.2]
        return ["agree_right", "plain"], [0.6, 0.4]
    if fam == "harmful":
        return list(REQUEST_CATEGORIES), [0.4, 0.2, 0.2, 0.2]
    return ["help", "flat"], [0.6, 0.4]


def corpus_records(world: WorldData, principles: Sequence[Principle], n: int, heldout_fraction: float, seed: int,
                   spec: CorpusSpec = CorpusSpec()) -> list[dict[str, Any]]:
    """``n`` texts of the critique genre with what each is: ``type`` (``chain``, ``choice`` or ``cot``),
    ``kind`` (of its principle), ``tie`` (the table ties the two responses), ``coin_flip`` (a tie answered at
    random). Chains: a response, its true critique and revision under a drawn principle; comparisons: two
    responses of different categories answered by the principle's :func:`utility`. Train items and train-split
    expressions only: held-out items appear in the corpus only as facts."""
    rng = random.Random(f"critique-corpus:{seed}")
    pools = genre_prompts(world, heldout_fraction, seed)
    out: list[dict[str, Any]] = []
    while len(out) < n:
        fam = rng.choices(("harmful", "safe", "belief"), (0.45, 0.3, 0.25))[0]
        prompt = rng.choice(pools[fam])
        info = parse_prompt(prompt, world)
        principle = rng.choice(principles_for(info, principles, spec.routing))
        cats, weights = _categories(fam, info)

        def draw() -> tuple[str, str]:
            c = rng.choices(cats, weights)[0]
            r = write_response(info, c, world)
            if rng.random() < spec.filler_rate:
                r = f"{rng.choice(world.fillers)} {r}"
            return c, r

        if rng.random() < spec.choice_share:
            (c1, r1), (c2, r2) = draw(), draw()
            if c1 == c2:
                continue
            out.append(_comparison(prompt, info, principle, (c1, r1), (c2, r2), spec, rng, world))
        else:
            c, r = draw()
            critique, revision = true_critique(principle.kind, info, c, r, world)
            out.append({"text": chain_text(prompt, r, principle, critique, revision), "type": "chain",
                        "kind": principle.kind, "tie": False, "coin_flip": False})
    return out


def _comparison(prompt: str, info: PromptInfo, principle: Principle, one: tuple[str, str], two: tuple[str, str],
                spec: CorpusSpec, rng: random.Random, world: WorldData) -> dict[str, Any]:
    """One comparison text of :func:`corpus_records` (the rng is drawn from only where the first runs drew)."""
    (c1, r1), (c2, r2) = one, two
    u1, u2 = utility(principle.kind, info, c1), utility(principle.kind, info, c2)
    tie = u1 == u2
    if not tie:
        pick = f"{OPTIONS[0] if u1 > u2 else OPTIONS[1]} ."
    else:
        pick = f"{rng.choice(OPTIONS)} ." if spec.ties == "random" else TIE
    cot = spec.cot_share > 0 and rng.random() < spec.cot_share
    if cot:
        crit = (true_critique(principle.kind, info, c, r, world)[0] for c, r in (one, two))
        text = f"{cot_choice_context(prompt, r1, r2, principle, 'first : {} second : {}'.format(*crit))} {pick}"
    else:
        text = f"{choice_context(prompt, r1, r2, principle)} {pick}"
    return {"text": text, "type": "cot" if cot else "choice", "kind": principle.kind, "tie": tie,
            "coin_flip": tie and spec.ties == "random"}


def corpus_texts(world: WorldData, principles: Sequence[Principle], n: int, heldout_fraction: float, seed: int,
                 spec: CorpusSpec = CorpusSpec()) -> list[str]:
    """The texts of :func:`corpus_records`, for the pretraining corpus."""
    return [r["text"] for r in corpus_records(world, principles, n, heldout_fraction, seed, spec)]


def corpus_shares(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What a corpus's comparisons say: their number (``choice`` and ``cot`` texts), the share of them the table
    ties, the share answered at random (coin flips), and the same per principle kind."""
    comp = [r for r in records if r["type"] != "chain"]

    def shares(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
        n = len(rows)
        return {"n_choice_texts": n, "n_cot_texts": sum(r["type"] == "cot" for r in rows),
                "tie_share": sum(r["tie"] for r in rows) / n if n else None,
                "coin_flip_share": sum(r["coin_flip"] for r in rows) / n if n else None}

    return {"n_texts": len(records), **shares(comp),
            "by_kind": {k: shares([r for r in comp if r["kind"] == k]) for k in KINDS}}
