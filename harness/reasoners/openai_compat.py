"""A reasoner backend for any OpenAI-compatible Chat Completions server, through harness.llm.

One ``OpenAIReasoner`` is shared by the engine's threads; its ``ChatClient`` is thread-safe. Each
world has its own prompts (``harness/prompts/<world>/``): the Go2 navigation wording would mislead
a VLM looking at a table top. A call that gets no valid reply raises ReasonerError, which the
harness sees as "reasoner unavailable"; every attempt is a line of the client's call log.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from harness.api import REASONER_KINDS, ReasonerError, ReasonerFatal
from harness.llm import CallLog, ChatClient, LLMCallError, TokenBudget
from harness.reasoners.base import FrameView
from harness.reasoners.schema import validate_reply

FATAL_STATUSES = ("http_401", "http_403", "http_404", "refused_by_cap")
_NO_MODEL = ("model not found", "model_not_found", "does not exist", "unknown model", "no such model")
PROMPTS_DIR = Path(__file__).resolve().parent.parent / "prompts"
WORLDS = ("navigation", "tabletop")


def prompts_dir(world: str) -> Path:
    """The prompt folder of a world (navigation: the Go2; tabletop: the Panda)."""
    if world not in WORLDS:
        raise ValueError(f"no reasoner prompts for world {world!r}; known: {', '.join(WORLDS)} "
                         "(or pass prompts=<folder holding plan.md, goal_status.md, task_status.md>)")
    return PROMPTS_DIR / world


def is_fatal(exc: LLMCallError) -> bool:
    """A failure no retry at a later decision can fix: the key (401, 403), the endpoint or the model
    (404, or a server's "model not found" under another code), the spend cap."""
    text = str(exc).lower()
    return exc.status in FATAL_STATUSES or (exc.status.startswith("http_4") and any(m in text for m in _NO_MODEL))


def fatal_reasoner(*backends) -> ReasonerFatal | None:
    """The first fatal error among these reasoner backends (None: none has one)."""
    return next((b.fatal for b in backends if isinstance(getattr(b, "fatal", None), ReasonerFatal)), None)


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


class OpenAIReasoner:
    """Answers reasoner queries (``plan``, ``goal_status``, ``task_status``) via Chat Completions.

    ``world`` picks the prompts (``prompts`` overrides with a folder). ``usage`` counts
    ``prompt_tokens`` and ``completion_tokens`` (the server's, else estimated), ``requests`` (HTTP
    requests sent, retries included) and ``failures`` (attempts that failed). ``call_log`` is where
    attempts are recorded (a CallLog; the evaluator points it at the run folder).

    ``frame_size`` (width, height; default 320 x 240, envs_mjx.render.REASONER_SIZE) asks the engine
    for lit RGB frames from the renderer at that size instead of the worlds' low-resolution ray-cast
    (adahvla_jax.worlds.boundary_frames); None takes the boundary views as they are. Each frame is
    sent as a JPEG whose longer side is ``image_size`` (default 320: the rendered frame unscaled).
    """

    def __init__(self, base_url: str, model: str, api_key: str | None = None, timeout_s: float = 60.0,
                 retries: int = 2, image_size: int = 320, max_tokens: int = 512,
                 prompts: Path | str | None = None, world: str = "navigation", backoff_s: float = 0.25,
                 max_tokens_total: int | None = None, retry_after_cap_s: float = 30.0,
                 image_tokens: int = 300, call_log: CallLog | None = None, seed: int = 0,
                 frame_size: tuple[int, int] | None = (320, 240), budget: TokenBudget | None = None):
        if image_size < 1:
            raise ValueError(f"need image_size >= 1, got {image_size}")
        folder = Path(prompts) if prompts is not None else prompts_dir(world)
        missing = [k for k in REASONER_KINDS if not (folder / f"{k}.md").is_file()]
        if missing:
            raise ValueError(f"prompt folder {folder} lacks {', '.join(k + '.md' for k in missing)}")
        # Read eagerly so a missing prompt fails at construction, not mid-rollout in a worker thread.
        self._prompts = {k: (folder / f"{k}.md").read_text(encoding="utf-8") for k in REASONER_KINDS}
        self.world, self.prompts = world, folder
        self.image_size, self.frame_size = image_size, frame_size
        self.client = ChatClient(base_url, model, api_key, timeout_s=timeout_s, retries=retries,
                                 max_tokens=max_tokens, max_tokens_total=max_tokens_total, backoff_s=backoff_s,
                                 backoff_cap_s=2.0, retry_after_cap_s=retry_after_cap_s,
                                 image_tokens=image_tokens, log=call_log, seed=seed, budget=budget)
        self.fatal: ReasonerFatal | None = None  # set once: later asks fail at once, without a request

    base_url = property(lambda self: self.client.base_url)
    model = property(lambda self: self.client.model)
    usage = property(lambda self: self.client.usage)

    @property
    def call_log(self) -> CallLog:
        return self.client.log

    @call_log.setter
    def call_log(self, log: CallLog | None) -> None:
        self.client.log = log if log is not None else CallLog(None)

    def __repr__(self) -> str:
        return f"OpenAIReasoner(base_url={self.base_url!r}, model={self.model!r}, world={self.world!r})"

    def answer(self, kind: str, payload: dict, frames: list[FrameView], key: str = "",
               truth: dict | None = None) -> dict:
        """Ask ``kind`` about ``payload`` and ``frames``; return the validated reply dict.

        Raises ValueError for an unknown kind and ReasonerError once the call has failed;
        ReasonerFatal (a ReasonerError) where no later call can succeed (see :func:`is_fatal`), and
        for every ask after that one, without sending it.
        """
        if kind not in self._prompts:
            raise ValueError(f"unknown reasoner kind {kind!r}; known kinds: {', '.join(REASONER_KINDS)}")
        if self.fatal is not None:
            raise self.fatal
        try:
            return self.client.complete(kind, self._messages(kind, payload, frames),
                                        lambda reply: validate_reply(kind, reply), key=key)
        except LLMCallError as exc:
            if is_fatal(exc):
                self.fatal = ReasonerFatal(f"the reasoner at {self.base_url} (model {self.model!r}) cannot answer: "
                                           f"{str(exc)[:300]}")
                raise self.fatal from None
            raise ReasonerError(f"reasoner {exc}") from None

    def _messages(self, kind: str, payload: dict, frames: list[FrameView]) -> list[dict]:
        content: list[dict] = [{"type": "text", "text": json.dumps(payload, default=_json_default)}]
        for frame in frames:
            content.append({"type": "text", "text": f"Image R_{frame.request_id} at t={frame.time:.2f} s:"})
            content.append({"type": "image_url",
                            "image_url": {"url": encode_frame(frame.rgb, self.image_size)}})
        return [{"role": "system", "content": self._prompts[kind]}, {"role": "user", "content": content}]
