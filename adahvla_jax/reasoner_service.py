"""The reasoner as the harnesses' asks reach it, parent side: frame references resolved to the
boundary views the engine kept, the backend called (one for the batch, or one per instance), the
reply validated, and what attribution and the evidence keep of each ask recorded."""

from __future__ import annotations

import hashlib
import json
import threading
from dataclasses import replace

from adahvla_jax.attribution import SHADOW
from adahvla_jax.worlds.boundary_frames import wants_rendered_frames
from harness.api import ReasonerError, ReasonerFatal
from harness.reasoners.base import is_privileged
from harness.reasoners.schema import reply_flags, validate_reply


class Reasoners:
    """Parent-side reasoner service: resolves frame references, calls the backend (one for the
    batch, or one per instance), validates. A backend that asks for rendered frames (a real VLM:
    ``frame_size``) gets each referenced frame's rgb drawn by ``render`` ((instance, request id)
    pairs, size -> rgb list; the world's BoundaryFrames) at that size; the offline stand-ins get
    the boundary views unchanged."""

    def __init__(self, backend, frames: list, truth: list, keys: list, index: dict, render=None):
        self.backends = backend if isinstance(backend, list) else [backend] * len(keys)
        self.frames, self.truth, self.keys, self.index, self.render = frames, truth, keys, index, render
        self.unavailable = [[0, ""] for _ in keys]  # per instance: failed asks, the last reason
        self.asked: dict = {}  # call key -> [(kind, frames, payload)]: recorded only for keys in `record`
        self.replied: dict = {}  # call key -> [the reply's flags (reply_flags) or None], one per asked
        self.record: set = set()
        self.fatal: ReasonerFatal | None = None  # the backend cannot answer anyone (401, 404, the cap): stop the batch
        self._lock = threading.Lock()  # asks are served from a thread pool

    def __call__(self, key: str, kind: str, payload: dict) -> dict:
        b = self.index[key]
        refs = payload.get("frames", [])
        if not isinstance(refs, list) or not all(isinstance(r, int) for r in refs):
            raise ValueError("payload 'frames' must be a list of request ids (ints)")
        store = self.frames[b]
        missing = [r for r in refs if r not in store]
        if missing:
            raise ValueError(f"no frames for request ids {missing}; known R_0..R_{max(store)}")
        views = [store[r] for r in refs[-12:]]
        slot = None
        if key in self.record:  # what attribution compares (and the evidence keeps): kind, frames, payload digest
            with self._lock:
                self.asked.setdefault(key, []).append((kind, list(refs), payload_digest(payload)))
                slot = self.replied.setdefault(key, [])
                slot.append(None)  # stays None where the ask fails
                at = len(slot) - 1
        backend = self.backends[b]
        size = wants_rendered_frames(backend)
        if size is not None and self.render is not None:
            rgbs = self.render([(b, v.request_id) for v in views], size)
            views = [replace(v, rgb=rgb) for v, rgb in zip(views, rgbs)]
        try:
            if is_privileged(backend):  # the oracle: ceilings only
                reply = backend.answer(kind, payload, views, self.keys[b], truth=self.truth[b])
            else:  # what the harness chose to show, and nothing of the instance or the true pose
                reply = backend.answer(kind, payload, [replace(v, pose=None) for v in views], self.keys[b])
        except ReasonerFatal as e:
            self.fatal = e
            raise
        except ReasonerError as e:  # the harness sees it as "reasoner unavailable"; the outcome counts it
            if key.endswith(SHADOW):  # a shadow parent's ask: the child's outcome counts its own only
                raise
            with self._lock:
                self.unavailable[b][0] += 1
                self.unavailable[b][1] = str(e)[:300]
            raise
        reply = validate_reply(kind, reply)
        if slot is not None:
            slot[at] = reply_flags(reply)
        return reply

    def prepare(self, views: dict) -> None:
        """Hand each backend that batches its perception (``prepare``) the boundary's new views of
        the instances it serves, before their harnesses ask about them."""
        rows: dict = {}
        for b, v in views.items():
            backend = self.backends[b]
            if hasattr(backend, "prepare"):
                rows.setdefault(id(backend), (backend, []))[1].append(v)
        for backend, vs in rows.values():
            backend.prepare(vs)

    def note_unavailable(self, b: int, outcome: "Outcome") -> None:
        """Record the failed asks in the outcome; an unsuccessful rollout names them in its reason."""
        n, last = self.unavailable[b]
        outcome.reasoner_unavailable = n
        if n and not outcome.metrics.get("success"):
            outcome.reason = (f"{outcome.reason}; " if outcome.reason else "") + \
                f"reasoner unavailable at {n} ask(s), last: {last}"


def payload_digest(payload: dict) -> str:
    """An ask's payload, for telling two asks apart: 16 hex digits of its canonical JSON."""
    return hashlib.blake2b(json.dumps(payload, sort_keys=True, default=str).encode(), digest_size=8).hexdigest()
