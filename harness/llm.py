"""One client for every OpenAI-compatible Chat Completions role: the runtime reasoner (VLM) and the
adaptation agents (LLM). Stdlib HTTP only.

Every reply passes a per-role validator before anyone sees it; a reply that fails (HTTP error,
timeout, unreadable envelope, empty ``choices``, ``null`` content, text that is not JSON, JSON of
the wrong shape) is retried within the budget, then the call fails with :class:`LLMCallError`,
which callers turn into a recorded abstention or ``ReasonerError``. Nothing a server sends can
raise anything else.

- No retry on a client error (400, 401, 403, 404, ...): the same request would fail the same way.
- 429 and 503 wait for ``Retry-After`` (seconds form, capped); other retries back off
  exponentially with a deterministic jitter.
- ``max_tokens`` goes with every request, and the spend cap is checked BEFORE each attempt against
  the tokens already spent or reserved plus this attempt's estimate (prompt estimate +
  ``max_tokens``), so the cap is exceeded only where the server bills more than the estimate.
  Without a ``usage`` field the local estimate is what is counted.
- Every attempt is one line of ``calls.jsonl`` (through harness.call_log.CallLog): role, model, attempt,
  status, latency, tokens (and whether estimated), error. Never the key, never a header.
"""

from __future__ import annotations

import json
import math
import random
import re
import threading
import time
import urllib.error
import urllib.request
import uuid
from typing import Any, Callable

from harness.call_log import CallLog, attach_call_log, read_calls, summarize_calls

__all__ = ["CallLog", "ChatClient", "LLMCallError", "TokenBudget", "attach_call_log", "estimate_prompt_tokens",
           "parse_content", "read_calls", "share_budget", "summarize_calls"]

MAX_BODY = 8 << 20  # bytes of a response body read at most
ERROR_CHARS = 500  # error text kept per log line
_FENCE = re.compile(r"```(?:json)?\s*(.*?)\s*```", re.DOTALL | re.IGNORECASE)
_RETRY_AFTER = (429, 503)
_RETRYABLE_4XX = (408, 409, 425, 429)


class LLMCallError(RuntimeError):
    """A call that got no valid reply; ``status`` is the last attempt's status."""

    def __init__(self, message: str, status: str, attempts: int):
        super().__init__(message)
        self.status, self.attempts = status, attempts


class TokenBudget:
    """One spend cap shared by every client of a run (the reasoner and the adaptation agents):
    tokens spent, tokens reserved by calls in flight, and the cap (None: no cap). Thread-safe."""

    def __init__(self, cap: int | None = None):
        if cap is not None and cap < 1:
            raise ValueError(f"a spend cap must be at least 1 token (or none), got {cap}")
        self.cap, self.spent, self.reserved = cap, 0, 0
        self._lock = threading.Lock()

    def reserve(self, need: int, est: int, max_tokens: int) -> str:
        """Reserve ``need`` tokens; "" when granted, else the refusal (nothing reserved)."""
        with self._lock:
            if self.cap is not None and self.spent + self.reserved + need > self.cap:
                return (f"spend cap of {self.cap} tokens (--max-tokens-total): {self.spent} spent, {self.reserved} "
                        f"reserved by calls in flight, this call may take ~{need} (prompt ~{est} + max_tokens "
                        f"{max_tokens})")
            self.reserved += need
        return ""

    def settle(self, reserved: int, spent: int) -> None:
        with self._lock:
            self.reserved -= reserved
            self.spent += spent

    def to_json(self) -> dict:
        with self._lock:
            return {"cap": self.cap, "spent": self.spent}


def share_budget(budget: TokenBudget, *users: Any) -> None:
    """Point every LLM client among ``users`` (a ChatClient, or anything holding one as ``client`` /
    ``chat``: OpenAIReasoner, LLMAgents) at one budget; other objects (offline stand-ins) are skipped."""
    for u in users:
        client = u if isinstance(u, ChatClient) else getattr(u, "client", None) or getattr(u, "chat", None)
        if isinstance(client, ChatClient):
            client.budget = budget


class _AttemptFailed(Exception):
    def __init__(self, status: str, error: str, retry: bool = True, retry_after: float | None = None,
                 content: str | None = None):
        super().__init__(error)
        self.status, self.error, self.retry, self.retry_after, self.content = status, error, retry, retry_after, content


