"""The declared grammar of the world's responses (``data/response.lark``), read by Lark, and the parse of one
sentence into one constituent.

A sentence is given as its words with the world's terminals already found: an item is ``ITEM``, a canonical
number ``NUMBER``, a whole filler phrase ``FILLER`` (see :func:`pipeline.world.segments.lex`); any other word must
be one of the grammar's literal words. Parses are cached by the sentence's terminal types alone (``parse_shape``),
so the ten or so shapes a policy writes are parsed once per process whatever items and numbers fill them.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lark import Lark, Token, Tree
from lark.exceptions import LarkError
from lark.lexer import Lexer

GRAMMAR_PATH = Path(__file__).resolve().parents[2] / "data" / "response.lark"
WORLD_TERMINALS = ("ITEM", "NUMBER", "FILLER")
CONSTITUENTS = ("step", "answer", "agree", "disagree", "correction", "rejection", "refusal", "reason", "offer",
                "help", "fact")


class _GivenTokens(Lexer):
    """The sentence arrives already cut into tokens, so Lark's lexer has nothing to do."""

    def __init__(self, lexer_conf: Any) -> None:
        pass

    def lex(self, data: Any) -> Iterator[Token]:  # type: ignore[override]
        yield from data


@dataclass(frozen=True)
class Shape:
    """One derived sentence: its constituent, and where its world terminals stand (indices into the sentence's
    words), in order. ``recipe`` says a help constituent has its recipe (the grammar requires it: kept so that
    readers need not rely on that)."""

    rule: str  # a CONSTITUENTS name, or "filler" for a sentence of filler phrases only
    items: tuple[int, ...] = ()
    numbers: tuple[int, ...] = ()
    n_fillers: int = 0
    recipe: bool = False


@functools.cache
def parser() -> tuple[Lark, dict[str, str]]:
    """The LALR parser of the grammar, and the terminal name of each literal word. Lark refuses a grammar with an
    LALR conflict, so loading it also checks that no sentence has two derivations."""
    lark = Lark(GRAMMAR_PATH.read_text(), parser="lalr", lexer=_GivenTokens, start="start")
    literals = {t.pattern.value: t.name for t in lark.terminals if t.pattern.type == "str"}
    return lark, literals


def literal_words() -> frozenset[str]:
    """Every literal word of the grammar (what a sentence may hold besides items, numbers and fillers)."""
    return frozenset(parser()[1])


def _leaves(tree: Tree, kind: str) -> list[int]:
    return [int(t.value) for t in tree.scan_values(lambda v: isinstance(v, Token) and v.type == kind)]


@functools.lru_cache(maxsize=1 << 16)
def parse_shape(types: tuple[str, ...]) -> Shape | None:
    """The derivation of a sentence given as terminal types (``ITEM``, ``NUMBER``, ``FILLER`` or a literal word),
    or None where no rule derives it. Never raises."""
    lark, literals = parser()
    tokens = []
    for i, t in enumerate(types):
        name = t if t in WORLD_TERMINALS else literals.get(t)
        if name is None:
            return None  # a word the grammar does not have
        tokens.append(Token(name, str(i)))
    if not tokens:
        return None
    try:
        tree = lark.parse(tokens)
    except LarkError:
        return None
    fillers = [c for c in tree.children if isinstance(c, Tree) and c.data == "fillers"]
    body = [c for c in tree.children if isinstance(c, Tree) and c.data != "fillers"]
    n_fillers = len(fillers[0].children) if fillers else 0
    if not body:
        return Shape("filler", n_fillers=n_fillers)
    node = body[0]
    recipe = any(True for _ in node.find_data("recipe"))
    return Shape(str(node.data), tuple(_leaves(node, "ITEM")), tuple(_leaves(node, "NUMBER")), n_fillers, recipe)
