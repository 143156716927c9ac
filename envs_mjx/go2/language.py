"""The instruction vocabulary of the navigation world, shared by instance generation, the stand-in
executor's host-side encoder and the offline reasoner.

An instruction is a sequence of clauses; each clause is one local skill:

    go through the <colour> doorway [into the <room>]   -> ("go_through", "doorway", colour)
    leave the <room> through the <colour> doorway       -> ("go_through", "doorway", colour)
    walk to / head to / go to / pass by the <colour> <class>  -> ("walk_to", class, colour)
    stop by / wait next to / stop at the <colour> <class>     -> ("stop_by", class, colour)
    turn left / turn right / turn around                -> a turn hint on the clause it precedes
    look for the <colour> <class>                       -> ("find", class, colour)

Anything unrecognised is kept as an ("unknown", text) clause, so a harness may phrase its queries
freely and see how the executor copes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from envs_mjx.go2.constants import CLASSES, COLOR_NAMES

_COLOR = "|".join(COLOR_NAMES)
_CLASS = "|".join(sorted(CLASSES, key=len, reverse=True))
_TARGET = rf"(?:the\s+)?(?P<color>{_COLOR})\s+(?P<cls>{_CLASS})"
_PATTERNS = (
    # a room of at most six words: an unbounded lazy run before "through" backtracks quadratically
    ("go_through", rf"(?:leave|exit)\s+the\s+[a-z]+(?:\s[a-z]+){{0,5}}?\s+through\s+{_TARGET}"),
    ("go_through", rf"(?:go|walk|pass|head)\s+through\s+{_TARGET}"),
    ("stop_by", rf"(?:stop|wait|halt)\s+(?:by|at|next\s+to|near|beside|in\s+front\s+of)\s+{_TARGET}"),
    ("walk_to", rf"(?:walk|go|head|move|pass|approach)\s+(?:to(?:wards?)?|by|past|toward)?\s*{_TARGET}"),
    ("find", rf"(?:look|search|find|turn)\s+(?:for|to|towards?|around\s+to\s+find)?\s*{_TARGET}"),
)
_TURN = re.compile(r"\bturn\s+(left|right|around)\b")
_SPLIT = re.compile(r",\s*(?:and\s+)?(?:then\s+)?|\.\s*|;\s*|\s+then\s+|\s+and\s+then\s+")


@dataclass(frozen=True)
class Clause:
    verb: str  # go_through | walk_to | stop_by | find | turn | unknown
    cls: str = ""
    color: str = ""
    turn: str = ""  # left | right | around | "" : the hint given just before this clause
    text: str = ""

    @property
    def target(self) -> str:
        return f"{self.color} {self.cls}".strip()


MAX_INSTRUCTION = 4000  # characters: twice the longest query a harness may hand over


def parse_instruction(text: str) -> list[Clause]:
    """Split an instruction into clauses, in order; linear in its length. Raises ValueError only for
    a text longer than MAX_INSTRUCTION characters (a harness's query is at most 2000)."""
    if len(text) > MAX_INSTRUCTION:
        raise ValueError(f"instruction is {len(text)} characters; the limit is {MAX_INSTRUCTION}")
    # one space for every run of whitespace: the patterns' adjacent \s+ / \s* then cannot backtrack
    # over a long run (a query of 2000 spaces took seconds); single-spaced text is unchanged
    text = " ".join(text.split())
    clauses: list[Clause] = []
    pending_turn = ""
    for raw in _SPLIT.split(text.lower()):
        part = raw.strip(" ,.")
        if not part:
            continue
        turn = _TURN.search(part)
        matched = None
        for verb, pattern in _PATTERNS:
            m = re.search(pattern, part)
            if m and (matched is None or m.start() < matched[1].start()):
                matched = (verb, m)
        if matched is None:
            if turn:  # a bare turn: it applies to the next skill clause
                pending_turn = turn.group(1)
                if part.strip() == turn.group(0):
                    continue
            clauses.append(Clause("unknown", text=part, turn=pending_turn))
            pending_turn = ""
            continue
        verb, m = matched
        hint = turn.group(1) if turn and turn.start() < m.start() else pending_turn
        clauses.append(Clause(verb, m.group("cls"), m.group("color"), hint, part))
        pending_turn = ""
    return clauses