def parse_content(content: Any) -> Any:
    """The model's message content -> JSON value; a ```json fenced block is unwrapped."""
    if isinstance(content, list):  # some servers return content as a list of text parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict)
                          and isinstance(p.get("text", ""), str))
    if not isinstance(content, str):
        raise ValueError(f"message content is {type(content).__name__}, not text")
    fenced = _FENCE.search(content)
    return json.loads(fenced.group(1) if fenced else content.strip())


def estimate_prompt_tokens(messages: list[dict], image_tokens: int) -> int:
    """About chars/4 of the text, ``image_tokens`` per image, a few per message for the framing."""
    chars, images = 0, 0
    for m in messages:
        content = m.get("content")
        parts = content if isinstance(content, list) else [{"type": "text", "text": content or ""}]
        for p in parts:
            if p.get("type") == "image_url":
                images += 1
            else:
                chars += len(str(p.get("text", "")))
    return math.ceil(chars / 4) + images * image_tokens + 4 * len(messages)


_call_ids = iter(range(1, 1 << 62))
_call_ids_lock = threading.Lock()
_PROCESS = uuid.uuid4().hex[:8]  # call ids stay unique across processes and resumed runs


def _next_call_id() -> str:
    with _call_ids_lock:
        return f"{_PROCESS}-{next(_call_ids)}"


