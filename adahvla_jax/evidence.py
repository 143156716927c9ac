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


def sample(doc: dict, n: int = 6) -> list[dict]:
    """``n`` of a rollout's records with a frame, evenly spaced over its decisions (first and last included)."""
    recs = [r for r in doc["records"] if "frame_jpeg" in r]
    return recs if len(recs) <= n else [recs[round(i * (len(recs) - 1) / (n - 1))] for i in range(n)]


def contact_sheet(doc: dict, n: int = 6, cols: int = 3) -> np.ndarray:
    """One rgb image: ``sample(doc, n)``'s frames in rows of ``cols``, each labelled with its request id."""
    tiles = []
    for rec in sample(doc, n):
        img = cv2.cvtColor(cv2.imdecode(np.frombuffer(rec["frame_jpeg"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        cv2.putText(img, f"R_{rec['R']}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % cols)
    return np.concatenate([np.concatenate(tiles[i:i + cols], 1) for i in range(0, len(tiles), cols)], 0)


def main(argv=None) -> int:
    """``python -m adahvla_jax.evidence ROLLOUT.msgpack --out sheet.png [--n 6]``: a rollout's frames
    (the format by the suffix: .png, .jpg)."""
    import argparse
    ap = argparse.ArgumentParser(prog="python -m adahvla_jax.evidence", description=main.__doc__)
    ap.add_argument("rollout", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=6)
    args = ap.parse_args(argv)
    if not cv2.imwrite(str(args.out), cv2.cvtColor(contact_sheet(read(args.rollout), args.n), cv2.COLOR_RGB2BGR)):
        raise SystemExit(f"error: could not write {args.out}")
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
