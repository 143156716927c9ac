"""The harness contract: what a harness revision reads and what it must hand back.

A harness revision is one plain ``.py`` file that defines

    API_VERSION = 1
    def reset(task: Task, reasoner: Reasoner) -> state          # m_0
    def step(state, obs: Observation, reasoner: Reasoner) -> Handoff

``state`` is anything picklable (the harness memory m_t). It lives in the worker process and travels
to the engine only as opaque bytes, so a revision can keep whatever it likes there. ``step`` returns a
:class:`Handoff`: the VLA query q_t, the context kappa_t (which frames, buffer refresh), the new state
m_{t+1} and the stop flag z_t. Nothing here imports JAX: harness code never enters a trace.

This module is plain data with validation; it is imported both by the engine and inside the sandboxed
worker, so it must stay dependency-free (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

API_VERSION = 1

PROGRESS = ("hold", "advance", "rollback", "complete")
MODES = ("execute", "recover")


@dataclass(frozen=True)
class Frame:
    """One egocentric camera frame at a decision boundary (arrays are [H, W] / [H, W, 3])."""

    request_id: int  # R_i of the boundary at which it was taken
    time: float  # episode seconds
    rgb: np.ndarray  # uint8 [H, W, 3]
    depth: np.ndarray  # float32 metres [H, W]; the camera range where nothing is hit
    segmentation: np.ndarray  # int16 semantic code per pixel, -1 = background (see envs_mjx.go2.constants)


@dataclass(frozen=True)
class Observation:
    """New evidence at decision boundary R_i."""

    request_id: int
    time: float
    frame: Frame
    executor_feedback: dict  # {"stopped": bool, "last_action": str, "actions": [str, ...]}
    proprioception: dict  # {"odometry": [x, y, yaw] relative to start, "speed": float}


@dataclass(frozen=True)
class Task:
    """What the harness is told at reset: the instruction and the world's vocabulary, never goals."""

    instance_id: str
    instruction: str
    suite: str
    options: dict = field(default_factory=dict)  # runtime ablations and harness parameters


@dataclass(frozen=True)
class Handoff:
    """The harness's output at one boundary (paper: q_t, kappa_t, m_{t+1}, z_t)."""

    query: str  # q_t, the VLA's instruction until the next boundary
    state: Any  # m_{t+1}
    stop: bool = False  # z_t: the harness declares the task complete
    refresh: bool = False  # kappa_t: clear the VLA's visual buffer before this segment
    vla_frames: int = 4  # kappa_t: how many recent buffered frames the VLA attends to (1..8)
    progress: str = "hold"
    mode: str = "execute"
    goal_index: int = 0
    evidence: str = ""
    mechanisms: tuple = ()  # names of the harness mechanisms that acted at this boundary


class HandoffError(ValueError):
    """A harness returned something that is not a valid Handoff."""


def check_handoff(value: Any) -> Handoff:
    """Validate a harness's return value; raise HandoffError naming the bad field."""
    if not isinstance(value, Handoff):
        raise HandoffError(f"step() must return harness.api.Handoff, got {type(value).__name__}")
    if not isinstance(value.query, str):
        raise HandoffError(f"Handoff.query must be str, got {type(value.query).__name__}")
    if len(value.query) > 2000:
        raise HandoffError(f"Handoff.query is {len(value.query)} characters; the limit is 2000")
    for name in ("stop", "refresh"):
        if not isinstance(getattr(value, name), (bool, np.bool_)):
            raise HandoffError(f"Handoff.{name} must be bool, got {getattr(value, name)!r}")
    if not isinstance(value.vla_frames, (int, np.integer)) or not 1 <= value.vla_frames <= 8:
        raise HandoffError(f"Handoff.vla_frames must be an int in 1..8, got {value.vla_frames!r}")
    if value.progress not in PROGRESS:
        raise HandoffError(f"Handoff.progress must be one of {PROGRESS}, got {value.progress!r}")
    if value.mode not in MODES:
        raise HandoffError(f"Handoff.mode must be one of {MODES}, got {value.mode!r}")
    if not isinstance(value.goal_index, (int, np.integer)) or value.goal_index < 0:
        raise HandoffError(f"Handoff.goal_index must be a non-negative int, got {value.goal_index!r}")
    if not isinstance(value.evidence, str):
        raise HandoffError("Handoff.evidence must be str")
    if not all(isinstance(m, str) for m in value.mechanisms):
        raise HandoffError("Handoff.mechanisms must be a tuple of str")
    return value


def handoff_record(h: Handoff) -> dict:
    """The JSON-safe part of a Handoff (everything but the state), as sent to the engine."""
    return {
        "query": h.query, "stop": bool(h.stop), "refresh": bool(h.refresh),
        "vla_frames": int(h.vla_frames), "progress": h.progress, "mode": h.mode,
        "goal_index": int(h.goal_index), "evidence": h.evidence[:2000],
        "mechanisms": [str(m) for m in h.mechanisms],
    }


class Reasoner(Protocol):
    """The runtime reasoning agent as a harness sees it.

    ``ask(kind, **payload)`` returns a dict. Kinds and replies (the same for every backend):

    - ``plan``: payload ``instruction: str`` -> ``{"goals": [{"instruction": str, "completion": str,
      "target": str}]}``; ``target`` names what marks the goal ("blue doorway", "red sofa").
    - ``goal_status``: payload ``goal: dict`` (one of the planned goals), ``frames: [R_i, ...]`` (the
      boundaries whose frames the reasoner may look at, latest last) -> ``{"reached": bool, "visible":
      bool, "direction": "ahead"|"left"|"right"|"behind"|"unknown", "evidence": str}``. ``direction``
      is where the target lies relative to the latest frame's heading, as far as the frames show it.
    - ``task_status``: payload ``remaining: [goal, ...]`` (goals not yet confirmed, last = final),
      ``frames: [R_i, ...]`` -> ``{"complete": bool, "evidence": str}``.

    A reply that cannot be obtained (timeout, malformed JSON after retries) raises ReasonerError;
    the harness may catch it and hold.
    """

    def ask(self, kind: str, **payload: Any) -> dict: ...


class ReasonerError(RuntimeError):
    """The reasoner could not answer (timeout, transport failure, malformed reply)."""


class ReasonerFatal(ReasonerError):
    """The reasoner can never answer in this run (HTTP 401, 403, 404, an unknown model, the spend cap):
    asking again at the next decision would fail the same way, so the run stops with this line."""


REASONER_KINDS = ("plan", "goal_status", "task_status")
DIRECTIONS = ("ahead", "left", "right", "behind", "unknown")
