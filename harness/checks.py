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


# -- the worker protocol: what each message may hold, in the state it may arrive in ------------------

MAX_LOADED_BYTES = 64 << 10  # a "loaded" frame: the error text at 4-byte UTF-8 plus framing
RESULT_SLACK = 16 << 10  # per result in a batch reply: the handoff record (bounded above) and framing
_HANDOFF_BYTES = 4 * (MAX_QUERY + MAX_EVIDENCE + MAX_MECHANISMS * MAX_MECHANISM) + 1024


def check_loaded(msg: Any, digest: str) -> str | None:
    if not isinstance(msg, dict) or msg.get("type") != "loaded":
        return "expected a 'loaded' message first"
    ok = msg.get("ok")
    keys = {"type", "digest", "ok"} | ({"error"} if ok is False else set())
    if set(msg) != keys or msg["digest"] != digest or type(ok) is not bool \
            or (ok is False and type(msg["error"]) is not str):
        return "malformed 'loaded' message"
    return None


def check_results(msg: dict, open_ids: set, flushed: bool) -> str | None:
    """A batch reply: every entry one of the batch's outstanding calls, each at most once; a partial
    reply (calls still running or pending) only in answer to a flush."""
    if set(msg) != {"type", "batch_id", "results", "running", "pending"} or type(msg["results"]) is not list \
            or type(msg["running"]) is not list or type(msg["pending"]) is not list:
        return "malformed 'results' message"
    seen = set()
    for e in msg["results"]:
        if not isinstance(e, dict) or type(e.get("call_id")) is not int or type(e.get("ok")) is not bool:
            return "malformed result entry"
        seen.add(e["call_id"])
    for e in msg["running"]:
        if type(e) is not list or len(e) != 2 or type(e[0]) is not int or type(e[1]) not in (int, float):
            return "malformed 'running' entry"
    running = {e[0] for e in msg["running"]}
    pending = set(msg["pending"]) if all(type(p) is int for p in msg["pending"]) else None
    if pending is None or len(seen) != len(msg["results"]) or len(running) != len(msg["running"]) \
            or len(pending) != len(msg["pending"]) or seen & running or seen & pending or running & pending:
        return "a call is named twice in one reply"
    if running or pending:
        if not flushed:
            return "a partial reply nobody asked for"
        if seen | running | pending != open_ids:
            return "a partial reply must account for every outstanding call"
    elif seen != open_ids:
        return "the final reply must answer exactly the outstanding calls"
    return None


def check_error_entry(e: dict) -> str | None:
    if set(e) != {"call_id", "ok", "error"} or type(e["error"]) is not str:
        return "malformed error entry"
    return None
