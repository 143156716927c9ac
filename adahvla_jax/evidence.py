"""Per-rollout evidence aligned by request id R_i: what the harness saw (JPEG), what it decided,
what the VLA did, where the robot went, and which harness source (digest) produced it.

One msgpack file per rollout under ``<out>/evidence/``; read back with :func:`read`.

Size. A rollout's file is about 50-100 kB on a CPU (the 40x30 ray-cast frames upscaled, JPEG
about 1 kB each) and up to 1-2 MB with the 320x240 rendered frames of an accelerator run; the frames
are two thirds of it on a CPU and nearly all of it when rendered. ``level`` bounds it
(``--evidence``): ``frames`` (the default) keeps every decision's frame, but a frame identical to the
rollout's previous one (a stalled robot, a still table) is stored once and referenced
(``frame_same_as``: about a fifth of the frames of a navigation run); ``decisions`` keeps the
decisions, poses and actions without frames (about a third of the bytes; what the adaptation agents
read); ``none`` writes no evidence (evaluate only: adaptation reads the decisions). No level changes
a rollout: the evidence is written after the decisions are made.
"""

from __future__ import annotations

import os
import re
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable

import cv2
import msgpack
import numpy as np


def jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    # optimized Huffman tables: the same pixels decoded, a third fewer bytes on the small ray-cast frames
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_OPTIMIZE, 1])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def safe_name(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", key)


LEVELS = ("none", "decisions", "frames")


def check_level(level: str, allowed=LEVELS) -> str:
    if level not in allowed:
        raise ValueError(f"unknown --evidence level {level!r}; known here: {', '.join(allowed)}")
    return level


class EvidenceLog:
    """Evidence of a batch; ``out`` is one folder, or one folder per item (a batch holding several
    candidates writes each candidate's rollouts under its own folder). ``level``: see the module doc
    (``none`` is the caller's: it makes no log)."""

    def __init__(self, out, items, level: str = "frames"):
        self.frames = check_level(level, ("decisions", "frames")) == "frames"
        self._last: dict = {}  # b -> (R, rgb) of the rollout's latest stored frame
        outs = list(out) if isinstance(out, (list, tuple)) else [out] * len(items)
        self.dirs = [Path(o) / "evidence" for o in outs]
        for d in set(self.dirs):
            d.mkdir(parents=True, exist_ok=True)
        self.items = items
        self.records = [dict() for _ in items]  # R_i -> record

    def decision(self, b: int, R: int, t: float, pose, rgb, handoff: dict, asks: list | None = None,
                 replies: list | None = None, feedback: dict | None = None) -> None:
        """``asks``: what the harness asked the reasoner at R, [(kind, frame ids, payload digest)] (the
        recorded rollout a child's attribution replays: adahvla_jax.attribution.recorded);
        ``replies``: each ask's reply flags (None where it failed); ``feedback``: the executor
        feedback the harness observed at R (its true/false entries: stopped, failed, holding)."""
        rec = {"R": R, "t": round(float(t), 3), "pose": [float(x) for x in pose], "handoff": handoff}
        if asks:
            rec["asks"] = [[k, list(f), p] for k, f, p in asks]
            rec["replies"] = list(replies or [None] * len(asks))
        if feedback:
            rec["feedback"] = {k: v for k, v in feedback.items() if isinstance(v, bool)}
        if self.frames:
            rgb = np.asarray(rgb)
            last = self._last.get(b)
            if last is not None and last[1].shape == rgb.shape and np.array_equal(last[1], rgb):
                rec["frame_same_as"] = last[0]  # read() puts the bytes back
            else:
                rec["frame_jpeg"] = jpeg(rgb)
                self._last[b] = (R, rgb.copy())
        self.records[b][R] = rec

    def segment(self, b: int, R: int, actions: list[str], poses: np.ndarray) -> None:
        rec = self.records[b].setdefault(R, {"R": R})
        rec["vla_actions"] = actions
        rec["segment_poses"] = np.round(np.asarray(poses, float), 4).tolist()

    def outcome(self, b: int, outcome: dict, path: np.ndarray) -> None:
        it = self.items[b]
        doc = {"key": it.key, "harness_digest": it.digest, "instance": it.instance["id"],
               "repeat": it.repeat, "seed": outcome.get("seed"), "outcome": outcome,
               "path": np.round(np.asarray(path, float), 4).tolist(),
               "asks_recorded": True,  # each decision's record holds what was asked (adahvla_jax.attribution.recorded)
               "records": [self.records[b][r] for r in sorted(self.records[b])]}
        path = self.dirs[b] / f"{safe_name(it.key)}.msgpack"
        tmp = path.with_name(path.name + ".tmp")  # a new file: never a torn one, never through a hard link
        tmp.write_bytes(msgpack.packb(doc, use_bin_type=True))
        os.replace(tmp, path)
        self.records[b] = {}
        self._last.pop(b, None)


def read(path: Path | str) -> dict:
    """One rollout's evidence; a repeated frame's record gets its bytes back (``frame_jpeg``)."""
    doc = msgpack.unpackb(Path(path).read_bytes(), raw=False)
    if not isinstance(doc, dict) or not isinstance(doc.get("records"), list):
        return doc  # not a rollout's evidence: the caller says so
    by_r = {r.get("R"): r for r in doc.get("records", [])}
    for r in doc.get("records", []):
        src = by_r.get(r.get("frame_same_as"))
        if "frame_jpeg" not in r and src is not None and "frame_jpeg" in src:
            r["frame_jpeg"] = src["frame_jpeg"]
    return doc


_DERIVED: OrderedDict = OrderedDict()  # (path, what) -> (the file's identity, what it gave)
DERIVED_FILES = 4096  # results kept (least recently used go first)


def derived(path: Path | str, what: Callable[[dict], Any]) -> Any:
    """``what(read(path))``, computed once while the file stays the same one: a parent's evidence is
    read by attribution and assessment at every race stage and round, and decoding it
    costs more than what they take from it. Evidence is replaced whole, never rewritten in place
    (``EvidenceLog.outcome``), so a new write is a new identity (inode, mtime, size). ``what`` must
    be a pure function of the document, and its result is shared: callers only read it."""
    st = os.stat(path)
    key, ident = (os.fspath(path), what), (st.st_ino, st.st_mtime_ns, st.st_size)
    hit = _DERIVED.get(key)
    if hit is not None and hit[0] == ident:
        _DERIVED.move_to_end(key)
        return hit[1]
    value = what(read(path))
    _DERIVED[key] = (ident, value)
    _DERIVED.move_to_end(key)
    while len(_DERIVED) > DERIVED_FILES:
        _DERIVED.popitem(last=False)
    return value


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
    (the format by the suffix: .png, .jpg). Every error is one line (exit 2)."""
    import argparse
    import sys
    ap = argparse.ArgumentParser(prog="python -m adahvla_jax.evidence", description=main.__doc__)
    ap.add_argument("rollout", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=6)
    args = ap.parse_args(argv)

    def fail(msg: str) -> int:
        print(f"error: {msg}", file=sys.stderr)
        return 2
    if args.n < 1:
        return fail(f"--n must be at least 1, got {args.n}")
    if not args.rollout.is_file():
        return fail(f"{args.rollout}: no such file")
    try:
        doc = read(args.rollout)
    except Exception as e:  # noqa: BLE001 - msgpack raises several kinds for a file that is not evidence
        return fail(f"{args.rollout} is not an evidence file (msgpack): {type(e).__name__}: {e}")
    if not isinstance(doc, dict) or not isinstance(doc.get("records"), list):
        return fail(f"{args.rollout} is msgpack but not a rollout's evidence (no records)")
    if not any("frame_jpeg" in r for r in doc["records"] if isinstance(r, dict)):
        return fail(f"{args.rollout} holds no frames (written at --evidence decisions?)")
    if args.out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        return fail(f"--out {args.out}: name a .png or .jpg file")
    try:
        ok = cv2.imwrite(str(args.out), cv2.cvtColor(contact_sheet(doc, args.n), cv2.COLOR_RGB2BGR))
    except cv2.error as e:
        return fail(f"could not write {args.out}: {str(e).strip().splitlines()[-1]}")
    if not ok:
        return fail(f"could not write {args.out}")
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
