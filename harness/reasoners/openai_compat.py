"""A reasoner backend for any OpenAI-compatible Chat Completions server (stdlib HTTP only).

One ``OpenAIReasoner`` is shared by the engine's threads: each ``answer`` call opens its own HTTP
connection, so the only shared mutable state is ``usage``, which is guarded by a lock.
"""

from __future__ import annotations

import base64
import http.client
import json
import re
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from harness.api import REASONER_KINDS, ReasonerError
from harness.reasoners.base import FrameView
from harness.reasoners.schema import validate_reply

PROMPTS_DIR = Path(__file__).resolve().parent.parent / "prompts"
BACKOFF_CAP_S = 2.0  # total sleep across retries of one answer call
_FENCE = re.compile(r"```(?:json)?\s*(.*?)\s*```", re.DOTALL | re.IGNORECASE)


class _Retryable(Exception):
    """One attempt failed in a way another attempt may fix."""


class _Fatal(Exception):
    """One attempt failed in a way no retry will fix (e.g. HTTP 401/404)."""


def _json_default(value: Any) -> Any:
    # Harness payloads may carry numpy scalars/arrays; json cannot encode them by itself.
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def encode_frame(rgb: np.ndarray, image_size: int) -> str:
    """RGB uint8 image -> JPEG data URL, longer side resized to ``image_size`` (nearest)."""
    h, w = rgb.shape[:2]
    scale = image_size / max(h, w)
    if scale != 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_NEAREST)
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr)
    if not ok:
        raise ValueError("cv2.imencode failed to encode a frame as JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def parse_content(content: Any) -> Any:
    """The model's message content -> JSON value; tolerates a ```json fenced block."""
    if isinstance(content, list):  # some servers return content as a list of text parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str):
        raise ValueError(f"message content is {type(content).__name__}, not text")
    fenced = _FENCE.search(content)
    return json.loads(fenced.group(1) if fenced else content.strip())


class OpenAIReasoner:
    """Answers reasoner queries (``plan``, ``goal_status``, ``task_status``) via Chat Completions.

    ``usage`` counts ``prompt_tokens`` and ``completion_tokens`` (from the server's ``usage`` field),
    ``requests`` (HTTP requests sent, retries included) and ``failures`` (attempts that failed).
    """

    def __init__(self, base_url: str, model: str, api_key: str | None = None, timeout_s: float = 60.0,
                 retries: int = 2, image_size: int = 256, max_tokens: int = 512,
                 prompts_dir: Path | None = None, backoff_s: float = 0.25):
        if retries < 0 or image_size < 1 or timeout_s <= 0:
            raise ValueError("need retries >= 0, image_size >= 1 and timeout_s > 0")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self._api_key = api_key or None
        self.timeout_s = timeout_s
        self.retries = retries
        self.image_size = image_size
        self.max_tokens = max_tokens
        self.backoff_s = backoff_s
        prompts_dir = Path(prompts_dir) if prompts_dir is not None else PROMPTS_DIR
        # Read eagerly so a missing prompt fails at construction, not mid-rollout in a worker thread.
        self._prompts = {k: (prompts_dir / f"{k}.md").read_text(encoding="utf-8") for k in REASONER_KINDS}
        self._lock = threading.Lock()
        self.usage = {"prompt_tokens": 0, "completion_tokens": 0, "requests": 0, "failures": 0}

    def __repr__(self) -> str:
        return f"OpenAIReasoner(base_url={self.base_url!r}, model={self.model!r})"

    def answer(self, kind: str, payload: dict, frames: list[FrameView], key: str = "",
               truth: dict | None = None) -> dict:
        """Ask ``kind`` about ``payload`` and ``frames``; return the validated reply dict.

        Raises ValueError for an unknown kind and ReasonerError once all attempts have failed.
        """
        if kind not in self._prompts:
            raise ValueError(f"unknown reasoner kind {kind!r}; known kinds: {', '.join(REASONER_KINDS)}")
        body = json.dumps(self._request_body(kind, payload, frames)).encode("utf-8")
        attempts, slept, cause = 1 + self.retries, 0.0, "no attempt made"
        for attempt in range(1, attempts + 1):
            if attempt > 1:
                pause = min(self.backoff_s * 2 ** (attempt - 2), BACKOFF_CAP_S - slept)
                if pause > 0:
                    time.sleep(pause)
                    slept += pause
            try:
                return self._attempt(kind, body)
            except _Retryable as exc:
                cause = str(exc)
            except _Fatal as exc:
                attempts, cause = attempt, str(exc)
                break
        raise ReasonerError(self._redact(f"reasoner {kind!r} failed after {attempts} attempt(s): {cause}"))

    def _request_body(self, kind: str, payload: dict, frames: list[FrameView]) -> dict:
        content: list[dict] = [{"type": "text", "text": json.dumps(payload, default=_json_default)}]
        for frame in frames:
            content.append({"type": "text", "text": f"Image R_{frame.request_id} at t={frame.time:.2f} s:"})
            content.append({"type": "image_url",
                            "image_url": {"url": encode_frame(frame.rgb, self.image_size)}})
        return {
            "model": self.model,
            "messages": [{"role": "system", "content": self._prompts[kind]},
                         {"role": "user", "content": content}],
            "temperature": 0,
            "max_tokens": self.max_tokens,
            "response_format": {"type": "json_object"},
        }

    def _attempt(self, kind: str, body: bytes) -> dict:
        """One HTTP round trip; raises _Retryable or _Fatal on failure."""
        self._count(requests=1)
        try:
            return validate_reply(kind, parse_content(self._post(body)))
        except ValueError as exc:  # json.JSONDecodeError is a ValueError too
            self._count(failures=1)
            raise _Retryable(f"invalid reply content: {exc}") from None
        except (_Retryable, _Fatal):
            self._count(failures=1)
            raise

    def _post(self, body: bytes) -> Any:
        """POST the request; return ``choices[0].message.content`` and record token usage."""
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self._api_key:
            headers["Authorization"] = f"Bearer {self._api_key}"
        request = urllib.request.Request(f"{self.base_url}/chat/completions", data=body,
                                         headers=headers, method="POST")
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                raw = response.read()
        except urllib.error.HTTPError as exc:
            message = f"HTTP {exc.code}: {exc.read(300).decode('utf-8', 'replace').strip()}"
            if exc.code == 429 or exc.code >= 500:
                raise _Retryable(message) from None
            raise _Fatal(message) from None  # bad key, unknown model, bad request: retrying won't help
        except (http.client.HTTPException, OSError) as exc:  # URLError and TimeoutError are OSErrors
            reason = getattr(exc, "reason", exc)
            if isinstance(reason, TimeoutError):
                raise _Retryable(f"timeout after {self.timeout_s:g} s") from None
            raise _Retryable(f"connection error: {reason!r}") from None
        try:
            envelope = json.loads(raw)
            self._count_tokens(envelope.get("usage"))
            return envelope["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError, AttributeError) as exc:
            raise _Retryable(f"malformed response envelope: {exc!r}") from None

    def _count(self, **deltas: int) -> None:
        with self._lock:
            for name, delta in deltas.items():
                self.usage[name] += delta

    def _count_tokens(self, usage: Any) -> None:
        if isinstance(usage, dict):
            self._count(**{name: int(usage[name]) for name in ("prompt_tokens", "completion_tokens")
                           if isinstance(usage.get(name), (int, float))})

    def _redact(self, text: str) -> str:
        # A server error page may echo request headers; never let the key reach a log.
        return text.replace(self._api_key, "<redacted>") if self._api_key else text
