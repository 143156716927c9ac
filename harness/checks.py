"""What the parent accepts from a harness worker, checked again on its side, and secret redaction.

A worker's own checks (``harness.api.check_handoff``) run in code the harness can patch, so the
parent re-validates every field of every message against the limits here; nothing a worker sends
reaches the engine, a result file or an error message unchecked.
"""

from __future__ import annotations

import os
import re
from typing import Any

from harness.api import MODES, PROGRESS

MAX_QUERY = 2000  # characters, as harness.api.check_handoff
MAX_EVIDENCE = 2000  # characters; harness.api.handoff_record cuts to this
MAX_MECHANISMS = 32
MAX_MECHANISM = 64  # characters per mechanism name
MAX_VLA_FRAMES = 8
MAX_GOAL_INDEX = 1 << 16
MAX_STATE_BYTES = 8 << 20  # the default cap on one instance's pickled harness state
MAX_ASK_BYTES = 1 << 20  # one reasoner request
MAX_ASKS = 256  # reasoner requests in one reset/step call
MAX_ERROR = 4000  # characters of error text kept from a worker
FRAME_SLACK = 1 << 20  # a result frame: the state plus this much for the handoff and framing
_FIELDS = {"query": str, "stop": bool, "refresh": bool, "vla_frames": int, "progress": str,
           "mode": str, "goal_index": int, "evidence": str, "mechanisms": list}
_SECRET = re.compile(r"(^|_)(API_?KEY|TOKEN|SECRET|PASSWORD|PASSWD|CREDENTIALS?)$", re.IGNORECASE)


def check_handoff_record(h: Any) -> str | None:
    """None if ``h`` is a handoff record the engine may use; else what is wrong with it."""
    if not isinstance(h, dict) or set(h) != set(_FIELDS):
        return "handoff record has the wrong fields"
    for name, typ in _FIELDS.items():
        if type(h[name]) is not typ:  # no subclasses: msgpack gives plain types
            return f"handoff.{name} has type {type(h[name]).__name__}"
    if len(h["query"]) > MAX_QUERY:
        return f"handoff.query is {len(h['query'])} characters; the limit is {MAX_QUERY}"
    if len(h["evidence"]) > MAX_EVIDENCE:
        return f"handoff.evidence is {len(h['evidence'])} characters; the limit is {MAX_EVIDENCE}"
    if len(h["mechanisms"]) > MAX_MECHANISMS:
        return f"handoff.mechanisms has {len(h['mechanisms'])} entries; the limit is {MAX_MECHANISMS}"
    if not all(type(m) is str and len(m) <= MAX_MECHANISM for m in h["mechanisms"]):
        return f"handoff.mechanisms must be names of at most {MAX_MECHANISM} characters"
    if h["progress"] not in PROGRESS or h["mode"] not in MODES:
        return "handoff.progress or handoff.mode is not one of the allowed values"
    if not 1 <= h["vla_frames"] <= MAX_VLA_FRAMES or not 0 <= h["goal_index"] <= MAX_GOAL_INDEX:
        return "handoff.vla_frames or handoff.goal_index is out of range"
    return None


def check_result(msg: dict, kind: str, max_state: int) -> str | None:
    """None if a worker's ``ok`` result for a reset/step call is acceptable; else why not."""
    allowed = {"type", "call_id", "ok", "state"} | ({"handoff"} if kind == "step" else set())
    if set(msg) != allowed:
        return "result message has the wrong fields"
    state = msg["state"]
    if type(state) is not bytes:
        return "state is not bytes"
    if len(state) > max_state:
        return f"harness state is {len(state)} bytes; the limit is {max_state}"
    return check_handoff_record(msg["handoff"]) if kind == "step" else None


def check_ask(msg: dict) -> str | None:
    if set(msg) != {"type", "call_id", "ask_id", "kind", "payload"} or type(msg["ask_id"]) is not int \
            or type(msg["kind"]) is not str or len(msg["kind"]) > 64 or type(msg["payload"]) is not dict:
        return "malformed ask"
    return None


def secret_values(environ: dict | None = None) -> list[str]:
    """Values of the environment's key, token and password variables (OPENAI_API_KEY, HF_TOKEN, ...)."""
    env = os.environ if environ is None else environ
    return sorted({v for k, v in env.items() if _SECRET.search(k) and len(v) >= 6}, key=len, reverse=True)


def redact(text: str, secrets: list[str] | None = None) -> str:
    """``text`` with every secret value of the parent's environment (or ``secrets``) replaced by [redacted]."""
    for v in secret_values() if secrets is None else secrets:
        text = text.replace(v, "[redacted]")
    return text


def worker_error(text: Any) -> str:
    """A worker's error text as the parent stores it: a string, capped, with no secret in it."""
    return redact(str(text))[:MAX_ERROR]  # redact before the cut: no half secrets
