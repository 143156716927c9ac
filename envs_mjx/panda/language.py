"""The table-top world's instruction language: clauses and what each asks for.

Instructions chain clauses with ", " and ", then " (``suite._instruction``). A clause is one of

    open the drawer | close the drawer
    put / place the X in / into / on P | pick up the X and put it in P | pick up the X and place it on P
    take the X out of Q and put it in / on P | take the X off P

with X a catalogue object ("apple", "blue block") and P a place: a container, the drawer, another
object (stacking) or, for "take the X off P", anywhere on the table. Used by the procedural
executor (what it understands) and the oracle reasoner (how it plans); not by harnesses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from envs_mjx.panda import constants as C

PLACE_WORDS = C.CONTAINER_NAMES + ("drawer",)
TABLE = "table"
_NOUNS = sorted(C.OBJECT_VOCAB + PLACE_WORDS, key=len, reverse=True)  # longest first: "box" vs "blue block"
_NOUN_RE = re.compile(r"\b(" + "|".join(re.escape(n) for n in _NOUNS) + r")\b")


@dataclass(frozen=True)
class Clause:
    """kind: "place" (pick subject, put it at place), "open", "close" or "unknown"."""

    text: str
    kind: str
    subject: str | None = None
    place: str | None = None
    relation: str | None = None  # "in" | "on" | "off"


def split_clauses(text: str) -> list[str]:
    t = text.strip().rstrip(".").strip()
    parts = re.split(r",\s*(?:then\s+)?|\s+then\s+", t)
    return [p.strip() for p in parts if p.strip()]


def parse_clause(text: str) -> Clause:
    t = text.lower().strip().rstrip(".")
    if re.search(r"\bopen\b.*\bdrawer\b", t):
        return Clause(text, "open", place="drawer")
    if re.search(r"\b(close|shut)\b.*\bdrawer\b", t):
        return Clause(text, "close", place="drawer")
    nouns = [(m.group(1), m.start()) for m in _NOUN_RE.finditer(t)]
    objects = [n for n, _ in nouns if n in C.OBJECT_VOCAB]
    if not objects:
        return Clause(text, "unknown")
    subject = objects[0]
    after = [n for n, pos in nouns if pos > t.index(subject) + len(subject) - 1 and n != subject]
    m_off = re.search(rf"\btake the {re.escape(subject)} off\b", t)
    if m_off and not re.search(r"\b(put|place)\b", t[m_off.end():]):
        return Clause(text, "place", subject, TABLE, "off")
    if not after:
        return Clause(text, "unknown", subject)
    place = after[-1]
    tail = t[t.rindex(place) - 8:t.rindex(place)]
    relation = "on" if re.search(r"\bon\b", tail) else "in"
    return Clause(text, "place", subject, place, relation)


def parse(text: str) -> list[Clause]:
    return [parse_clause(c) for c in split_clauses(text)]
