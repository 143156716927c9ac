"""Reply shapes of the LLM adaptation roles (see adapt/prompts/*.md), checked before any reply is used.

Like harness.reasoners.schema for the reasoner: each validator returns the reply normalised (known
keys only, strings stripped and cut to size, lists bounded) or raises ValueError naming the bad
field. harness.llm.ChatClient retries a reply that fails, telling the model what was wrong.
"""

from __future__ import annotations

import re
from typing import Any

MECHANISMS = ("task plan", "progress", "context", "recover", "completion")
TARGETED = ("improved", "worsened", "none")
TEXT = 1000  # characters kept of a free-text field
MAX_HYPOTHESES, MAX_EVENTS, MAX_EVIDENCE, MAX_IDS, MAX_EDITS = 8, 50, 10, 50, 20
MAX_EDIT_CHARS = 20_000
_TAG = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")


def _obj(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a JSON object, got {type(value).__name__}")
    return value


def _list(value: Any, where: str, limit: int, required: bool = True) -> list:
    if value is None and not required:
        return []
    if not isinstance(value, list):
        raise ValueError(f"{where} must be a list, got {type(value).__name__}")
    return value[:limit]


def _str(d: dict, name: str, where: str, required: bool = True, limit: int = TEXT) -> str:
    value = d.get(name)
    if value is None and not required:
        return ""
    if not isinstance(value, str) or (required and not value.strip()):
        raise ValueError(f"{where}.{name} must be a non-empty str, got {str(value)[:60]!r}")
    return value.strip()[:limit]


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{where} must be an int, got {str(value)[:60]!r}")
    return value


def analysis(reply: Any, signature: str = "") -> dict:
    """{"events": [...], "signature": str, "hypotheses": [hypothesis, ...]}; a hypothesis needs a
    mechanism, supporting evidence by request id, an expected effect, an indicator and a falsifier."""
    reply = _obj(reply, "analysis reply")
    events = []
    for i, e in enumerate(_list(reply.get("events"), "events", MAX_EVENTS, required=False)):
        e = _obj(e, f"events[{i}]")
        events.append({"rollout": _str(e, "rollout", f"events[{i}]", required=False, limit=200),
                       "R": _int(e.get("R", 0), f"events[{i}].R"),
                       "event": _str(e, "event", f"events[{i}]")})
    sig = reply.get("signature", signature)
    if not isinstance(sig, str):
        raise ValueError(f"signature must be a str, got {type(sig).__name__}")
    hyps = []
    for i, h in enumerate(_list(reply.get("hypotheses"), "hypotheses", MAX_HYPOTHESES)):
        where = f"hypotheses[{i}]"
        h = _obj(h, where)
        mechanism = _str(h, "mechanism", where).lower()
        if mechanism not in MECHANISMS:
            raise ValueError(f"{where}.mechanism must be one of {', '.join(MECHANISMS)}, got {mechanism!r}")
        evidence = []
        for j, ev in enumerate(_list(h.get("evidence"), f"{where}.evidence", MAX_EVIDENCE)):
            ev = _obj(ev, f"{where}.evidence[{j}]")
            ids = _list(ev.get("request_ids"), f"{where}.evidence[{j}].request_ids", MAX_IDS)
            evidence.append({"rollout": _str(ev, "rollout", f"{where}.evidence[{j}]", limit=200),
                             "request_ids": [_int(r, f"{where}.evidence[{j}].request_ids[{k}]")
                                             for k, r in enumerate(ids)]})
        if not any(ev["request_ids"] for ev in evidence):
            raise ValueError(f"{where}.evidence must cite at least one request id (R_i) of a failed rollout")
        name = h.get("name", "llm")
        hyps.append({"revision": re.sub(r"[^a-z0-9-]+", "-", str(name).lower()).strip("-")[:60] or "llm",
                     "signature": _str(h, "signature", where, required=False, limit=120) or sig.strip()[:120],
                     "mechanism": mechanism, "hypothesis": _str(h, "hypothesis", where),
                     "evidence": evidence, "expected_effect": _str(h, "expected_effect", where),
                     "indicator": _str(h, "indicator", where), "falsifier": _str(h, "falsifier", where)})
    return {"events": events, "signature": sig.strip()[:120], "hypotheses": hyps}


def revision(reply: Any, source: str, n_hypotheses: int) -> dict:
    """{"abstain": true[, "reason"]} or exact edits that apply to ``source``, one of the
    hypotheses by index, and a tag that the new code appends to ``mechanisms``."""
    reply = _obj(reply, "revision reply")
    abstain = reply.get("abstain", False)
    if not isinstance(abstain, bool):
        raise ValueError(f"abstain must be a bool, got {str(abstain)[:60]!r}")
    if abstain:
        return {"abstain": True, "reason": _str(reply, "reason", "revision", required=False)}
    k = _int(reply.get("hypothesis_index", 0), "hypothesis_index")
    if not 0 <= k < n_hypotheses:
        raise ValueError(f"hypothesis_index must be in 0..{n_hypotheses - 1}, got {k}")
    tag = reply.get("tag")
    if not isinstance(tag, str) or not _TAG.match(tag):
        raise ValueError(f"tag must be an identifier-like str (letters, digits, _), got {str(tag)[:60]!r}")
    edits = _list(reply.get("edits"), "edits", MAX_EDITS + 1)
    if not edits or len(edits) > MAX_EDITS:
        raise ValueError(f"edits must hold 1..{MAX_EDITS} edits, got {len(edits)}")
    out, text = [], source
    for i, e in enumerate(edits):
        e = _obj(e, f"edits[{i}]")
        old, new = e.get("old"), e.get("new")
        if not isinstance(old, str) or not old or not isinstance(new, str):
            raise ValueError(f"edits[{i}] needs a non-empty str 'old' and a str 'new'")
        if len(old) + len(new) > MAX_EDIT_CHARS:
            raise ValueError(f"edits[{i}] is over {MAX_EDIT_CHARS} characters")
        n = text.count(old)
        if n != 1:  # the same rule as adapt.edit_space.apply_edits, applied in order
            raise ValueError(f"edits[{i}].old must occur exactly once in the source (after the earlier "
                             f"edits), found {n} times: {old[:60]!r}")
        text = text.replace(old, new)
        out.append([old, new])
    if tag not in "".join(new for _, new in out):
        raise ValueError(f"no edit's new text contains the tag {tag!r}: its effect could not be measured")
    return {"abstain": False, "hypothesis_index": k, "tag": tag, "edits": out,
            "predicted_effect": _str(reply, "predicted_effect", "revision", required=False)}


def assessment(reply: Any) -> dict:
    """{"targeted_effect": improved|worsened|none, "overall", "final", "reasoning"}."""
    reply = _obj(reply, "assessment reply")
    effect = reply.get("targeted_effect")
    effect = effect.strip().lower() if isinstance(effect, str) else effect
    if effect not in TARGETED:
        raise ValueError(f"targeted_effect must be one of {', '.join(TARGETED)}, got {str(effect)[:60]!r}")
    return {"targeted_effect": effect, **{k: _str(reply, k, "assessment", required=False)
                                         for k in ("overall", "final", "reasoning")}}
