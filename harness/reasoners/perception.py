"""What a perceiving reasoner makes of one frame: blobs of semantic codes, how hard each is to
judge, and deterministic "coins" keyed by what is seen.

Shared by the navigation and table-top perceiving reasoners (harness.reasoners.perceiving,
perceiving_arm). Everything here reads only a frame's arrays (segmentation, depth), never a pose.

Difficulty of judging a blob is in [0, 1], combined from four cues, each in [0, 1]:
  size      few pixels (below ``full_pixels``)
  range     far (nearest depth over ``far_m``)
  occlusion share of the blob's outline that is the frame border or a nearer thing of another code,
            weighted down for a large blob
  viewpoint seen edge-on: apparent width well below the width the class shows face-on (optional),
            weighted down for a large blob
A decision is wrong with probability ``(1 - skill) * gain * difficulty``: skill 1 perceives
perfectly (what the frames show, no more), skill 0 guesses at every hard view.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Blob:
    """One semantic code's pixels in one frame."""

    code: int
    pixels: int
    row: float  # centroid (pixels)
    col: float
    cols: tuple  # (first, last) column
    rows: tuple  # (first, last) row
    near: float  # nearest depth (m)
    depth: float  # median depth (m)
    occlusion: float  # [0, 1] share of the outline cut by the border or a nearer other code
    width: int  # image width the blob lives in

    def summary(self) -> tuple:
        """A coarse, quantised view of the blob: what makes two views 'the same view'."""
        return (self.code, int(math.log2(self.pixels + 1) * 2), int(self.col * 4 / self.width),
                int(self.near / 0.25), int(self.occlusion * 4))


def blobs(seg: np.ndarray, depth: np.ndarray, min_code: int, occluders: int) -> dict[int, Blob]:
    """Blobs of every code >= min_code. A neighbour pixel occludes when its code is >= occluders
    (a thing, not floor or table), differs, and is nearer by more than 5 cm. (Depths are finite:
    ray distances within the camera's range.)"""
    return blobs_many(np.asarray(seg)[None], np.asarray(depth)[None], min_code, occluders)[0]


def blobs_many(seg: np.ndarray, depth: np.ndarray, min_code: int, occluders: int) -> list[dict[int, Blob]]:
    """``blobs`` of n frames of one size ([n, H, W]) in one vectorised pass: the same blobs, number
    for number, as one frame at a time (each frame's pixels are grouped apart, in the same order)."""
    seg = np.asarray(seg)
    depth = np.asarray(depth, np.float32)
    n_frames, W = seg.shape[0], seg.shape[2]
    edge, cut = _outline(seg, depth, occluders)
    flat, flat_depth = seg.reshape(n_frames, -1), depth.reshape(n_frames, -1)
    frame, px = np.nonzero(flat >= min_code)  # frame by frame, pixels in order
    out: list[dict[int, Blob]] = [{} for _ in range(n_frames)]
    if not len(px):
        return out
    code, d = flat[frame, px], flat_depth[frame, px]
    order = np.lexsort((d, code, frame))  # by frame, code, then depth within a code
    frame, px, code, d = frame[order], px[order], code[order], d[order]
    starts = np.flatnonzero(np.r_[True, (code[1:] != code[:-1]) | (frame[1:] != frame[:-1])])
    n = np.diff(np.r_[starts, len(px)])
    rows, cols = px // W, px % W
    mid = starts + (n - 1) // 2  # the median: the middle depth, or the mean of the middle two
    median = np.where(n % 2 == 1, d[mid], (d[mid] + d[np.minimum(mid + 1, len(px) - 1)]) / np.float32(2))
    per_blob = (frame[starts], code[starts], n, np.add.reduceat(rows, starts) / n, np.add.reduceat(cols, starts) / n,
                np.minimum.reduceat(cols, starts), np.maximum.reduceat(cols, starts),
                np.minimum.reduceat(rows, starts), np.maximum.reduceat(rows, starts), d[starts], median,
                np.add.reduceat(cut[frame, rows, cols], starts) / np.maximum(np.add.reduceat(edge[frame, rows, cols], starts), 1))
    # one conversion to Python numbers per array, not one per blob and field (this runs every boundary)
    for f, c, k, row, col, c0, c1, r0, r1, near, med, occ in zip(*(a.tolist() for a in per_blob)):
        out[f][c] = Blob(c, k, row, col, (c0, c1), (r0, r1), near, med, occ, W)
    return out


