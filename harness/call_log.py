"""``calls.jsonl``: one line per LLM/VLM attempt (role, model, attempt, status, latency, tokens and
whether they were estimated, error), written by harness.llm.ChatClient, and its summary for
results.json and report.html. Lines carry no key and no header.
"""

from __future__ import annotations

import json
import threading
from collections import Counter
from pathlib import Path
from typing import Any


class CallLog:
    """Thread-safe append-only ``calls.jsonl`` writer (``path=None``: no file), with a running
    summary of what it wrote."""

    def __init__(self, path: Path | str | None = None):
        self.path = Path(path) if path is not None else None
        self._lock = threading.Lock()
        self._records: list[dict] = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, record: dict) -> None:
        line = json.dumps(record, default=str) + "\n"
        with self._lock:
            self._records.append(record)
            if self.path is not None:
                with open(self.path, "a", encoding="utf-8") as f:
                    f.write(line)

    def summary(self) -> dict:
        with self._lock:
            return summarize_records(list(self._records))


def read_calls(path: Path | str) -> list[dict]:
    """The records of one calls.jsonl (a missing file: none; a torn last line is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def summarize_records(records: list[dict]) -> dict:
    """calls (logical calls), attempts, failed calls, failures by status, tokens, seconds."""
    calls: dict[str, str] = {}
    failures: Counter = Counter()
    tokens = {"prompt_tokens": 0, "completion_tokens": 0, "estimated_tokens": 0}
    waiting = in_calls = 0.0
    events: Counter = Counter()
    for r in records:
        if "event" in r:  # connection_lost / connection_restored: an episode, not an attempt
            events[str(r["event"])] += 1
            continue
        status = str(r.get("status", "unknown"))
        calls[r.get("call", id(r))] = status  # the last attempt decides the call
        if status != "ok":
            failures[status] += 1
        p, c = int(r.get("prompt_tokens") or 0), int(r.get("completion_tokens") or 0)
        tokens["prompt_tokens"] += p
        tokens["completion_tokens"] += c
        if r.get("tokens_estimated"):
            tokens["estimated_tokens"] += p + c
        waiting += float(r.get("wait_s") or 0.0)
        in_calls += float(r.get("latency_s") or 0.0)
    return {"calls": len(calls), "attempts": len(records) - sum(events.values()),
            "failed_calls": sum(s != "ok" for s in calls.values()),
            "failures": dict(sorted(failures.items())), **tokens,
            "total_tokens": tokens["prompt_tokens"] + tokens["completion_tokens"],
            "seconds_waiting": round(waiting, 3), "seconds_in_calls": round(in_calls, 3),
            **({"connection": dict(sorted(events.items()))} if events else {})}


def summarize_calls(path: Path | str | list) -> dict:
    """Summary of one calls.jsonl, or of several (a call written to several folders counts once)."""
    paths = path if isinstance(path, (list, tuple)) else [path]
    seen, records = set(), []
    for p in paths:
        for r in read_calls(p):
            key = (r.get("call"), r.get("attempt"), r.get("status"), r.get("event"), r.get("t"))
            if r.get("call") is not None and key in seen:
                continue
            seen.add(key)
            records.append(r)
    return summarize_records(records)


def attach_call_log(backend: Any, folders: list) -> CallLog | None:
    """Point an LLM-backed reasoner's log at calls.jsonl in every given run folder (the calls of
    one batch serve every candidate in it); None for a backend without one."""
    if not hasattr(backend, "call_log"):
        return None
    paths = [Path(f) / "calls.jsonl" for f in folders if f]
    log = _TeeLog(paths) if len(paths) > 1 else CallLog(paths[0] if paths else None)
    backend.call_log = log
    return log


class _TeeLog(CallLog):
    def __init__(self, paths: list[Path]):
        super().__init__(None)
        self.paths = paths
        for p in paths:
            p.parent.mkdir(parents=True, exist_ok=True)

    def write(self, record: dict) -> None:
        line = json.dumps(record, default=str) + "\n"
        with self._lock:
            self._records.append(record)
            for p in self.paths:
                with open(p, "a", encoding="utf-8") as f:
                    f.write(line)
