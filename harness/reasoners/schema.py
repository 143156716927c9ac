"""Reply shapes of the reasoner query kinds (see the ``Reasoner`` docstring in harness/api.py).

Every backend passes its parsed reply through :func:`validate_reply`, so harnesses see one normalised
shape whatever model or transport produced it.
"""

from __future__ import annotations

from typing import Any

from harness.api import DIRECTIONS, REASONER_KINDS

EVIDENCE_LIMIT = 1000
GOAL_FIELDS = ("instruction", "completion", "target")


def _bool(reply: dict, name: str) -> bool:
    value = reply.get(name)
    # Strict: a model answering "false" as a string must not read as True.
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return value


def _evidence(reply: dict) -> str:
    # Models often omit a free-text field; that is harmless, a wrong type is not.
    value = reply.get("evidence", "")
    if not isinstance(value, str):
        raise ValueError(f"evidence must be a str, got {type(value).__name__}")
    return value.strip()[:EVIDENCE_LIMIT]


def _plan(reply: dict) -> dict:
    goals = reply.get("goals")
    if not isinstance(goals, list) or not goals:
        raise ValueError(f"goals must be a non-empty list, got {goals!r}")
    out = []
    for i, goal in enumerate(goals):
        if not isinstance(goal, dict):
            raise ValueError(f"goals[{i}] must be an object, got {type(goal).__name__}")
        norm = {}
        for name in GOAL_FIELDS:
            value = goal.get(name)
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"goals[{i}].{name} must be a non-empty str, got {value!r}")
            norm[name] = value.strip()
        out.append(norm)
    return {"goals": out}


def _goal_status(reply: dict) -> dict:
    direction = reply.get("direction")
    if isinstance(direction, str):
        direction = direction.strip().lower()
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {reply.get('direction')!r}")
    return {"reached": _bool(reply, "reached"), "visible": _bool(reply, "visible"),
            "direction": direction, "evidence": _evidence(reply)}


def _task_status(reply: dict) -> dict:
    return {"complete": _bool(reply, "complete"), "evidence": _evidence(reply)}


_VALIDATORS = {"plan": _plan, "goal_status": _goal_status, "task_status": _task_status}
assert tuple(_VALIDATORS) == REASONER_KINDS


def validate_reply(kind: str, reply: Any) -> dict:
    """Check ``reply`` against ``kind``'s shape; return it normalised (known keys only, strings
    stripped, evidence cut to 1000 chars). Raise ValueError naming the bad field."""
    validator = _VALIDATORS.get(kind)
    if validator is None:
        raise ValueError(f"unknown reasoner kind {kind!r}; known kinds: {', '.join(REASONER_KINDS)}")
    if not isinstance(reply, dict):
        raise ValueError(f"{kind} reply must be a JSON object, got {type(reply).__name__}")
    return validator(reply)


def reply_flags(reply: dict) -> dict:
    """What the evidence keeps of a validated reply: its flags and direction, a plan's goal count
    (not the free text, which the harness's own evidence string already carries)."""
    if "goals" in reply:
        return {"goals": len(reply["goals"])}
    return {k: v for k, v in reply.items() if k != "evidence"}
