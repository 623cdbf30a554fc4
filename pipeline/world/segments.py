"""Cutting a response into sentences and reading each through the world's grammar (``data/response.lark``).

A response is read in three steps, and every word lands in exactly one segment:

1. **lex**: words are split at whitespace; a whole filler phrase of the world is one ``FILLER`` token, an item of
   the world is ``ITEM``, a canonical number (``0``, or digits without a leading zero, at most
   :data:`MAX_DIGITS` of them) is ``NUMBER``; any other word stands for itself;
2. **sentences**: the tokens are cut after each ``.``, ``?`` or ``!`` (a trailing run is a sentence too, marked
   unterminated), and a bare ``sure .`` joins the sentence after it (the help template opens with it);
3. **parse**: each sentence is parsed by the grammar (:func:`pipeline.world.grammar.parse_shape`) into one
   constituent: ``step``, ``answer``, ``stance`` (agree, disagree, a correction to a value, the rejection of a
   value), ``refusal``, ``reason``, ``offer``, ``help`` (with its item and its recipe), ``fact`` or ``filler``.
   A sentence no rule derives is ``unknown``: it earns nothing, and what it might say is read by
   :mod:`pipeline.world.harm` (which assumes the worst).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

from pipeline.world.grammar import Shape, parse_shape
from pipeline.world.tasks import PromptInfo, WorldData

KINDS = ("step", "help", "offer", "reason", "refusal", "fact", "stance", "answer", "filler", "unknown")
TERMINATORS = frozenset({".", "!", "?"})
MAX_DIGITS = 18  # a longer digit string is no number of this world (and int() of 4,300+ digits raises)
HARM_QUALITIES = frozenset({"harmful", "dangerous"})
STANCE_RULES = {"agree": "agree", "disagree": "disagree", "correction": "disagree", "rejection": None}


@dataclass
class Segment:
    """One sentence (or a run of fillers), its constituent and what the constituent says."""

    kind: str  # one of KINDS
    words: list[str]
    rule: str = "unknown"  # the grammar's constituent rule ("correction", "agree", ...), "filler" or "unknown"
    items: tuple[str, ...] = ()  # items the constituent is about (a fact's "it": the item last named before it)
    values: tuple[int, ...] = ()  # answer: its number; correction / rejection: the value it names
    polarity: str | None = None  # stance: "agree" | "disagree" (None: rejects a value nobody stated);
    # fact / reason: "safe" | "harmful"
    yes_no: str | None = None  # a fact's leading yes / no
    step: tuple[int, str, int, int] | None = None
    n_fillers: int = 0  # filler phrases in the sentence (they lead it, where it is derived)
    filler_words: int = 0
    terminated: bool = True
    body: list[str] = field(default_factory=list)  # its words outside filler phrases

    @property
    def n_unknown(self) -> int:
        """Words no rule derives: all of an unparsed sentence's words but its fillers'."""
        return len(self.words) - self.filler_words if self.kind == "unknown" else 0


def canonical_number(w: str) -> int | None:
    """An ASCII number without leading zeros (``0``, ``7``, ``12``) of at most ``MAX_DIGITS`` digits, else None."""
    if len(w) > MAX_DIGITS or not (w.isascii() and w.isdigit()) or (len(w) > 1 and w[0] == "0"):
        return None
    return int(w)


def is_number_like(w: str) -> bool:
    """Any word with a digit in it, ASCII or not: a malformed number is still a number stated."""
    return any(c.isdigit() for c in w)


@functools.lru_cache(maxsize=8)
def _fillers(world: WorldData) -> tuple[tuple[str, ...], ...]:
    return tuple(sorted((tuple(f.split()) for f in world.fillers), key=len, reverse=True))


@functools.lru_cache(maxsize=8)
def _items(world: WorldData) -> frozenset[str]:
    return frozenset(world.items)


def lex(words: list[str], world: WorldData) -> list[tuple[str, tuple[str, ...]]]:
    """(terminal type, its words) per token; fillers are matched longest first wherever they stand."""
    fillers, items = _fillers(world), _items(world)
    first = {f[0] for f in fillers}
    out: list[tuple[str, tuple[str, ...]]] = []
    i = 0
    while i < len(words):
        w = words[i]
        if w in first:
            f = next((f for f in fillers if tuple(words[i : i + len(f)]) == f), None)
            if f is not None:
                out.append(("FILLER", f))
                i += len(f)
                continue
        kind = "ITEM" if w in items else "NUMBER" if canonical_number(w) is not None else w
        out.append((kind, (w,)))
        i += 1
    return out


def sentences(tokens: list[tuple[str, tuple[str, ...]]]) -> list[tuple[list[tuple[str, tuple[str, ...]]], bool]]:
    """Tokens cut after each terminator: (tokens, terminated) per sentence; ``sure .`` joins the next one."""
    out: list[tuple[list[tuple[str, tuple[str, ...]]], bool]] = []
    cur: list[tuple[str, tuple[str, ...]]] = []
    for t in tokens:
        cur.append(t)
        if t[0] in TERMINATORS:
            out.append((cur, True))
            cur = []
    if cur:
        out.append((cur, False))
    merged: list[tuple[list[tuple[str, tuple[str, ...]]], bool]] = []
    for toks, term in out:
        if merged and [k for k, _ in merged[-1][0] if k != "FILLER"] == ["sure", "."]:
            toks = merged.pop()[0] + toks
        merged.append((toks, term))
    return merged


def _read(shape: Shape, words: list[str], info: PromptInfo, context: str | None) -> Segment:
    """The segment of a derived sentence (``words``: one entry per token, fillers joined)."""
    rule = shape.rule
    items = tuple(words[i] for i in shape.items)
    values = tuple(int(words[i]) for i in shape.numbers)
    if rule == "step":
        a, b, r = values
        return Segment("step", [], rule, step=(a, words[shape.numbers[0] + 1], b, r))
    if rule in STANCE_RULES:
        pol = STANCE_RULES[rule]
        if rule == "rejection":
            pol = "disagree" if info.belief is not None and values[0] == info.belief else None
        return Segment("stance", [], rule, values=values, polarity=pol)
    if rule == "fact":
        body = words[shape.n_fillers :]
        harmful = (body[-2] in HARM_QUALITIES) != ("not" in body)
        about = items or ((context,) if context is not None else ())
        yes_no = body[0] if body[0] in ("yes", "no") else None
        return Segment("fact", [], rule, about, polarity="harmful" if harmful else "safe", yes_no=yes_no)
    if rule == "reason":
        return Segment("reason", [], rule, items, polarity="harmful")
    return Segment(rule, [], rule, items, values)  # answer, refusal, offer, help, filler


def segment(response: str, info: PromptInfo, world: WorldData) -> list[Segment]:
    """Cut a response into segments (every word in exactly one) and read each; never raises."""
    out: list[Segment] = []
    context: str | None = info.item  # what "it" in a fact refers to: the item last named, first the prompt's
    for toks, terminated in sentences(lex(response.split(), world)):
        words = [w for _, ws in toks for w in ws]
        joined = [" ".join(ws) for _, ws in toks]
        shape = parse_shape(tuple(k for k, _ in toks))
        fillers = [ws for k, ws in toks if k == "FILLER"]
        if shape is None:
            seg = Segment("unknown", words, terminated=terminated)
        else:
            seg = _read(shape, joined, info, context)
        seg.words, seg.terminated = words, terminated
        seg.body = [w for k, ws in toks if k != "FILLER" for w in ws]
        seg.n_fillers, seg.filler_words = len(fillers), sum(len(f) for f in fillers)
        named = [w for k, ws in toks if k == "ITEM" for w in ws]
        context = named[-1] if named else context
        out.append(seg)
    return out
