"""What every reasoner backend receives: one call signature for offline stand-ins, the oracle and
real VLMs alike.

    reply = backend.answer(kind, payload, frames, key)                 # every backend
    reply = backend.answer(kind, payload, frames, key, truth=truth)    # privileged backends only

``frames`` are the boundary frames the harness chose to send (``payload["frames"]``), each with the
proprioception the harness received at that boundary; ``key`` names the rollout ("instance/r<k>",
the same for parent and child revisions, so they can be compared step by step). The engine fills
``FrameView.pose`` and passes ``truth`` (the instance record) ONLY to a backend whose ``privileged``
attribute is true: the ``oracle`` reasoner, used for ceilings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class FrameView:
    """One stored boundary frame (arrays [H, W] / [H, W, 3]) as a reasoner may see it."""

    request_id: int
    time: float
    rgb: np.ndarray  # uint8 [H, W, 3]
    depth: np.ndarray  # float32 metres [H, W]
    segmentation: np.ndarray  # int16 semantic code per pixel, -1 = background
    proprioception: dict  # what the harness received at this boundary (odometry, end effector, ...)
    pose: np.ndarray | None = None  # true robot state; None unless the backend is privileged


class ReasonerBackend(Protocol):
    name: str
    privileged: bool

    def answer(self, kind: str, payload: dict, frames: list[FrameView], key: str,
               truth: dict | None = None) -> dict: ...

    # Optional: ``prepare(frames: list[FrameView]) -> None``, given each boundary's new views before
    # any ask about them (work shared over the batch; it must change no answer).


def is_privileged(backend: Any) -> bool:
    return bool(getattr(backend, "privileged", False))