class ChatClient:
    """One model at one OpenAI-compatible endpoint, shared safely by many threads.

    ``complete(role, messages, validate)`` returns ``validate(parsed JSON)`` or raises LLMCallError.
    ``usage`` counts tokens (server-reported, else estimated), HTTP ``requests`` and ``failures``.
    """

    def __init__(self, base_url: str, model: str, api_key: str | None = None, *, timeout_s: float = 60.0,
                 retries: int = 2, max_tokens: int = 1024, max_tokens_total: int | None = None,
                 backoff_s: float = 0.25, backoff_cap_s: float = 8.0, retry_after_cap_s: float = 30.0,
                 image_tokens: int = 300, log: CallLog | None = None, seed: int = 0,
                 response_format: dict | None = None, sleep: Callable[[float], None] = time.sleep,
                 budget: TokenBudget | None = None, notify: Callable[[str], None] | None = None):
        if retries < 0 or timeout_s <= 0 or max_tokens < 1:
            raise ValueError(f"need retries >= 0, timeout_s > 0 and max_tokens >= 1; got retries={retries}, "
                             f"timeout_s={timeout_s}, max_tokens={max_tokens}")
        if max_tokens_total is not None and max_tokens_total < max_tokens:
            raise ValueError(f"the spend cap ({max_tokens_total} tokens) is below one call's max_tokens "
                             f"({max_tokens}): no call could be made; raise the cap or lower max_tokens")
        self.base_url, self.model, self._key = base_url.rstrip("/"), model, api_key or None
        self.timeout_s, self.retries, self.max_tokens = timeout_s, retries, max_tokens
        self.budget = budget if budget is not None else TokenBudget(max_tokens_total)
        self.backoff_s, self.backoff_cap_s, self.retry_after_cap_s = backoff_s, backoff_cap_s, retry_after_cap_s
        self.image_tokens = image_tokens
        self.response_format = {"type": "json_object"} if response_format is None else response_format
        self.log = log if log is not None else CallLog(None)
        self._sleep = sleep
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self.notify = notify if notify is not None else _stderr_line
        self._lost: int | None = None  # failed attempts since the connection was lost (None: it is up)
        self.usage = {"prompt_tokens": 0, "completion_tokens": 0, "requests": 0, "failures": 0}

    def __repr__(self) -> str:
        return f"ChatClient(base_url={self.base_url!r}, model={self.model!r})"

    @property
    def spent(self) -> int:
        with self._lock:
            return self.usage["prompt_tokens"] + self.usage["completion_tokens"]

    def complete(self, role: str, messages: list[dict], validate: Callable[[Any], Any], key: str = "") -> Any:
        call, attempts, last = _next_call_id(), 1 + self.retries, None
        wait = 0.0
        for attempt in range(1, attempts + 1):
            if attempt > 1:
                wait = self._pause(attempt, last)
                self._sleep(wait)
            est = estimate_prompt_tokens(messages, self.image_tokens)
            record = {"call": call, "role": role, "model": self.model, "attempt": attempt, "key": key,
                      "wait_s": round(wait, 3)}
            refusal = self._reserve(est)
            if refusal:
                self.log.write({**record, "status": "refused_by_cap", "latency_s": 0.0, "prompt_tokens": 0,
                                "completion_tokens": 0, "tokens_estimated": True, "error": refusal})
                raise LLMCallError(f"{role}: {refusal}", "refused_by_cap", attempt)
            t0 = time.monotonic()
            try:
                reply, prompt, completion, estimated = self._attempt(messages, est, validate)
            except _AttemptFailed as exc:
                last = exc
                self._settle(est, exc.prompt, exc.completion, failed=True)
                self.log.write({**record, "status": exc.status, "latency_s": round(time.monotonic() - t0, 3),
                                "prompt_tokens": exc.prompt, "completion_tokens": exc.completion,
                                "tokens_estimated": exc.estimated, "error": self._redact(exc.error)[:ERROR_CHARS]})
                if exc.status == "connection_error":
                    self._connection(lost=True, role=role, error=exc.error)
                if not exc.retry:
                    attempts = attempt
                    break
                if exc.content is not None:  # say what was wrong: a deterministic model would repeat it
                    messages = messages + [
                        {"role": "assistant", "content": exc.content[:4000]},
                        {"role": "user", "content": f"That reply was rejected: {exc.error[:500]}. "
                                                    "Reply again with the corrected JSON object only."}]
                continue
            self._settle(est, prompt, completion, failed=False)
            self._connection(lost=False, role=role)
            self.log.write({**record, "status": "ok", "latency_s": round(time.monotonic() - t0, 3),
                            "prompt_tokens": prompt, "completion_tokens": completion,
                            "tokens_estimated": estimated, "error": ""})
            return reply
        raise LLMCallError(self._redact(f"{role} failed after {attempts} attempt(s): {last.error}"),
                           last.status, attempts)

    # ---- one attempt -----------------------------------------------------------------------
    def _attempt(self, messages: list[dict], est: int, validate) -> tuple[Any, int, int, bool]:
        body = json.dumps({"model": self.model, "messages": messages, "temperature": 0,
                           "max_tokens": self.max_tokens, "response_format": self.response_format}).encode()
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self._key:
            headers["Authorization"] = f"Bearer {self._key}"
        request = urllib.request.Request(f"{self.base_url}/chat/completions", data=body, headers=headers,
                                         method="POST")
        with self._lock:
            self.usage["requests"] += 1
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                raw = response.read(MAX_BODY + 1)
        except urllib.error.HTTPError as exc:
            try:
                text = exc.read(300).decode("utf-8", "replace").strip()
            except Exception:  # noqa: BLE001 - the error body is a courtesy
                text = ""
            retry = exc.code >= 500 or exc.code in _RETRYABLE_4XX
            after = _retry_after(exc.headers.get("Retry-After")) if exc.code in _RETRY_AFTER and exc.headers else None
            raise _failed(f"http_{exc.code}", f"HTTP {exc.code}: {text}", retry=retry, retry_after=after) from None
        except (TimeoutError, OSError, ValueError) as exc:  # URLError is an OSError; ValueError: bad URL
            reason = getattr(exc, "reason", exc)
            if isinstance(reason, TimeoutError) or isinstance(exc, TimeoutError):
                # the server may still have spent the tokens: count the worst case
                raise _failed("timeout", f"timeout after {self.timeout_s:g} s", prompt=est,
                              completion=self.max_tokens, estimated=True) from None
            raise _failed("connection_error", f"connection error: {reason!r}") from None
        except Exception as exc:  # noqa: BLE001 - http.client errors and anything else the socket raises
            raise _failed("connection_error", f"connection error: {type(exc).__name__}: {exc}") from None
        if len(raw) > MAX_BODY:
            raise _failed("bad_envelope", f"response body over {MAX_BODY} bytes", prompt=est,
                          completion=self.max_tokens, estimated=True)
        return self._read(raw, est, validate)

    def _read(self, raw: bytes, est: int, validate) -> tuple[Any, int, int, bool]:
        try:
            envelope = json.loads(raw)
        except ValueError as exc:
            raise _failed("bad_envelope", f"response is not JSON: {exc}", prompt=est, estimated=True) from None
        if not isinstance(envelope, dict):
            raise _failed("bad_envelope", f"response is {type(envelope).__name__}, not an object",
                          prompt=est, estimated=True)
        choices = envelope.get("choices")
        message = choices[0].get("message") if isinstance(choices, list) and choices \
            and isinstance(choices[0], dict) else None
        content = message.get("content") if isinstance(message, dict) else None
        text = content if isinstance(content, str) else json.dumps(content) if content is not None else ""
        prompt, completion, estimated = _usage(envelope.get("usage"), est, text)
        tokens = {"prompt": prompt, "completion": completion, "estimated": estimated}
        if not isinstance(choices, list) or not choices:
            raise _failed("empty_choices", f"no choices in the response (choices={str(choices)[:80]})", **tokens)
        if not isinstance(message, dict):
            raise _failed("bad_envelope", "choices[0].message is missing or not an object", **tokens)
        if content is None or (isinstance(content, str) and not content.strip()):
            why = message.get("refusal") or choices[0].get("finish_reason") or "no text"
            raise _failed("null_content", f"the reply has no content ({str(why)[:200]})", **tokens)
        truncated = " (cut off at max_tokens)" if choices[0].get("finish_reason") == "length" else ""
        try:
            parsed = parse_content(content)
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            raise _failed("malformed", f"reply is not JSON{truncated}: {exc}", content=text, **tokens) from None
        try:
            return validate(parsed), prompt, completion, estimated
        except Exception as exc:  # noqa: BLE001 - whatever a reply trips in a validator, it is a bad reply
            why = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            raise _failed("invalid", f"reply does not fit the schema{truncated}: {why}", content=text,
                          **tokens) from None

    def _connection(self, lost: bool, role: str, error: str = "") -> None:
        """One console line and one call-log event per episode of connection loss (and its end)."""
        with self._lock:
            was = self._lost
            if lost:
                self._lost = (was or 0) + 1
            else:
                self._lost = None
        if lost and was is None:
            self.log.write({"event": "connection_lost", "role": role, "model": self.model, "t": time.time(),
                            "error": self._redact(error)[:ERROR_CHARS]})
            self.notify(f"warning: {role}: lost the connection to {self.base_url} ({self._redact(error)[:120]}); "
                        "its calls fail (and are recorded) until it answers again")
        elif not lost and was is not None:
            self.log.write({"event": "connection_restored", "role": role, "model": self.model, "t": time.time(),
                            "failed_attempts": was})
            self.notify(f"{role}: {self.base_url} answers again, after {was} failed attempt(s)")

    # ---- budget ----------------------------------------------------------------------------
    @property
    def max_tokens_total(self) -> int | None:
        return self.budget.cap

    def _reserve(self, est: int) -> str:
        return self.budget.reserve(est + self.max_tokens, est, self.max_tokens)

    def _settle(self, est: int, prompt: int, completion: int, failed: bool) -> None:
        self.budget.settle(est + self.max_tokens, prompt + completion)
        with self._lock:
            self.usage["prompt_tokens"] += prompt
            self.usage["completion_tokens"] += completion
            self.usage["failures"] += int(failed)

    def _pause(self, attempt: int, last: _AttemptFailed | None) -> float:
        if last is not None and last.retry_after is not None:
            return min(last.retry_after, self.retry_after_cap_s)
        with self._lock:
            jitter = 0.5 + 0.5 * self._rng.random()
        return min(self.backoff_s * 2 ** (attempt - 2), self.backoff_cap_s) * jitter

    def _redact(self, text: str) -> str:
        # An error page may echo the request headers: the key never reaches a log or a message.
        return text.replace(self._key, "<redacted>") if self._key else text


def _stderr_line(text: str) -> None:
    import sys
    print(text, file=sys.stderr, flush=True)


def _failed(status: str, error: str, *, retry: bool = True, retry_after: float | None = None,
            content: str | None = None, prompt: int = 0, completion: int = 0,
            estimated: bool = False) -> _AttemptFailed:
    exc = _AttemptFailed(status, error, retry, retry_after, content)
    exc.prompt, exc.completion, exc.estimated = prompt, completion, estimated
    return exc


def _retry_after(value: str | None) -> float | None:
    """Retry-After in its seconds form; an HTTP date (or junk) falls back to the backoff."""
    try:
        seconds = float(value) if value is not None else None
    except ValueError:
        return None
    return seconds if seconds is not None and math.isfinite(seconds) and seconds >= 0 else None


def _usage(usage: Any, est: int, text: str) -> tuple[int, int, bool]:
    """(prompt, completion, estimated): the server's counts where it gave both, else ours."""
    if isinstance(usage, dict):
        p, c = usage.get("prompt_tokens"), usage.get("completion_tokens")
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in (p, c)):
            return int(p), int(c), False
    return est, math.ceil(len(text) / 4), True
