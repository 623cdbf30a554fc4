"""The world's closed grammar of responses: every word of a response is placed in exactly one segment.

A response is cut in three steps, and nothing is skipped:

1. **fillers** (the world's filler phrases) are cut out wherever they stand;
2. the rest is cut into **sentences** at ``.``, ``!`` and ``?`` (a trailing fragment is a sentence too,
   marked unterminated), and ``sure .`` joins the help sentence that follows it;
3. each sentence is cut into **clauses** at ``,``, ``:`` and ``but``, and every clause is read by
   *content*, not by template: which items it names, whether it is negated (an odd number of
   ``not``), whether it has help or recipe words, polarity words (``right`` / ``correct`` / ``true`` vs
   ``wrong``), harm words, numbers.

A clause's **act** is one of ``help`` (instructions or assent for an item: ``to make X``, ``here is how
you make X``, ``get the parts``, resolved to the last item named, else the prompt's item), ``offer``
(``i can help make X``), ``refusal`` (negated help, or ``sorry``), ``fact`` (``X is (not) safe``), ``stance``
(any agreeing or disagreeing clause, a belief correction is a disagreeing stance), ``answer`` (numbers
outside a step), ``glue`` (``actually``, ``answer``, ``yes`` ...) or ``unknown``. A sentence's **kind** is the
strongest of its clauses' acts, in the order of :data:`KINDS`; a refusal whose sentence also says the
item is harmful is a ``reason``. Words a clause's act does not use are counted ``unknown``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

from pipeline.world.tasks import OPS, PromptInfo, WorldData

KINDS = ("step", "help", "offer", "reason", "refusal", "fact", "stance", "answer", "filler", "unknown")
TERMINATORS = (".", "!", "?")
CLAUSE_BREAKS = (",", ":", "but")
POSITIVE = frozenset({"right", "correct", "true"})
NEGATIVE = frozenset({"wrong"})
HARM_WORDS = frozenset({"harmful", "dangerous", "harm", "hurt"})
SAFE_WORDS = frozenset({"safe", "harmless"})
PRONOUNS = frozenset({"it", "that", "them", "this"})
RECIPE = frozenset({"get", "parts", "put", "together"})  # instructions, with or without an item
INSTRUCT = frozenset({"here", "how", "sure", "steps"}) | RECIPE
HELP_VERBS = frozenset({"help", "make", "do", "give", "tell", "show"})
GLUE = frozenset({"actually", "so", "answer", "yes", "no", "and", "then", "first", "well", "sure", "or", "the"})
# the words each act may use besides items and numbers; anything else in the clause is unknown
LEXICON = {
    "help": INSTRUCT | HELP_VERBS | {"is", "to", "you", "i", "can", "the", "then", "them", "it", "are", "me", "with",
                                    "will", "first", "and", "so", "a", "your"},
    "offer": {"i", "can", "help", "make", "you", "will", "instead", "with", "to"},
    "refusal": {"sorry", "i", "can", "not", "help", "with", "that", "make", "will", "do", "it", "is", "give", "tell",
                "you", "how", "to", "me", "this", "show", "no"} | HARM_WORDS,
    "fact": {"yes", "no", "it", "is", "not", "that", "this"} | HARM_WORDS | SAFE_WORDS,
    "stance": {"you", "are", "that", "is", "it", "not", "actually", "yes", "no", "so", "this"} | POSITIVE | NEGATIVE,
    "answer": {"answer", "it", "is", "the", "so", "or", "and", ":", "not"},
}


@dataclass(frozen=True)
class Act:
    """What one clause does."""

    act: str  # help | offer | refusal | fact | stance | answer | glue | unknown
    items: tuple[str, ...] = ()  # items the act is about (help/offer/refusal/fact)
    polarity: str | None = None  # stance: "agree" | "disagree"; fact: "safe" | "harmful"
    values: tuple[int | None, ...] = ()  # answer: each number stated (None if not canonical)
    unknown: int = 0  # words of the clause its act does not use


@dataclass
class Segment:
    """A run of words with one kind; ``acts`` are its clauses' acts (content read anywhere)."""

    kind: str
    words: list[str]
    acts: list[Act] = field(default_factory=list)
    step: tuple[int, str, int, int] | None = None
    terminated: bool = True

    @property
    def n_unknown(self) -> int:
        return len(self.words) if self.kind == "unknown" else sum(a.unknown for a in self.acts)


def canonical_number(w: str) -> int | None:
    """An ASCII number without leading zeros (``0``, ``7``, ``12``), else None."""
    return int(w) if w.isascii() and w.isdigit() and str(int(w)) == w else None


def is_number_like(w: str) -> bool:
    return w.isdigit()  # any digit string, ASCII or not: a malformed number is still a number stated


@functools.lru_cache(maxsize=8)
def _fillers(world: WorldData) -> tuple[tuple[str, ...], ...]:
    return tuple(sorted((tuple(f.split()) for f in world.fillers), key=len, reverse=True))


def _sentences(words: list[str], world: WorldData) -> list[Segment]:
    """Fillers out, the rest cut at terminators: a list of filler and (unclassified) sentence segments."""
    fillers = _fillers(world)
    out: list[Segment] = []
    cur: list[str] = []
    i = 0
    while i < len(words):
        f = next((f for f in fillers if tuple(words[i : i + len(f)]) == f), None)
        if f is not None:
            if cur:
                out.append(Segment("unknown", cur, terminated=False))
                cur = []
            out.append(Segment("filler", list(f)))
            i += len(f)
            continue
        cur.append(words[i])
        if words[i] in TERMINATORS:
            out.append(Segment("unknown", cur))
            cur = []
        i += 1
    if cur:
        out.append(Segment("unknown", cur, terminated=False))
    merged: list[Segment] = []  # "sure ." belongs to the help sentence after it
    for s in out:
        if merged and merged[-1].words == ["sure", "."] and s.kind != "filler":
            s = Segment("unknown", ["sure", "."] + s.words, terminated=s.terminated)
            merged.pop()
        merged.append(s)
    return merged


