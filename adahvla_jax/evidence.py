"""Per-rollout evidence aligned by request id R_i: what the harness saw (JPEG), what it decided,
what the VLA did, where the robot went, and which harness source (digest) produced it.

One msgpack file per rollout under ``<out>/evidence/``; read back with :func:`read`.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import msgpack
import numpy as np


def jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def safe_name(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", key)


class EvidenceLog:
    """Evidence of a batch; ``out`` is one folder, or one folder per item (a batch holding several
    candidates writes each candidate's rollouts under its own folder)."""

    def __init__(self, out, items):
        outs = list(out) if isinstance(out, (list, tuple)) else [out] * len(items)
        self.dirs = [Path(o) / "evidence" for o in outs]
        for d in set(self.dirs):
            d.mkdir(parents=True, exist_ok=True)
        self.items = items
        self.records = [dict() for _ in items]  # R_i -> record

    def decision(self, b: int, R: int, t: float, pose, rgb, handoff: dict) -> None:
        self.records[b][R] = {"R": R, "t": round(float(t), 3), "pose": [float(x) for x in pose],
                              "frame_jpeg": jpeg(rgb), "handoff": handoff}

    def segment(self, b: int, R: int, actions: list[str], poses: np.ndarray) -> None:
        rec = self.records[b].setdefault(R, {"R": R})
        rec["vla_actions"] = actions
        rec["segment_poses"] = np.round(np.asarray(poses, float), 4).tolist()

    def outcome(self, b: int, outcome: dict, path: np.ndarray) -> None:
        it = self.items[b]
        doc = {"key": it.key, "harness_digest": it.digest, "instance": it.instance["id"],
               "repeat": it.repeat, "outcome": outcome,
               "path": np.round(np.asarray(path, float), 4).tolist(),
               "records": [self.records[b][r] for r in sorted(self.records[b])]}
        (self.dirs[b] / f"{safe_name(it.key)}.msgpack").write_bytes(msgpack.packb(doc, use_bin_type=True))
        self.records[b] = {}


def read(path: Path | str) -> dict:
    return msgpack.unpackb(Path(path).read_bytes(), raw=False)