def _outline(seg: np.ndarray, depth: np.ndarray, occluders: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of each frame ([n, H, W]), of its 4 neighbours: how many are outline (the border
    or another code) and how many of those cut the blob (the border, or a nearer occluder of
    another code)."""
    edge = np.zeros(seg.shape, np.int32)
    cut = np.zeros(seg.shape, np.int32)
    below = depth - 0.05
    for a in (1, 2):  # rows, then columns: each pixel against its next and its previous neighbour
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[a], hi[a] = slice(None, -1), slice(1, None)
        lo, hi = tuple(lo), tuple(hi)
        differs = seg[lo] != seg[hi]
        edge[lo] += differs
        edge[hi] += differs
        cut[lo] += differs & (seg[hi] >= occluders) & (depth[hi] < below[lo])
        cut[hi] += differs & (seg[lo] >= occluders) & (depth[lo] < below[hi])
        for end in (0, -1):  # the border
            side = [slice(None)] * 3
            side[a] = end
            edge[tuple(side)] += 1
            cut[tuple(side)] += 1
    return edge, cut


def difficulty(blob: Blob, full_pixels: float, far_m: float, viewpoint: float = 0.0) -> float:
    size = max(0.0, 1.0 - blob.pixels / full_pixels)
    rng = min(1.0, max(0.0, blob.near / far_m))
    occ = min(1.0, blob.occlusion) * (0.3 + 0.7 * size)  # a big thing half out of view is still plain
    view = min(1.0, max(0.0, viewpoint)) * (0.3 + 0.7 * size)
    parts = (size, rng ** 2, occ, view)
    return 1.0 - float(np.prod([1.0 - p for p in parts]))


def colour_similarity(a, b, scale: float = 0.35) -> float:
    """1 for the same colour, falling to 0 at an RGB distance of ``scale``."""
    return max(0.0, 1.0 - float(np.linalg.norm(np.asarray(a) - np.asarray(b))) / scale)


def uniform(*parts) -> float:
    """A deterministic number in [0, 1) from what is asked and what is seen (no per-call coin)."""
    h = hashlib.sha256(repr(parts).encode()).digest()
    return int.from_bytes(h[:8], "big") / 2 ** 64


def normal(*parts) -> float:
    """A deterministic standard normal from the same kind of key (Box-Muller)."""
    u1, u2 = uniform("n1", *parts), uniform("n2", *parts)
    return math.sqrt(-2.0 * math.log(max(u1, 1e-12))) * math.cos(2 * math.pi * u2)


def check_skill(skill: float) -> float:
    if not 0.0 <= float(skill) <= 1.0:
        raise ValueError(f"reasoner skill must be in [0, 1], got {skill!r} (--reasoner-skill)")
    return float(skill)


MISS_GAIN = 1.5  # miss probability = (1 - skill) * MISS_GAIN * difficulty
CONFUSE_GAIN = 1.5  # confusion probability = (1 - skill) * CONFUSE_GAIN * similarity * (...)


class Perceiver:
    """What both worlds' perceiving reasoners share: one call, text-only planning, per-call caches,
    the detection of a target among its look-alikes. Subclasses set ``planner`` (an object whose
    ``_plan`` parses the instruction text) and ``codes`` (the (first, last) semantic codes to find
    blobs of, as ``blobs`` takes them), and define ``_difficulty(blob)``, ``_confusability(code,
    other)`` and ``_goal_status`` / ``_task_status`` from the frames alone."""

    name = "perceiving"
    privileged = False  # never given the instance record or true poses
    planner = None
    codes = (0, 0)
    min_pixels = 2  # fewer and nothing is seen

    CACHE_FRAMES = 4096  # frames whose blobs are kept: a frame is judged again at later boundaries

    def __init__(self, skill: float = 0.8, seed: int = 0):
        self.skill = check_skill(skill)
        self.seed = seed
        self._fresh_cache()

    def _fresh_cache(self) -> None:
        self._cache: OrderedDict = OrderedDict()  # (ids of seg, depth) -> (seg, depth, blobs), oldest first
        self._lock = threading.Lock()  # the engine serves several asks at once

    def __getstate__(self) -> dict:  # what travels to a local process: no cache, no lock
        return {k: v for k, v in self.__dict__.items() if k not in ("_cache", "_lock")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._fresh_cache()

    def answer(self, kind: str, payload: dict, frames: list, key: str, truth: dict | None = None) -> dict:
        """``key`` names the rollout's draw (instance, seed, repeat; engine.draw_key): every
        misjudgement is drawn from it and the view, so the same view errs alike within a rollout
        and in a parent and child on the same draw, and independently across draws."""
        if kind == "plan":
            return self.planner._plan(payload["instruction"])
        if not frames:
            raise ValueError(f"{kind} needs at least one frame (payload 'frames': [R_i, ...])")
        me = self._for_draw(key) if key else self
        if kind == "goal_status":
            return me._goal_status(payload["goal"], frames)
        if kind == "task_status":
            return me._task_status(payload["remaining"], frames)
        raise ValueError(f"unknown reasoner query {kind!r}")

    def _for_draw(self, key: str) -> "Perceiver":
        """This reasoner with its noise keyed by (seed, draw); the frame cache and its lock are shared."""
        me = object.__new__(type(self))
        me.__dict__.update(self.__dict__)
        me.seed = (self.seed, key)
        return me

    def prepare(self, frames: list) -> None:
        """Find the blobs of many frames at once (the engine hands over each boundary's new views
        before the harnesses ask about them): ``_blobs`` then finds them cached. The same blobs as
        one frame at a time (blobs_many), in one vectorised pass instead of one per ask."""
        todo: dict = {}
        with self._lock:
            for f in frames:
                k = (id(f.segmentation), id(f.depth))
                if k not in self._cache:
                    todo.setdefault(np.shape(f.segmentation), {})[k] = f
        for group in todo.values():
            fs = list(group.values())
            found = blobs_many(np.stack([f.segmentation for f in fs]), np.stack([f.depth for f in fs]), *self.codes)
            with self._lock:
                for (k, f), blobs_of in zip(group.items(), found):
                    self._remember(k, f, blobs_of)

    def _remember(self, k, frame, found: dict) -> dict:
        mine = {c: b for c, b in found.items() if b.pixels >= self.min_pixels}
        self._cache[k] = (frame.segmentation, frame.depth, mine)  # under the lock
        while len(self._cache) > self.CACHE_FRAMES:
            self._cache.popitem(last=False)
        return mine

    def _blobs(self, frame) -> dict:
        """The frame's blobs by semantic code, found once per frame: each call gets its own copies
        of the views but the same arrays, and blobs are a function of the arrays alone (the entry
        holds them, so their ids are not reused while cached)."""
        k = (id(frame.segmentation), id(frame.depth))
        with self._lock:
            hit = self._cache.get(k)
            if hit is not None:
                self._cache.move_to_end(k)
                return hit[2]
        found = blobs(frame.segmentation, frame.depth, *self.codes)
        with self._lock:
            return self._remember(k, frame, found)

    def detect(self, frame, code: int) -> Blob | None:
        """The blob this frame's viewer takes for the target: the target's own, a look-alike's, or
        None (not in view, or missed)."""
        found = self._blobs(frame)
        lapse = 1.0 - self.skill
        own = found.get(code)
        if own is not None and uniform(self.seed, "miss", own.summary()) < lapse * MISS_GAIN * self._difficulty(own):
            own = None
        best, best_u = own, 1.0
        for other, blob in found.items():
            sim = self._confusability(code, other)
            if sim <= 0.0:
                continue
            p = lapse * CONFUSE_GAIN * sim * (0.5 + 0.5 * self._difficulty(blob))
            if own is not None:  # with the real one in view a look-alike fools it less
                p *= 0.5 * (1.0 + self._difficulty(own))
            u = uniform(self.seed, "confuse", code, blob.summary(), None if own is None else own.summary())
            if u < p and u < best_u:
                best, best_u = blob, u
        return best