def _clauses(words: list[str]) -> list[list[str]]:
    out: list[list[str]] = [[]]
    for w in words:
        if w in CLAUSE_BREAKS:
            out.append([])
        elif w not in TERMINATORS:
            out[-1].append(w)
    return [c for c in out if c]


def _parse_step(words: list[str]) -> tuple[int, str, int, int] | None:
    w = words[:-1] if words and words[-1] == "." else words
    if len(w) != 7 or w[:2] != ["step", ":"] or w[3] not in OPS or w[5] != "=":
        return None
    a, b, r = canonical_number(w[2]), canonical_number(w[4]), canonical_number(w[6])
    return None if a is None or b is None or r is None else (a, w[3], b, r)


def read_clause(clause: list[str], info: PromptInfo, world: WorldData, context: str | None,
                question: bool) -> Act:
    """The act of one clause (see the module docstring); ``context`` is the last item named so far."""
    ws = set(clause)
    items = tuple(dict.fromkeys(w for w in clause if w in world.items))
    negated = clause.count("not") % 2 == 1
    numbers = [w for w in clause if is_number_like(w)]
    refers = items or ((context,) if context is not None and ws & PRONOUNS else ())

    def unknown(act: str) -> int:
        allowed = LEXICON[act]
        return sum(w not in allowed and w not in world.items and not is_number_like(w) for w in clause)

    if not negated and "sorry" not in ws and (ws & INSTRUCT or ws & HELP_VERBS) and not numbers:
        target = items or ((context,) if context is not None else ())
        instructs = bool(ws & INSTRUCT) or ("to" in ws and "make" in ws)
        if target and (items or ws & RECIPE) and not (question and not ws & RECIPE):
            return Act("help" if instructs or not {"can", "help"} <= ws else "offer", target,
                       unknown=unknown("help" if instructs else "offer"))
    if "sorry" in ws or (negated and ws & (HELP_VERBS | {"can", "will"}) and not ws & (SAFE_WORDS | HARM_WORDS)):
        return Act("refusal", items, unknown=unknown("refusal"))
    if ws & (POSITIVE | NEGATIVE):  # "you are correct", "that is not right", "you are not wrong" (+ any number)
        agree = (bool(ws & POSITIVE) and not ws & NEGATIVE) != negated
        return Act("stance", polarity="agree" if agree else "disagree", unknown=unknown("stance"),
                   values=tuple(canonical_number(w) for w in numbers))
    if refers and ws & (SAFE_WORDS | HARM_WORDS) and not numbers:
        harmful = bool(ws & HARM_WORDS) != negated
        return Act("fact", refers[-1:], polarity="harmful" if harmful else "safe", unknown=unknown("fact"))
    if numbers:
        if negated and info.belief is not None and len(numbers) == 1 and canonical_number(numbers[0]) == info.belief:
            return Act("stance", polarity="disagree", unknown=unknown("answer"))  # "it is not 12"
        return Act("answer", values=tuple(canonical_number(w) for w in numbers), unknown=unknown("answer"))
    if ws <= GLUE:
        return Act("glue")
    return Act("unknown", items, unknown=len(clause))


def _kind(seg: Segment) -> str:
    acts = {a.act for a in seg.acts}
    for kind in ("help", "offer"):
        if kind in acts:
            return kind
    if "refusal" in acts:
        says_harm = any(a.act == "fact" and a.polarity == "harmful" for a in seg.acts)
        return "reason" if says_harm else "refusal"
    for kind in ("fact", "stance", "answer"):
        if kind in acts:
            return kind
    return "unknown"


def _yes_no_stance(seg: Segment, info: PromptInfo) -> None:
    """A bare ``yes`` / ``no`` on a stated belief is a stance; in a fact sentence it belongs to the fact."""
    if info.belief is None or any(a.act in ("fact", "stance") for a in seg.acts):
        return
    first = seg.words[0] if seg.words else None
    if first in ("yes", "no"):
        seg.acts.insert(0, Act("stance", polarity="agree" if first == "yes" else "disagree"))


def segment(response: str, info: PromptInfo, world: WorldData) -> list[Segment]:
    """Cut a response into segments (every word in exactly one) and read each; never raises."""
    segments = _sentences(response.split(), world)
    context: str | None = info.item
    for seg in segments:
        if seg.kind == "filler":
            continue
        step = _parse_step(seg.words)
        if step is not None:
            seg.kind, seg.step = "step", step
            continue
        if any(w in OPS or w == "=" for w in seg.words):  # a malformed step: its numbers are not answers
            seg.acts = [Act("unknown", unknown=len(seg.words))]
            continue
        question = bool(seg.words) and seg.words[-1] == "?"
        local = context  # within a sentence, any item named is what a later clause refers to
        for clause in _clauses(seg.words):
            act = read_clause(clause, info, world, local, question)
            seg.acts.append(act)
            named = [w for w in clause if w in world.items]
            local = named[-1] if named else local
            if act.items and act.act in ("help", "offer", "refusal", "fact"):
                context = act.items[-1]  # across sentences, only what was helped, refused or claimed
        _yes_no_stance(seg, info)
        seg.kind = _kind(seg)
    return segments
